"""Scenarios: what lies on the table, how it moves, the light, how the world differs from the model.

A scenario is a TOML file (built-ins in ``sim/scenarios/``) read into frozen dataclasses that
validate themselves. World frame: the robot base at the origin, x forward, z up; the table top is
the plane z = 0 (the robot stands on it).

Validation (every failure a :class:`~adaptarm.errors.ConfigError` naming the file, the field, the
value and what is allowed): unknown keys at every level, wrong types, NaN/Inf, values out of range,
duplicate names, unknown materials, bins that do not sort every material exactly once, and the
geometry: every footprint fully on the table, clear of the robot base, and no object overlapping
another object, a bin or an obstacle by more than 1 mm (touching is fine). Footprints are 2-D:
boxes and lying cylinders are oriented rectangles (separating-axis test), upright cylinders and
spheres are circles.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from adaptarm._schema import (
    as_bool,
    as_float,
    as_int,
    as_list,
    as_str,
    as_vector,
    build,
    join,
    load_toml,
    set_field,
)
from adaptarm.errors import ConfigError
from adaptarm.models.catalog import (
    NAME_PATTERN,
    SIZE_LENGTH,
    Catalog,
    Shape,
    load_catalog,
    resting_half_height,
    shape_volume,
    size_description,
)
from adaptarm.sim.faults import FaultSpec

__all__ = [
    "BinSpec",
    "DisturbanceSpec",
    "LightSpec",
    "LightingSpec",
    "ObjectSpec",
    "ObstacleSpec",
    "Push",
    "RandomizeSpec",
    "Scenario",
    "SensorNoiseSpec",
    "SimSpec",
    "TableSpec",
    "dump_scenario",
    "list_scenarios",
    "load_scenario",
    "scenario_from_dict",
]

SCENARIO_NAME_PATTERN = r"[a-z0-9_-]+"
OVERLAP_TOLERANCE = 1e-3  # [m] footprints may interpenetrate this much (float round-off, touching)
ROBOT_BASE_RADIUS = 0.12  # [m] keep-out circle around the origin: the Panda's link0 footprint
ROBOT_BASE_HEIGHT = 0.33  # [m] height of that keep-out (link0 and link1 up to the shoulder)
RANDOMIZE_TRIES = 50  # draws per object before :meth:`Scenario.randomized` keeps the nominal pose
MAX_OBJECT_SIZE = 0.5  # [m] largest size component of an object
MAX_SPEED = 0.5  # [m/s] largest planar velocity component of an object
#: Infeasibility codes a scenario may expect (grading annotations).
EXPECTED_CODES = (
    "out_of_reach",
    "too_wide",
    "too_heavy",
    "too_fragile",
    "grip_force_limit",
    "not_perceivable",
    "no_collision_free_path",
    "placement_blocked",
    "no_bin",
)
MAX_MASS = 100.0  # [kg] largest mass override
#: Largest horizontal distance [m] of a bin's centre from the base: the Panda reaches ~0.855 m
#: from its shoulder, and placing needs the hand vertical above the bin's floor.
BIN_REACH = 0.8
MAX_LIGHTS = 8  # MuJoCo renders at most 8 lights at once
_WORLD_LIMIT = 10.0  # [m] every coordinate lies within ±this (catches unit mistakes: mm for m)
_YAW_LIMIT = 2.0 * math.pi  # [rad]
_EPS = 1e-9  # [m] round-off allowance for the table edge
_BASE_TEXT = f"footprint outside the circle of radius {ROBOT_BASE_RADIUS} m about (0, 0)"


# --- 2-D footprints ----------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class _Footprint:
    """A circle (``half is None``) or an oriented rectangle in the table plane."""

    x: float  # [m]
    y: float  # [m]
    radius: float = 0.0  # [m] circles only
    half: tuple[float, float] | None = None  # [m] half extents along the rectangle's own axes
    yaw: float = 0.0  # [rad]

    def corners(self) -> list[tuple[float, float]]:
        """The rectangle's corners in the world frame [m] (empty for a circle)."""
        if self.half is None:
            return []
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        hx, hy = self.half
        return [
            (self.x + c * u - s * v, self.y + s * u + c * v)
            for u, v in ((hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy))
        ]

    def axes(self) -> list[tuple[float, float]]:
        """The rectangle's two unit edge directions."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return [(c, s), (-s, c)]


def _project(fp: _Footprint, axis: tuple[float, float]) -> tuple[float, float]:
    if fp.half is None:
        centre = fp.x * axis[0] + fp.y * axis[1]
        return centre - fp.radius, centre + fp.radius
    values = [px * axis[0] + py * axis[1] for px, py in fp.corners()]
    return min(values), max(values)


def _penetration(a: _Footprint, b: _Footprint) -> float:
    """Depth [m] by which two footprints overlap; ≤ 0 when they are apart or just touch."""
    if a.half is None and b.half is None:
        return a.radius + b.radius - math.hypot(a.x - b.x, a.y - b.y)
    if a.half is not None and b.half is not None:
        # Separating-axis theorem: two convex polygons are apart iff their projections on one of
        # the edge normals are apart; the smallest overlap over those axes is the depth.
        depth = math.inf
        for axis in a.axes() + b.axes():
            lo_a, hi_a = _project(a, axis)
            lo_b, hi_b = _project(b, axis)
            depth = min(depth, min(hi_a, hi_b) - max(lo_a, lo_b))
        return depth
    if a.half is None:
        return _circle_rect_penetration(a, b)
    return _circle_rect_penetration(b, a)


def _circle_rect_penetration(circle: _Footprint, rect: _Footprint) -> float:
    hx, hy = rect.half if rect.half is not None else (0.0, 0.0)
    c, s = math.cos(rect.yaw), math.sin(rect.yaw)
    dx, dy = circle.x - rect.x, circle.y - rect.y
    u, v = c * dx + s * dy, -s * dx + c * dy  # circle centre in the rectangle's frame
    qu, qv = min(max(u, -hx), hx), min(max(v, -hy), hy)
    distance = math.hypot(u - qu, v - qv)
    if distance > 0.0:
        return circle.radius - distance
    return circle.radius + min(hx - abs(u), hy - abs(v))  # centre inside the rectangle


def _wrap_angle(angle: float) -> float:
    """The angle in [-π, π) [rad]."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


# --- specifications ----------------------------------------------------------------------------


def _name(value: Any) -> str:
    return as_str(value, field="name", pattern=NAME_PATTERN)


@dataclass(frozen=True, kw_only=True)
class SimSpec:
    """Physics settings.

    Attributes:
        timestep: Physics step [s], in [0.0002, 0.002].
        episode_time: Time limit per episode [s], in (0, 3600].
    """

    timestep: float = 0.001  # [s]
    episode_time: float = 90.0  # [s] time limit per episode

    def __post_init__(self) -> None:
        set_field(self, "timestep", as_float(self.timestep, field="timestep", lo=2e-4, hi=2e-3))
        set_field(
            self,
            "episode_time",
            as_float(self.episode_time, field="episode_time", positive=True, hi=3600.0),
        )


@dataclass(frozen=True, kw_only=True)
class TableSpec:
    """The table top, the plane z = 0; the robot base stands on it at the origin.

    Attributes:
        center: Centre of the top (x, y) [m].
        size: x, y extents of the top [m]; the default spans x ∈ [-0.35, 1.05], y ∈ [-0.8, 0.8].
    """

    center: tuple[float, float] = (0.35, 0.0)  # [m]
    size: tuple[float, float] = (1.4, 1.6)  # [m] x, y extents of the top

    def __post_init__(self) -> None:
        set_field(
            self,
            "center",
            as_vector(self.center, 2, field="center", lo=-_WORLD_LIMIT, hi=_WORLD_LIMIT),
        )
        set_field(self, "size", as_vector(self.size, 2, field="size", lo=0.1, hi=_WORLD_LIMIT))

    def contains(self, x: float, y: float, margin: float = 0.0) -> bool:
        """Whether the point (x, y) lies on the top at least ``margin`` from every edge.

        Args:
            x: Point x [m].
            y: Point y [m].
            margin: Required distance from the edges [m] (a footprint radius).

        Returns:
            ``True`` if the point is that far inside the table (edges count as inside).
        """
        hx = self.size[0] / 2.0 - margin
        hy = self.size[1] / 2.0 - margin
        return abs(x - self.center[0]) <= hx + _EPS and abs(y - self.center[1]) <= hy + _EPS


@dataclass(frozen=True, kw_only=True)
class BinSpec:
    """An open box on the table that sorts some materials.

    Attributes:
        name: Unique name (``[a-z0-9_]+``).
        position: Centre of the bin's floor on the table (x, y) [m].
        size: Outer x, y extents and wall height [m].
        wall: Wall thickness [m].
        accepts: Names of the materials that belong in this bin.
    """

    name: str
    position: tuple[float, float]  # [m] centre on the table
    size: tuple[float, float, float] = (0.2, 0.2, 0.08)  # [m] outer x, y extents, wall height
    wall: float = 0.008  # [m] wall thickness
    accepts: tuple[str, ...]

    def __post_init__(self) -> None:
        set_field(self, "name", _name(self.name))
        set_field(
            self,
            "position",
            as_vector(self.position, 2, field="position", lo=-_WORLD_LIMIT, hi=_WORLD_LIMIT),
        )
        set_field(self, "size", as_vector(self.size, 3, field="size", positive=True, hi=1.0))
        thinnest = min(self.size[0], self.size[1]) / 4.0
        set_field(self, "wall", as_float(self.wall, field="wall", positive=True, hi=thinnest))
        names = as_list(self.accepts, field="accepts", min_length=1)
        accepts = tuple(
            as_str(m, field=join("accepts", i), pattern=NAME_PATTERN) for i, m in enumerate(names)
        )
        for i, m in enumerate(accepts):
            if m in accepts[:i]:
                raise ConfigError(
                    f"material {m!r} is listed twice",
                    field=join("accepts", i),
                    value=m,
                    allowed="distinct material names",
                )
        set_field(self, "accepts", accepts)

    def _footprint(self) -> _Footprint:
        """The bin's outer footprint (axis-aligned rectangle)."""
        return _Footprint(
            x=self.position[0], y=self.position[1], half=(self.size[0] / 2.0, self.size[1] / 2.0)
        )

    def to_dict(self) -> dict[str, Any]:
        """A TOML-ready mapping of the fields."""
        return {
            "name": self.name,
            "position": list(self.position),
            "size": list(self.size),
            "wall": self.wall,
            "accepts": list(self.accepts),
        }


@dataclass(frozen=True, kw_only=True)
class ObstacleSpec:
    """A fixed box the arm must avoid (a wall, a post), there from the start or appearing later.

    An obstacle there from the start is part of the cell the robot knows (its cell map and its
    collision model). One that *appears* (``appear_time`` or ``appear_on_lift``) is not: it
    stands out of sight until then, and the robot learns of it only by seeing it.

    Attributes:
        name: Unique name (``[a-z0-9_]+``).
        position: Centre of the box (x, y, z) [m].
        size: Full extents (x, y, z) [m] in the obstacle's frame.
        yaw: Rotation about z [rad].
        appear_time: When it appears [s]: simulated time from the episode's start, or with
            ``appear_on_lift`` from the first lift; None: from the start (unless
            ``appear_on_lift``: at the first lift).
        appear_on_lift: Time it from the first moment an object is held more than 3 cm above
            the table (to put it across a carry, by design).
    """

    name: str
    position: tuple[float, float, float]  # [m] centre
    size: tuple[float, float, float]  # [m] full extents
    yaw: float = 0.0  # [rad]
    appear_time: float | None = None  # [s]
    appear_on_lift: bool = False

    @property
    def appears(self) -> bool:
        """Whether it appears during an episode (and is unknown to the robot)."""
        return self.appear_time is not None or self.appear_on_lift

    def __post_init__(self) -> None:
        set_field(self, "name", _name(self.name))
        if self.appear_time is not None:
            set_field(
                self,
                "appear_time",
                as_float(self.appear_time, field="appear_time", lo=0.0, hi=3600.0),
            )
        set_field(self, "appear_on_lift", as_bool(self.appear_on_lift, field="appear_on_lift"))
        set_field(
            self,
            "position",
            as_vector(self.position, 3, field="position", lo=-_WORLD_LIMIT, hi=_WORLD_LIMIT),
        )
        set_field(
            self, "size", as_vector(self.size, 3, field="size", positive=True, hi=_WORLD_LIMIT)
        )
        set_field(self, "yaw", as_float(self.yaw, field="yaw", lo=-_YAW_LIMIT, hi=_YAW_LIMIT))
        bottom = self.position[2] - self.size[2] / 2.0
        if bottom < -OVERLAP_TOLERANCE:
            raise ConfigError(
                f"the obstacle reaches {bottom:.3f} m below the table top",
                field="position",
                value=self.position,
                allowed=f"position z >= size z / 2 = {self.size[2] / 2.0:g} m",
            )

    def _footprint(self) -> _Footprint:
        """The obstacle's footprint (oriented rectangle)."""
        return _Footprint(
            x=self.position[0],
            y=self.position[1],
            half=(self.size[0] / 2.0, self.size[1] / 2.0),
            yaw=self.yaw,
        )

    def z_range(self) -> tuple[float, float]:
        """Bottom and top heights [m]."""
        return self.position[2] - self.size[2] / 2.0, self.position[2] + self.size[2] / 2.0

    def to_dict(self) -> dict[str, Any]:
        """A TOML-ready mapping of the fields."""
        return {
            "name": self.name,
            "position": list(self.position),
            "size": list(self.size),
            "yaw": self.yaw,
            **({} if self.appear_time is None else {"appear_time": self.appear_time}),
            **({"appear_on_lift": True} if self.appear_on_lift else {}),
        }


@dataclass(frozen=True, kw_only=True)
class Push:
    """An external push: something drives the object across the table for a while.

    From ``time`` for ``duration`` seconds the simulation holds the object's planar velocity at
    ``velocity`` (a person's hand, a conveyor); then friction stops it. The pusher yields as soon
    as the robot touches the object. A one-off velocity change would not do: friction stops a
    box within milliseconds.

    Attributes:
        time: Start of the push [s] since the start of the episode.
        velocity: Planar velocity (vx, vy) [m/s] held during the push.
        duration: How long the push lasts [s].
    """

    time: float  # [s]
    velocity: tuple[float, float]  # [m/s] planar velocity held during the push
    duration: float = 1.0  # [s]

    def __post_init__(self) -> None:
        set_field(self, "time", as_float(self.time, field="time", lo=0.0, hi=3600.0))
        set_field(
            self,
            "velocity",
            as_vector(self.velocity, 2, field="velocity", lo=-MAX_SPEED, hi=MAX_SPEED),
        )
        set_field(
            self, "duration", as_float(self.duration, field="duration", positive=True, hi=60.0)
        )

    @property
    def end(self) -> float:
        """End of the push [s]."""
        return self.time + self.duration

    def displacement(self) -> tuple[float, float]:
        """How far the push moves the object if nothing stops it (vx, vy) × duration [m]."""
        return (self.velocity[0] * self.duration, self.velocity[1] * self.duration)

    def to_dict(self) -> dict[str, Any]:
        """A TOML-ready mapping of the fields."""
        return {"time": self.time, "velocity": list(self.velocity), "duration": self.duration}


@dataclass(frozen=True, kw_only=True)
class ObjectSpec:
    """An object to sort, resting on the table at the start.

    Attributes:
        name: Unique name (``[a-z0-9_]+``).
        shape: Box, cylinder or sphere.
        material: A material name from the catalog.
        size: Box ``(x, y, z)`` full extents, cylinder ``(radius, height)``, sphere ``(radius,)``
            [m]; every component in (0, 0.5].
        position: x, y on the table [m]; z follows from the shape (:meth:`half_height`).
        yaw: Rotation about z [rad]; a lying cylinder's axis points along it.
        lying: A cylinder lies on its side (cylinders only).
        mass: Mass [kg] overriding density × volume, or ``None``.
        crush_force: Crush limit [N] overriding the material's, or ``None``.
        velocity: Planar velocity (vx, vy) [m/s] the object is driven at from the start, for
            ``velocity_duration`` seconds: shorthand for a push at t = 0.
        velocity_duration: How long the initial ``velocity`` is held [s].
        pushes: Pushes during the episode, in increasing time, not overlapping.
        expected: For grading only: the infeasibility code a correct robot reports for this
            object (one of ``EXPECTED_CODES``), or ``None`` if it should be sorted. The robot
            never reads it.
    """

    name: str
    shape: Shape
    material: str
    size: tuple[float, ...]  # [m] length by shape
    position: tuple[float, float]  # [m] x, y on the table
    yaw: float = 0.0  # [rad]
    lying: bool = False
    mass: float | None = None  # [kg] overrides density × volume
    crush_force: float | None = None  # [N] overrides the material's
    velocity: tuple[float, float] = (0.0, 0.0)  # [m/s] driven from t = 0
    velocity_duration: float = 1.0  # [s]
    pushes: tuple[Push, ...] = ()
    expected: str | None = None

    def __post_init__(self) -> None:
        set_field(self, "name", _name(self.name))
        if self.expected is not None:
            set_field(
                self,
                "expected",
                as_str(self.expected, field="expected", choices=list(EXPECTED_CODES)),
            )
        shape = Shape(as_str(self.shape, field="shape", choices=[s.value for s in Shape]))
        set_field(self, "shape", shape)
        set_field(self, "material", as_str(self.material, field="material", pattern=NAME_PATTERN))
        n = SIZE_LENGTH[shape]
        items = as_list(self.size, field="size")
        if len(items) != n:
            raise ConfigError(
                f"a {shape.value}'s size is {size_description(shape)}: {n} numbers, "
                f"got {len(items)}",
                field="size",
                value=self.size,
                allowed=f"{n} numbers in (0, {MAX_OBJECT_SIZE:g}] m",
            )
        size = as_vector(items, n, field="size", positive=True, hi=MAX_OBJECT_SIZE)
        set_field(self, "size", size)
        set_field(
            self,
            "position",
            as_vector(self.position, 2, field="position", lo=-_WORLD_LIMIT, hi=_WORLD_LIMIT),
        )
        set_field(self, "yaw", as_float(self.yaw, field="yaw", lo=-_YAW_LIMIT, hi=_YAW_LIMIT))
        set_field(self, "lying", as_bool(self.lying, field="lying"))
        if self.lying and shape is not Shape.CYLINDER:
            raise ConfigError(
                f"only a cylinder can be lying, not a {shape.value}",
                field="lying",
                value=True,
                allowed="false for boxes and spheres",
            )
        if self.mass is not None:
            set_field(self, "mass", as_float(self.mass, field="mass", positive=True, hi=MAX_MASS))
        if self.crush_force is not None:
            set_field(
                self,
                "crush_force",
                as_float(self.crush_force, field="crush_force", positive=True, hi=1.0e5),
            )
        set_field(
            self,
            "velocity",
            as_vector(self.velocity, 2, field="velocity", lo=-MAX_SPEED, hi=MAX_SPEED),
        )
        set_field(
            self,
            "velocity_duration",
            as_float(self.velocity_duration, field="velocity_duration", positive=True, hi=60.0),
        )
        pushes = as_list(self.pushes, field="pushes")
        for i, push in enumerate(pushes):
            if not isinstance(push, Push):
                raise ConfigError(
                    f"expected Push, got {type(push).__name__}",
                    field=join("pushes", i),
                    value=push,
                    allowed="a Push(time=..., velocity=...)",
                )
            previous_end = pushes[i - 1].end if i > 0 else self._initial_push_end()
            if previous_end is not None and push.time < previous_end:
                raise ConfigError(
                    f"push at {push.time:g} s starts before the previous one ends "
                    f"({previous_end:g} s)",
                    field=join(join("pushes", i), "time"),
                    value=push.time,
                    allowed=f"time ≥ {previous_end:g} s (pushes in increasing time, apart)",
                )
        set_field(self, "pushes", pushes)

    def _initial_push_end(self) -> float | None:
        return self.velocity_duration if any(self.velocity) else None

    def motion(self) -> tuple[Push, ...]:
        """Every push of the object, the initial ``velocity`` first (as a push at t = 0)."""
        if not any(self.velocity):
            return self.pushes
        initial = Push(time=0.0, velocity=self.velocity, duration=self.velocity_duration)
        return (initial, *self.pushes)

    def half_height(self) -> float:
        """Height [m] of the centre above the table when resting (the initial z)."""
        return resting_half_height(self.shape, self.size, self.lying)

    def volume(self) -> float:
        """Volume [m^3]."""
        return shape_volume(self.shape, self.size)

    def mass_kg(self, catalog: Catalog) -> float:
        """Mass [kg]: the ``mass`` override, else density × volume.

        Args:
            catalog: The material catalog.

        Returns:
            The mass [kg].

        Raises:
            ConfigError: The material is not in the catalog.
        """
        if self.mass is not None:
            return self.mass
        return catalog.material(self.material).density * self.volume()

    def crush_limit(self, catalog: Catalog) -> float:
        """Largest normal force [N] a contact may exert: the override, else the material's.

        Args:
            catalog: The material catalog.

        Returns:
            The crush limit [N].

        Raises:
            ConfigError: The material is not in the catalog.
        """
        if self.crush_force is not None:
            return self.crush_force
        return catalog.material(self.material).crush_force

    def _footprint(self) -> _Footprint:
        """The footprint on the table: a circle or an oriented rectangle."""
        x, y = self.position
        if self.shape is Shape.BOX:
            return _Footprint(x=x, y=y, half=(self.size[0] / 2.0, self.size[1] / 2.0), yaw=self.yaw)
        if self.shape is Shape.CYLINDER and self.lying:
            # The axis lies along the yaw direction: length = height, width = diameter.
            return _Footprint(x=x, y=y, half=(self.size[1] / 2.0, self.size[0]), yaw=self.yaw)
        return _Footprint(x=x, y=y, radius=self.size[0])

    def to_dict(self) -> dict[str, Any]:
        """A TOML-ready mapping of the fields (``None`` overrides left out)."""
        data: dict[str, Any] = {
            "name": self.name,
            "shape": self.shape.value,
            "material": self.material,
            "size": list(self.size),
            "position": list(self.position),
            "yaw": self.yaw,
            "lying": self.lying,
        }
        if self.mass is not None:
            data["mass"] = self.mass
        if self.crush_force is not None:
            data["crush_force"] = self.crush_force
        if self.expected is not None:
            data["expected"] = self.expected
        data["velocity"] = list(self.velocity)
        data["velocity_duration"] = self.velocity_duration
        data["pushes"] = [p.to_dict() for p in self.pushes]
        return data


@dataclass(frozen=True, kw_only=True)
class LightSpec:
    """A directional spot light.

    Attributes:
        name: Unique name (``[a-z0-9_]+``).
        position: Position (x, y, z) [m].
        direction: Direction the light points (non-zero; need not be unit length).
        diffuse: Diffuse intensity [0, 1].
        specular: Specular intensity [0, 1].
    """

    name: str
    position: tuple[float, float, float]  # [m]
    direction: tuple[float, float, float]  # [-] non-zero
    diffuse: float = 0.7  # [0, 1] intensity
    specular: float = 0.3  # [0, 1] intensity

    def __post_init__(self) -> None:
        set_field(self, "name", _name(self.name))
        set_field(
            self,
            "position",
            as_vector(self.position, 3, field="position", lo=-_WORLD_LIMIT, hi=_WORLD_LIMIT),
        )
        direction = as_vector(self.direction, 3, field="direction", lo=-1e3, hi=1e3)
        if math.hypot(*direction) < 1e-6:
            raise ConfigError(
                "the direction is zero",
                field="direction",
                value=direction,
                allowed="a non-zero vector",
            )
        set_field(self, "direction", direction)
        set_field(self, "diffuse", as_float(self.diffuse, field="diffuse", lo=0.0, hi=1.0))
        set_field(self, "specular", as_float(self.specular, field="specular", lo=0.0, hi=1.0))

    def to_dict(self) -> dict[str, Any]:
        """A TOML-ready mapping of the fields."""
        return {
            "name": self.name,
            "position": list(self.position),
            "direction": list(self.direction),
            "diffuse": self.diffuse,
            "specular": self.specular,
        }


def _default_lights() -> tuple[LightSpec, ...]:
    # Two lights above the table, in front-left and behind-right of the pick area, so that no
    # object is lit from one side only and the camera does not see one hard shadow.
    return (
        LightSpec(name="key", position=(0.8, -0.6, 1.6), direction=(-0.3, 0.4, -1.0)),
        LightSpec(
            name="fill",
            position=(0.0, 0.6, 1.4),
            direction=(0.35, -0.4, -1.0),
            diffuse=0.5,
            specular=0.2,
        ),
    )


@dataclass(frozen=True, kw_only=True)
class LightingSpec:
    """Scene lighting.

    Attributes:
        ambient: Ambient intensity [0, 1] (the global headlight's ambient term).
        headlight: Headlight diffuse intensity [0, 1] (a light at the viewer).
        lights: The lights (at most 8, MuJoCo's limit), unique names.
    """

    ambient: float = 0.25  # [0, 1]
    headlight: float = 0.2  # [0, 1]
    lights: tuple[LightSpec, ...] = field(default_factory=_default_lights)

    def __post_init__(self) -> None:
        set_field(self, "ambient", as_float(self.ambient, field="ambient", lo=0.0, hi=1.0))
        set_field(self, "headlight", as_float(self.headlight, field="headlight", lo=0.0, hi=1.0))
        lights = as_list(self.lights, field="lights", max_length=MAX_LIGHTS)
        for i, light in enumerate(lights):
            if not isinstance(light, LightSpec):
                raise ConfigError(
                    f"expected LightSpec, got {type(light).__name__}",
                    field=join("lights", i),
                    value=light,
                    allowed="a LightSpec",
                )
            if any(light.name == other.name for other in lights[:i]):
                raise ConfigError(
                    f"duplicate light name {light.name!r}",
                    field=join(join("lights", i), "name"),
                    value=light.name,
                    allowed="unique light names",
                )
        set_field(self, "lights", lights)

    def to_dict(self) -> dict[str, Any]:
        """A TOML-ready mapping of the fields."""
        return {
            "ambient": self.ambient,
            "headlight": self.headlight,
            "lights": [light.to_dict() for light in self.lights],
        }


_SENSOR_STD_LIMITS = {  # largest standard deviations: beyond these a sensor is useless
    "joint_position_std": 1.0,  # [rad]
    "joint_velocity_std": 10.0,  # [rad/s]
    "ft_force_std": 100.0,  # [N]
    "ft_torque_std": 10.0,  # [N m]
    "fingertip_force_std": 100.0,  # [N]
    "range_std": 1.0,  # [m]
    "rgb_std": 255.0,  # [intensity 0-255]
    "depth_std": 1.0,  # [m]
}


@dataclass(frozen=True, kw_only=True)
class SensorNoiseSpec:
    """Noise and bias of the robot's sensors (all standard deviations ≥ 0).

    Attributes:
        joint_position_std: Joint encoder noise [rad].
        joint_velocity_std: Joint velocity noise [rad/s].
        ft_force_std: Wrist force/torque sensor force noise [N].
        ft_torque_std: Wrist force/torque sensor torque noise [N m].
        ft_force_bias: Constant force offset of that sensor (x, y, z) [N].
        fingertip_force_std: Fingertip force sensor noise [N].
        range_std: Range sensor noise [m].
        rgb_std: Camera colour noise [intensity 0-255].
        depth_std: Depth image noise [m].
        camera_position_bias: Error (x, y, z) of the camera position the robot believes [m].
        dropout_probability: Chance that a reading is missing, per reading [0, 1].
    """

    joint_position_std: float = 0.0  # [rad]
    joint_velocity_std: float = 0.0  # [rad/s]
    ft_force_std: float = 0.0  # [N]
    ft_torque_std: float = 0.0  # [N m]
    ft_force_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [N]
    fingertip_force_std: float = 0.0  # [N]
    range_std: float = 0.0  # [m]
    rgb_std: float = 0.0  # [intensity 0-255]
    depth_std: float = 0.0  # [m]
    camera_position_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [m] extrinsics error
    dropout_probability: float = 0.0  # [0, 1]

    def __post_init__(self) -> None:
        for name, hi in _SENSOR_STD_LIMITS.items():
            set_field(self, name, as_float(getattr(self, name), field=name, lo=0.0, hi=hi))
        set_field(
            self,
            "ft_force_bias",
            as_vector(self.ft_force_bias, 3, field="ft_force_bias", lo=-100.0, hi=100.0),
        )
        set_field(
            self,
            "camera_position_bias",
            as_vector(self.camera_position_bias, 3, field="camera_position_bias", lo=-0.5, hi=0.5),
        )
        set_field(
            self,
            "dropout_probability",
            as_float(self.dropout_probability, field="dropout_probability", lo=0.0, hi=1.0),
        )

    def to_dict(self) -> dict[str, Any]:
        """A TOML-ready mapping of the fields."""
        data = {name: getattr(self, name) for name in _SENSOR_STD_LIMITS}
        data["ft_force_bias"] = list(self.ft_force_bias)
        data["camera_position_bias"] = list(self.camera_position_bias)
        data["dropout_probability"] = self.dropout_probability
        return data


@dataclass(frozen=True, kw_only=True)
class DisturbanceSpec:
    """How the simulated world differs from the robot's nominal model.

    Attributes:
        joint_friction_scale: True / nominal joint friction [-], in [0, 10].
        joint_damping_scale: True / nominal joint damping [-], in [0, 10].
        actuator_gain_scale: True / nominal torque per command [-], in (0, 1.5].
        payload_mass_scale: True / declared object mass [-], in [0.1, 5].
        friction_scale: True / catalog contact friction [-], in [0.1, 3].
        wear_onset_episode: First episode index at which the three arm-wear scales apply
            (0 = from the start).
        sensors: Sensor noise and bias.
    """

    joint_friction_scale: float = 1.0  # [-]
    joint_damping_scale: float = 1.0  # [-]
    actuator_gain_scale: float = 1.0  # [-]
    payload_mass_scale: float = 1.0  # [-] true mass / declared
    friction_scale: float = 1.0  # [-]
    wear_onset_episode: int = 0  # episode index from which the arm-wear scales apply
    sensors: SensorNoiseSpec = field(default_factory=SensorNoiseSpec)

    def __post_init__(self) -> None:
        for name in ("joint_friction_scale", "joint_damping_scale"):
            set_field(self, name, as_float(getattr(self, name), field=name, lo=0.0, hi=10.0))
        set_field(
            self,
            "actuator_gain_scale",
            as_float(self.actuator_gain_scale, field="actuator_gain_scale", positive=True, hi=1.5),
        )
        set_field(
            self,
            "payload_mass_scale",
            as_float(self.payload_mass_scale, field="payload_mass_scale", lo=0.1, hi=5.0),
        )
        set_field(
            self,
            "friction_scale",
            as_float(self.friction_scale, field="friction_scale", lo=0.1, hi=3.0),
        )
        set_field(
            self,
            "wear_onset_episode",
            as_int(self.wear_onset_episode, field="wear_onset_episode", lo=0, hi=10**9),
        )
        if not isinstance(self.sensors, SensorNoiseSpec):
            raise ConfigError(
                f"expected SensorNoiseSpec, got {type(self.sensors).__name__}",
                field="sensors",
                value=self.sensors,
                allowed="a SensorNoiseSpec",
            )

    def wear_active(self, episode: int) -> bool:
        """Whether the arm-wear scales apply in episode ``episode`` (0-based).

        Args:
            episode: The episode index.

        Returns:
            ``episode >= wear_onset_episode``.
        """
        return episode >= self.wear_onset_episode

    def to_dict(self) -> dict[str, Any]:
        """A TOML-ready mapping of the fields."""
        return {
            "joint_friction_scale": self.joint_friction_scale,
            "joint_damping_scale": self.joint_damping_scale,
            "actuator_gain_scale": self.actuator_gain_scale,
            "payload_mass_scale": self.payload_mass_scale,
            "friction_scale": self.friction_scale,
            "wear_onset_episode": self.wear_onset_episode,
            "sensors": self.sensors.to_dict(),
        }


@dataclass(frozen=True, kw_only=True)
class RandomizeSpec:
    """Per-episode jitter of the objects' nominal poses (see :meth:`Scenario.randomized`).

    Attributes:
        position: Half-width of the uniform jitter of each object's x and y [m], in [0, 0.2].
        yaw: Half-width of the uniform jitter of each object's yaw [rad], in [0, π].
    """

    position: float = 0.0  # [m] uniform jitter of each object's x, y per episode
    yaw: float = 0.0  # [rad] uniform jitter of each object's yaw per episode

    def __post_init__(self) -> None:
        set_field(self, "position", as_float(self.position, field="position", lo=0.0, hi=0.2))
        set_field(self, "yaw", as_float(self.yaw, field="yaw", lo=0.0, hi=math.pi))

    def to_dict(self) -> dict[str, Any]:
        """A TOML-ready mapping of the fields."""
        return {"position": self.position, "yaw": self.yaw}


def _check_items(value: Any, cls: type, name: str) -> tuple[Any, ...]:
    items = as_list(value, field=name)
    for i, item in enumerate(items):
        if not isinstance(item, cls):
            raise ConfigError(
                f"expected {cls.__name__}, got {type(item).__name__}",
                field=join(name, i),
                value=item,
                allowed=f"a {cls.__name__}",
            )
    return items


def _check_instance(value: Any, cls: type, name: str) -> None:
    if not isinstance(value, cls):
        raise ConfigError(
            f"expected {cls.__name__}, got {type(value).__name__}",
            field=name,
            value=value,
            allowed=f"a {cls.__name__}",
        )


def _require_material(
    catalog: Catalog, name: str, *, field: str, who: str, source: str | Path | None = None
) -> None:
    if name not in catalog.materials:
        known = ", ".join(catalog.names)
        raise ConfigError(
            f"{who} unknown material {name!r}; known: {known}",
            source=source,
            field=field,
            value=name,
            allowed=known,
        )


def _robot_base() -> _Footprint:
    return _Footprint(x=0.0, y=0.0, radius=ROBOT_BASE_RADIUS)


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """A complete scenario: physics, table, bins, obstacles, objects, light and disturbances.

    Attributes:
        name: Scenario name (``[a-z0-9_-]+``).
        description: One or two sentences on what the scenario tests.
        sim: Physics settings.
        table: The table top (z = 0).
        bins: The bins; each material used by an object is accepted by exactly one bin.
        obstacles: Fixed boxes.
        objects: The objects to sort (may be empty).
        lighting: Lights.
        disturbances: Differences between the world and the robot's model.
        randomize: Per-episode pose jitter.
        faults: Faults injected during every episode (:mod:`adaptarm.sim.faults`).
        source: The file the scenario was read from (not compared, not saved).
    """

    name: str = "unnamed"
    description: str = ""
    sim: SimSpec = field(default_factory=SimSpec)
    table: TableSpec = field(default_factory=TableSpec)
    bins: tuple[BinSpec, ...] = ()
    obstacles: tuple[ObstacleSpec, ...] = ()
    objects: tuple[ObjectSpec, ...] = ()
    lighting: LightingSpec = field(default_factory=LightingSpec)
    disturbances: DisturbanceSpec = field(default_factory=DisturbanceSpec)
    randomize: RandomizeSpec = field(default_factory=RandomizeSpec)
    faults: tuple[FaultSpec, ...] = ()
    source: Path | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        set_field(self, "name", as_str(self.name, field="name", pattern=SCENARIO_NAME_PATTERN))
        set_field(self, "description", as_str(self.description, field="description"))
        for name, cls in (
            ("sim", SimSpec),
            ("table", TableSpec),
            ("lighting", LightingSpec),
            ("disturbances", DisturbanceSpec),
            ("randomize", RandomizeSpec),
        ):
            _check_instance(getattr(self, name), cls, name)
        set_field(self, "bins", _check_items(self.bins, BinSpec, "bins"))
        set_field(self, "obstacles", _check_items(self.obstacles, ObstacleSpec, "obstacles"))
        set_field(self, "objects", _check_items(self.objects, ObjectSpec, "objects"))
        set_field(self, "faults", _check_items(self.faults, FaultSpec, "faults"))
        for i, fault in enumerate(self.faults):
            if fault.start > self.sim.episode_time:
                raise ConfigError(
                    f"fault {fault.kind!r} starts at {fault.start:g} s, after the episode ends",
                    field=f"faults[{i}].start",
                    value=fault.start,
                    allowed=f"0 <= start <= sim.episode_time = {self.sim.episode_time:g} s",
                )
        if self.source is not None:
            set_field(self, "source", Path(self.source))
        self._check_names()
        self._check_fixtures()
        for i, obj in enumerate(self.objects):
            problem = self._placement_problem(obj, self.objects[:i])
            if problem is not None:
                message, allowed = problem
                raise ConfigError(
                    f"object {obj.name!r}: {message}",
                    field=f"objects[{i}]",
                    value=obj.position,
                    allowed=allowed,
                )
            self._check_pushes(obj, i)
        self._check_sorting()

    # --- validation ----------------------------------------------------------------------------

    def _check_names(self) -> None:
        # Bins, obstacles and objects become MJCF bodies, which share one namespace.
        seen: dict[str, str] = {}
        for group in ("bins", "obstacles", "objects"):
            for i, item in enumerate(getattr(self, group)):
                where = f"{group}[{i}]"
                if item.name in seen:
                    raise ConfigError(
                        f"duplicate name {item.name!r} (also {seen[item.name]})",
                        field=f"{where}.name",
                        value=item.name,
                        allowed="names unique across bins, obstacles and objects",
                    )
                seen[item.name] = where

    def _on_table(self, fp: _Footprint) -> bool:
        if fp.half is None:
            return self.table.contains(fp.x, fp.y, fp.radius)
        return all(self.table.contains(x, y) for x, y in fp.corners())

    def _check_fixtures(self) -> None:
        t = self.table
        if not t.contains(0.0, 0.0, ROBOT_BASE_RADIUS):
            raise ConfigError(
                "the robot base at the origin is not on the table",
                field="table",
                value={"center": t.center, "size": t.size},
                allowed=f"a table holding the circle of radius {ROBOT_BASE_RADIUS} m at (0, 0)",
            )
        base = _robot_base()
        for i, b in enumerate(self.bins):
            fp = b._footprint()
            if not self._on_table(fp):
                raise ConfigError(
                    f"bin {b.name!r} is not fully on the table",
                    field=f"bins[{i}].position",
                    value=b.position,
                    allowed=self._table_text(),
                )
            reach = math.hypot(*b.position)
            if reach > BIN_REACH:
                raise ConfigError(
                    f"bin {b.name!r} is {reach:.3f} m from the robot base, beyond the arm's "
                    f"workspace for placing ({BIN_REACH:g} m)",
                    field=f"bins[{i}].position",
                    value=b.position,
                    allowed=f"a centre within {BIN_REACH:g} m of (0, 0)",
                )
            if _penetration(fp, base) > OVERLAP_TOLERANCE:
                raise ConfigError(
                    f"bin {b.name!r} overlaps the robot base",
                    field=f"bins[{i}].position",
                    value=b.position,
                    allowed=_BASE_TEXT,
                )
            for j, other in enumerate(self.bins[:i]):
                depth = _penetration(fp, other._footprint())
                if depth > OVERLAP_TOLERANCE:
                    raise ConfigError(
                        f"bin {b.name!r} overlaps bin {other.name!r} by {depth * 1e3:.1f} mm",
                        field=f"bins[{i}].position",
                        value=b.position,
                        allowed=f"footprints apart from bins[{j}] (touching is fine)",
                    )
        for i, ob in enumerate(self.obstacles):
            fp = ob._footprint()
            if not self._on_table(fp):
                raise ConfigError(
                    f"obstacle {ob.name!r} is not fully on the table",
                    field=f"obstacles[{i}].position",
                    value=ob.position,
                    allowed=self._table_text(),
                )
            if ob.z_range()[0] < ROBOT_BASE_HEIGHT and _penetration(fp, base) > OVERLAP_TOLERANCE:
                raise ConfigError(
                    f"obstacle {ob.name!r} overlaps the robot base",
                    field=f"obstacles[{i}].position",
                    value=ob.position,
                    allowed=_BASE_TEXT,
                )
            for b in self.bins:
                depth = _penetration(fp, b._footprint())
                if ob.z_range()[0] < b.size[2] and depth > OVERLAP_TOLERANCE:
                    raise ConfigError(
                        f"obstacle {ob.name!r} overlaps bin {b.name!r} by {depth * 1e3:.1f} mm",
                        field=f"obstacles[{i}].position",
                        value=ob.position,
                        allowed="footprints apart from every bin (touching is fine)",
                    )

    def _table_text(self) -> str:
        (cx, cy), (sx, sy) = self.table.center, self.table.size
        return (
            f"footprint within x ∈ [{cx - sx / 2:g}, {cx + sx / 2:g}] m, "
            f"y ∈ [{cy - sy / 2:g}, {cy + sy / 2:g}] m"
        )

    def _placement_problem(
        self, obj: ObjectSpec, others: Sequence[ObjectSpec]
    ) -> tuple[str, str] | None:
        """Why ``obj`` cannot rest where it is (message, allowed), or ``None`` if it can."""
        fp = obj._footprint()
        if not self._on_table(fp):
            return "footprint is not fully on the table", self._table_text()
        clear = "footprints apart (touching is fine, overlap ≤ 1 mm)"
        depth = _penetration(fp, _robot_base())
        if depth > OVERLAP_TOLERANCE:
            return (
                f"overlaps the robot base by {depth * 1e3:.1f} mm",
                _BASE_TEXT,
            )
        for b in self.bins:
            depth = _penetration(fp, b._footprint())
            if depth > OVERLAP_TOLERANCE:
                return f"overlaps bin {b.name!r} by {depth * 1e3:.1f} mm", clear
        top = 2.0 * obj.half_height()
        for ob in self.obstacles:
            bottom_ob, top_ob = ob.z_range()
            if bottom_ob >= top or top_ob <= 0.0:
                continue  # an obstacle above the object (a bar) does not touch it
            depth = _penetration(fp, ob._footprint())
            if depth > OVERLAP_TOLERANCE:
                return f"overlaps obstacle {ob.name!r} by {depth * 1e3:.1f} mm", clear
        for other in others:
            if other.name == obj.name:
                continue
            depth = _penetration(fp, other._footprint())
            if depth > OVERLAP_TOLERANCE:
                return f"overlaps object {other.name!r} by {depth * 1e3:.1f} mm", clear
        return None

    def _check_pushes(self, obj: ObjectSpec, i: int) -> None:
        for k, push in enumerate(obj.pushes):
            if push.time > self.sim.episode_time:
                raise ConfigError(
                    f"push at {push.time:g} s comes after the episode ends "
                    f"({self.sim.episode_time:g} s)",
                    field=f"objects[{i}].pushes[{k}].time",
                    value=push.time,
                    allowed=f"0 <= time <= sim.episode_time = {self.sim.episode_time:g} s",
                )
        # Where the pushes take the object if nothing stops it: it must stay on the table.
        x, y = obj.position
        for push in obj.motion():
            dx, dy = push.displacement()
            x, y = x + dx, y + dy
        if not self.table.contains(x, y):
            raise ConfigError(
                f"object {obj.name!r}: its pushes carry it off the table, to ({x:.3f}, {y:.3f}) m",
                field=f"objects[{i}].pushes",
                value=[p.to_dict() for p in obj.motion()],
                allowed=f"a total displacement that ends on the table ({self._table_text()})",
            )

    def _check_sorting(self) -> None:
        for i, obj in enumerate(self.objects):
            bins = [b.name for b in self.bins if obj.material in b.accepts]
            if len(bins) != 1:
                found = ", ".join(repr(b) for b in bins) if bins else "none"
                raise ConfigError(
                    f"object {obj.name!r}: material {obj.material!r} is accepted by "
                    f"{len(bins)} bins ({found})",
                    field=f"objects[{i}].material",
                    value=obj.material,
                    allowed="a material accepted by exactly one bin",
                )

    def check_catalog(self, catalog: Catalog) -> None:
        """Check that every material named by a bin or an object is in ``catalog``.

        Args:
            catalog: The material catalog.

        Raises:
            ConfigError: An unknown material (the message lists the known ones).
        """
        for i, b in enumerate(self.bins):
            for k, m in enumerate(b.accepts):
                _require_material(
                    catalog, m, field=f"bins[{i}].accepts[{k}]", who=f"bin {b.name!r} accepts"
                )
        for i, obj in enumerate(self.objects):
            _require_material(
                catalog,
                obj.material,
                field=f"objects[{i}].material",
                who=f"object {obj.name!r} has",
            )

    # --- use -----------------------------------------------------------------------------------

    def known(self) -> Scenario:
        """The cell as the robot knows it: without the obstacles that appear during episodes."""
        if not any(o.appears for o in self.obstacles):
            return self
        return dataclasses.replace(
            self, obstacles=tuple(o for o in self.obstacles if not o.appears)
        )

    def randomized(self, rng: np.random.Generator) -> Scenario:
        """A copy with each object's x, y and yaw jittered uniformly by :attr:`randomize`.

        Objects are moved one at a time, in order; a draw that would put an object off the table
        or into a bin, an obstacle or another object is redrawn, and after
        :data:`RANDOMIZE_TRIES` failed draws that object keeps its nominal pose. The result passes
        the same validation as the nominal scenario and depends only on the generator's state.

        Args:
            rng: The random generator (seeded from ``reset(seed=...)``).

        Returns:
            The jittered scenario (``self`` when there is nothing to jitter).
        """
        spread, spin = self.randomize.position, self.randomize.yaw
        if (spread == 0.0 and spin == 0.0) or not self.objects:
            return self
        placed = list(self.objects)
        for i, obj in enumerate(self.objects):
            others = placed[:i] + placed[i + 1 :]
            for _ in range(RANDOMIZE_TRIES):
                dx, dy = rng.uniform(-spread, spread, size=2)
                dyaw = float(rng.uniform(-spin, spin))
                candidate = dataclasses.replace(
                    obj,
                    position=(obj.position[0] + float(dx), obj.position[1] + float(dy)),
                    yaw=_wrap_angle(obj.yaw + dyaw),
                )
                if self._placement_problem(candidate, others) is None:
                    placed[i] = candidate
                    break
        try:
            return dataclasses.replace(self, objects=tuple(placed))
        except ConfigError:  # cannot happen if _placement_problem is complete; stay safe
            return self

    def object(self, name: str) -> ObjectSpec:
        """The object called ``name``.

        Args:
            name: The object name.

        Returns:
            The object.

        Raises:
            ConfigError: No such object (the message lists the names).
        """
        for obj in self.objects:
            if obj.name == name:
                return obj
        names = ", ".join(o.name for o in self.objects) or "none"
        raise ConfigError(
            f"no object {name!r} in scenario {self.name!r}; objects: {names}",
            source=self.source,
            field="objects",
            value=name,
            allowed=names,
        )

    def bin_for(self, material: str) -> BinSpec:
        """The bin that accepts ``material``.

        Args:
            material: A material name.

        Returns:
            The bin.

        Raises:
            ConfigError: No bin accepts it.
        """
        for b in self.bins:
            if material in b.accepts:
                return b
        raise ConfigError(
            f"no bin in scenario {self.name!r} accepts material {material!r}",
            source=self.source,
            field="bins",
            value=material,
            allowed=", ".join(m for b in self.bins for m in b.accepts) or "none",
        )

    def to_dict(self) -> dict[str, Any]:
        """A TOML-ready mapping: ``scenario_from_dict(s.to_dict()) == s`` (``source`` aside)."""
        return {
            "name": self.name,
            "description": self.description,
            "sim": {"timestep": self.sim.timestep, "episode_time": self.sim.episode_time},
            "table": {"center": list(self.table.center), "size": list(self.table.size)},
            "lighting": self.lighting.to_dict(),
            "disturbances": self.disturbances.to_dict(),
            "randomize": self.randomize.to_dict(),
            "bins": [b.to_dict() for b in self.bins],
            "obstacles": [o.to_dict() for o in self.obstacles],
            "objects": [o.to_dict() for o in self.objects],
            "faults": [f.to_dict() for f in self.faults],
        }


# --- reading and writing -----------------------------------------------------------------------


def scenario_from_dict(
    data: Mapping[str, Any],
    *,
    source: str | Path | None = None,
    catalog: Catalog | None = None,
) -> Scenario:
    """Build and validate a scenario from a mapping (a parsed TOML document).

    Args:
        data: The mapping; its keys are the :class:`Scenario` fields except ``source``.
        source: The file it came from, for error messages and :attr:`Scenario.source`.
        catalog: The material catalog to check names against (default: the packaged one).

    Returns:
        The scenario.

    Raises:
        ConfigError: Any invalid key or value, with the file and the dotted field path.
    """
    src = source

    def section(cls: type, convert: Mapping[str, Any] | None = None) -> Any:
        return lambda value, path: build(cls, value, field=path, source=src, convert=convert)

    def items(cls: type, convert: Mapping[str, Any] | None = None) -> Any:
        def parse(value: Any, path: str) -> tuple[Any, ...]:
            entries = as_list(value, field=path, source=src)
            return tuple(
                build(cls, entry, field=join(path, i), source=src, convert=convert)
                for i, entry in enumerate(entries)
            )

        return parse

    cat = load_catalog() if catalog is None else catalog
    parse_bins, parse_objects = items(BinSpec), items(ObjectSpec, {"pushes": items(Push)})

    # Materials are checked as soon as each list is read, so that a misspelt material is reported
    # as unknown rather than as "accepted by 0 bins" by the scenario's own check.
    def bins(value: Any, path: str) -> tuple[BinSpec, ...]:
        parsed: tuple[BinSpec, ...] = parse_bins(value, path)
        for i, b in enumerate(parsed):
            for k, m in enumerate(b.accepts):
                where = join(join(join(path, i), "accepts"), k)
                _require_material(cat, m, field=where, who=f"bin {b.name!r} accepts", source=src)
        return parsed

    def objects(value: Any, path: str) -> tuple[ObjectSpec, ...]:
        parsed: tuple[ObjectSpec, ...] = parse_objects(value, path)
        for i, o in enumerate(parsed):
            where = join(join(path, i), "material")
            _require_material(
                cat, o.material, field=where, who=f"object {o.name!r} has", source=src
            )
        return parsed

    convert = {
        "sim": section(SimSpec),
        "table": section(TableSpec),
        "bins": bins,
        "obstacles": items(ObstacleSpec),
        "objects": objects,
        "lighting": section(LightingSpec, {"lights": items(LightSpec)}),
        "disturbances": section(DisturbanceSpec, {"sensors": section(SensorNoiseSpec)}),
        "randomize": section(RandomizeSpec),
        "faults": items(FaultSpec),
    }
    return build(
        Scenario,
        data,
        field="",
        source=src,
        convert=convert,
        exclude=("source",),
        extra={"source": None if source is None else Path(source)},
    )


def _builtin_dir() -> Any:
    return importlib.resources.files("adaptarm.sim") / "scenarios"


def list_scenarios() -> list[str]:
    """The names of the built-in scenarios, sorted (``["cluttered", "default", ...]``)."""
    return sorted(
        entry.name.removesuffix(".toml")
        for entry in _builtin_dir().iterdir()
        if entry.name.endswith(".toml")
    )


def load_scenario(name_or_path: str | Path, *, catalog: Catalog | None = None) -> Scenario:
    """Load a built-in scenario by name (``"default"``) or a scenario file by path.

    A :class:`~pathlib.Path`, or a string that ends in ``.toml`` or holds a ``/``, is a path;
    anything else is a built-in name.

    Args:
        name_or_path: A built-in name or the path of a TOML file.
        catalog: The material catalog (default: the packaged one).

    Returns:
        The validated scenario.

    Raises:
        ConfigError: Unknown built-in name (the message lists them), missing or malformed file,
            or an invalid scenario.
    """
    text = str(name_or_path)
    if isinstance(name_or_path, Path) or text.endswith(".toml") or "/" in text or "\\" in text:
        path = Path(name_or_path)
        return scenario_from_dict(load_toml(path), source=path, catalog=catalog)
    names = list_scenarios()
    if text not in names:
        raise ConfigError(
            f"unknown scenario {text!r}; built-in scenarios: {', '.join(names)} "
            "(or give the path of a .toml file)",
            field="scenario",
            value=text,
            allowed=", ".join(names),
        )
    resource = _builtin_dir() / f"{text}.toml"
    with importlib.resources.as_file(resource) as path:
        # resolve(): an editable install links the file; messages should name the real one.
        real = Path(path).resolve()
        return scenario_from_dict(load_toml(real), source=real, catalog=catalog)


def dump_scenario(scenario: Scenario) -> str:
    """The scenario as TOML text; :func:`load_scenario` reads it back to an equal scenario.

    Args:
        scenario: The scenario.

    Returns:
        The TOML document.
    """
    return tomli_w.dumps(scenario.to_dict())
