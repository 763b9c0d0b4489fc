"""Collision checking of arm configurations against a scenario's world, with a safety margin.

The checker owns a *private* MuJoCo model of the scenario, compiled from
:func:`adaptarm.sim.scene.build_scene_spec` with its own collision bits, and a private
``MjData``; it never touches the simulation's model or data. One check is
``mj_kinematics`` + ``mj_collision`` in C (≈ 25 µs for the Panda in ``cluttered`` on these
machines; :func:`adaptarm.controller.planner.bench_planner` measures it), so the planner can
afford thousands per query.

Why MuJoCo and not Pinocchio + coal: the world (table, bins, obstacles, objects) already lives in
the MuJoCo scene, and MuJoCo's broad phase, margins and convex-mesh narrow phase cover everything
we need in one C call. Coal would need the world rebuilt in a second geometry model.

What is checked (contact bits of the private model, not the simulation's):

* arm, hand and fingers against the world: table, floor, bins, obstacles and, optionally, the
  scenario's objects (except the one held);
* self-collision: every pair of robot bodies except those MuJoCo filters anyway (parent and
  child, bodies welded together) and the pairs ``panda.srdf`` of ``example-robot-data`` disables
  (adjacent links and pairs that can never or always touch);
* a held object attached to the TCP (a box, cylinder or sphere geom that moves with the hand)
  against the world and the other objects, not against the fingers that hold it.

Margin semantics: MuJoCo reports a contact for a pair whose signed surface distance is below the
pair's margin. The checker sets ``margin`` on every robot and held-object geom (world geoms have
none), so a configuration is *free* iff every checked pair is more than ``margin`` apart.
:meth:`CollisionChecker.distance` returns the smallest signed distance (negative: penetration
depth) among pairs closer than ``distance_cap``, or ``distance_cap`` if none is; thus
``is_free(q) == (distance(q) >= margin)`` up to round-off.
"""

from __future__ import annotations

import functools
import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

from adaptarm.errors import ConfigError
from adaptarm.models import constants as C
from adaptarm.models.catalog import Catalog, Shape
from adaptarm.models.limits import PANDA_LIMITS
from adaptarm.models.robot import RobotConfig, panda_description_dir
from adaptarm.perception.obstacles import PerceivedObstacle
from adaptarm.sim.scenario import Scenario
from adaptarm.sim.scene import build_scene_spec

FloatArray = npt.NDArray[np.float64]

# Contact bits of the private model (MuJoCo: a pair collides iff ct1 & ca2 or ct2 & ca1).
# The simulation's bits (models/robot.py) keep robot geoms from touching each other; here they do.
_WORLD_BIT, _ROBOT_BIT, _HELD_BIT = 1, 2, 4
_WORLD_CT, _WORLD_CA = _WORLD_BIT, _ROBOT_BIT  # world: robot only (held sees it via its ca)
_ROBOT_CT, _ROBOT_CA_SELF, _ROBOT_CA_NOSELF = _ROBOT_BIT, _ROBOT_BIT | _WORLD_BIT, _WORLD_BIT
_HELD_CT, _HELD_CA = _HELD_BIT, _WORLD_BIT  # held object: world and objects, not the robot

_HELD_GEOMS = {
    Shape.BOX: "held_box",
    Shape.CYLINDER: "held_cylinder",
    Shape.SPHERE: "held_sphere",
}
_MJ_TYPE = {
    Shape.BOX: mujoco.mjtGeom.mjGEOM_BOX,
    Shape.CYLINDER: mujoco.mjtGeom.mjGEOM_CYLINDER,
    Shape.SPHERE: mujoco.mjtGeom.mjGEOM_SPHERE,
}
_FINGER_MIN_WIDTH, _FINGER_MAX_WIDTH = 0.0, PANDA_LIMITS.gripper_width_max  # [m]
#: Boxes for obstacles the robot has seen but did not know (see set_perceived_obstacles).
PERCEIVED_SLOTS = 6
_PERCEIVED_PREFIX = "perceived_obstacle_"


@dataclass(frozen=True, kw_only=True)
class CollisionConfig:
    """What the checker checks, and how close is too close.

    Attributes:
        margin: Safety margin [m]: a configuration is in collision when any checked pair of
            surfaces is closer than this, in [0, 0.1].
        distance_cap: Largest distance [m] that :meth:`CollisionChecker.distance` resolves;
            farther pairs are reported as this value. In (margin, 0.5].
        self_collision: Check robot bodies against each other (SRDF-disabled pairs excepted).
        include_objects: Check the scenario's objects (except a held one) as obstacles.
        finger_width: Opening between the fingers [m] used for checks, in [0, 0.08].
    """

    margin: float = 0.01  # [m]
    distance_cap: float = 0.2  # [m]
    self_collision: bool = True
    include_objects: bool = True
    finger_width: float = 0.08  # [m]

    def __post_init__(self) -> None:
        validate_margin(self.margin)
        if not (math.isfinite(self.distance_cap) and self.margin < self.distance_cap <= 0.5):
            raise ConfigError(
                "must lie in (margin, 0.5] m",
                field="distance_cap",
                value=self.distance_cap,
                allowed=f"({self.margin}, 0.5] m",
            )
        _check_width(self.finger_width)


def validate_margin(margin: float, field: str = "margin") -> None:
    """Check a safety margin [m] lies in [0, 0.1].

    Raises:
        ConfigError: Naming ``field``, the value and the range, if it does not.
    """
    if not (math.isfinite(margin) and 0.0 <= margin <= 0.1):
        raise ConfigError(
            f"safety margin {margin} m is outside [0, 0.1] m",
            field=field,
            value=margin,
            allowed="[0, 0.1] m",
        )


def _check_width(width: float) -> None:
    if not (math.isfinite(width) and _FINGER_MIN_WIDTH <= width <= _FINGER_MAX_WIDTH):
        raise ConfigError(
            f"finger width {width} m is outside [0, {_FINGER_MAX_WIDTH}] m",
            field="finger_width",
            value=width,
            allowed=f"[0, {_FINGER_MAX_WIDTH}] m",
        )


@dataclass(frozen=True)
class CollisionPair:
    """One pair of geoms closer than the margin (or the distance cap).

    Attributes:
        part1: Robot body (or ``"held_object"``) of the pair.
        part2: What it is near: a world geom's name, an object (``"obj_..."``) or a robot body.
        distance: Signed surface distance [m]; negative is penetration depth.
    """

    part1: str
    part2: str
    distance: float

    def describe(self) -> str:
        """A short sentence: ``"panda_hand hits table (penetration 3.1 mm)"``."""
        if self.distance < 0:
            return f"{self.part1} hits {self.part2} (penetration {-1e3 * self.distance:.1f} mm)"
        return f"{self.part1} is {1e3 * self.distance:.1f} mm from {self.part2}"


@functools.cache
def srdf_disabled_pairs() -> tuple[tuple[str, str], ...]:
    """The link pairs that ``panda.srdf`` (example-robot-data) disables for self-collision.

    Raises:
        ConfigError: If the SRDF is missing or unreadable.
    """
    path = panda_description_dir() / "srdf" / "panda.srdf"
    try:
        root = ET.parse(path).getroot()  # a file of the installed wheel, not user input
    except (OSError, ET.ParseError) as err:
        raise ConfigError(f"cannot read the Panda SRDF {path}: {err}") from err
    pairs = []
    for element in root.iter("disable_collisions"):
        a, b = element.get("link1"), element.get("link2")
        if a and b:
            pairs.append((a, b))
    return tuple(pairs)


def build_collision_spec(
    scenario: Scenario,
    *,
    catalog: Catalog | None = None,
    robot_config: RobotConfig | None = None,
) -> mujoco.MjSpec:
    """Return the scenario's scene spec with the checker's collision bits and exclusions.

    Robot geoms collide with each other except the SRDF-disabled pairs (``<exclude>``), world and
    object geoms collide with the robot and the held object, and three disabled held-object geoms
    (box, cylinder, sphere) sit on the TCP body, for :meth:`CollisionChecker.attach` to enable.

    Args:
        scenario: The validated scenario.
        catalog: Materials; defaults to the packaged catalog.
        robot_config: Robot joint parameters; defaults to the nominal ones.
    """
    spec = build_scene_spec(scenario, catalog=catalog, robot_config=robot_config)
    spec.modelname = f"adaptarm_collision_{scenario.name}"
    robot_bodies = set(C.LINKS)
    for body in spec.bodies:
        for geom in body.geoms:
            if body.name in robot_bodies:
                geom.contype, geom.conaffinity = _ROBOT_CT, _ROBOT_CA_SELF
            elif geom.contype or geom.conaffinity:
                geom.contype, geom.conaffinity = _WORLD_CT, _WORLD_CA
    for link1, link2 in srdf_disabled_pairs():
        spec.add_exclude(bodyname1=link1, bodyname2=link2)
    tcp = spec.body(C.TCP_FRAME)
    for shape, name in _HELD_GEOMS.items():
        tcp.add_geom(
            name=name,
            type=_MJ_TYPE[shape],
            size=[0.01, 0.01, 0.01],
            contype=0,
            conaffinity=0,
            group=5,
            mass=0.0,
        )
    for k in range(PERCEIVED_SLOTS):
        # Off, away from the cell, until set_perceived_obstacles places a seen obstacle here.
        spec.worldbody.add_geom(
            name=f"{_PERCEIVED_PREFIX}{k}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[50.0 + k, 50.0, 0.0],
            size=[0.01, 0.01, 0.01],
            contype=0,
            conaffinity=0,
            group=5,
        )
    return spec


class CollisionChecker:
    """Checks Panda configurations for collisions with a scenario's world and with itself.

    Args:
        scenario: The scenario whose table, bins, obstacles and objects are the world.
        config: What to check and the margin; defaults to :class:`CollisionConfig`'s defaults.
        catalog: Materials; defaults to the packaged catalog.
        robot_config: Robot joint parameters; defaults to the nominal ones.

    Raises:
        ConfigError: If MuJoCo cannot compile the private model.

    Objects stand where the scenario puts them until :meth:`set_object_pose` moves them (the
    robot's belief, e.g. from perception). Not thread-safe: one checker per thread.
    """

    def __init__(
        self,
        scenario: Scenario,
        config: CollisionConfig | None = None,
        *,
        catalog: Catalog | None = None,
        robot_config: RobotConfig | None = None,
    ) -> None:
        self.config = config or CollisionConfig()
        self.scenario = scenario
        spec = build_collision_spec(scenario, catalog=catalog, robot_config=robot_config)
        try:
            self.model = spec.compile()
        except ValueError as err:  # MuJoCo reports compile errors as ValueError
            raise ConfigError(
                f"MuJoCo could not compile the collision model of {scenario.name!r}: {err}"
            ) from err
        m = self.model
        # MuJoCo's mid phase culls geom pairs of multi-geom bodies (the fingers, the world) with
        # bounding boxes that ignore the margins set at run time, and with the held-object geoms'
        # compile-time sizes; it then misses box-box pairs that are inside the margin but not
        # touching. Without it the body-level broad phase (which uses the run-time margins) feeds
        # the narrow phase directly: ≈ 25 % slower, and right.
        m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_MIDPHASE
        self.data = mujoco.MjData(m)
        self._arm_qpos = np.array([m.joint(n).qposadr[0] for n in C.ARM_JOINTS])
        self._finger_qpos = np.array([m.joint(n).qposadr[0] for n in C.FINGER_JOINTS])
        robot_bodies = {m.body(n).id for n in C.LINKS}
        self._held_geom = {s: m.geom(n).id for s, n in _HELD_GEOMS.items()}
        self._tcp_body = m.body(C.TCP_FRAME).id
        held_ids = set(self._held_geom.values())
        self._robot_geoms = np.array(
            [
                g
                for g in range(m.ngeom)
                if m.geom_bodyid[g] in robot_bodies and g not in held_ids and m.geom_contype[g]
            ]
        )
        self._robot_geom_set = frozenset(self._robot_geoms.tolist())
        self._object_names = tuple(o.name for o in scenario.objects)
        self._object_geom = {n: m.geom(f"{C.OBJECT_PREFIX}{n}").id for n in self._object_names}
        self._object_qpos = {
            n: int(m.joint(f"{C.OBJECT_PREFIX}{n}_joint").qposadr[0]) for n in self._object_names
        }
        self._names = [self._part_name(g) for g in range(m.ngeom)]
        self._perceived_geoms = [
            m.geom(f"{_PERCEIVED_PREFIX}{k}").id for k in range(PERCEIVED_SLOTS)
        ]
        self.perceived: tuple[PerceivedObstacle, ...] = ()
        self._held_shape: Shape | None = None
        self._held_object: str | None = None
        self._margin = -1.0
        self._finger_width = self.config.finger_width
        self.data.qpos[:] = m.qpos0
        self._set_margin(self.config.margin)
        m.geom_conaffinity[self._robot_geoms] = (
            _ROBOT_CA_SELF if self.config.self_collision else _ROBOT_CA_NOSELF
        )
        self._set_objects_active()

    # ------------------------------------------------------------------ set-up
    def _part_name(self, g: int) -> str:
        m = self.model
        if g in self._held_geom.values():
            return "held_object"
        body = m.body(m.geom_bodyid[g]).name
        name = m.geom(g).name
        if body in C.LINKS:
            return body  # the URDF's collision meshes are unnamed; the link says enough
        return name or body

    def _set_margin(self, margin: float) -> None:
        if margin != self._margin:
            self.model.geom_margin[self._robot_geoms] = margin
            for g in self._held_geom.values():
                self.model.geom_margin[g] = margin
            self._margin = margin

    def _set_objects_active(self) -> None:
        m = self.model
        for name, g in self._object_geom.items():
            active = self.config.include_objects and name != self._held_object
            m.geom_contype[g] = _WORLD_CT if active else 0
            m.geom_conaffinity[g] = _WORLD_CA if active else 0

    @property
    def margin(self) -> float:
        """The default safety margin [m] (``config.margin``)."""
        return self.config.margin

    @property
    def finger_width(self) -> float:
        """The finger opening [m] used for the checks."""
        return self._finger_width

    def set_finger_width(self, width: float) -> None:
        """Set the opening between the fingers [m] used from now on (0 to 0.08 m).

        Raises:
            ConfigError: If the width is outside the gripper's range.
        """
        _check_width(float(width))
        self._finger_width = float(width)

    def set_object_pose(self, name: str, position: npt.ArrayLike, quat: npt.ArrayLike) -> None:
        """Move a scenario object in the checker's world (e.g. to where perception saw it).

        Args:
            name: Scenario object name.
            position: Position of its centre [m] in the world frame.
            quat: Orientation (w, x, y, z); normalised here.

        Raises:
            ConfigError: If the object is unknown or the pose is not finite.
        """
        if name not in self._object_qpos:
            raise ConfigError(
                f"unknown object {name!r}",
                field="name",
                value=name,
                allowed=", ".join(self._object_names),
            )
        p = np.asarray(position, dtype=np.float64)
        quat_arr = np.asarray(quat, dtype=np.float64)
        norm = float(np.linalg.norm(quat_arr)) if quat_arr.shape == (4,) else 0.0
        if p.shape != (3,) or not np.all(np.isfinite(p)) or not (math.isfinite(norm) and norm > 0):
            raise ConfigError(
                f"object {name!r}: pose must be a finite position (3) and a nonzero quaternion (4)",
                field="position",
                value=(p, quat_arr),
            )
        adr = self._object_qpos[name]
        self.data.qpos[adr : adr + 3] = p
        self.data.qpos[adr + 3 : adr + 7] = quat_arr / norm

    def set_perceived_obstacles(self, obstacles: Sequence[PerceivedObstacle]) -> None:
        """Check against these seen obstacles from now on (replacing the previous ones).

        Obstacles the cell map did not know (one that appeared) are boxes in the checker's
        world, like the scenario's own; at most :data:`PERCEIVED_SLOTS` of them, the largest
        first.

        Raises:
            ConfigError: If a box is not finite or has a non-positive size.
        """
        chosen = sorted(obstacles, key=lambda o: -float(np.prod(o.half_extents)))
        chosen = chosen[:PERCEIVED_SLOTS]
        for o in chosen:
            c, h = np.asarray(o.center, dtype=np.float64), np.asarray(o.half_extents)
            if c.shape != (3,) or h.shape != (3,) or not np.isfinite([*c, *h, o.yaw]).all():
                raise ConfigError("obstacle box must be finite", field="obstacles", value=o)
            if np.any(h <= 0):
                raise ConfigError("obstacle box size must be > 0", field="obstacles", value=o)
        m = self.model
        for k, g in enumerate(self._perceived_geoms):
            if k >= len(chosen):
                m.geom_contype[g] = m.geom_conaffinity[g] = 0
                continue
            o = chosen[k]
            half = np.asarray(o.half_extents, dtype=np.float64)
            m.geom_size[g] = half
            m.geom_aabb[g] = [0.0, 0.0, 0.0, *half]
            m.geom_rbound[g] = float(np.linalg.norm(half))
            m.geom_pos[g] = o.center
            m.geom_quat[g] = [math.cos(0.5 * o.yaw), 0.0, 0.0, math.sin(0.5 * o.yaw)]
            m.geom_sameframe[g] = mujoco.mjtSameFrame.mjSAMEFRAME_NONE
            m.geom_contype[g], m.geom_conaffinity[g] = _WORLD_CT, _WORLD_CA
        self.perceived = tuple(chosen)

    def attach(
        self,
        shape: Shape | str,
        size: npt.ArrayLike,
        T_tcp_obj: npt.ArrayLike | None = None,
        *,
        object_name: str | None = None,
    ) -> None:
        """Attach a held object to the TCP; it is checked against the world until :meth:`detach`.

        Args:
            shape: ``"box"``, ``"cylinder"`` or ``"sphere"``.
            size: As in a scenario: box (x, y, z) full extents, cylinder (radius, height),
                sphere (radius,) [m].
            T_tcp_obj: 4×4 pose of the object's centre in the TCP frame; identity (centred
                between the pads) if None.
            object_name: The scenario object being held, which stops being an obstacle.

        Raises:
            ConfigError: If the shape, size, pose or name is invalid.
        """
        try:
            shape = Shape(shape)
        except ValueError as err:
            raise ConfigError(
                f"unknown shape {shape!r}",
                field="shape",
                value=shape,
                allowed="box, cylinder, sphere",
            ) from err
        dims = np.atleast_1d(np.asarray(size, dtype=np.float64))
        expected = {Shape.BOX: 3, Shape.CYLINDER: 2, Shape.SPHERE: 1}[shape]
        if dims.shape != (expected,) or not np.all(np.isfinite(dims)) or np.any(dims <= 0):
            raise ConfigError(
                f"{shape.value} size must be {expected} positive numbers [m]",
                field="size",
                value=dims,
                allowed=f"shape ({expected},), > 0",
            )
        T = np.eye(4) if T_tcp_obj is None else np.asarray(T_tcp_obj, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ConfigError("must be a finite 4×4 transform", field="T_tcp_obj", value=T)
        if object_name is not None and object_name not in self._object_geom:
            raise ConfigError(
                f"unknown object {object_name!r}",
                field="object_name",
                value=object_name,
                allowed=", ".join(self._object_names),
            )
        self.detach()
        m = self.model
        g = self._held_geom[shape]
        if shape == Shape.BOX:
            half = 0.5 * dims
            m.geom_size[g] = half
            m.geom_aabb[g] = [0.0, 0.0, 0.0, *half]
            m.geom_rbound[g] = float(np.linalg.norm(half))
        elif shape == Shape.CYLINDER:
            r, h = float(dims[0]), 0.5 * float(dims[1])
            m.geom_size[g] = [r, h, 0.0]
            m.geom_aabb[g] = [0.0, 0.0, 0.0, r, r, h]
            m.geom_rbound[g] = math.hypot(r, h)
        else:
            r = float(dims[0])
            m.geom_size[g] = [r, 0.0, 0.0]
            m.geom_aabb[g] = [0.0, 0.0, 0.0, r, r, r]
            m.geom_rbound[g] = r
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, np.ascontiguousarray(T[:3, :3]).ravel())
        m.geom_pos[g] = T[:3, 3]
        m.geom_quat[g] = quat
        # Compiled at the TCP's origin, the geom was flagged as sharing the body's frame, and
        # mj_kinematics would then ignore geom_pos and geom_quat.
        m.geom_sameframe[g] = mujoco.mjtSameFrame.mjSAMEFRAME_NONE
        m.geom_contype[g], m.geom_conaffinity[g] = _HELD_CT, _HELD_CA
        # The broad phase first filters bodies by the OR of their geoms' bits, computed when
        # compiling (with every held geom off): switch the TCP body on as well.
        m.body_contype[self._tcp_body] = _HELD_CT
        m.body_conaffinity[self._tcp_body] = _HELD_CA
        self._held_shape = shape
        self._held_object = object_name
        self._set_objects_active()

    def detach(self) -> None:
        """Remove the held object (it becomes an obstacle again where the checker last saw it)."""
        if self._held_shape is not None:
            g = self._held_geom[self._held_shape]
            self.model.geom_contype[g] = 0
            self.model.geom_conaffinity[g] = 0
            self.model.body_contype[self._tcp_body] = 0
            self.model.body_conaffinity[self._tcp_body] = 0
        self._held_shape = None
        self._held_object = None
        self._set_objects_active()

    @property
    def holding(self) -> str | None:
        """Name of the held scenario object (or ``""`` for an anonymous one), None if empty."""
        if self._held_shape is None:
            return None
        return self._held_object or ""

    # ------------------------------------------------------------------ queries
    def _collide(self, q: npt.ArrayLike, margin: float) -> int:
        d = self.data
        d.qpos[self._arm_qpos] = q
        d.qpos[self._finger_qpos] = 0.5 * self._finger_width
        self._set_margin(margin)
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_collision(self.model, d)
        return int(d.ncon)

    def is_free(self, q: npt.ArrayLike, margin: float | None = None) -> bool:
        """Whether every checked pair is at least ``margin`` apart at configuration ``q``.

        Args:
            q: Arm joint positions (7) [rad].
            margin: Safety margin [m]; ``config.margin`` if None.
        """
        margin = self.config.margin if margin is None else margin
        n = self._collide(q, margin)
        # MuJoCo's convex (mesh) narrow phase may report a pair a little beyond the margin; the
        # contact's distance is exact, so it decides.
        return n == 0 or float(self.data.contact.dist[:n].min()) >= margin

    def distance(self, q: npt.ArrayLike) -> float:
        """Smallest signed surface distance [m] among the checked pairs, capped at ``distance_cap``.

        Negative values are penetration depths. ``is_free(q, m)`` holds iff ``distance(q) ≥ m``
        (for ``m < distance_cap``).
        """
        n = self._collide(q, self.config.distance_cap)
        if n == 0:
            return self.config.distance_cap
        return min(float(self.data.contact.dist[:n].min()), self.config.distance_cap)

    def collisions(self, q: npt.ArrayLike, margin: float | None = None) -> list[CollisionPair]:
        """The pairs closer than ``margin`` [m] at ``q``, closest first (empty when free)."""
        margin = self.config.margin if margin is None else margin
        n = self._collide(q, margin)
        out: dict[tuple[str, str], float] = {}
        held = set(self._held_geom.values())
        for i in range(n):
            contact = self.data.contact[i]
            if contact.dist >= margin:
                continue
            g1, g2 = int(contact.geom[0]), int(contact.geom[1])
            if g2 in held or (g2 in self._robot_geom_set and g1 not in self._robot_geom_set):
                g1, g2 = g2, g1
            key = (self._names[g1], self._names[g2])
            out[key] = min(out.get(key, math.inf), float(contact.dist))
        pairs = [CollisionPair(a, b, dist) for (a, b), dist in out.items()]
        return sorted(pairs, key=lambda p: p.distance)

    def segment_free(
        self,
        q_a: npt.ArrayLike,
        q_b: npt.ArrayLike,
        resolution: float = 0.02,
        margin: float | None = None,
    ) -> bool:
        """Whether the straight joint-space segment from ``q_a`` to ``q_b`` is free.

        Checks both ends and interior points no farther apart than ``resolution`` (Euclidean
        norm in joint space [rad]), in bisection order so that a blocked segment fails early.
        Between samples a link point moves at most its distance to the joint axes times the step,
        so keep ``margin`` above that (≈ 1 m × resolution for the hand).

        Args:
            q_a: Start configuration (7) [rad].
            q_b: End configuration (7) [rad].
            resolution: Largest step between checked configurations [rad], > 0.
            margin: Safety margin [m]; ``config.margin`` if None.

        Raises:
            ConfigError: If ``resolution`` is not positive.
        """
        if not (math.isfinite(resolution) and resolution > 0):
            raise ConfigError(
                "must be > 0 rad", field="resolution", value=resolution, allowed="> 0 rad"
            )
        a = np.asarray(q_a, dtype=np.float64)
        b = np.asarray(q_b, dtype=np.float64)
        margin = self.config.margin if margin is None else margin
        if not (self.is_free(b, margin) and self.is_free(a, margin)):
            return False
        n = math.ceil(float(np.linalg.norm(b - a)) / resolution)
        return all(self.is_free(a + (k / n) * (b - a), margin) for k in _bisection_order(n))


@functools.lru_cache(maxsize=4096)
def _bisection_order(n: int) -> tuple[int, ...]:
    """Interior indices 1 … n−1, midpoints first: the order that finds a blocked segment soonest."""
    order: list[int] = []
    seen = {0, n}
    queue = [(0, n)]
    while queue:
        next_queue = []
        for lo, hi in queue:
            if hi - lo < 2:
                continue
            mid = (lo + hi) // 2
            if mid not in seen:
                seen.add(mid)
                order.append(mid)
            next_queue += [(lo, mid), (mid, hi)]
        queue = next_queue
    return tuple(order)
