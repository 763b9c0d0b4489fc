"""Helpers that validate values read from TOML files (or given in Python) and say what is wrong.

Every check raises :class:`~adaptarm.errors.ConfigError` naming the source file, the dotted path of
the field (``"objects[2].size"``), the offending value and what is allowed. The checks normalise as
they go (``int`` → ``float``, ``list`` → ``tuple``) so that a frozen dataclass can call them in its
``__post_init__`` and store the result.

The pattern used by the config dataclasses:

* ``__post_init__`` checks each field with the ``as_*`` helpers, giving only the field name;
* :func:`build` turns a mapping into a dataclass: it rejects unknown and missing keys, converts
  nested sections, and re-raises errors from ``__post_init__`` with the file and the full path
  (:func:`located`).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import re
import tomllib
from collections.abc import Callable, Collection, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from adaptarm.errors import ConfigError

__all__ = [
    "all_finite",
    "as_bool",
    "as_float",
    "as_int",
    "as_list",
    "as_mapping",
    "as_str",
    "as_vector",
    "build",
    "check_keys",
    "join",
    "load_toml",
    "located",
    "reject_nonfinite",
    "set_field",
]

T = TypeVar("T")

Source = str | Path | None


def all_finite(x: Any) -> bool:
    """Whether every entry of a small float array is finite: ``np.isfinite(x).all()``.

    For the handful of values checked several times per physics step, Python's ``math`` on
    ``tolist()`` costs half of the two NumPy calls (0.8 against 1.75 µs for 7 values).
    """
    return all(map(math.isfinite, np.asarray(x, dtype=np.float64).ravel().tolist()))


def join(parent: str, key: str | int) -> str:
    """Extend a dotted field path: ``join("objects", 2)`` → ``"objects[2]"``, then ``".size"``.

    Args:
        parent: Path so far (``""`` at the top level).
        key: A mapping key (``str``) or a list index (``int``).

    Returns:
        The longer path.
    """
    if isinstance(key, int):
        return f"{parent}[{key}]"
    return f"{parent}.{key}" if parent else key


def _range_text(lo: float | None, hi: float | None, positive: bool) -> str:
    if positive and hi is not None:
        return f"0 < x <= {hi:g}"
    if positive:
        return "x > 0"
    if lo is not None and hi is not None:
        return f"{lo:g} <= x <= {hi:g}"
    if lo is not None:
        return f"x >= {lo:g}"
    if hi is not None:
        return f"x <= {hi:g}"
    return "a finite number"


def _is_number(value: Any) -> bool:
    # bool is an int subclass in Python; `true` in a TOML file is never meant as 1.
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def as_float(
    value: Any,
    *,
    field: str,
    source: Source = None,
    lo: float | None = None,
    hi: float | None = None,
    positive: bool = False,
) -> float:
    """Check that ``value`` is a finite real number in range and return it as ``float``.

    Args:
        value: The value to check (``int`` or ``float``; ``bool`` is rejected).
        field: Dotted field path for the error message.
        source: File the value came from.
        lo: Smallest allowed value (inclusive), or ``None``.
        hi: Largest allowed value (inclusive), or ``None``.
        positive: Require ``value > 0`` (strictly).

    Returns:
        The value as a Python ``float``.

    Raises:
        ConfigError: Not a number, NaN/Inf, or out of range.
    """
    allowed = _range_text(lo, hi, positive)
    if not _is_number(value):
        raise ConfigError(
            f"expected a number, got {type(value).__name__} {value!r}",
            source=source,
            field=field,
            value=value,
            allowed=allowed,
        )
    try:
        x = float(value)
    except OverflowError as err:  # an int too large for a float (10**400)
        raise ConfigError(
            "number too large", source=source, field=field, value=value, allowed=allowed
        ) from err
    if not math.isfinite(x):
        raise ConfigError(
            f"{x} is not finite (NaN and Inf are not allowed)",
            source=source,
            field=field,
            value=value,
            allowed=allowed,
        )
    if (positive and x <= 0.0) or (lo is not None and x < lo) or (hi is not None and x > hi):
        raise ConfigError(
            f"{x:g} is out of range; allowed {allowed}",
            source=source,
            field=field,
            value=value,
            allowed=allowed,
        )
    return x


def as_int(
    value: Any,
    *,
    field: str,
    source: Source = None,
    lo: int | None = None,
    hi: int | None = None,
) -> int:
    """Check that ``value`` is an integer (not ``bool``, not ``2.0``) in ``[lo, hi]``.

    Args:
        value: The value to check.
        field: Dotted field path for the error message.
        source: File the value came from.
        lo: Smallest allowed value, or ``None``.
        hi: Largest allowed value, or ``None``.

    Returns:
        The value as a Python ``int``.

    Raises:
        ConfigError: Not an integer or out of range.
    """
    allowed = _range_text(lo, hi, False).replace("a finite number", "an integer")
    if not isinstance(value, numbers.Integral) or isinstance(value, bool):
        raise ConfigError(
            f"expected an integer, got {type(value).__name__} {value!r}",
            source=source,
            field=field,
            value=value,
            allowed=allowed,
        )
    n = int(value)
    if (lo is not None and n < lo) or (hi is not None and n > hi):
        raise ConfigError(
            f"{n} is out of range; allowed {allowed}",
            source=source,
            field=field,
            value=value,
            allowed=allowed,
        )
    return n


def as_bool(value: Any, *, field: str, source: Source = None) -> bool:
    """Check that ``value`` is a ``bool`` (``0``/``1`` are not accepted).

    Args:
        value: The value to check.
        field: Dotted field path for the error message.
        source: File the value came from.

    Returns:
        The value.

    Raises:
        ConfigError: Not a ``bool``.
    """
    if not isinstance(value, bool):
        raise ConfigError(
            f"expected true or false, got {type(value).__name__} {value!r}",
            source=source,
            field=field,
            value=value,
            allowed="true or false",
        )
    return value


def as_str(
    value: Any,
    *,
    field: str,
    source: Source = None,
    choices: Collection[str] | None = None,
    pattern: str | None = None,
) -> str:
    """Check that ``value`` is a string, optionally one of ``choices`` or matching ``pattern``.

    Args:
        value: The value to check.
        field: Dotted field path for the error message.
        source: File the value came from.
        choices: The allowed strings, or ``None`` for any.
        pattern: A regular expression the whole string must match, or ``None``.

    Returns:
        The string (a plain ``str``, also for a ``StrEnum`` member).

    Raises:
        ConfigError: Not a string, not among ``choices`` or not matching ``pattern``.
    """
    if choices is not None:
        allowed = "one of " + ", ".join(repr(c) for c in sorted(choices))
    elif pattern is not None:
        allowed = f"a string matching {pattern!r}"
    else:
        allowed = "a string"
    if not isinstance(value, str):
        raise ConfigError(
            f"expected a string, got {type(value).__name__} {value!r}",
            source=source,
            field=field,
            value=value,
            allowed=allowed,
        )
    text = str(value)
    if choices is not None and text not in choices:
        raise ConfigError(
            f"unknown value {text!r}; allowed {allowed}",
            source=source,
            field=field,
            value=value,
            allowed=allowed,
        )
    if pattern is not None and re.fullmatch(pattern, text) is None:
        raise ConfigError(
            f"{text!r} does not match {pattern!r}",
            source=source,
            field=field,
            value=value,
            allowed=allowed,
        )
    return text


def as_list(
    value: Any,
    *,
    field: str,
    source: Source = None,
    min_length: int = 0,
    max_length: int | None = None,
) -> tuple[Any, ...]:
    """Check that ``value`` is a list, tuple or 1-D array (not a string); return it as a tuple.

    Args:
        value: The value to check.
        field: Dotted field path for the error message.
        source: File the value came from.
        min_length: Fewest items allowed.
        max_length: Most items allowed, or ``None``.

    Returns:
        The items as a tuple.

    Raises:
        ConfigError: Not a list, or a wrong number of items.
    """
    if max_length is None:
        allowed = f"a list of at least {min_length} items"
    elif max_length == min_length:
        allowed = f"a list of {min_length} items"
    else:
        allowed = f"a list of {min_length} to {max_length} items"
    if getattr(value, "ndim", None) == 1 and hasattr(value, "tolist"):
        value = value.tolist()  # a 1-D NumPy array: ArrayLike is welcome at the boundary
    if not isinstance(value, Sequence) or isinstance(value, (str, bytes)):
        raise ConfigError(
            f"expected a list, got {type(value).__name__} {value!r}",
            source=source,
            field=field,
            value=value,
            allowed=allowed,
        )
    n = len(value)
    if n < min_length or (max_length is not None and n > max_length):
        raise ConfigError(
            f"has {n} items; expected {allowed}",
            source=source,
            field=field,
            value=value,
            allowed=allowed,
        )
    return tuple(value)


def as_vector(
    value: Any,
    length: int,
    *,
    field: str,
    source: Source = None,
    lo: float | None = None,
    hi: float | None = None,
    positive: bool = False,
) -> tuple[float, ...]:
    """Check a fixed-length vector of finite numbers, each in range.

    Args:
        value: A list or tuple of numbers.
        length: The required number of components.
        field: Dotted field path for the error message.
        source: File the value came from.
        lo: Smallest allowed component (inclusive), or ``None``.
        hi: Largest allowed component (inclusive), or ``None``.
        positive: Require every component ``> 0``.

    Returns:
        The components as a tuple of ``float``.

    Raises:
        ConfigError: Not a list, wrong length, or a bad component (named ``field[i]``).
    """
    items = as_list(value, field=field, source=source, min_length=length, max_length=length)
    return tuple(
        as_float(x, field=join(field, i), source=source, lo=lo, hi=hi, positive=positive)
        for i, x in enumerate(items)
    )


def as_mapping(value: Any, *, field: str, source: Source = None) -> Mapping[str, Any]:
    """Check that ``value`` is a mapping (a TOML table).

    Args:
        value: The value to check.
        field: Dotted field path for the error message (``""`` for the whole file).
        source: File the value came from.

    Returns:
        The mapping.

    Raises:
        ConfigError: Not a mapping.
    """
    if not isinstance(value, Mapping):
        raise ConfigError(
            f"expected a table, got {type(value).__name__} {value!r}",
            source=source,
            field=field,
            value=value,
            allowed="a TOML table (key = value pairs)",
        )
    return value


def check_keys(
    data: Mapping[Any, Any],
    allowed: Collection[str],
    *,
    field: str,
    source: Source = None,
    required: Collection[str] = (),
) -> None:
    """Reject unknown keys (a typo would otherwise be silently ignored) and missing required ones.

    Args:
        data: The mapping to check.
        allowed: The keys that may appear.
        field: Dotted path of the mapping (``""`` for the top level).
        source: File the mapping came from.
        required: The keys that must appear.

    Raises:
        ConfigError: An unknown key (named in ``field``) or a missing required key.
    """
    allowed_text = ", ".join(sorted(allowed))
    for key in data:
        if key not in allowed:
            raise ConfigError(
                f"unknown key {key!r}; allowed keys: {allowed_text}",
                source=source,
                field=join(field, str(key)),
                value=key,
                allowed=allowed_text,
            )
    for key in required:
        if key not in data:
            raise ConfigError(
                f"missing required key {key!r}",
                source=source,
                field=join(field, key),
                value=None,
                allowed=f"required keys: {', '.join(sorted(required))}",
            )


def set_field(obj: object, name: str, value: Any) -> None:
    """Store a normalised value on a frozen dataclass (only from its ``__post_init__``).

    Args:
        obj: The dataclass instance being initialised.
        name: The field name.
        value: The normalised value.
    """
    object.__setattr__(obj, name, value)


def _bare_message(err: ConfigError) -> str:
    # ConfigError formats its text as "{source}: {field}: {message}"; recover the message part.
    text = str(err)
    if err.source:
        text = text.removeprefix(f"{err.source}: ")
    if err.field:
        text = text.removeprefix(f"{err.field}: ")
    return text


@contextmanager
def located(source: Source, prefix: str) -> Iterator[None]:
    """Re-raise a :class:`ConfigError` that has no source with ``source`` and ``prefix`` added.

    Errors raised in a dataclass's ``__post_init__`` know only the field name (``"size"``); this
    turns them into ``"scenes/a.toml: objects[2].size: ..."``.

    Args:
        source: The file the data came from.
        prefix: The dotted path of the dataclass being built.

    Yields:
        Nothing.

    Raises:
        ConfigError: The relocated error.
    """
    try:
        yield
    except ConfigError as err:
        if err.source is not None or (source is None and not prefix):
            raise
        if not err.field:
            field = prefix
        elif err.field.startswith("["):
            field = prefix + err.field
        else:
            field = join(prefix, err.field)
        raise ConfigError(
            _bare_message(err),
            source=source,
            field=field,
            value=err.value,
            allowed=err.allowed,
        ) from err


def build(
    cls: type[T],
    data: Any,
    *,
    field: str,
    source: Source = None,
    convert: Mapping[str, Callable[[Any, str], Any]] | None = None,
    exclude: Collection[str] = (),
    extra: Mapping[str, Any] | None = None,
) -> T:
    """Build the dataclass ``cls`` from a mapping, rejecting unknown and missing keys.

    Args:
        cls: A dataclass whose ``__post_init__`` validates its fields.
        data: The mapping read from TOML.
        field: Dotted path of ``data`` (``""`` for the top level).
        source: File the data came from.
        convert: For nested sections: key → ``f(value, path)`` returning the field value.
        exclude: Dataclass fields that may not be set from the mapping (``source``).
        extra: Values for excluded fields, given by the caller rather than the file.

    Returns:
        The validated instance.

    Raises:
        ConfigError: A bad key or value, with ``source`` and the full path.
    """
    mapping = as_mapping(data, field=field, source=source)
    fields = [f for f in dataclasses.fields(cls) if f.init and f.name not in exclude]  # type: ignore[arg-type]
    allowed = [f.name for f in fields]
    required = [
        f.name
        for f in fields
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    check_keys(mapping, allowed, field=field, source=source, required=required)
    kwargs: dict[str, Any] = {}
    converters = convert or {}
    for key, value in mapping.items():
        kwargs[key] = converters[key](value, join(field, key)) if key in converters else value
    kwargs.update(extra or {})
    with located(source, field):
        return cls(**kwargs)


def reject_nonfinite(data: Any, *, field: str = "", source: Source = None) -> None:
    """Reject NaN and Inf anywhere in a nested structure (``tomllib`` accepts ``nan``/``inf``).

    Args:
        data: Nested mappings, lists and scalars.
        field: Dotted path of ``data``.
        source: File the data came from.

    Raises:
        ConfigError: At the first non-finite float, with its path.
    """
    if isinstance(data, float) and not math.isfinite(data):
        raise ConfigError(
            f"{data} is not finite (NaN and Inf are not allowed)",
            source=source,
            field=field,
            value=data,
            allowed="a finite number",
        )
    if isinstance(data, Mapping):
        for key, value in data.items():
            reject_nonfinite(value, field=join(field, str(key)), source=source)
    elif isinstance(data, (list, tuple)):
        for i, value in enumerate(data):
            reject_nonfinite(value, field=join(field, i), source=source)


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file, rejecting a missing file, malformed TOML and NaN/Inf values.

    Args:
        path: The file.

    Returns:
        The parsed document.

    Raises:
        ConfigError: The file cannot be read, is not valid TOML, or holds NaN/Inf.
    """
    path = Path(path)
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError as err:
        raise ConfigError(
            "file not found", source=path, value=str(path), allowed="an existing TOML file"
        ) from err
    except OSError as err:
        raise ConfigError(
            f"cannot read file: {err.strerror or err}",
            source=path,
            value=str(path),
            allowed="a readable TOML file",
        ) from err
    except ValueError as err:  # tomllib.TOMLDecodeError, or UnicodeDecodeError for non-UTF-8
        raise ConfigError(
            f"malformed TOML: {err}", source=path, value=str(path), allowed="valid TOML 1.0"
        ) from err
    reject_nonfinite(data, source=path)
    return data
