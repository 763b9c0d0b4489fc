"""The object catalog: materials (mass, friction, strength, looks) and the geometry of shapes.

The catalog lives in ``models/data/materials.toml``; :func:`load_catalog` reads and validates it.
Shape sizes follow one convention everywhere (scenarios, scene builder, perception):

* box: ``(x, y, z)`` full extents [m] in the object's frame (yaw about the world z axis);
* cylinder: ``(radius, height)`` [m]; upright (axis along z) or lying (axis horizontal, along the
  object's yaw direction);
* sphere: ``(radius,)`` [m].
"""

from __future__ import annotations

import functools
import importlib.resources
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from types import MappingProxyType

from adaptarm._schema import (
    as_float,
    as_mapping,
    as_str,
    as_vector,
    build,
    check_keys,
    join,
    load_toml,
    located,
    set_field,
)
from adaptarm.errors import ConfigError

__all__ = [
    "NAME_PATTERN",
    "SIZE_LENGTH",
    "TEXTURES",
    "Catalog",
    "Material",
    "Shape",
    "footprint_radius",
    "load_catalog",
    "resting_half_height",
    "shape_volume",
    "size_description",
]

NAME_PATTERN = r"[a-z0-9_]+"
"""Names of materials and scene things: lower-case, digits and ``_`` (safe as MJCF names)."""

TEXTURES = ("none", "checker", "gradient")
"""Texture kinds: ``"none"`` (plain colour) or a MuJoCo builtin texture."""

_MAX_DENSITY = 25_000.0  # [kg/m^3] above osmium (22 590): anything larger is a typo
_MAX_FRICTION = 2.0  # [-] beyond this MuJoCo contacts behave like glue
_MAX_CRUSH_FORCE = 1.0e5  # [N]


class Shape(StrEnum):
    """Primitive object shapes (MuJoCo geom types)."""

    BOX = "box"
    CYLINDER = "cylinder"
    SPHERE = "sphere"


SIZE_LENGTH: Mapping[Shape, int] = MappingProxyType(
    {Shape.BOX: 3, Shape.CYLINDER: 2, Shape.SPHERE: 1}
)
"""Number of ``size`` components per shape."""

_SIZE_NAMES = {
    Shape.BOX: "(x, y, z)",
    Shape.CYLINDER: "(radius, height)",
    Shape.SPHERE: "(radius,)",
}


@dataclass(frozen=True, kw_only=True)
class Material:
    """One material: physical properties and appearance.

    Attributes:
        name: Catalog key (``[a-z0-9_]+``).
        density: Mass density [kg/m^3].
        friction: Coulomb friction coefficient against the finger pads [-], in (0, 2].
        crush_force: Largest normal force [N] one contact may exert before damage.
        rgba: Base colour and opacity, each in [0, 1].
        specular: Specular intensity [0, 1].
        shininess: Specular exponent, normalised [0, 1].
        reflectance: Mirror reflectance [0, 1].
        texture: ``"none"``, ``"checker"`` or ``"gradient"`` (MuJoCo builtin texture kinds).
        texture_rgb2: Second texture colour (RGB in [0, 1]); unused for ``"none"``.
    """

    name: str
    density: float  # [kg/m^3]
    friction: float  # Coulomb coefficient against the finger pads [-]
    crush_force: float  # [N] largest normal force a contact may exert before damage
    rgba: tuple[float, float, float, float]  # [0, 1] each
    specular: float = 0.5  # [0, 1]
    shininess: float = 0.5  # [0, 1]
    reflectance: float = 0.0  # [0, 1]
    texture: str = "none"
    texture_rgb2: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [0, 1] each

    def __post_init__(self) -> None:
        set_field(self, "name", as_str(self.name, field="name", pattern=NAME_PATTERN))
        set_field(
            self,
            "density",
            as_float(self.density, field="density", positive=True, hi=_MAX_DENSITY),
        )
        set_field(
            self,
            "friction",
            as_float(self.friction, field="friction", positive=True, hi=_MAX_FRICTION),
        )
        set_field(
            self,
            "crush_force",
            as_float(self.crush_force, field="crush_force", positive=True, hi=_MAX_CRUSH_FORCE),
        )
        set_field(self, "rgba", as_vector(self.rgba, 4, field="rgba", lo=0.0, hi=1.0))
        for name in ("specular", "shininess", "reflectance"):
            set_field(self, name, as_float(getattr(self, name), field=name, lo=0.0, hi=1.0))
        set_field(self, "texture", as_str(self.texture, field="texture", choices=TEXTURES))
        set_field(
            self,
            "texture_rgb2",
            as_vector(self.texture_rgb2, 3, field="texture_rgb2", lo=0.0, hi=1.0),
        )


@dataclass(frozen=True)
class Catalog:
    """The known materials, by name (read-only).

    Attributes:
        materials: Material name → :class:`Material`.
    """

    materials: Mapping[str, Material]

    def __post_init__(self) -> None:
        mapping = as_mapping(self.materials, field="materials")
        if not mapping:
            raise ConfigError(
                "the catalog has no materials",
                field="materials",
                value={},
                allowed="at least one material",
            )
        for key, material in mapping.items():
            if not isinstance(material, Material):
                raise ConfigError(
                    f"expected Material, got {type(material).__name__}",
                    field=join("materials", str(key)),
                    value=material,
                    allowed="a Material",
                )
            if material.name != key:
                raise ConfigError(
                    f"key {key!r} differs from the material's name {material.name!r}",
                    field=join("materials", str(key)),
                    value=key,
                    allowed=repr(material.name),
                )
        set_field(self, "materials", MappingProxyType(dict(mapping)))

    @property
    def names(self) -> tuple[str, ...]:
        """The material names, sorted."""
        return tuple(sorted(self.materials))

    def material(self, name: str) -> Material:
        """Look a material up by name.

        Args:
            name: The material name.

        Returns:
            The material.

        Raises:
            ConfigError: ``name`` is not in the catalog (the message lists the known names).
        """
        try:
            return self.materials[name]
        except (KeyError, TypeError) as err:
            known = ", ".join(self.names)
            raise ConfigError(
                f"unknown material {name!r}; known materials: {known}",
                field="material",
                value=name,
                allowed=known,
            ) from err


def _catalog_from_dict(data: Mapping[str, object], source: str | Path | None) -> Catalog:
    check_keys(data, ("materials",), field="", source=source, required=("materials",))
    section = as_mapping(data["materials"], field="materials", source=source)
    materials: dict[str, Material] = {}
    for key, value in section.items():
        path = join("materials", str(key))
        table = as_mapping(value, field=path, source=source)
        if "name" in table:
            raise ConfigError(
                "the name is the table key; remove 'name'",
                source=source,
                field=join(path, "name"),
                value=table["name"],
                allowed="no 'name' key",
            )
        materials[key] = build(Material, {"name": key, **table}, field=path, source=source)
    with located(source, ""):
        return Catalog(materials)


@functools.cache
def _default_catalog() -> Catalog:
    resource = importlib.resources.files("adaptarm.models") / "data" / "materials.toml"
    with importlib.resources.as_file(resource) as path:
        return _catalog_from_dict(load_toml(path), path)


def load_catalog(path: str | Path | None = None) -> Catalog:
    """Load and validate a material catalog.

    Args:
        path: A TOML file with one ``[materials.<name>]`` table per material, or ``None`` for the
            packaged ``materials.toml`` (read once, then cached; a :class:`Catalog` is immutable).

    Returns:
        The catalog.

    Raises:
        ConfigError: Missing or malformed file, unknown keys, or values out of range.
    """
    if path is None:
        return _default_catalog()
    return _catalog_from_dict(load_toml(path), path)


# --- geometry of shapes ----------------------------------------------------------------------


def _checked_size(shape: Shape | str, size: Sequence[float]) -> tuple[Shape, tuple[float, ...]]:
    kind = Shape(as_str(shape, field="shape", choices=[s.value for s in Shape]))
    n = SIZE_LENGTH[kind]
    dims = as_vector(size, n, field="size", positive=True)
    return kind, dims


def _check_lying(kind: Shape, lying: bool) -> None:
    if lying and kind is not Shape.CYLINDER:
        raise ConfigError(
            f"only a cylinder can be lying, not a {kind.value}",
            field="lying",
            value=lying,
            allowed="false for boxes and spheres",
        )


def shape_volume(shape: Shape | str, size: Sequence[float]) -> float:
    r"""Volume of a shape [m^3].

    Box :math:`x y z`; cylinder :math:`\pi r^2 h`; sphere :math:`\tfrac{4}{3} \pi r^3`.

    Args:
        shape: The shape.
        size: Box ``(x, y, z)`` full extents, cylinder ``(radius, height)``, sphere ``(radius,)``
            [m].

    Returns:
        The volume [m^3].

    Raises:
        ConfigError: Unknown shape, or ``size`` of the wrong length or not positive.
    """
    kind, s = _checked_size(shape, size)
    if kind is Shape.BOX:
        return s[0] * s[1] * s[2]
    if kind is Shape.CYLINDER:
        return math.pi * s[0] ** 2 * s[1]
    return 4.0 / 3.0 * math.pi * s[0] ** 3


def resting_half_height(shape: Shape | str, size: Sequence[float], lying: bool = False) -> float:
    """Height [m] of the centre above the table when the object rests on it.

    Args:
        shape: The shape.
        size: The size (see :func:`shape_volume`) [m].
        lying: A cylinder lies on its side (axis horizontal).

    Returns:
        Box ``z / 2``; upright cylinder ``height / 2``; lying cylinder and sphere ``radius`` [m].

    Raises:
        ConfigError: Bad shape or size, or ``lying`` for a box or sphere.
    """
    kind, s = _checked_size(shape, size)
    _check_lying(kind, lying)
    if kind is Shape.BOX:
        return s[2] / 2.0
    if kind is Shape.CYLINDER:
        return s[0] if lying else s[1] / 2.0
    return s[0]


def footprint_radius(shape: Shape | str, size: Sequence[float], lying: bool = False) -> float:
    """Radius [m] of the smallest circle about the centre that holds the object's footprint.

    Independent of yaw, so it bounds the footprint for any orientation about z.

    Args:
        shape: The shape.
        size: The size (see :func:`shape_volume`) [m].
        lying: A cylinder lies on its side (axis horizontal).

    Returns:
        Box ``hypot(x, y) / 2``; upright cylinder and sphere ``radius``; lying cylinder
        ``hypot(height / 2, radius)`` [m].

    Raises:
        ConfigError: Bad shape or size, or ``lying`` for a box or sphere.
    """
    kind, s = _checked_size(shape, size)
    _check_lying(kind, lying)
    if kind is Shape.BOX:
        return math.hypot(s[0], s[1]) / 2.0
    if kind is Shape.CYLINDER and lying:
        return math.hypot(s[1] / 2.0, s[0])
    return s[0]


def size_description(shape: Shape) -> str:
    """The meaning of ``size`` for a shape, for messages (``"(radius, height)"``).

    Args:
        shape: The shape.

    Returns:
        The description.
    """
    return _SIZE_NAMES[shape]
