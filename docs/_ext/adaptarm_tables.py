"""Tables generated at build time from the code, so that the docs cannot go stale.

Three directives, each used inside an ``{eval-rst}`` block of a MyST page (they emit
reStructuredText):

``adaptarm-materials``
    The object catalog, read with :func:`adaptarm.models.catalog.load_catalog`.
``adaptarm-scenario-fields``
    The field reference of the scenario file: every section of :class:`adaptarm.sim.scenario.
    Scenario` and every field, with its TOML type, unit, default and allowed values. Types and
    defaults come from :func:`dataclasses.fields`, descriptions from the classes' ``Attributes:``
    docstrings, and the allowed values from the validators themselves: each field is given a
    value of the wrong type and the ``allowed`` text of the resulting
    :class:`~adaptarm.errors.ConfigError` is shown.
``adaptarm-scenarios``
    The built-in scenarios (:func:`adaptarm.sim.scenario.list_scenarios`), with what each one
    changes from the defaults.
``adaptarm-scenario-file``
    A scenario file shown as a code block, after :func:`adaptarm.sim.scenario.load_scenario`
    accepted it.
"""

from __future__ import annotations

import dataclasses
import math
import re
import sys
import types
import typing
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.application import Sphinx
from sphinx.errors import ExtensionError
from sphinx.util.docutils import SphinxDirective

# --- reStructuredText helpers ----------------------------------------------------------------


def _cell(text: str) -> str:
    """Make text safe for one cell of a list-table (one logical line)."""
    return " ".join(text.split()) or "\\"


def list_table(
    header: Sequence[str], rows: Sequence[Sequence[str]], *, widths: Sequence[int] | None = None
) -> list[str]:
    """A ``list-table`` directive as lines of reStructuredText."""
    lines = [".. list-table::", "   :header-rows: 1"]
    if widths:
        lines.append("   :widths: " + " ".join(str(w) for w in widths))
    lines.append("")
    for row in [header, *rows]:
        for k, cell in enumerate(row):
            lines.append(("   * - " if k == 0 else "     - ") + _cell(cell))
    lines.append("")
    return lines


def _number(x: float) -> str:
    return f"{x:g}"


class _RstDirective(SphinxDirective):
    """A directive whose output is reStructuredText generated in :meth:`lines`."""

    has_content = False

    def lines(self) -> list[str]:
        raise NotImplementedError

    def run(self) -> list[nodes.Node]:
        container = nodes.container()
        content = StringList(self.lines(), source=f"<{self.name}>")
        self.state.nested_parse(content, self.content_offset, container)
        return container.children


# --- the object catalog ----------------------------------------------------------------------

CUBE_EDGE = 0.05  # [m] the reference object whose mass the table shows


def _swatch(rgba: Sequence[float]) -> str:
    r, g, b, a = rgba
    colour = f"rgba({round(255 * r)}, {round(255 * g)}, {round(255 * b)}, {a:g})"
    return (
        ':raw-html:`<span style="display:inline-block;width:1.2em;height:1.2em;'
        f'vertical-align:middle;border:1px solid #888;background:{colour}"></span>`'
    )


class MaterialsTable(_RstDirective):
    """The packaged material catalog as a table."""

    def lines(self) -> list[str]:
        from adaptarm.models.catalog import load_catalog

        catalog = load_catalog()
        header = [
            "material",
            "density [kg/m³]",
            "friction μ [-]",
            "crush force [N]",
            f"{CUBE_EDGE * 100:g} cm cube [g]",
            "colour",
            "appearance",
        ]
        rows = []
        for name in catalog.materials:  # file order: the order the TOML lists them
            m = catalog.materials[name]
            looks = [
                "rgba (" + ", ".join(_number(c) for c in m.rgba) + ")",
                f"specular {m.specular:g}, shininess {m.shininess:g}",
            ]
            if m.reflectance:
                looks.append(f"reflectance {m.reflectance:g}")
            if m.texture != "none":
                looks.append(f"``{m.texture}`` texture")
            if m.rgba[3] < 1.0:
                looks.append("translucent")
            rows.append(
                [
                    f"``{m.name}``",
                    _number(m.density),
                    _number(m.friction),
                    _number(m.crush_force),
                    f"{m.density * CUBE_EDGE**3 * 1e3:.0f}",
                    _swatch(m.rgba),
                    "; ".join(looks),
                ]
            )
        return [
            ".. role:: raw-html(raw)",
            "   :format: html",
            "",
            *list_table(header, rows, widths=[10, 10, 9, 9, 9, 6, 40]),
        ]


# --- the scenario field reference ------------------------------------------------------------

#: Scenario fields that a file may not set (the loader fills them in).
NOT_IN_FILE = frozenset({"source"})
#: Valid values for the required fields of each section, so that one field at a time can be
#: probed (the rest of the instance must be valid for the probed field's error to surface).
SAMPLES: dict[str, dict[str, Any]] = {
    "BinSpec": {"name": "bin_a", "position": (0.35, 0.5), "accepts": ("metal",)},
    "ObstacleSpec": {"name": "wall", "position": (0.4, 0.3, 0.075), "size": (0.3, 0.02, 0.15)},
    "ObjectSpec": {
        "name": "block",
        "shape": "box",
        "material": "wood",
        "size": (0.05, 0.05, 0.05),
        "position": (0.4, 0.0),
    },
    "Push": {"time": 1.0, "velocity": (0.02, 0.0)},
    "LightSpec": {"name": "key", "position": (0.8, -0.6, 1.6), "direction": (0.0, 0.0, -1.0)},
    "FaultSpec": {"kind": "camera_drop"},
}
_PROBE = "?"  # a value of the wrong type for every number, list and bool validator


def attribute_docs(cls: type) -> dict[str, str]:
    """The ``Attributes:`` section of a Google-style class docstring: name → description."""
    doc = typing.cast(str, cls.__doc__ or "")
    lines = doc.expandtabs().splitlines()
    out: dict[str, str] = {}
    inside = False
    base_indent = None
    current = None
    for line in lines:
        stripped = line.strip()
        if stripped == "Attributes:":
            inside, base_indent, current = True, None, None
            continue
        if not inside:
            continue
        if not stripped:
            continue
        indent = len(line) - len(line.lstrip())
        if base_indent is None:
            base_indent = indent
        if indent < base_indent:
            break  # the next section
        match = re.match(r"(\w+)(?: \(.*?\))?: (.*)", stripped)
        if indent == base_indent and match:
            current = match.group(1)
            out[current] = match.group(2)
        elif current is not None:
            out[current] += " " + stripped
    return out


def _unwrap_optional(tp: Any) -> tuple[Any, bool]:
    args = typing.get_args(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType) and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        return rest[0], True
    return tp, False


def _item_type(tp: Any) -> tuple[Any, int | None] | None:
    """For ``tuple[X, ...]`` → (X, None); ``tuple[X, X]`` → (X, 2); otherwise None."""
    if typing.get_origin(tp) is not tuple:
        return None
    args = typing.get_args(tp)
    if len(args) == 2 and args[1] is Ellipsis:
        return args[0], None
    return args[0], len(args)


def _is_dataclass_type(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _scalar_type(tp: Any) -> str:
    if tp is bool:
        return "boolean"
    if tp is int:
        return "integer"
    if tp is float:
        return "number"
    return "string"  # str and StrEnum


def toml_type(tp: Any) -> str:
    """How a field is written in TOML."""
    tp, optional = _unwrap_optional(tp)
    item = _item_type(tp)
    if _is_dataclass_type(tp):
        text = "table"
    elif item is not None and _is_dataclass_type(item[0]):
        text = "array of tables"
    elif item is not None:
        kind = _scalar_type(item[0])
        text = f"array of {item[1]} {kind}s" if item[1] else f"array of {kind}s"
    else:
        text = _scalar_type(tp)
    return f"{text}, optional" if optional else text


def _toml_value(value: Any) -> str:
    if value is None:
        return "not set"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):  # also StrEnum
        return f'"{value}"'
    if isinstance(value, float | int):
        return _number(value)
    if isinstance(value, tuple | list):
        if value and dataclasses.is_dataclass(value[0]):
            names = [getattr(v, "name", None) for v in value]
            if all(names):
                return f"{len(value)}: " + ", ".join(f'"{n}"' for n in names)
            return f"{len(value)} entries"
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if dataclasses.is_dataclass(value):
        return "its defaults"
    return repr(value)


def default_text(f: dataclasses.Field[Any]) -> str:
    """The default of a field as it would be written in TOML, or "required"."""
    if f.default is not dataclasses.MISSING:
        value = f.default
    elif f.default_factory is not dataclasses.MISSING:
        value = f.default_factory()
    else:
        return "**required**"
    if value is None:
        return "not set"
    if dataclasses.is_dataclass(value):
        return "the section's defaults"
    if isinstance(value, tuple) and value and dataclasses.is_dataclass(value[0]):
        names = [getattr(v, "name", None) for v in value]
        if all(names):
            return f"{len(value)} entries: " + ", ".join(f"``{n}``" for n in names)
        return f"{len(value)} entries"
    return f"``{_toml_value(value)}``"


def unit_of(description: str) -> str:
    """The first ``[unit]`` of a description, ignoring code and numeric ranges like ``[0, 1]``."""
    text = re.sub(r"``.*?``", "", description)
    for match in re.finditer(r"\[([^\[\]]+)\]", text):
        unit = match.group(1).strip()
        if not re.fullmatch(r"[-+\d.eπ ]+,[-+\d.eπ ]+", unit):
            return unit
    return "—"


def _pi_multiple(match: re.Match[str]) -> str:
    """``6.28319`` → ``2π``: ranges of angles read better in multiples of π."""
    x = float(match.group(0))
    halves = 2.0 * x / math.pi
    if x == 0.0 or abs(halves - round(halves)) > 1e-4:
        return match.group(0)
    k = round(halves)
    sign = "-" if k < 0 else ""
    k = abs(k)
    if k % 2 == 0:
        return f"{sign}{k // 2 if k != 2 else ''}π"
    return f"{sign}{k if k != 1 else ''}π/2"


def _allowed_from(err: Exception) -> str:
    allowed = str(getattr(err, "allowed", ""))
    allowed = allowed.replace(" <= ", " ≤ ").replace(">=", "≥")
    return re.sub(r"-?\d+\.\d+", _pi_multiple, allowed)


def _probe(cls: type, name: str, value: Any) -> tuple[str, str] | None:
    """Build ``cls`` with ``name = value``; return (field path, allowed) of the error, if any."""
    from adaptarm.errors import ConfigError

    kwargs = dict(SAMPLES.get(cls.__name__, {}))
    kwargs[name] = value
    try:
        cls(**kwargs)
    except ConfigError as err:
        return err.field, _allowed_from(err)
    except TypeError as err:  # a required field without a sample value
        raise ExtensionError(
            f"cannot probe {cls.__name__}.{name}: {err}; give every required field of "
            f"{cls.__name__} a valid value in SAMPLES (docs/_ext/adaptarm_tables.py)"
        ) from err
    return None


def _list_length_text(allowed: str) -> str:
    """Turn ``"a list of 0 to 8 items"`` into ``"at most 8"`` and the like."""
    match = re.fullmatch(r"a list of (\d+) to (\d+) items", allowed)
    if match:
        lo, hi = match.groups()
        return f"at most {hi}" if lo == "0" else f"{lo} to {hi}"
    match = re.fullmatch(r"a list of at least (\d+) items", allowed)
    if match:
        return "" if match.group(1) == "0" else f"at least {match.group(1)}"
    match = re.fullmatch(r"a list of (\d+) items", allowed)
    return f"exactly {match.group(1)}" if match else allowed


def _anchor(path: str) -> str:
    return "scenario-field-" + (path.replace(".", "-") or "top")


def _section_link(path: str) -> str:
    brackets = f"[[{path}]]" if _is_array(path) else f"[{path}]"
    return f"see :ref:`{brackets} <{_anchor(path)}>`"


def allowed_text(cls: type, f: dataclasses.Field[Any], tp: Any, path: str) -> str:
    """What the field's validator accepts, found by giving it a wrong value."""
    tp, _ = _unwrap_optional(tp)
    item = _item_type(tp)
    if _is_dataclass_type(tp):
        return _section_link(path)
    if item is not None:
        length = _probe(cls, f.name, _PROBE)
        parts = []
        if length is not None and length[0] == f.name:
            counted = _list_length_text(length[1])
            if counted:
                parts.append(counted)
        if _is_dataclass_type(item[0]):
            parts.append(_section_link(path))
            return "; ".join(parts)
        n = item[1] or len(SAMPLES.get(cls.__name__, {}).get(f.name, ())) or 1
        bad = 0 if item[0] is str else _PROBE
        element = _probe(cls, f.name, [bad] * n)
        if element is not None and element[0].startswith(f"{f.name}["):
            parts.append(f"each {element[1]}")
        return "; ".join(parts) or "—"
    bad = 0 if tp is str or (isinstance(tp, type) and issubclass(tp, str)) else _PROBE
    found = _probe(cls, f.name, bad)
    if found is None or found[0] != f.name:
        return "—"
    return found[1]


def _format_allowed(text: str) -> str:
    # Regular expressions and choices are code; ranges read as maths-like text.
    text = re.sub(r"a string matching '(.*)'", r"a string matching ``\1``", text)
    return re.sub(r"'([^']*)'", r"``\1``", text)


def sections(cls: type, path: str = "") -> Iterator[tuple[str, type]]:
    """Every section of the scenario file: (TOML header, dataclass), depth first."""
    yield path, cls
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in NOT_IN_FILE:
            continue
        tp, _ = _unwrap_optional(hints[f.name])
        item = _item_type(tp)
        sub = f"{path}.{f.name}" if path else f.name
        if _is_dataclass_type(tp):
            yield from sections(tp, sub)
        elif item is not None and _is_dataclass_type(item[0]):
            yield from sections(item[0], sub)


def _header(path: str) -> str:
    if not path:
        return "top level"
    return f"``[[{path}]]``" if _is_array(path) else f"``[{path}]``"


_ARRAYS: set[str] = set()


def _is_array(path: str) -> bool:
    return path in _ARRAYS


def _collect_arrays(cls: type, path: str = "") -> None:
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in NOT_IN_FILE:
            continue
        tp, _ = _unwrap_optional(hints[f.name])
        item = _item_type(tp)
        sub = f"{path}.{f.name}" if path else f.name
        if _is_dataclass_type(tp):
            _collect_arrays(tp, sub)
        elif item is not None and _is_dataclass_type(item[0]):
            _ARRAYS.add(sub)
            _collect_arrays(item[0], sub)


def _qualify_roles(text: str, cls: type) -> str:
    """Make ``:meth:`half_height``` in a docstring of ``cls`` point at ``cls.half_height``."""
    module = sys.modules[cls.__module__]

    def qualify(match: re.Match[str]) -> str:
        role, target = match.groups()
        if target.startswith("~") or "." in target:
            return match.group(0)
        if hasattr(cls, target):
            return f":{role}:`~{cls.__module__}.{cls.__qualname__}.{target}`"
        if hasattr(module, target):
            return f":{role}:`~{cls.__module__}.{target}`"
        return match.group(0)

    return re.sub(r":(\w+):`([^`]+)`", qualify, text)


def field_rows(cls: type, path: str) -> list[list[str]]:
    """One table row per field of ``cls``: key, type, unit, default, allowed, meaning."""
    hints = typing.get_type_hints(cls)
    docs = attribute_docs(cls)
    rows = []
    for f in dataclasses.fields(cls):
        if f.name in NOT_IN_FILE or not f.init:
            continue
        description = _qualify_roles(docs.get(f.name, ""), cls)
        sub = f"{path}.{f.name}" if path else f.name
        rows.append(
            [
                f"``{f.name}``",
                toml_type(hints[f.name]),
                unit_of(description),
                default_text(f),
                _format_allowed(allowed_text(cls, f, hints[f.name], sub)),
                description,
            ]
        )
    return rows


def _summary(cls: type) -> str:
    doc = (cls.__doc__ or "").strip().splitlines()
    return doc[0] if doc else ""


class ScenarioFields(_RstDirective):
    """Every section and field of a scenario file."""

    def lines(self) -> list[str]:
        from adaptarm.sim.scenario import Scenario

        _ARRAYS.clear()
        _collect_arrays(Scenario)
        out: list[str] = []
        header = ["key", "TOML type", "unit", "default", "allowed", "meaning"]
        for path, cls in sections(Scenario):
            title = _header(path)
            out += [f".. _{_anchor(path)}:", "", f".. rubric:: {title}", ""]
            kind = "Array of tables, one per entry" if _is_array(path) else "Table"
            if not path:
                kind = "Keys outside any table"
            out += [f"{kind} (:class:`~{cls.__module__}.{cls.__name__}`): {_summary(cls)}", ""]
            out += list_table(header, field_rows(cls, path), widths=[14, 11, 7, 12, 18, 38])
        return out


# --- the built-in scenarios ------------------------------------------------------------------


def _changes(value: Any, default: Any, prefix: str) -> list[str]:
    """``key = value`` for every field of a dataclass that differs from its default."""
    out = []
    for f in dataclasses.fields(value):
        a, b = getattr(value, f.name), getattr(default, f.name)
        if dataclasses.is_dataclass(a) and not isinstance(a, type):
            out += _changes(a, b, f"{prefix}{f.name}.")
        elif f.name == "lights" and a != b:
            levels = sorted({light.diffuse for light in a})
            out.append(f"{prefix}lights: " + ", ".join(f"diffuse {d:g}" for d in levels))
        elif a != b:
            out.append(f"{prefix}{f.name} = {_toml_value(a)}")
    return out


class ScenariosTable(_RstDirective):
    """The built-in scenarios and what each changes from the defaults."""

    def lines(self) -> list[str]:
        from adaptarm.sim.scenario import (
            DisturbanceSpec,
            LightingSpec,
            RandomizeSpec,
            SimSpec,
            list_scenarios,
            load_scenario,
        )

        defaults = {
            "sim": SimSpec(),
            "lighting": LightingSpec(),
            "disturbances": DisturbanceSpec(),
            "randomize": RandomizeSpec(),
        }
        rows = []
        for name in list_scenarios():
            s = load_scenario(name)
            moving = sum(1 for o in s.objects if o.motion())
            changes = []
            for key, default in defaults.items():
                changes += _changes(getattr(s, key), default, f"{key}.")
            rows.append(
                [
                    f"``{name}``",
                    str(len(s.objects)),
                    str(moving),
                    str(len(s.bins)),
                    str(len(s.obstacles)),
                    s.description,
                    ", ".join(f"``{c}``" for c in changes) or "—",
                ]
            )
        header = [
            "name",
            "objects",
            "moving",
            "bins",
            "obstacles",
            "description",
            "settings that differ from the defaults",
        ]
        return list_table(header, rows, widths=[10, 6, 6, 5, 7, 30, 36])


# --- a scenario file shown on a page, loaded first -------------------------------------------


class ScenarioFile(_RstDirective):
    """Show a scenario file, after checking that :func:`load_scenario` accepts it.

    The argument is the file's path relative to the page. The build fails if the file is not a
    valid scenario, so the example on the page always loads.
    """

    required_arguments = 1

    def lines(self) -> list[str]:
        from adaptarm.sim.scenario import load_scenario

        rel, path = self.env.relfn2path(self.arguments[0], self.env.docname)
        self.env.note_dependency(rel)
        scenario = load_scenario(Path(path))  # raises ConfigError: the build stops
        text = Path(path).read_text(encoding="utf-8")
        shown = Path(path).resolve().relative_to(Path(self.env.srcdir).resolve().parent)
        return [
            ".. code-block:: toml",
            f"   :caption: ``{shown}`` (scenario ``{scenario.name}``)",
            "",
            *("   " + line if line else "" for line in text.splitlines()),
            "",
        ]


def setup(app: Sphinx) -> dict[str, Any]:
    """Register the directives."""
    app.add_directive("adaptarm-materials", MaterialsTable)
    app.add_directive("adaptarm-scenario-fields", ScenarioFields)
    app.add_directive("adaptarm-scenarios", ScenariosTable)
    app.add_directive("adaptarm-scenario-file", ScenarioFile)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
