"""The task supervisor: the seed's four phases with their feedback loops, one object at a time.

1. **Recognise** — fold the arm out of the overhead camera's view, take an RGB-D frame, perceive
   the objects (class, pose, size), check every new object for feasibility (reach, width, weight,
   fragility, a bin that takes it) and report the ones that cannot be done, then choose the next
   object (the nearest feasible one) and its bin.
2. **Grasp** — plan a top grasp from the object's geometry, check the pre-grasp and grasp poses
   with IK, move to the pre-grasp with the MPC while perception keeps tracking the object (the
   target moves with it), refine the estimate with the wrist camera, descend slowly along a
   straight line, close with the force of the grip-force QP and confirm the grasp with the finger
   sensors ("closed but nothing between the fingers" is a failed grasp), lift, and weigh the
   payload with the wrist F/T sensor.
3. **Transport** — plan a collision-free joint path to above the object's bin with the object
   attached to the hand, follow it, and watch grip force and slip: on slip raise the force
   (within the crush and gripper limits); a lost object is a failed transport.
4. **Release and verify** — lower into the bin, open, retreat, look with the overhead camera and
   verify that the object lies in the right bin, at rest and undamaged.

Feedback loops: the approach target follows the tracked object (vision-based re-estimation and
trajectory correction); failed grasps are retried after re-perception with the alternative
grasp; and the seed's threshold rule — per-phase success rates over a rolling window; at or below
50 % the phase runs in *re-analysis* mode: it re-perceives with the wrist camera before acting,
tries the alternative grasp first and moves at half speed — is kept across episodes and logged.

The supervisor decides from sensors, camera frames and perception only. The episode is a
generator that yields at every decision tick (``decision_period``), so that a learned residual
(:mod:`adaptarm.policies`) can adjust the references from outside; a plain run sends ``None``.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import enum
import itertools
import math
from collections import deque
from collections.abc import Callable, Generator, Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol, TypeVar

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from adaptarm._schema import as_bool, as_float, as_int, as_str
from adaptarm.controller.adaptation import (
    FrictionAdaptationConfig,
    GainAdaptationConfig,
    GripMemory,
    GripMemoryConfig,
)
from adaptarm.controller.arm import ArmController
from adaptarm.controller.cartesian import LinearMove
from adaptarm.controller.collision import CollisionChecker, CollisionConfig
from adaptarm.controller.grasp import (
    HAND_CLEARANCE,
    PAD_HALF_HEIGHT,
    PAD_HALF_X,
    PAD_THICKNESS,
    Grasp,
    GraspConfig,
    Neighbour,
    closing_yaw_of,
    finger_clearance,
    footprint_gap,
    graspable_widths,
    hand_clearance,
    looks_leaning,
    object_height,
    plan_top_grasp,
    top_grasp_rotation,
)
from adaptarm.controller.grip import (
    GripConfig,
    GripInfeasible,
    GripTask,
    build_grip_allocation,
    solve_grip,
)
from adaptarm.controller.ik import IkSolver
from adaptarm.controller.mpc import PoseTarget
from adaptarm.controller.planner import JointPlanner, PlannerConfig
from adaptarm.controller.safety import SafetyConfig, SafetyMonitor
from adaptarm.controller.trajectory import JointPath
from adaptarm.errors import AdaptarmError, ConfigError, InfeasibleTask, NoSolutionFound
from adaptarm.models import constants as C
from adaptarm.models.catalog import Catalog, Shape, load_catalog, shape_volume
from adaptarm.models.robot import Q_VIEW, RobotConfig, palm_zone_directions
from adaptarm.perception.obstacles import ObstacleWatch, PerceivedObstacle
from adaptarm.perception.pipeline import plausible_materials, settle
from adaptarm.sim.gripper import GripperCommand
from adaptarm.sim.render import Frame
from adaptarm.sim.scenario import EXPECTED_CODES, BinSpec, Scenario
from adaptarm.sim.world import SensorReadings

FloatArray = npt.NDArray[np.float64]
T = TypeVar("T")


class Phase(enum.StrEnum):
    """The seed's four phases."""

    RECOGNISE = "recognise"
    GRASP = "grasp"
    TRANSPORT = "transport"
    DELIVERY = "delivery"


#: Machine-readable reasons a task cannot be done (the codes a scenario may expect).
INFEASIBLE_CODES = EXPECTED_CODES

#: Extra grasp attempts for an object found elsewhere after a failed attempt (it was pushed).
MOVED_RETRIES = 2
#: The wrist camera's motion window in a descent [s] (see ``Supervisor._descend``).
DESCENT_WINDOW = 0.5
#: Physics steps in a row the rangefinder must miss the object for it to count as gone.
LEFT_STEPS = 5
#: Highest squeeze a learned residual may raise the grip to, as a fraction of the crush limit.
RESIDUAL_SQUEEZE_FRACTION = 0.5
#: How far [m] from where the rangefinder lost it the wrist camera looks for the object.
LOST_RADIUS = 0.12
#: Height [m] the fingertips clear every top near the hand by when it rises after a descent
#: contact, before it may move sideways (see ``Supervisor._clear_above``).
RISE_MARGIN = 0.02
#: How far below its goal [m] that rise may end (the goal is as much higher): the arm need
#: not settle there (settling to the 2–3 mm of the other lines took 0.9 s after a contact).
RISE_TOLERANCE = 0.01
#: Horizontal distance [m] from the hand within which a top counts for that rise: the object
#: is looked for within ``LOST_RADIUS``, and the open fingers reach ~5 cm beyond the TCP.
RISE_RADIUS = LOST_RADIUS + 0.05
#: How far [m] inside an estimate's footprint a palm zone's hit must be to count as on the
#: object: not on a neighbour's top beside it (a neighbour's ray, moving inward as the hand
#: descends, would pass over the gap to the table), within perception's ~4 mm error.
ZONE_FOOTPRINT_INSET = 0.004
#: How far [m] the palm zones' first answer to an object leaving moves the target: the zones
#: lose it once its edge has passed one of them (0.5–2 cm of motion), and the wrist camera
#: refines the estimate from the pre-grasp.
ZONE_SHIFT = 0.015
#: Largest distance [m] of a class-uncertain wrist detection from the tracked target for it to
#: be the target (see ``Supervisor._tracked``); neighbours' centres are ≥ 4 cm away.
WRIST_MATCH = 0.02
#: Largest difference [m] between a box's two horizontal sides for it to count as square:
#: either pinch fits alike, so a re-plan keeps the one in force (see ``Supervisor._plan_grasp``).
SQUARE_TOLERANCE = 0.005
#: Smallest probability [0, 1] a material has in either view of a closer look, or in their
#: combination, for its crush limit to bound the squeeze (see ``Supervisor._look_closer``).
CLOSER_PLAUSIBLE = 0.02

#: Distance [m] within which two estimates' centres are taken for the same object (an earlier
#: attempt, report, give-up or closer look at it).
SAME_PLACE = 0.03

#: Distance [m] from a delivered object within which an object given up earlier (its grasps
#: failed) is tried once more: the delivered one may have been what blocked its fingers.
UNBLOCK_RADIUS = 0.1

#: The values of ``SupervisorConfig.look_in_bins``.
LOOK_IN_BINS = ("never", "after_loss", "always")


# --------------------------------------------------------------------------------------- inputs
class ObjectEstimate(Protocol):
    """What perception tells the supervisor about one object (its fields are read-only)."""

    @property
    def track_id(self) -> int:
        """Identity kept across frames."""
        ...

    @property
    def shape(self) -> Shape:
        """Box, cylinder or sphere."""
        ...

    @property
    def material(self) -> str:
        """Material name from the catalog."""
        ...

    @property
    def lying(self) -> bool:
        """A cylinder on its side."""
        ...

    @property
    def position(self) -> FloatArray:
        """Centre of the object in the world (3) [m]."""
        ...

    @property
    def yaw(self) -> float:
        """Yaw [rad] (a box's x axis, a lying cylinder's axis)."""
        ...

    @property
    def size(self) -> tuple[float, ...]:
        """Box (x, y, z), cylinder (radius, height), sphere (radius,) [m]."""
        ...

    @property
    def confidence(self) -> float:
        """Confidence in [0, 1]."""
        ...


class SceneEstimate(Protocol):
    """One perception result."""

    @property
    def ok(self) -> bool:
        """False when perception cannot perceive (then ``reason`` says why)."""
        ...

    @property
    def reason(self) -> str:
        """Why perception failed, or ""."""
        ...

    @property
    def objects(self) -> list[Any]:
        """The perceived objects (:class:`ObjectEstimate`)."""
        ...


class Perceiver(Protocol):
    """The perception facade the supervisor uses (:class:`adaptarm.perception.Perception`)."""

    def perceive(self, frame: Frame, q: FloatArray, gripper_width: float = 0.08) -> SceneEstimate:
        """Detect, classify, locate and track the objects in one frame."""
        ...

    def verify(self, frame: Frame, estimate: Any, bin_spec: BinSpec, q: FloatArray) -> Any:
        """Whether the released object lies in ``bin_spec``, at rest and undamaged."""
        ...

    def reset(self) -> None:
        """Forget tracks (a new episode)."""
        ...


class RobotIO(Protocol):
    """What the supervisor can do with the robot: its sensors, cameras and actuators."""

    @property
    def time(self) -> float:
        """Simulation time [s]."""
        ...

    @property
    def timestep(self) -> float:
        """Physics timestep [s]."""
        ...

    def sensors(self) -> SensorReadings:
        """Current sensor readings."""
        ...

    def render(self, camera: str, width: int, height: int, *, rgb: bool = True) -> Frame:
        """An RGB-D frame."""
        ...

    def step(self, tau: npt.ArrayLike, gripper: GripperCommand | None = None, n: int = 1) -> None:
        """Apply commands for ``n`` physics steps."""
        ...


# --------------------------------------------------------------------------------------- config
@dataclass(frozen=True, kw_only=True)
class SupervisorConfig:
    """How the supervisor runs the four phases.

    Attributes:
        decision_period: Period of decision ticks (where a residual policy may act) [s].
        perception_period: Re-perception period while approaching an object [s].
        perception_delay: Processing latency of perception, spent in simulated time [s].
        camera_width: Camera image width [px].
        camera_height: Camera image height [px].
        min_confidence: Estimates below this are not acted on (not perceivable).
        moved_threshold: Displacement of the target that triggers a corrected command [m].
        descent_speed: Path speed of the final descent and of lowering into a bin [m/s].
        lift_speed: Path speed of lifting and retreating [m/s].
        transport_speed: Fraction of the (torque-rate-safe) joint limits for transport paths.
        grip_margin: Safety factor of the grip-force QP.
        transport_accel: Largest TCP acceleration planned during transport [m/s²].
        grasp_force_floor: Smallest squeeze force commanded [N].
        slip_ratio: Finger force below this fraction of the command means slip.
        max_attempts: Grasp attempts per object and episode.
        success_window: Attempts per phase in the rolling success rate.
        reanalysis_threshold: Rolling success rate at or below which a phase re-analyses.
        place_clearance: Height of the object's bottom above the bin floor at release [m].
        above_bin: Height of the TCP above the bin's rim before lowering [m].
        view_settle: Time to let objects settle before a verification image [s].
        place_contact_force: Change of the wrist force [N] that stops the lowering into a bin
            (the object has touched down); the hand opens there.
        place_slow_height: Height above the place pose [m] from which the lowering slows to a
            quarter of ``lift_speed``.
        descent_contact_force: Change of the wrist force [N] that stops the open hand's
            descent to a grasp (it met the object or the table: the grasp is retried).
        tcp_speed_max: Largest TCP speed of joint moves [m/s] (libfranka's is 1.7 m/s; a held
            object swings less at lower speed).
        episode_time: Time limit of one episode [s] (None: the scenario's).
        adapt_grip: Learn each material's true mass (from the wrist F/T sensor) and friction
            (from slips) online, across objects and episodes, and size squeezes with them
            (:class:`~adaptarm.controller.adaptation.GripMemory`); False: the catalog's values.
        adapt_gains: The inner loop compensates the actuator gains it estimates from the
            measured torques (:class:`~adaptarm.controller.adaptation.ActuatorGainEstimator`);
            False: estimate only (the watchdog still reads the estimate).
        adapt_friction: The inner loop compensates the joint friction it estimates from the
            torque residuals (:class:`~adaptarm.controller.adaptation.JointFrictionEstimator`);
            False: estimate only.
        watch_obstacles: While the arm follows a joint path or carries an object, look with
            the overhead camera every ``watch_period`` for obstacles the cell map does not
            know (:class:`~adaptarm.perception.obstacles.ObstacleWatch`); every later plan
            avoids them, and one across the rest of the path being followed stops the arm and
            the path is planned again around it.
        watch_period: Period of the obstacle watch [s].
        watch_delay: Processing time of one look, spent in simulated time before its result
            acts [s].
        watch_width: Image width of the obstacle watch [px] (height: ¾ of it).
        confirm_width: Image width [px] (height: ¾ of it) of the one more overhead look taken
            before objects are reported (uncertain, too wide, ...), when it is wider than
            ``camera_width``: a frame that sees a metal cylinder at 320 × 240 with material
            confidence 0.57–0.77 sees it at 0.86–0.98 at 640 × 480.
        confirm_mirrored: In that one more look, classify each object's crop also mirrored
            and average the two answers (the perceiver's ``inspect``): seen so, a metal
            cylinder at 0.79 reads 0.85 (benchmarks/perception.py ``--mirrored``).
        check_cameras: At the start of each episode, take a 640 × 480 frame with each camera
            and check its believed position against the bins' rims (the perceiver's
            ``calibrate``, :mod:`adaptarm.perception.calibration`); a trusted offset is
            corrected in every later frame of the episode.
        scene_looks: Further looks, ``view_settle`` apart, at a scene that would end the
            episode (nothing left to grasp) when its frame is not the overhead camera's own,
            taken now: a dropped overhead frame is replaced by an older one or by the wrist
            camera's, which sees only part of the table from the view pose, so an empty
            view then is not a sorted table. As many again at a scene whose frame and its
            immediate retry could not be used, before it is reported ``not_perceivable``.
        look_in_bins: When the overhead look also searches the bins for objects that do not
            belong there (the perceiver's ``objects_in_bins``, one more segmentation of the
            frame): ``"after_loss"`` once an object was lost on its way to a bin, or a
            delivery failed its check, this episode (it may lie in another bin), and then
            only for objects of a lost one's class and form; ``"always"`` (any class and
            form); or ``"never"``. What that look sees counts for the place search too. An
            object found in a bin that does not take its class, which the robot did not put
            there (:func:`foreign_objects`), is picked out of that bin and sorted (a failed
            attempt looks into the bins again), or reported ``no_path`` when no top grasp's
            open fingers clear the bin's walls.
        look_closer: Before an object is reported ``not_perceivable`` because its shape or
            material is uncertain, look at it from its pre-grasp pose with the wrist camera
            (each crop also mirrored), and combine that answer with the overhead one (the
            product of the two views' class probabilities, normalised); when the result is
            confident the object is sorted (squeezed no harder than the weakest material
            still plausible allows), otherwise reported as before.
    """

    decision_period: float = 0.04  # [s]
    perception_period: float = 0.05  # [s]
    perception_delay: float = 0.03  # [s]
    camera_width: int = 640
    camera_height: int = 480
    min_confidence: float = 0.5
    moved_threshold: float = 0.01  # [m]
    descent_speed: float = 0.1  # [m/s]
    lift_speed: float = 0.2  # [m/s]
    transport_speed: float = 0.9
    grip_margin: float = 1.5
    transport_accel: float = 2.0  # [m/s²]
    grasp_force_floor: float = 2.0  # [N]
    slip_ratio: float = 0.5
    max_attempts: int = 2
    success_window: int = 10
    reanalysis_threshold: float = 0.5
    place_clearance: float = 0.02  # [m]
    above_bin: float = 0.12  # [m]
    view_settle: float = 0.3  # [s]
    place_contact_force: float = 2.0  # [N]
    place_slow_height: float = 0.05  # [m]
    descent_contact_force: float = 5.0  # [N]
    tcp_speed_max: float = 0.8  # [m/s]
    episode_time: float | None = None  # [s]
    adapt_grip: bool = False
    adapt_gains: bool = True
    adapt_friction: bool = True
    watch_obstacles: bool = True
    watch_period: float = 0.08  # [s]
    watch_delay: float = 0.01  # [s]
    watch_width: int = 160  # [px]
    confirm_width: int = 640  # [px]
    confirm_mirrored: bool = True
    check_cameras: bool = True
    scene_looks: int = 3
    look_in_bins: str = "after_loss"
    look_closer: bool = True

    def __post_init__(self) -> None:
        as_str(self.look_in_bins, field="look_in_bins", choices=LOOK_IN_BINS)
        as_bool(self.look_closer, field="look_closer")
        as_bool(self.check_cameras, field="check_cameras")
        as_bool(self.confirm_mirrored, field="confirm_mirrored")
        as_bool(self.adapt_grip, field="adapt_grip")
        as_bool(self.adapt_gains, field="adapt_gains")
        as_bool(self.adapt_friction, field="adapt_friction")
        as_bool(self.watch_obstacles, field="watch_obstacles")
        as_int(self.watch_width, field="watch_width", lo=64, hi=1920)
        as_int(self.confirm_width, field="confirm_width", lo=64, hi=1920)
        positive = (
            "decision_period",
            "perception_period",
            "descent_speed",
            "lift_speed",
            "transport_speed",
            "grip_margin",
            "transport_accel",
            "tcp_speed_max",
            "grasp_force_floor",
            "place_contact_force",
            "descent_contact_force",
            "watch_period",
        )
        # as_float/as_int: a wrong type (a string, a bool) is a ConfigError too, not a TypeError.
        for name in positive:
            as_float(getattr(self, name), field=name, positive=True)
        for name in (
            "perception_delay",
            "moved_threshold",
            "place_clearance",
            "above_bin",
            "place_slow_height",
            "watch_delay",
        ):
            as_float(getattr(self, name), field=name, lo=0.0)
        as_float(self.view_settle, field="view_settle", lo=0.0)
        if self.episode_time is not None:
            as_float(self.episode_time, field="episode_time", positive=True, hi=3600.0)
        if self.transport_speed > 1:
            raise ConfigError(
                "fraction of the limits",
                field="transport_speed",
                value=self.transport_speed,
                allowed="(0, 1]",
            )
        for name in ("min_confidence", "reanalysis_threshold", "slip_ratio"):
            as_float(getattr(self, name), field=name, lo=0.0, hi=1.0)
        for name in ("max_attempts", "success_window", "camera_width", "camera_height"):
            as_int(getattr(self, name), field=name, lo=1)
        as_int(self.scene_looks, field="scene_looks", lo=0, hi=100)


# --------------------------------------------------------------------------------------- records
@dataclass
class PhaseStats:
    """Attempts and successes of one phase, and the rolling window of the seed's rule."""

    attempts: int = 0
    successes: int = 0
    window: deque[bool] = field(default_factory=deque)

    def record(self, success: bool, size: int) -> None:
        """Count one attempt."""
        self.attempts += 1
        self.successes += int(success)
        self.window.append(success)
        while len(self.window) > size:
            self.window.popleft()

    @property
    def rolling_rate(self) -> float:
        """Success rate over the window (1.0 while empty)."""
        return sum(self.window) / len(self.window) if self.window else 1.0


@dataclass(frozen=True)
class InfeasibleReport:
    """A task the robot will not attempt, with a machine-readable code and the numbers.

    Attributes:
        episode: Episode index.
        label: The robot's name for the object (class and perceived position).
        position: Perceived position (3) [m].
        code: One of :data:`INFEASIBLE_CODES`.
        message: A sentence with the numbers.
        time: Simulation time of the report [s].
    """

    episode: int
    label: str
    position: tuple[float, float, float]
    code: str
    message: str
    time: float


@dataclass
class EpisodeOutcome:
    """What one episode did, as the supervisor saw it.

    Attributes:
        episode: Episode index.
        delivered: Labels of objects verified in their bin.
        failed: Labels of objects whose attempt failed.
        reports: Infeasibility reports.
        reaction_latencies: Time from a detected change of the target to the first corrected
            command [s], per correction.
        grip_forces: (commanded squeeze force [N], crush limit [N]) per grasp.
        time: Simulated duration [s].
        timed_out: The episode hit its time limit.
        error: The exception that ended the episode early, if any (as text).
    """

    episode: int
    delivered: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    reports: list[InfeasibleReport] = field(default_factory=list)
    reaction_latencies: list[float] = field(default_factory=list)
    grip_forces: list[tuple[float, float]] = field(default_factory=list)
    time: float = 0.0
    timed_out: bool = False
    error: str | None = None


@dataclass(frozen=True)
class DecisionPoint:
    """Where the episode pauses for a residual policy.

    Attributes:
        time: Simulation time [s].
        phase: The current phase.
        sensors: The sensor readings now.
        target: The estimate of the object being handled, if any.
        grip_scale: What the online grip memory has learned of the target's material: its
            mass and friction scales against the catalog's (1, 1 with no target, no evidence
            or ``adapt_grip`` off).
    """

    time: float
    phase: Phase
    sensors: SensorReadings
    target: Any
    grip_scale: tuple[float, float] = (1.0, 1.0)


@dataclass(frozen=True)
class Residual:
    """Corrections a learned policy may add to the supervisor's references (all bounded).

    Attributes:
        tcp_offset: Offset of the grasp TCP position (3) [m] (the release point is the bin
            placement search's: an offset could put a pad into a wall).
        yaw: Offset of the grasp yaw [rad].
        grip_force: Offset of the squeeze force [N] (the crush limit still caps it).
        speed_scale: Multiplier of the approach and transport speeds, in [0.5, 1.5] (capped
            at 1: the nominal speeds are the safe ones).
    """

    tcp_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw: float = 0.0
    grip_force: float = 0.0
    speed_scale: float = 1.0


EpisodeGenerator = Generator[DecisionPoint, Residual | None, EpisodeOutcome]
#: A sub-step of an episode: yields decision points, receives residuals, returns a ``T``.
Step = Generator[DecisionPoint, Residual | None, T]


class _Stop(Exception):
    """The episode's time is up."""


def neighbour_radius(est: Any) -> float:
    """Radius [m] of the circle around an object's footprint."""
    if est.shape == Shape.BOX:
        return 0.5 * math.hypot(est.size[0], est.size[1])
    if est.shape == Shape.CYLINDER and est.lying:
        return 0.5 * math.hypot(est.size[1], 2 * est.size[0])
    return float(est.size[0])


def neighbours_of(scene: Any, target: Any) -> list[Neighbour]:
    """Everything a scene found other than ``target``, as prisms over their footprints.

    The objects perceived too poorly to act on (``scene.uncertain``) count too: their class
    may be in doubt, their place and size are still what the fingers must clear (seen in
    ``cluttered``: a metal cylinder at confidence 0.63 left out, and a pad landed on it).
    """
    out = []
    for other in everything_found(scene):
        if other is target or 0 <= target.track_id == other.track_id:
            continue
        out.append(neighbour_of(other))
    return out


def everything_found(scene: Any) -> list[Any]:
    """A scene's objects and its uncertain detections (a perceiver may have none of those)."""
    return [*scene.objects, *getattr(scene, "uncertain", [])]


def _other_tracks(scene: Any, target: Any) -> set[int]:
    """The overhead track ids of the scene's objects other than ``target``."""
    return {o.track_id for o in scene.objects if o.track_id >= 0 and o.track_id != target.track_id}


def neighbour_of(est: Any) -> Neighbour:
    """An estimate's footprint prism: a rectangle for a box or a lying cylinder, else a circle."""
    height = object_height(est.shape, est.size, est.lying)
    p = np.asarray(est.position, dtype=np.float64)
    half: tuple[float, float] | None = None
    if est.shape == Shape.BOX:
        half = (0.5 * est.size[0], 0.5 * est.size[1])
    elif est.shape == Shape.CYLINDER and est.lying:
        half = (0.5 * est.size[1], est.size[0])  # its axis is its x axis
    return Neighbour(
        position=p,
        radius=neighbour_radius(est),
        top=float(p[2] + 0.5 * height),
        half_extents=half,
        yaw=float(est.yaw),
        flat=est.shape == Shape.BOX or (est.shape == Shape.CYLINDER and not est.lying),
    )


def _in_footprint(n: Neighbour, xy: FloatArray, grow: float) -> npt.NDArray[np.bool_]:
    """Which points (N, 2) lie over a footprint (:func:`neighbour_of`) grown by ``grow`` [m].

    ``grow`` < 0 shrinks it.
    """
    d = np.asarray(xy, dtype=np.float64) - n.position[:2]
    if n.half_extents is None:
        return np.hypot(d[:, 0], d[:, 1]) <= n.radius + grow
    c, s = math.cos(n.yaw), math.sin(n.yaw)
    u = c * d[:, 0] + s * d[:, 1]
    v = -s * d[:, 0] + c * d[:, 1]
    hx, hy = n.half_extents
    return (np.abs(u) <= hx + grow) & (np.abs(v) <= hy + grow)


def bin_walls(b: BinSpec) -> list[Neighbour]:
    """A bin's four walls as neighbours: what the open fingers must clear to pick from it."""
    walls = []
    for axis in (0, 1):
        for sign in (-1.0, 1.0):
            centre = np.array([b.position[0], b.position[1], 0.5 * b.size[2]])
            centre[axis] += sign * 0.5 * (b.size[axis] - b.wall)
            half = [0.5 * b.size[0], 0.5 * b.size[1]]
            half[axis] = 0.5 * b.wall
            walls.append(
                Neighbour(
                    position=centre,
                    radius=math.hypot(*half),
                    top=float(b.size[2]),
                    half_extents=(half[0], half[1]),
                )
            )
    return walls


def in_bin(est: Any, b: BinSpec) -> bool:
    """Whether an estimate's centre lies over a bin's footprint."""
    p = np.asarray(est.position)
    return bool(
        abs(p[0] - b.position[0]) < 0.5 * b.size[0] and abs(p[1] - b.position[1]) < 0.5 * b.size[1]
    )


def foreign_objects(
    found: list[Any],
    bins: Any,
    placed: dict[str, list[tuple[Any, Neighbour]]],
    min_confidence: float = 0.0,
) -> list[Any]:
    """Objects seen in a bin that does not take their class, which the robot did not put there.

    An object dropped on the way into a wrong bin, for instance (seen in ``object_push``: a
    plastic box pushed out of the hand fell into ``bin_metal``). ``found``: what a look into
    the bins saw. Each object placed in a bin this episode (``placed[bin]``: its estimate
    when grasped and where it was released) claims the seen object of the same form nearest
    to where it was released, or else the nearest one at all: an object of the robot's own
    that the camera now sees with another class (a bin's walls shade it) stays where it is.
    Of the rest, those seen with at least ``min_confidence`` whose class the bin does not
    take and whose footprint stays 1 cm clear of every placed one's are returned: a part of
    an object of the robot's own seen as an object of its own (a sphere's highlight cut off)
    is not to be grasped.
    """
    out = []
    for b in bins:
        seen = [e for e in found if in_bin(e, b)]
        for est, footprint in placed.get(b.name, []):
            if not seen:
                break
            where = np.asarray(footprint.position)[:2]

            def claim(e: Any, est: Any = est, where: FloatArray = where) -> tuple[bool, float]:
                gap = float(np.linalg.norm(np.asarray(e.position)[:2] - where))
                return (not _same_form(e, est), gap)

            seen.remove(min(seen, key=claim))
        ours = [footprint for _, footprint in placed.get(b.name, [])]
        out += [
            e
            for e in seen
            if e.confidence >= min_confidence
            and e.material not in b.accepts
            and all(footprint_gap(neighbour_of(e), f) >= 0.01 for f in ours)
        ]
    return out


def _same_form(a: Any, b: Any) -> bool:
    """Whether two estimates could be one object: shape, lying, dimensions (30 % or 1 cm).

    A box's two horizontal sides are compared either way round (its size is reported along
    its yaw, which a quarter turn swaps).
    """
    if a.shape != b.shape or bool(a.lying) != bool(b.lying) or len(a.size) != len(b.size):
        return False
    sa, sb = list(a.size), list(b.size)
    if a.shape == Shape.BOX:
        sa[:2], sb[:2] = sorted(sa[:2]), sorted(sb[:2])
    pairs = zip(sa, sb, strict=True)
    return all(abs(x - y) <= max(0.3 * max(x, y), 0.01) for x, y in pairs)


def _squarish(est: Any) -> bool:
    """Whether a box estimate's two horizontal sides agree within ``SQUARE_TOLERANCE``."""
    return abs(float(est.size[0]) - float(est.size[1])) <= SQUARE_TOLERANCE


def _axis_turn(a: float, b: float) -> float:
    """The turn [rad] between two closing axes' yaws (a pinch is the same turned by π)."""
    d = (a - b) % math.pi
    return min(d, math.pi - d)


def _similar_footprint(a: Any, b: Any) -> bool:
    """Whether two estimates' horizontal extents agree (30 % or 1 cm), whatever their shapes."""
    ea, eb = np.sort(_full_extents(a)[:2]), np.sort(_full_extents(b)[:2])  # yaw aside
    return bool(np.all(np.abs(ea - eb) <= np.maximum(0.3 * np.maximum(ea, eb), 0.01)))


def _full_extents(est: Any) -> FloatArray:
    """An estimate's bounding box extents (x, y, z) [m] from its catalog size."""
    size = tuple(float(x) for x in est.size)
    if est.shape == Shape.BOX:
        return np.array(size[:3])
    if est.shape == Shape.CYLINDER:
        return np.array([2 * size[0], 2 * size[0], size[1]])
    return np.full(3, 2 * size[0])


def _with_settled(scene: Any, looked: Callable[[Any], tuple[Any, Any, float] | None]) -> Any:
    """``scene`` with each uncertain object a closer look settled moved to its objects.

    ``looked`` gives an object's closer look (``Supervisor._looked_closer``). The object keeps
    the overhead view's place, yaw and size when the settled class has their form (else the
    close view's), and takes the settled class and confidence; a copy of ``scene`` is returned
    when anything moved, ``scene`` itself otherwise.
    """
    settled, unsure = [], []
    for est in getattr(scene, "uncertain", []):
        entry = looked(est)
        close = None if entry is None else entry[1]
        if close is None:
            unsure.append(est)
            continue
        fields: dict[str, Any] = {
            "shape": close.shape,
            "material": close.material,
            "lying": close.lying,
            "confidence": close.confidence,
        }
        if not _same_form(close, est):
            yaw = float(close.yaw)
            fields.update(
                position=np.asarray(close.position),
                yaw=yaw if math.isfinite(yaw) else 0.0,
                size=tuple(close.size),
            )
        if hasattr(est, "estimate"):
            fields["estimate"] = close
        settled.append(dataclasses.replace(est, **fields))
    if not settled:
        return scene
    out = copy.copy(scene)
    object.__setattr__(out, "objects", [*scene.objects, *settled])
    object.__setattr__(out, "uncertain", unsure)
    return out


def _same_place(a: npt.ArrayLike, b: npt.ArrayLike) -> bool:
    """Whether two positions are horizontally within ``SAME_PLACE`` (the same object)."""
    d = np.asarray(a, dtype=np.float64)[:2] - np.asarray(b, dtype=np.float64)[:2]
    return float(np.linalg.norm(d)) < SAME_PLACE


def _class_uncertain(est: Any) -> bool:
    """Whether ``est`` is uncertain for its shape or material, with the classifier's answer."""
    base = getattr(est, "estimate", est)
    return getattr(base, "reason", "") in ("shape_uncertain", "material_uncertain") and bool(
        getattr(base, "shape_probabilities", ()) and getattr(base, "material_probabilities", ())
    )


def _label(est: Any) -> str:
    p = est.position
    shape = f"lying {est.shape.value}" if est.lying else est.shape.value
    return f"{est.material} {shape} at ({p[0]:.2f}, {p[1]:.2f}) m"


# ------------------------------------------------------------------------------ the supervisor
class Supervisor:
    """Runs episodes of the sorting task on a robot.

    Args:
        scenario: The task: which bins take which materials, the cell's fixed layout, time limit.
            Object poses and classes are *not* read from it: they come from perception.
        perception: The perception facade.
        config: Supervisor settings.
        robot: The controller's nominal robot model.
        catalog: Materials (density, friction, crush limits).
        on_event: Called with every event dict (phase transitions, reports, corrections).
    """

    def __init__(
        self,
        scenario: Scenario,
        perception: Perceiver,
        *,
        config: SupervisorConfig | None = None,
        robot: RobotConfig | None = None,
        catalog: Catalog | None = None,
        physics_dt: float | None = None,
        on_event: Callable[[dict[str, Any]], None] | None = None,
    ) -> None:
        # The robot knows the cell without the obstacles that appear: those it must see.
        scenario = scenario.known()
        self.scenario = scenario
        self.perception = perception
        self.config = config or SupervisorConfig()
        self.robot = robot or RobotConfig()
        self.catalog = catalog or load_catalog()
        self.limits = self.robot.limits
        dt = physics_dt if physics_dt is not None else scenario.sim.timestep
        self.arm = ArmController(
            dt,
            robot=self.robot,
            adaptation=GainAdaptationConfig(enabled=self.config.adapt_gains),
            friction=FrictionAdaptationConfig(enabled=self.config.adapt_friction),
        )
        self.ik = IkSolver()
        self.checker = CollisionChecker(
            scenario, CollisionConfig(include_objects=False), catalog=self.catalog
        )
        self.planner = JointPlanner(self.checker, PlannerConfig())
        self.obstacle_watch = ObstacleWatch(scenario)
        #: Obstacles seen this episode that the cell map did not know.
        self.seen_obstacles: list[PerceivedObstacle] = []
        self._carrying: Any = None  # the estimate of the object in the closed hand
        self._next_watch = 0.0
        self._watch_result: tuple[float, list[PerceivedObstacle]] | None = None
        self._blocked = False  # the path being followed was stopped for an obstacle
        self.grasp_config = GraspConfig()
        self.grip_config = GripConfig(safety_margin=self.config.grip_margin)
        #: Per-material mass and friction learned online (used when ``config.adapt_grip``); it
        #: lives as long as the supervisor, across episodes.
        self.grip_memory = GripMemory(GripMemoryConfig(enabled=self.config.adapt_grip))
        # Commands are checked with their reference derivatives; measured accelerations would be
        # finite differences of encoder velocities, dominated by contact impacts at 1 kHz.
        self.safety = SafetyMonitor(
            limits=self.limits, config=SafetyConfig(measured_derivatives=False)
        )
        self.stats = {phase: PhaseStats() for phase in Phase}
        self._on_event = on_event
        self._io: RobotIO | None = None
        self._grip = GripperCommand.open()
        self._episode = 0
        self._deadline = math.inf
        self._residual = Residual()
        self._phase = Phase.RECOGNISE
        self._target: Any = None
        self._outcome = EpisodeOutcome(episode=0)
        self._next_decision = 0.0
        self._look_time = 0.0  # when the last look (_perceive) took its frame [s]
        self._held_crush = math.inf
        #: Footprints of the objects released in each bin this episode.
        self._placed: dict[str, list[Neighbour]] = {b.name: [] for b in scenario.bins}
        # what was placed where this episode: (its estimate when grasped, where it was released)
        self._placed_objects: dict[str, list[tuple[Any, Neighbour]]] = {
            b.name: [] for b in scenario.bins
        }
        # the objects that left the hand in transport, or failed their delivery's check, this
        # episode (as estimated when grasped): they may lie in another bin
        self._lost: list[Any] = []
        # the closer looks of this episode: (the overhead estimate looked at, the confident
        # estimate the look gave or None, the crush limit of the weakest plausible material)
        self._closer: list[tuple[Any, Any, float]] = []
        #: Footprints of the objects the last look into the bins saw in each bin.
        self._bin_seen: dict[str, list[Neighbour]] = {}
        self._last_place = np.eye(4)
        self._held_width = 0.0  # gripper width when the held object was grasped [m]
        self._abandon = False
        self._put_back: Grasp | None = None
        #: Lifts of the object in hand that it slipped out of (each doubles the next squeeze).
        self._lift_slips = 0
        #: Force change [N] that stopped the last descent to a grasp, or None.
        self._descent_contact: float | None = None
        self._object_left = False  # the rangefinder lost the object in the blind descent
        # where the palm zones saw the object go, when they saw it leave (xy shift) [m]
        self._zone_shift: FloatArray | None = None
        self._neighbours: list[Neighbour] = []
        #: Overhead track ids of the other objects when the target was chosen: never the target.
        self._other_tracks: set[int] = set()
        self._others_xy: tuple[FloatArray, ...] = ()
        #: The closing yaw [rad] of the grasp in force during an attempt, else None.
        self._pinch_yaw: float | None = None
        self._q_lo = np.asarray(self.limits.q_min)
        self._q_hi = np.asarray(self.limits.q_max)
        #: Closest approach of each joint to its position limits over the episode [rad].
        self.min_margin = np.full(7, np.inf)

    # ------------------------------------------------------------------ events
    def _event(self, kind: str, **fields: Any) -> None:
        event: dict[str, Any] = {
            "t": round(self._io.time, 4) if self._io else 0.0,
            "episode": self._episode,
        }
        event.update(event=kind, **fields)
        if self._on_event is not None:
            self._on_event(event)

    def _enter(self, phase: Phase, **fields: Any) -> None:
        self._phase = phase
        self._event("phase", phase=phase.value, **fields)

    def _record(self, phase: Phase, success: bool) -> None:
        stats = self.stats[phase]
        was = self.reanalysing(phase)
        stats.record(success, self.config.success_window)
        if self.reanalysing(phase) and not was:
            self._event(
                "reanalysis",
                phase=phase.value,
                rolling_rate=stats.rolling_rate,
                window=len(stats.window),
                action="re-perceive with the wrist camera, alternative grasp first, half speed",
            )

    @property
    def target(self) -> Any:
        """The estimate of the object being handled now (None between objects)."""
        return self._target

    def reanalysing(self, phase: Phase) -> bool:
        """Whether the seed's rule puts ``phase`` into re-analysis mode now.

        The rule applies once the window holds at least 4 attempts.
        """
        stats = self.stats[phase]
        return len(stats.window) >= 4 and stats.rolling_rate <= self.config.reanalysis_threshold

    def _speed(self) -> float:
        slow = 0.5 if any(self.reanalysing(p) for p in (Phase.GRASP, Phase.TRANSPORT)) else 1.0
        return float(np.clip(slow * self._residual.speed_scale, 0.05, 1.0))

    # ------------------------------------------------------------------ the low-level loop
    def _advance(self, seconds: float, until: Callable[[], bool] | None = None) -> Step[None]:
        """Run the physics and the arm controller for up to ``seconds`` (or until ``until()``).

        Yields a :class:`DecisionPoint` at every decision tick.
        """
        io = self._io
        assert io is not None  # set by episode()
        t = io.time  # read once per step: the clock moves only in io.step
        end = t + seconds
        dt = io.timestep
        while t < end - 0.5 * dt:
            if until is not None and until():
                return
            if t >= self._deadline:
                raise _Stop
            s = io.sensors()
            # The measured torques let the inner loop adapt to weakened drives.
            tau = self.arm.step(t, s.q, s.v, s.gripper_width, tau_measured=s.tau)
            ref = self.arm.reference
            if ref is not None:
                self.safety.check_command(t, q=ref[0], v=ref[1], a=ref[2], tau=tau)
            self.safety.check_state(t, s.q, s.v)
            np.minimum(
                self.min_margin, np.minimum(s.q - self._q_lo, self._q_hi - s.q), out=self.min_margin
            )
            io.step(tau, self._grip)
            t = io.time
            if self.config.watch_obstacles:
                self._watch_step(t)
            if self.arm.holding:
                end += dt  # the MPC holds after solver failures: the move's time is paused
            if t >= self._next_decision:
                self._next_decision = t + self.config.decision_period
                residual = yield DecisionPoint(t, self._phase, s, self._target, self._grip_scale())
                if residual is not None:
                    self._residual = residual
                t = io.time

    def _set_grip(self, command: GripperCommand, *, squeeze: bool = False) -> None:
        """Send a hand command; a squeeze is checked against the held object's crush limit."""
        io = self._io
        assert io is not None
        self._grip = command
        if command.width > 0.0:
            self._carrying = None  # opening: nothing held any more
            if self.arm.payload:
                self.arm.set_payload(0.0)
        if squeeze:
            self.safety.check_grip(io.time, command.force, self._held_crush)

    def _move_tcp(
        self, target: Any, timeout: float, speed: float = 1.0, tolerance: float = 0.002
    ) -> Step[None]:
        """Track a TCP reference with the MPC until within ``tolerance`` [m] or ``timeout`` [s].

        Arrival also needs the arm nearly at rest and the orientation within 10 × tolerance rad.
        """
        self.arm.set_target(target, min(speed * self._speed(), 1.0))
        yield from self._advance(timeout, self._arrival(target, tolerance))

    def _arrival(self, target: Any, tolerance: float) -> Callable[[], bool]:
        """Whether the TCP has arrived at ``target``'s final pose, as a check for `_advance`.

        Within ``tolerance`` [m] and 10 × tolerance [rad], joint speeds (norm) under
        25 × tolerance [rad/s], and a moving reference (with ``done``) at its end.
        """
        io = self._io
        assert io is not None
        final = PoseTarget(
            position=np.asarray(target.position), rotation=np.asarray(target.rotation)
        )

        def arrived() -> bool:
            s = io.sensors()
            if np.linalg.norm(s.v) > 25 * tolerance:
                return False
            if hasattr(target, "done") and not target.done(io.time):
                return False
            e = self.arm.mpc.pose_error(s.q, final, s.gripper_width)
            return bool(
                np.linalg.norm(e[:3]) < tolerance and np.linalg.norm(e[3:]) < 10 * tolerance
            )

        return arrived

    def _line(
        self,
        goal_T: FloatArray,
        speed: float,
        timeout: float | None = None,
        tolerance: float = 0.002,
    ) -> Step[None]:
        """Move the TCP along a straight line to ``goal_T`` at path speed ``speed`` [m/s]."""
        line = self._line_from_here(goal_T, speed)
        yield from self._move_tcp(
            line, timeout if timeout is not None else line.duration + 1.5, tolerance=tolerance
        )

    def _line_from_here(self, goal_T: FloatArray, speed: float) -> LinearMove:
        """A straight TCP line from the measured pose to ``goal_T`` at ``speed`` [m/s] (scaled)."""
        io = self._io
        assert io is not None
        s = io.sensors()
        start = self.arm.mpc.tcp_pose(s.q, s.gripper_width).translation
        return LinearMove(
            start, goal_T[:3, 3], goal_T[:3, :3], io.time, v_max=speed * self._speed()
        )

    def _plan_path(self, q_goal: FloatArray) -> JointPath:
        """A collision-free, jerk-limited path from the measured state to ``q_goal``.

        Planned and timed against the checker as it is now (a held object attached or not).
        Joint-space timing does not see the TCP, so the path is slowed down until the TCP stays
        under ``tcp_speed_max``.
        """
        io = self._io
        assert io is not None
        s = io.sensors()
        if self.checker.holding is None:
            width = min(max(s.gripper_width, 0.0), self.limits.gripper_width_max)
            self.checker.set_finger_width(width)
        plan = self.planner.plan(s.q, q_goal)
        speed = self.config.transport_speed * self._speed()
        path = self.planner.time_plan(plan, speed=speed)
        for _ in range(4):
            peak = self._peak_tcp_speed(path, s.gripper_width)
            if peak <= self.config.tcp_speed_max:
                break
            speed *= 0.9 * self.config.tcp_speed_max / peak
            path = self.planner.time_plan(plan, speed=speed)
        return path

    def _joint_move(self, q_goal: FloatArray) -> Step[None]:
        """Follow a planned joint path (:meth:`_plan_path`) to ``q_goal``, watching the way.

        Raises:
            InfeasibleTask: ``no_collision_free_path`` when an obstacle seen on the way leaves
                no path.
        """
        io = self._io
        assert io is not None
        path = self._plan_path(q_goal)
        self.arm.follow(path, io.time)
        end = io.time + path.duration + 0.5
        while self.arm.mode == "path" and io.time < end:
            yield from self._advance(self.config.decision_period, lambda: self.arm.mode != "path")
            if self._blocked:
                path = yield from self._replan(q_goal)
                end = io.time + path.duration + 0.5

    # ------------------------------------------------------------------ unknown obstacles
    def _register_obstacles(self, found: list[PerceivedObstacle], source: str) -> bool:
        """Add obstacles not seen before to the checker; True if there were new ones."""
        new = [o for o in found if not any(k.covers(o) for k in self.seen_obstacles)]
        if not new:
            return False
        self.seen_obstacles.extend(new)
        self.checker.set_perceived_obstacles(self.seen_obstacles)
        self._event("obstacle_seen", source=source, obstacles=[o.to_dict() for o in new])
        return True

    def _grip_scale(self) -> tuple[float, float]:
        """The grip memory's (mass, friction) scales of the target's material."""
        if self._target is None:
            return (1.0, 1.0)
        material = str(self._target.material)
        return (self.grip_memory.mass_scale(material), self.grip_memory.friction_scale(material))

    def _watch_step(self, t: float) -> None:
        """The obstacle watch at ``t``, once per physics step: a look is due, or its result is.

        A look (overhead frame, :meth:`ObstacleWatch.look`) is taken every ``watch_period``
        while the arm follows a joint path or carries an object; its result acts
        ``watch_delay`` later: new obstacles join the checker, and if one lies across the
        rest of the path being followed the arm is stopped there (:attr:`_blocked`).
        """
        io = self._io
        assert io is not None
        cfg = self.config
        result = self._watch_result
        if result is not None and t >= result[0] - 1e-9:
            self._watch_result = None
            if self._register_obstacles(result[1], "watch") and self._path_blocked():
                self._blocked = True
        if t < self._next_watch - 1e-9:
            return
        if self._carrying is None and self.arm.mode != "path":
            return
        self._next_watch = t + cfg.watch_period
        w = cfg.watch_width
        frame = io.render(C.OVERHEAD_CAMERA, w, (3 * w) // 4, rgb=False)  # the watch reads depth
        if frame.time < t - 1e-9:
            # The watchdog's last good frame, handed on for a dropped one: it shows the arm
            # where it was, and the self-filter at today's configuration would leave the moved
            # arm in it as an obstacle (seen under camera_drop: tall phantom boxes across the
            # transport, every path blocked). That scene was looked at already.
            return
        s = io.sensors()
        held_at, radius = None, 0.0
        if self._carrying is not None:
            held_at = np.asarray(self.arm.mpc.tcp_pose(s.q, s.gripper_width).translation)
            radius = 0.5 * float(np.linalg.norm(_full_extents(self._carrying)))
        found = self.obstacle_watch.look(
            frame, s.q, s.gripper_width, held_at=held_at, held_radius=radius
        )
        if found:
            self._watch_result = (t + cfg.watch_delay, found)

    def _path_blocked(self) -> bool:
        """Whether a seen obstacle lies across the rest of the joint path being followed.

        The rest of the path is sampled every 20 ms against the checker (with the carried
        object attached); if it collides, the arm is stopped at once — a TCP hold where it
        is, which the MPC brakes into within the limits: the corrected command.
        """
        io = self._io
        assert io is not None
        following = self.arm.path
        if following is None:
            return False
        path, t0 = following
        t_path = io.time - t0
        with self._held_in_checker(self._carrying):
            blocked = next(
                (
                    t
                    for t in np.arange(t_path, path.duration, 0.02)
                    if not self.checker.is_free(path.sample(float(t)).q)
                ),
                None,
            )
        if blocked is None:
            return False
        self._hold_here()
        self._event(
            "path_blocked",
            stage=self._phase.value,
            ahead_s=round(float(blocked - t_path), 3),
            obstacles=len(self.seen_obstacles),
        )
        return True

    @contextlib.contextmanager
    def _held_in_checker(self, held: Any) -> Iterator[None]:
        """The held object (an estimate, or None: nothing) attached to the checker meanwhile."""
        if held is None:
            yield
            return
        self.checker.attach(held.shape, held.size, object_name=None)
        try:
            yield
        finally:
            self.checker.detach()

    def _replan(self, q_goal: FloatArray) -> Step[JointPath]:
        """Let the arm stop, then plan and follow a new path to ``q_goal`` around what it saw.

        Raises:
            InfeasibleTask: ``no_collision_free_path`` if there is none.
        """
        io = self._io
        assert io is not None
        self._blocked = False
        yield from self._advance(1.0, lambda: float(np.linalg.norm(io.sensors().v)) < 0.02)
        try:
            with self._held_in_checker(self._carrying):
                path = self._plan_path(q_goal)
        except (InfeasibleTask, NoSolutionFound) as err:
            raise InfeasibleTask(
                "no_collision_free_path", f"no collision-free path around the obstacle seen: {err}"
            ) from err
        self._event("replanned", stage=self._phase.value, duration=round(path.duration, 3))
        self.arm.follow(path, io.time)
        return path

    def _peak_tcp_speed(self, path: JointPath, width: float) -> float:
        """Largest TCP speed [m/s] along a timed path, sampled every 20 ms."""
        mpc = self.arm.mpc
        peak = 0.0
        for t in np.arange(0.0, path.duration, 0.02):
            ref = path.sample(float(t))
            q9 = mpc._set(ref.q, width)
            J = pin.computeFrameJacobian(
                mpc.model, mpc.data, q9, mpc._frame, pin.LOCAL_WORLD_ALIGNED
            )
            peak = max(peak, float(np.linalg.norm(J[:3, :7] @ ref.v)))
        return peak

    def _perceive(
        self, camera: str = C.OVERHEAD_CAMERA, width: int | None = None, *, careful: bool = False
    ) -> Step[tuple[Frame, Any]]:
        """Take a frame, spend the perception latency in simulated time, return the estimate.

        The frame is ``camera_width`` × ``camera_height``, or ``width`` × ¾ ``width`` [px].
        ``careful``: the perceiver's ``inspect`` (each crop also classified mirrored) where
        it has one and ``confirm_mirrored`` is on.
        """
        io = self._io
        assert io is not None
        self._look_time = io.time
        if width is None:
            frame = io.render(camera, self.config.camera_width, self.config.camera_height)
        else:
            frame = io.render(camera, width, (3 * width) // 4)
        s = io.sensors()
        look = self.perception.perceive
        if careful and self.config.confirm_mirrored:
            look = getattr(self.perception, "inspect", look)
        result = look(frame, s.q, s.gripper_width)
        yield from self._advance(self.config.perception_delay)
        return frame, result

    def _check_cameras(self) -> Step[None]:
        """Check each camera's believed position against the cell (``check_cameras``).

        One 640 × 480 frame per camera, from where the arm stands; each check is an event
        (``camera_check``: the offset found, the points it rests on, whether it is trusted and
        corrected). A perceiver without ``calibrate`` (ground truth) skips it.
        """
        io = self._io
        assert io is not None
        calibrate = getattr(self.perception, "calibrate", None)
        if not self.config.check_cameras or calibrate is None:
            return
        for camera in (C.OVERHEAD_CAMERA, C.WRIST_CAMERA):
            check = calibrate(io.render(camera, 640, 480))
            self._event("camera_check", **check.fields())
        yield from self._advance(self.config.perception_delay)

    # ------------------------------------------------------------------ feasibility
    def _mass(self, est: Any) -> float:
        density = self.catalog.material(est.material).density
        return float(density * shape_volume(est.shape, est.size))

    def _bin_for(self, material: str) -> BinSpec | None:
        for b in self.scenario.bins:
            if material in b.accepts:
                return b
        return None

    def _ik(self, T: FloatArray, q0: FloatArray) -> FloatArray:
        return np.asarray(self.ik.solve(T, q0).q)

    def _feasibility(self, est: Any, q_now: FloatArray) -> tuple[str, str] | None:
        """(code, message) if the object cannot be sorted, else None."""
        label = _label(est)
        if est.confidence < self.config.min_confidence:
            return "not_perceivable", (
                f"{label}: perception confidence {est.confidence:.2f} is below "
                f"{self.config.min_confidence:.2f}"
            )
        if self._bin_for(est.material) is None:
            return "no_bin", f"{label}: no bin accepts {est.material}"
        mass = self._mass(est)
        if mass > self.limits.payload_max:
            return "too_heavy", (
                f"{label}: estimated {mass:.2f} kg ({est.material}, "
                f"{shape_volume(est.shape, est.size) * 1e6:.0f} cm³) exceeds the "
                f"{self.limits.payload_max:.1f} kg payload"
            )
        try:
            grasp = self._plan_grasp(est, q_now)
        except InfeasibleTask as err:
            return err.code, str(err)  # the message names the object already
        try:
            self._grip_force(est, grasp)
        except GripInfeasible as err:
            return err.code, str(err)
        try:
            self._ik(grasp.T_pregrasp, q_now)
            self._ik(grasp.T_grasp, q_now)
        except NoSolutionFound as err:
            dist = float(np.linalg.norm(grasp.T_grasp[:3, 3] - np.array([0.0, 0.0, 0.333])))
            return "out_of_reach", (
                f"{label}: the grasp pose {dist:.2f} m from the shoulder is not reachable ({err})"
            )
        return None

    def _out_of_reach(self, est: Any, q_now: FloatArray) -> str | None:
        """A message if no top grasp can reach the object's position, whatever its class."""
        T = np.eye(4)
        T[:3, :3] = top_grasp_rotation(closing_yaw_of(self.arm.mpc.tcp_pose(q_now).rotation))
        T[:3, 3] = np.asarray(est.position)
        try:
            self._ik(T, q_now)
        except NoSolutionFound as err:
            dist = float(np.linalg.norm(T[:3, 3] - np.array([0.0, 0.0, 0.333])))
            return f"{_label(est)}: {dist:.2f} m from the shoulder, not reachable ({err})"
        return None

    def _aim_at(self, scene: Any, est: Any) -> None:
        """Make ``est`` the target, seen in ``scene`` (an overhead look) with its neighbours."""
        self._target = est
        others = neighbours_of(scene, est)
        self._neighbours = others + self._walls_around(est)
        self._other_tracks = _other_tracks(scene, est)
        # where the other objects were seen: a class-uncertain wrist detection there is one of
        # them (what lies within 2·WRIST_MATCH of the target is the target, seen twice)
        p = np.asarray(est.position)[:2]
        self._others_xy = tuple(
            xy
            for xy in (np.asarray(n.position)[:2] for n in others)
            if float(np.linalg.norm(xy - p)) >= 2.0 * WRIST_MATCH
        )

    def _neighbours_around(self, scene: Any, est: Any) -> list[Neighbour]:
        """What the fingers must clear to grasp ``est``: the other objects and a bin's walls."""
        return neighbours_of(scene, est) + self._walls_around(est)

    def _walls_around(self, est: Any) -> list[Neighbour]:
        """The walls of the bin ``est`` lies in, if any."""
        held_in = self._bin_of(est)
        return bin_walls(held_in) if held_in is not None else []

    def _plan_grasp(self, est: Any, q_now: FloatArray, alternative: bool = False) -> Grasp:
        """The grasp whose open fingers clear the other perceived objects best.

        Candidates: for a box both pinch directions (the alternative first when asked; across
        the wider side first, always, when it `looks_leaning`), for an upright cylinder or a
        sphere closing axes every 15°, for a lying cylinder the one across its axis; each
        pinching low, halfway up, or high (fingertips above a lower neighbour; boxes and
        upright cylinders only). Among those with the most clearance (all that clear 5 mm
        count as equal), the first is taken. When every centred pinch
        of a box or a lying cylinder is blocked, the same pinches slid along the faces (half
        and all the way to either end) are tried as well.
        """
        T_now = self.arm.mpc.tcp_pose(q_now)
        hand_yaw = closing_yaw_of(T_now.rotation)
        centre = np.asarray(est.position) + np.asarray(self._residual.tcp_offset)
        yaw = est.yaw + self._residual.yaw
        symmetric = est.shape == Shape.SPHERE or (est.shape == Shape.CYLINDER and not est.lying)
        # (option, closing yaw) candidates, in order of preference
        candidates: list[tuple[int, float | None]]
        if symmetric:
            candidates = [(0, hand_yaw + math.radians(15 * k)) for k in range(12)]
        elif est.shape == Shape.BOX:
            candidates = [(1, None), (0, None)] if alternative else [(0, None), (1, None)]
            if looks_leaning(est.shape, tuple(est.size), self.grasp_config.leaning_ratio):
                # its vertical faces first, in the alternative attempt as well
                candidates = [(1, None), (0, None)]
            elif self._pinch_yaw is not None and _squarish(est):
                # Which side is "narrower" is noise here, and a flip asks for a quarter turn
                # of the wrist over the object: the MPC swept the hand 14 cm sideways at 8 cm
                # over the table doing it, and a finger then landed on a glass sphere
                # (`cluttered` seed 1006). The pinch in force goes first.
                turn = [
                    _axis_turn(yaw + offset, self._pinch_yaw)
                    for _, offset in graspable_widths(est.shape, tuple(est.size), est.lying)
                ]
                # (the options that fit are a prefix of these, narrowest first)
                candidates = sorted(candidates, key=lambda c: turn[c[0]])
        else:
            candidates = [(0, None)]
        best: tuple[float, Grasp] | None = None
        error: AdaptarmError | None = None
        # A round side (a sphere, a lying cylinder) slips out of a pinch above its middle.
        round_side = est.shape == Shape.SPHERE or (est.shape == Shape.CYLINDER and est.lying)
        pinches = (0.0,) if round_side else (0.0, 0.5, 1.0)
        slides = (0.0,) if symmetric else (0.0, 0.5, -0.5, 1.0, -1.0)
        tries = itertools.product(slides, candidates, pinches)
        for slide, (option, closing), pinch in tries:
            if slide and best is not None and best[0] >= 0.0:
                break  # a centred pinch clears: sliding is only for blocked ones
            try:
                grasp = plan_top_grasp(
                    est.shape,
                    tuple(est.size),
                    centre,
                    yaw,
                    lying=est.lying,
                    hand_yaw=hand_yaw,
                    option=option,
                    closing_yaw=closing,
                    pinch_height=pinch,
                    slide=slide,
                    config=self.grasp_config,
                    limits=self.limits,
                    name=_label(est),
                )
            except (InfeasibleTask, ConfigError) as err:
                error = error or err
                continue
            clearance = min(finger_clearance(grasp, self._neighbours), 0.0)
            if best is None or clearance > best[0] + 1e-9:
                best = (clearance, grasp)
        if best is None:
            assert error is not None
            raise error
        if self._pinch_yaw is not None:
            self._pinch_yaw = closing_yaw_of(best[1].T_grasp[:3, :3])
        return best[1]

    def _grip_force(self, est: Any, grasp: Grasp) -> float:
        material = self.catalog.material(est.material)
        memory = self.grip_memory
        mass = self._mass(est) * memory.mass_scale(est.material)
        friction = memory.friction_scale(est.material)
        if friction != 1.0:
            material = dataclasses.replace(material, friction=material.friction * friction)
        task = GripTask.from_material(
            material,
            mass,
            width=grasp.width,
            acceleration=(self.config.transport_accel, 0.0, 0.0),
            grasp_axis=(0.0, 1.0, 0.0),
            name=_label(est),
        )
        solution = solve_grip(build_grip_allocation(task, self.grip_config))
        return float(max(solution.squeeze_force, self.config.grasp_force_floor))

    def _report(self, est: Any, code: str, message: str) -> None:
        io = self._io
        assert io is not None
        p = tuple(float(x) for x in est.position)
        report = InfeasibleReport(
            episode=self._episode,
            label=_label(est),
            position=(p[0], p[1], p[2]),
            code=code,
            message=message,
            time=io.time,
        )
        self._outcome.reports.append(report)
        self._event("infeasible", code=code, message=message, label=report.label, position=p)

    # ------------------------------------------------------------------ the episode
    def episode(self, io: RobotIO, episode: int = 0) -> EpisodeGenerator:
        """Run one episode on ``io`` (already reset); a generator yielding decision points.

        Returns (as the generator's value) the :class:`EpisodeOutcome`. The overhead frame of
        each recognition also verifies the previous delivery (the arm is out of view then).
        """
        self._io = io
        self._episode = episode
        self._outcome = EpisodeOutcome(episode=episode)
        self._residual = Residual()
        self._phase = Phase.RECOGNISE  # the camera check's decision points are the first phase's
        self._target = None  # an episode cut short must not leave its target to the next one
        self._put_back = None
        self._grip = GripperCommand.open()
        self.arm.set_payload(0.0)
        self._held_crush = math.inf
        self._next_decision = io.time
        self._placed = {b.name: [] for b in self.scenario.bins}
        self._placed_objects = {b.name: [] for b in self.scenario.bins}
        self._lost = []
        self._bin_seen = {}
        self._closer = []
        limit = self.config.episode_time or self.scenario.sim.episode_time
        self._deadline = io.time + limit
        self.perception.reset()
        self.safety.reset()
        self.seen_obstacles = []
        self.checker.set_perceived_obstacles([])
        self._carrying = None
        self._next_watch = io.time
        self._watch_result = None
        self._blocked = False
        self.min_margin = np.full(7, np.inf)
        s = io.sensors()
        self.arm.reset(io.time, s.q, s.v)
        self._event("episode_start", time_limit=limit)
        handled: list[FloatArray] = []  # perceived positions already attempted or reported
        # objects given up (where they were aimed at, and their label in the failures), and
        # the positions already tried once more
        gave_up: list[tuple[FloatArray, str]] = []
        retried: list[FloatArray] = []
        pending: tuple[Any, BinSpec] | None = None  # released, awaiting verification
        last_look = False  # the scene was looked at again before the final reports
        looks_again = 0  # further looks at a seemingly finished scene not seen from above
        try:
            yield from self._check_cameras()
            while True:
                self._enter(Phase.RECOGNISE)
                yield from self._joint_move(Q_VIEW)
                if pending is not None:
                    yield from self._advance(self.config.view_settle)
                # The look before the reports are final is taken at the full resolution.
                wide = last_look and self.config.confirm_width > self.config.camera_width
                frame, scene = yield from self._perceive(
                    width=self.config.confirm_width if wide else None, careful=last_look
                )
                if pending is not None:
                    yield from self._verify(frame, *pending)
                    pending = None
                if not scene.ok:
                    frame, scene = yield from self._perceive()  # one retry: a dropped frame
                unusable = 0
                while not scene.ok and unusable < self.config.scene_looks:
                    # Under camera_drop every camera's frame and every retry can drop at once
                    # (at 0.3 per frame: 0.07 % of looks): the scene is looked at again.
                    unusable += 1
                    self._event(
                        "look_again", reason=f"unusable frame: {scene.reason}", look=unusable
                    )
                    yield from self._advance(self.config.view_settle)
                    frame, scene = yield from self._perceive()
                if not scene.ok:
                    self._record(Phase.RECOGNISE, False)
                    self._report_scene(scene.reason)
                    break
                self._record(Phase.RECOGNISE, True)
                self._register_obstacles(getattr(scene, "obstacles", []), "overhead look")
                self._bin_seen = {}
                for est in everything_found(scene):
                    held_in = self._bin_of(est)
                    if held_in is not None:
                        self._bin_seen.setdefault(held_in.name, []).append(neighbour_of(est))
                q_now = io.sensors().q
                # An object in a bin that does not take it, put there by something else than
                # the robot, is to be sorted too (picked out of that bin).
                foreign = self._foreign_in_bins(frame)

                def unhandled(est: Any) -> bool:
                    return not any(_same_place(est.position, p) for p in handled)

                def fresh(est: Any) -> bool:
                    return not self._in_bin(est) and unhandled(est)

                # Reports wait until nothing else can be done: in clutter an object that is
                # uncertain, or looks too wide (two touching objects seen as one), is often
                # seen clearly once its neighbours are sorted.
                problems: list[tuple[Any, str, str]] = []
                if self._closer:
                    # uncertain here, settled by a closer look: an object like the others
                    scene = _with_settled(scene, self._looked_closer)
                for est in filter(fresh, getattr(scene, "uncertain", [])):
                    reason = getattr(getattr(est, "estimate", est), "reason", "") or "uncertain"
                    # Out of reach whatever it is: the more useful report.
                    far = self._out_of_reach(est, q_now)
                    problems.append(
                        (est, "out_of_reach", far)
                        if far is not None
                        else (
                            est,
                            "not_perceivable",
                            f"{_label(est)}: perception is not confident enough to act "
                            f"(confidence {est.confidence:.2f}, {reason}); not attempted",
                        )
                    )
                candidates = []
                for est in [*filter(fresh, scene.objects), *filter(unhandled, foreign)]:
                    self._neighbours = self._neighbours_around(scene, est)
                    problem = self._feasibility(est, q_now)
                    if problem is not None:
                        problems.append((est, *problem))
                        continue
                    grasp = self._plan_grasp(est, q_now)
                    clear = finger_clearance(grasp, self._neighbours)
                    held_in = self._bin_of(est)
                    if held_in is not None:
                        walls = finger_clearance(grasp, bin_walls(held_in))
                        if walls < 0.0:  # a wall stays where it is: this grasp never clears
                            problems.append((est, "no_path", self._walled_in(est, held_in, walls)))
                            continue
                    distance = float(np.linalg.norm(np.asarray(est.position)[:2]))
                    candidates.append((clear < 0.0, -clear if clear < 0.0 else distance, est))
                if not candidates:
                    if problems and not last_look:
                        last_look = True  # one more look before the reports are final
                        continue
                    stale = frame.time < self._look_time - 1e-9
                    if (
                        stale or frame.camera.name != C.OVERHEAD_CAMERA
                    ) and looks_again < self.config.scene_looks:
                        # The episode ends here only on what the overhead camera saw now.
                        looks_again += 1
                        seen_by = "an older frame of the " if stale else "a frame of the "
                        self._event(
                            "look_again",
                            reason="no object to grasp in " + seen_by + frame.camera.name,
                            look=looks_again,
                        )
                        yield from self._advance(self.config.view_settle)
                        continue
                    unsure = next(
                        (
                            est
                            for est, code, _ in problems
                            if code == "not_perceivable"
                            and _class_uncertain(est)
                            and self._looked_closer(est) is None
                        ),
                        None,
                    )
                    if unsure is not None and self.config.look_closer:
                        yield from self._look_closer(scene, unsure)
                        continue  # and look again from the view pose
                    for est, code, message in problems:
                        self._report(est, code, message)
                    break
                last_look = False
                looks_again = 0
                # Objects whose grasp clears every neighbour first, nearest first; then the
                # blocked ones, least blocked first: a blocked one may be free once its
                # neighbours are sorted.
                est = min(candidates, key=lambda c: (c[0], c[1]))[2]
                held_in = self._bin_of(est)
                if held_in is not None:
                    self._event("foreign_object", object=_label(est), bin=held_in.name)
                self._aim_at(scene, est)
                aimed_at = np.asarray(est.position)
                handled.append(aimed_at)
                failures = len(self._outcome.failed)
                released = yield from self._handle(est)
                if released is not None:
                    pending = released
                    self._unblock(aimed_at, gave_up, handled, retried)
                elif len(self._outcome.failed) > failures and not any(
                    _same_place(p, aimed_at) for p in retried
                ):
                    gave_up.append((aimed_at, self._outcome.failed[-1]))
        except _Stop:
            self._outcome.timed_out = True
            self._event("timeout", time=io.time)
        self._outcome.time = io.time
        self._event(
            "episode_end",
            delivered=len(self._outcome.delivered),
            failed=len(self._outcome.failed),
            reports=len(self._outcome.reports),
        )
        return self._outcome

    def _unblock(
        self,
        delivered_at: FloatArray,
        gave_up: list[tuple[FloatArray, str]],
        handled: list[FloatArray],
        retried: list[FloatArray],
    ) -> None:
        """Try the objects given up within ``UNBLOCK_RADIUS`` of a delivered one once more.

        In clutter an object's grasps fail on contact with a neighbour (`cluttered` seed 1012:
        a wooden box and a rubber cylinder beside an aluminium box, twice each); once that
        neighbour is sorted, they may be free. Each is tried once more at most per episode
        (``retried``); its failure is taken back until that attempt tells.
        """
        for entry in list(gave_up):
            where, label = entry
            if float(np.linalg.norm(where[:2] - delivered_at[:2])) >= UNBLOCK_RADIUS:
                continue
            gave_up.remove(entry)
            handled[:] = [p for p in handled if p is not where]
            retried.append(where)
            if label in self._outcome.failed:
                self._outcome.failed.remove(label)
            self._event("retry_freed", object=label)

    def _looked_closer(self, est: Any) -> tuple[Any, Any, float] | None:
        """This episode's closer look at the object of ``est`` (``SAME_PLACE``), or None."""
        return next((e for e in self._closer if _same_place(e[0].position, est.position)), None)

    def _crush_limit(self, est: Any) -> float:
        """The crush limit [N] to squeeze ``est`` under.

        Its material's, or, after a closer look settled its class, that of the weakest
        material the look left plausible.
        """
        limit = self.catalog.material(est.material).crush_force
        closer = self._looked_closer(est)
        return limit if closer is None else min(limit, closer[2])

    def _look_closer(self, scene: Any, est: Any) -> Step[None]:
        """Look at an uncertain object from its pre-grasp pose with the wrist camera.

        The overhead camera sees a 5 cm object in ~300 pixels of a 640 × 480 frame, the
        wrist camera at the pre-grasp in ~10 000: `cluttered` seed 1012's aluminium box read
        metal 0.61 / glass 0.39 from above at the final look, and metal 0.89 / glass 0.11 in
        a wrist view from just above it. The two views' class probabilities are combined as
        independent evidence (their product, normalised); a combined estimate of the close
        view's own classes that is confident (``min_confidence`` of the perception, with the
        close view's occlusion and light) replaces the uncertain one for the rest of the
        episode, and every material with a probability of at least ``CLOSER_PLAUSIBLE`` in
        either view or in their combination bounds its squeeze (``_crush_limit``): on
        held-out scenes (``benchmarks/perception.py --close-look``) one object of 13 so
        settled was a glass box read metal 0.60 from above and 0.98 from the pre-grasp. The
        look is recorded either way (``looked_closer``), so an object is looked at closely
        once per episode. The arm is left at the pre-grasp.
        """
        io = self._io
        assert io is not None
        label = _label(est)
        base = getattr(est, "estimate", est)
        entry: tuple[Any, Any, float] = (est, None, math.inf)
        self._closer.append(entry)
        self._neighbours = self._neighbours_around(scene, est)
        try:
            q_now = io.sensors().q
            grasp = self._plan_grasp(est, q_now)
            yield from self._joint_move(self._ik(grasp.T_pregrasp, q_now))
        except (InfeasibleTask, NoSolutionFound) as err:
            self._event("looked_closer", object=label, result=f"no view: {err}")
            return
        yield from self._move_tcp(PoseTarget.from_matrix(grasp.T_pregrasp), 1.5)
        _, close_scene = yield from self._perceive(C.WRIST_CAMERA, careful=True)
        close = None
        if close_scene.ok:
            p, dist = np.asarray(est.position)[:2], WRIST_MATCH
            for other in [*close_scene.objects, *getattr(close_scene, "uncertain", [])]:
                d = float(np.linalg.norm(np.asarray(other.position)[:2] - p))
                if d < dist and _similar_footprint(est, other):
                    close, dist = other, d
        if close is None:
            self._event("looked_closer", object=label, result="not seen")
            return
        near = getattr(close, "estimate", close)
        both = settle(base, near)
        fields = {
            "object": label,
            "seen_as": _label(near),
            "close_view": {
                "shape_probability": round(float(near.shape_probability), 3),
                "material_probability": round(float(near.material_probability), 3),
            },
            "shape_probability": round(both.shape_probability, 3),
            "material_probability": round(both.material_probability, 3),
            "occlusion": round(float(near.detection.confidence), 3),
            "confidence": round(both.confidence, 3),
        }
        needed = float(getattr(self.perception, "min_confidence", 1.0))
        if not both.confidence >= needed or self._bin_for(near.material) is None:
            self._event("looked_closer", result="still uncertain", **fields)
            return
        plausible = plausible_materials(base, near, both, threshold=CLOSER_PLAUSIBLE)
        crush = min(self.catalog.material(m).crush_force for m in plausible)
        settled = dataclasses.replace(both, reason="")
        self._closer[-1] = (est, settled, crush)
        self._event(
            "looked_closer", result="confident", plausible=plausible, crush_limit=crush, **fields
        )

    def _bin_of(self, est: Any) -> BinSpec | None:
        """The bin whose footprint an estimate lies in, if any."""
        return next((b for b in self.scenario.bins if in_bin(est, b)), None)

    def _foreign_in_bins(self, frame: Frame) -> list[Any]:
        """What an overhead ``frame`` shows in bins that do not take it, not put there by us.

        See ``SupervisorConfig.look_in_bins``; nothing without the perceiver's
        ``objects_in_bins``.
        """
        io = self._io
        assert io is not None
        mode = self.config.look_in_bins
        look = getattr(self.perception, "objects_in_bins", None)
        if look is None or mode == "never" or frame.camera.name != C.OVERHEAD_CAMERA:
            return []
        if mode == "after_loss" and not self._lost:
            return []
        s = io.sensors()
        found = look(frame, s.q, s.gripper_width)
        self._bin_seen = {}
        for est in found:
            held_in = self._bin_of(est)
            if held_in is not None:  # what to clear when placing there
                self._bin_seen.setdefault(held_in.name, []).append(neighbour_of(est))
        foreign = foreign_objects(
            found, self.scenario.bins, self._placed_objects, self.config.min_confidence
        )
        if mode == "after_loss":
            # Only what can be one of the lost objects: seen between a bin's walls, a box
            # leaning on one was a 7 mm sliver (object_push, seed 2013), and a grasp planned
            # on that put a pad on its top. (Taken with the wide pinch since `looks_leaning`,
            # such a box still met a finger in the bin: it is left there.)
            foreign = [
                e
                for e in foreign
                if any(e.material == lost.material and _same_form(e, lost) for lost in self._lost)
            ]
        return foreign

    def _nearest_foreign(self, frame: Frame, est: Any, radius: float) -> Any:
        """``est`` (an object picked from a bin) seen again by a look into the bins, or None."""
        return self._nearest_of(self._foreign_in_bins(frame), est, radius)

    def _walled_in(self, est: Any, held_in: BinSpec, gap: float) -> str:
        return (
            f"{_label(est)}: lies in {held_in.name}, which does not take {est.material}, and "
            f"no top grasp's open fingers clear the bin's walls (by {-gap * 1e3:.0f} mm too "
            "little); not attempted"
        )

    def _in_bin(self, est: Any) -> bool:
        """Whether an estimate lies inside a bin's footprint (already sorted)."""
        return self._bin_of(est) is not None

    def _report_scene(self, reason: str) -> None:
        io = self._io
        assert io is not None
        self._outcome.reports.append(
            InfeasibleReport(
                episode=self._episode,
                label="scene",
                position=(0.0, 0.0, 0.0),
                code="not_perceivable",
                message=f"cannot perceive the scene: {reason}",
                time=io.time,
            )
        )
        self._event("infeasible", code="not_perceivable", message=reason, label="scene")

    def _verify(self, frame: Frame, est: Any, bin_spec: BinSpec) -> Step[None]:
        """Phase 4's check from an overhead frame: right bin, at rest, undamaged.

        An object still rolling or settling fails the check; it is looked at again up to
        twice, 0.4 s apart, before the delivery counts as failed.
        """
        io = self._io
        assert io is not None
        for attempt in range(3):
            if attempt:
                yield from self._advance(0.4)
                frame = io.render(
                    C.OVERHEAD_CAMERA, self.config.camera_width, self.config.camera_height
                )
            verdict = self.perception.verify(frame, est, bin_spec, io.sensors().q)
            ok = bool(getattr(verdict, "ok", verdict))
            if ok:
                break
        self._record(Phase.DELIVERY, ok)
        (self._outcome.delivered if ok else self._outcome.failed).append(_label(est))
        if not ok:  # not where it was put: it may lie in another bin
            self._lost.append(est)
        detail = str(getattr(verdict, "reason", ""))
        self._event("verified", ok=ok, bin=bin_spec.name, detail=detail, looks=attempt + 1)

    def _handle(self, est: Any) -> Step[tuple[Any, BinSpec] | None]:
        """Grasp, transport and release one object; returns it (and its bin) when released."""
        io = self._io
        assert io is not None
        label = _label(est)
        bin_spec = self._bin_for(est.material)
        assert bin_spec is not None  # checked by _feasibility
        self._lift_slips = 0
        budget = self.config.max_attempts
        attempt = -1
        while attempt + 1 < budget:
            attempt += 1
            self._enter(Phase.GRASP, object=label, attempt=attempt)
            alternative = attempt > 0 or self.reanalysing(Phase.GRASP)
            self._abandon = False
            try:
                grasp = yield from self._grasp(est, alternative)
            except (InfeasibleTask, NoSolutionFound) as err:
                # A re-perceived estimate the planner cannot grasp or reach (a misperception,
                # or the object moved away): this attempt fails, the next one looks again.
                self._event("grasp_aborted", reason=f"{type(err).__name__}: {err}")
                grasp = None
            self._record(Phase.GRASP, grasp is not None)
            if grasp is None:
                if self._abandon:
                    return None  # reported infeasible during the attempt (weighed too heavy)
                # Retreat and look again from the view pose before the next attempt.
                yield from self._retreat_open()
                yield from self._joint_move(Q_VIEW)
                frame, scene = yield from self._perceive()
                if scene.ok:
                    if self._bin_of(est) is not None:  # picked from a bin: look there again
                        seen = self._nearest_foreign(frame, est, 0.1)
                    else:
                        seen = self._nearest(scene, est, 0.1)
                    if seen is None:
                        break
                    shift = np.asarray(seen.position)[:2] - np.asarray(est.position)[:2]
                    moved = float(np.linalg.norm(shift))
                    est = seen
                    self._aim_at(scene, est)
                    if moved > 2.0 * self.config.moved_threshold:
                        # It was somewhere else than the attempt aimed (pushed while the
                        # fingers hid it): that attempt does not count against the object,
                        # up to MOVED_RETRIES extra ones.
                        budget = min(budget + 1, self.config.max_attempts + MOVED_RETRIES)
                        self._event("target_moved", moved=moved, stage="retry")
                continue
            self._enter(Phase.TRANSPORT, object=label, bin=bin_spec.name)
            self._target = None  # carried: no longer a target to track on the table
            carried = yield from self._transport(est, grasp, bin_spec)
            self._record(Phase.TRANSPORT, carried)
            if not carried:
                self._outcome.failed.append(label)
                if self._put_back is not None:
                    yield from self._put_back_down()
                else:
                    yield from self._retreat_open()
                return None
            self._enter(Phase.DELIVERY, object=label, bin=bin_spec.name)
            yield from self._release()
            footprint = self._released_footprint(est, grasp)
            self._placed[bin_spec.name].append(footprint)
            self._placed_objects[bin_spec.name].append((est, footprint))
            return est, bin_spec
        self._outcome.failed.append(label)
        return None

    # ------------------------------------------------------------------ phase 2
    def _grasp(self, est: Any, alternative: bool) -> Step[Grasp | None]:
        """One attempt at ``est``: its re-plans keep a square box's pinch (``_pinch_yaw``)."""
        self._pinch_yaw = None
        try:
            return (yield from self._attempt(est, alternative))
        finally:
            self._pinch_yaw = None

    def _attempt(self, est: Any, alternative: bool) -> Step[Grasp | None]:
        io = self._io
        assert io is not None
        s = io.sensors()
        try:
            grasp = self._plan_grasp(est, s.q, alternative)
        except InfeasibleTask:
            grasp = self._plan_grasp(est, s.q, False)
        self._pinch_yaw = closing_yaw_of(grasp.T_grasp[:3, :3])
        force = self._grip_force(est, grasp)
        self._held_crush = self._crush_limit(est)
        # Open to the approach width; its force limit stays under the crush limit too, in case
        # a finger meets the object on the way.
        open_force = min(20.0, 0.8 * self._held_crush)
        self._set_grip(GripperCommand(width=grasp.opening, force=open_force, speed=0.1))
        # Approach the pre-grasp: the planner's path to its IK configuration, then the MPC.
        q_pre = self._ik(grasp.T_pregrasp, s.q)
        est = yield from self._approach(est, q_pre, alternative)
        # Track the object while settling over it; correct the target when it moves.
        est = yield from self._track_over(est, grasp, alternative)
        if est is None:
            return None
        grasp = self._plan_grasp(est, io.sensors().q, alternative)
        yield from self._move_tcp(PoseTarget.from_matrix(grasp.T_pregrasp), 1.5)
        # Wrist camera from the pre-grasp: the close-up refines position and yaw.
        _, scene = yield from self._perceive(C.WRIST_CAMERA)
        refined = self._nearest(scene, est, 0.04) if scene.ok else None
        if refined is not None:
            est = refined
            self._target = est
            grasp = self._plan_grasp(est, io.sensors().q, alternative)
            yield from self._move_tcp(PoseTarget.from_matrix(grasp.T_pregrasp), 1.0)
        for attempt in range(3):
            closing = yield from self._descend_and_close(est, grasp, alternative)
            if closing is None:
                return None
            est, grasp, force, left = closing
            if not left:
                break
            # The rangefinder or the palm zones lost the object under the hand (pushed or
            # rolled away while the fingers hid it): open, and look for it from the pre-grasp
            # with the wrist camera.
            self._event("object_left", stage=left, attempt=attempt)
            self._set_grip(GripperCommand(width=grasp.opening, force=open_force, speed=0.1))
            if self._zone_shift is not None:
                # the zones saw which way it went: the pre-grasp over there is the corrected
                # command, at once; the wrist camera refines it from there
                est, grasp = self._zone_corrected(est, grasp, alternative)
            # it may be a few centimetres off by now: the same class within LOST_RADIUS
            found = yield from self._track_over(est, grasp, alternative, lost=True)
            if found is est:  # not seen again from above: the retry looks with both cameras
                self._event("grasp_failed", stage=left, reason="object_left")
                return None
            est = found
            grasp = self._plan_grasp(est, io.sensors().q, alternative)
            yield from self._move_tcp(PoseTarget.from_matrix(grasp.T_pregrasp), 1.5)
        else:
            self._event("grasp_failed", stage="closing", reason="the object kept leaving")
            return None
        yield from self._advance(0.1)
        memory = self.grip_memory
        s = io.sensors()
        if not self._holding(s, force):
            self._event(
                "grasp_failed", width=s.gripper_width, finger_forces=s.finger_forces.tolist()
            )
            return None
        f_before = float(np.linalg.norm(s.wrist_force)) if s.ft_valid else math.nan
        self._carrying = est  # from the lift on, the watch looks out for the carry
        yield from self._line(grasp.T_lift, self.config.lift_speed, tolerance=0.005)
        s = io.sensors()
        if not self._holding(s, force):
            self._event("grasp_failed", stage="lift", width=s.gripper_width)
            if s.gripper_width < 0.003:  # it slid out of the closed hand
                self._lift_slips += 1
                if memory.config.enabled:
                    scale = memory.slipped(est.material)
                    self._event("adapted", material=est.material, friction_scale=scale)
            return None
        if s.ft_valid and math.isfinite(f_before):
            payload = (float(np.linalg.norm(s.wrist_force)) - f_before) / 9.81
            self._event("weighed", payload_kg=payload)
            if memory.config.enabled:
                force = yield from self._regrip(est, grasp, force, payload)
            if payload > self.limits.payload_max:
                self._report(
                    est,
                    "too_heavy",
                    f"{_label(est)}: weighs {payload:.2f} kg with the "
                    f"wrist sensor, above the {self.limits.payload_max:.1f} kg payload",
                )
                yield from self._line(grasp.T_grasp, self.config.descent_speed)
                yield from self._retreat_open()
                self._abandon = True  # reported: no retry
                return None
        self._held_width = float(s.gripper_width)
        self._event("grasped", force=force, width=s.gripper_width)
        return grasp

    def _descend_and_close(
        self, est: Any, grasp: Grasp, alternative: bool
    ) -> Step[tuple[Any, Grasp, float, str] | None]:
        """Descend (following the object when it moves) and close the hand on it.

        Returns ``(estimate, grasp, squeeze force, left)``: ``left`` is ``""`` when the hand
        closed, or the stage (``"descent"``, ``"closing"``) at which the rangefinder showed the
        object gone from under the hand (the hand then stops there, open or closing); None
        when the attempt failed (reported).
        """
        io = self._io
        assert io is not None
        for _ in range(3):
            est, moved_to = yield from self._descend(est, grasp, alternative)
            if self._object_left:
                return est, grasp, 0.0, "descent"
            if moved_to is None and self._descent_contact is not None:
                # The open hand met something on the way down: the object is not where it was
                # seen (pushed into a finger), or a finger landed on it. Pressing on would
                # crush it: back up to the pre-grasp looking for it with both cameras. Seen
                # moved, the descent starts anew on it; else the attempt fails (below) and
                # the retry takes the other pinch. Straight up first, until the fingertips
                # clear every top nearby: a sighting elsewhere while the fingers are still
                # down among the objects would send the hand sideways through them
                # (`cluttered` seed 1042: a finger dragged over a glass cylinder, 55.8 N
                # against its 25 N).
                self._event("descent_contact", force=self._descent_contact)
                yield from self._rise_clear(est, grasp)
                found = yield from self._track_over(est, grasp, alternative, lost=True)
                shift = np.asarray(found.position)[:2] - np.asarray(est.position)[:2]
                if float(np.linalg.norm(shift)) <= self.config.moved_threshold:
                    break
                est = found
                grasp = self._plan_grasp(est, io.sensors().q, alternative)
                yield from self._move_tcp(PoseTarget.from_matrix(grasp.T_pregrasp), 1.5)
                continue
            if moved_to is None:
                break
            # The object moved under the hand: up to its new pre-grasp, settle over it again.
            grasp = moved_to
            yield from self._move_tcp(PoseTarget.from_matrix(grasp.T_pregrasp), 1.5)
            est = yield from self._track_over(est, grasp, alternative)
            grasp = self._plan_grasp(est, io.sensors().q, alternative)
        else:
            self._event("grasp_failed", stage="descent", reason="the object kept moving")
            return None
        if self._descent_contact is not None:
            # a contact with the object where it was seen (a finger on it): the retry looks
            # again and takes the other pinch
            self._event(
                "grasp_failed", stage="descent", reason="contact", force=self._descent_contact
            )
            yield from self._line(grasp.T_pregrasp, self.config.lift_speed, tolerance=0.01)
            return None
        force = self._grip_force(est, grasp)
        # An object that slipped out on a lift has less friction than the catalog says: each
        # such slip doubles the squeeze, kept within 80 % of the crush limit. With the grip
        # memory the slip has lowered the material's friction estimate instead, which raises
        # the squeeze through the grip model (and is remembered for the next object).
        memory = self.grip_memory
        boost = 1.0 if memory.config.enabled else 2.0**self._lift_slips
        force = float(
            np.clip(
                self._with_residual(boost * force),
                self.config.grasp_force_floor,
                self._squeeze_cap(est),
            )
        )
        self._outcome.grip_forces.append((force, self._held_crush))
        self._set_grip(GripperCommand(width=0.0, force=force, speed=0.1), squeeze=True)
        left = self._left_watch(est)
        gone = False

        def closed_or_left() -> bool:
            nonlocal gone
            gone = left()
            return gone or self._closed(force)

        yield from self._advance(1.2, closed_or_left)
        if gone:
            self._hold_here()
            return est, grasp, force, "closing"
        return est, grasp, force, ""

    def _descend(self, est: Any, grasp: Grasp, alternative: bool) -> Step[tuple[Any, Any]]:
        """The straight descent to the grasp, watched by the wrist camera.

        Returns ``(estimate, None)`` on arrival. When the object moves by more than twice
        ``moved_threshold`` from the estimate, or by more than ``moved_threshold`` within the
        last ``DESCENT_WINDOW`` s, while the fingertips are still above its top, the descent
        stops at once: the first corrected command sends the hand to the new pre-grasp, and the
        result is ``(new estimate, new grasp)``. Below that the fingers hide the object from the
        camera and the descent finishes unwatched (the grasp check catches a miss).
        """
        io = self._io
        assert io is not None
        line = self._line_from_here(grasp.T_grasp, self.config.descent_speed)
        self.arm.set_target(line, min(self._speed(), 1.0))
        reached = self._arrival(line, 0.002)
        self._descent_contact = None
        self._object_left = False
        touch = self._touch_watch(0.1, self.config.descent_contact_force)

        def arrived() -> bool:
            force = touch()
            if force is not None:
                self._descent_contact = force
                self._hold_here()
                return True
            return reached()

        height = object_height(est.shape, est.size, est.lying)
        watch_above = float(est.position[2]) + 0.5 * height + PAD_HALF_HEIGHT  # TCP height [m]
        end = io.time + line.duration + 1.5
        period = max(self.config.perception_period - self.config.perception_delay, 0.0)
        recent: list[tuple[float, FloatArray]] = []  # (frame time, seen xy) this descent
        blind = False

        while io.time < end and not arrived():
            s = io.sensors()
            tcp_z = float(self.arm.mpc.tcp_pose(s.q, s.gripper_width).translation[2])
            if tcp_z < watch_above:
                blind = True
                break
            t_frame = io.time
            _, scene = yield from self._perceive(C.WRIST_CAMERA)
            seen = self._tracked(scene, est, 0.05, nearer_than_others=True) if scene.ok else None
            if seen is not None:
                xy = np.asarray(seen.position)[:2]
                moved = float(np.linalg.norm(xy - np.asarray(est.position)[:2]))
                # Closing in, the wrist camera sees more of a tall object's sides, and its
                # estimate drifts by up to ~1.1 cm over a descent with no motion. So the test
                # is twice the threshold from the estimate the descent started from, or the
                # threshold within the last ``DESCENT_WINDOW`` s (drift ≲ 3 mm there): a push
                # of ≥ 0.02 m/s is then seen as soon as the object is ``moved_threshold`` off.
                while len(recent) > 1 and t_frame - recent[1][0] >= DESCENT_WINDOW:
                    recent.pop(0)
                recent.append((t_frame, xy))
                shift = float(np.linalg.norm(xy - recent[0][1]))
                threshold = self.config.moved_threshold
                if moved > 2.0 * threshold or shift > threshold:
                    try:
                        regrasp = self._plan_grasp(seen, io.sensors().q, alternative)
                    except InfeasibleTask:
                        regrasp = None
                    if regrasp is not None:
                        self._target = seen
                        self.arm.set_target(PoseTarget.from_matrix(regrasp.T_pregrasp))
                        latency = io.time - t_frame
                        self._outcome.reaction_latencies.append(latency)
                        self._event("target_moved", moved=moved, latency=latency, stage="descent")
                        return seen, regrasp
            yield from self._advance(period, arrived)
        if blind:
            # The rest is blind (the fingers hide the object): the rangefinder watches.
            left = self._left_watch(est)

            def arrived_or_left() -> bool:
                if left():
                    self._object_left = True
                    self._hold_here()
                    return True
                return arrived()

            yield from self._advance(end - io.time, arrived_or_left)
        return est, None

    def _rise_clear(self, est: Any, grasp: Grasp) -> Step[None]:
        """Rise straight up along a line until the fingertips clear the tops nearby.

        The line goes to :meth:`_clear_above`; it ends as soon as the TCP is within
        ``RISE_TOLERANCE`` below that goal's height (the arm need not come to rest there: the
        next command takes the hand on up, or over to a new pre-grasp).
        """
        io = self._io
        assert io is not None
        goal = self._clear_above(est, grasp)
        line = self._line_from_here(goal, self.config.lift_speed)
        self.arm.set_target(line, min(self._speed(), 1.0))
        height = float(goal[2, 3]) - RISE_TOLERANCE

        def cleared() -> bool:
            s = io.sensors()
            return float(self.arm.mpc.tcp_pose(s.q, s.gripper_width).translation[2]) >= height

        yield from self._advance(line.duration + 1.5, cleared)

    def _clear_above(self, est: Any, grasp: Grasp) -> FloatArray:
        """The TCP pose straight above the hand where its fingertips clear every top nearby.

        The tops are the target's and those of the neighbours (other objects, a bin's walls)
        within ``RISE_RADIUS`` of the hand, as seen when the target was chosen; the fingertips
        (the pads' lower edge) end ``RISE_MARGIN`` above the highest (``RISE_TOLERANCE`` more:
        the rise may end that much short of it), never higher than the pre-grasp; the hand
        turns back to the grasp's orientation on the way. From there a move to any pre-grasp
        (as high or higher) passes over them.

        Rising all the way to the pre-grasp first (session 17) made the answer to an object
        pushed into a finger 1.2–2.0 s late in `moving` (0.2–0.3 s without a rise).
        """
        io = self._io
        assert io is not None
        s = io.sensors()
        here = self.arm.mpc.tcp_pose(s.q, s.gripper_width)
        xy = here.translation[:2]
        top = float(est.position[2]) + 0.5 * object_height(est.shape, est.size, est.lying)
        for n in self._neighbours:
            if float(np.linalg.norm(np.asarray(n.position)[:2] - xy)) <= RISE_RADIUS:
                top = max(top, float(n.top))
        z = top + PAD_HALF_HEIGHT + RISE_MARGIN + RISE_TOLERANCE
        z = min(z, float(grasp.T_pregrasp[2, 3]))
        T = np.array(grasp.T_pregrasp, dtype=np.float64)
        T[:3, 3] = (xy[0], xy[1], max(z, float(here.translation[2])))
        return T

    def _with_residual(self, force: float) -> float:
        """The squeeze ``force`` [N] with the residual's offset, kept in the learned envelope.

        A learned offset may lower the squeeze, or raise it up to ``RESIDUAL_SQUEEZE_FRACTION``
        of the held object's crush limit, never beyond (a squeeze the supervisor's own model
        asks for above that is kept): whatever a policy outputs, the learned part of a squeeze
        keeps half the crush limit in reserve. (The session-6 crushes that prompted it were
        the benchmark's fault — it fed the policy through the wrong action scaling.)
        """
        offset = self._residual.grip_force
        if offset <= 0.0:
            return force + offset
        ceiling = max(force, RESIDUAL_SQUEEZE_FRACTION * self._held_crush)
        return min(force + offset, ceiling)

    def _squeeze_cap(self, est: Any) -> float:
        """The largest squeeze for the held object [N]: its crush limit and the hand's limit.

        Once a slip has shown less friction than the catalog's (this object's, or its
        material's in the grip memory), only 80 % of the crush limit: the squeeze is then
        larger than planned and its margin to the limit smaller.
        """
        lowered = self._lift_slips or self.grip_memory.friction_scale(est.material) < 1.0
        cap = 0.8 * self._held_crush if lowered else self._held_crush
        return float(min(cap, self.limits.gripper_force_max))

    def _hold_here(self) -> pin.SE3:
        """Hold the TCP where it is now (the MPC keeps it there); returns that pose."""
        io = self._io
        assert io is not None
        s = io.sensors()
        here = self.arm.mpc.tcp_pose(s.q, s.gripper_width)
        self.arm.set_target(PoseTarget(position=here.translation, rotation=here.rotation))
        return here

    def _regrip(self, est: Any, grasp: Grasp, force: float, payload: float) -> Step[float]:
        """Learn from a weighing; squeeze harder now if the object is heavier than expected.

        Returns the squeeze in force afterwards [N]. The raised squeeze is the grip model's for
        the weighed mass, within the same caps as the first one.
        """
        expected = self._mass(est)
        scale = self.grip_memory.weighed(est.material, expected, payload)
        if math.isfinite(payload):
            # The weighed object joins the controller's Pinocchio models until the hand opens.
            self.arm.set_payload(float(np.clip(payload, 0.0, self.limits.payload_max)))
        self._event(
            "adapted", material=est.material, mass_scale=scale, model_payload_kg=self.arm.payload
        )
        if not (
            math.isfinite(payload) and payload > self.grip_memory.config.regrip_ratio * expected
        ):
            return force
        needed = float(
            min(self._with_residual(self._grip_force(est, grasp)), self._squeeze_cap(est))
        )
        if needed <= force:
            return force
        self._set_grip(GripperCommand(width=0.0, force=needed, speed=0.1), squeeze=True)
        yield from self._advance(0.2)
        self._outcome.grip_forces.append((needed, self._held_crush))
        self._event("regrip", force=needed, before=force, payload_kg=payload)
        return needed

    def _closed(self, force: float) -> bool:
        s = self._io.sensors() if self._io else None
        if s is None:
            return False
        loaded = s.fingers_valid and float(np.min(s.finger_forces)) > 0.8 * force
        return bool(loaded or s.gripper_width < 0.002)

    def _holding(self, s: SensorReadings, force: float) -> bool:
        if s.gripper_width < 0.003:
            return False  # closed on nothing: "closed but the object stayed"
        if not s.fingers_valid:
            return True  # the width alone says something is between the fingers
        # The mean of the two fingers: an object pressed against one finger (by its inertia, or
        # turning in the pads) unloads the other, but the hand still holds it.
        return bool(float(np.mean(s.finger_forces)) > self.config.slip_ratio * force)

    def _tracked(
        self,
        scene: Any,
        est: Any,
        radius: float,
        unsure_radius: float = WRIST_MATCH,
        others: tuple[FloatArray, ...] = (),
        *,
        nearer_than_others: bool = False,
    ) -> Any:
        """The target in a wrist frame: :meth:`_nearest`, or the same object seen unsurely.

        Over its target the wrist camera looks at it from ~18 cm; its crop is not the overhead
        camera's the classifier learned from, and a box is then often "shape uncertain". The
        identity is known, so the nearest such detection (never an occluded one) within
        ``unsure_radius`` of the estimate is the target — by default ``WRIST_MATCH``, where no
        other object's centre can be; farther (an object that left the hand) only where no
        object of ``others`` (the other objects' positions, seen surely) lies within
        ``WRIST_MATCH`` of it; nor, either way, where another object was seen when the target
        was chosen (``_others_xy``: `cluttered` seed 1006's lost foam cube was "found" in the
        wrist camera's shape-uncertain view of the glass sphere of the same size beside it, 11
        cm away, and the hand went down on the sphere). Only its position is taken, the class
        stays the tracked one, and only from a detection of about the target's footprint
        (:func:`_similar_footprint`): the last sliver of a top the open fingers hide, seen as a
        small uncertain object, lies off the object's centre (seen: 1.5 cm on a glass
        cylinder, read as a push).

        ``nearer_than_others`` (the approach and the descent): a sure wrist detection nearer to
        where another object was seen when the target was chosen than to the estimate is that
        object, not the target moved (:meth:`_nearer_another`): the wrist camera's detections
        carry no track, and with the target hidden or missed, the look-alike beside it is the
        nearest of its class within ``radius`` (`cluttered` seed 1042: a wooden box 5 cm from
        the target taken for it during the descent, a finger then put on the target; seeds
        1001, 1011, 1023, 1026 and 1038: the same 5 cm jump on the approach).
        """
        seen = self._nearest(scene, est, radius)
        if (
            nearer_than_others
            and seen is not None
            and getattr(seen, "track_id", -1) < 0
            and self._nearer_another(np.asarray(seen.position)[:2], est)
        ):
            seen = None
        if seen is not None or not scene.ok:
            return seen
        p = np.asarray(est.position)[:2]
        best, dist = None, unsure_radius
        known = (*others, *self._others_xy)
        for other in getattr(scene, "uncertain", []):
            reason = getattr(getattr(other, "estimate", other), "reason", "")
            if reason not in ("shape_uncertain", "material_uncertain"):
                continue
            if not _similar_footprint(est, other):
                continue
            xy = np.asarray(other.position)[:2]
            d = float(np.linalg.norm(xy - p))
            if d < dist and all(float(np.linalg.norm(xy - o)) >= WRIST_MATCH for o in known):
                best, dist = other, d
        if best is None:
            return None
        return dataclasses.replace(est, position=np.asarray(best.position))

    def _nearer_another(self, xy: FloatArray, est: Any) -> bool:
        """Whether ``xy`` lies nearer to where another object was seen than to ``est``.

        The others are ``_others_xy`` (seen when the target was chosen), less any within
        ``2·WRIST_MATCH`` of ``est``: once the target has been followed to a place, what was
        seen there is the target. So a detection this rejects lies more than half the ≥ 4 cm
        between the estimate and that object from the estimate (> 2 cm, twice
        ``moved_threshold``). A target truly pushed that far toward a neighbour is lost to the
        wrist camera, not followed to the wrong object: the approach then looks with the
        overhead camera, whose tracks tell the two apart, and a descent finishes as planned,
        with the grasp check to catch a miss.
        """
        p = np.asarray(est.position)[:2]
        d = float(np.linalg.norm(xy - p))
        return any(
            float(np.linalg.norm(o - p)) >= 2.0 * WRIST_MATCH and float(np.linalg.norm(xy - o)) < d
            for o in self._others_xy
        )

    def _nearest(self, scene: Any, est: Any, radius: float) -> Any:
        """The perceived object most likely to be ``est`` again: same class, within ``radius``.

        The overhead tracker's identity decides when both carry one; otherwise the nearest
        object of the same shape and material within ``radius`` [m] (another class nearby is
        another object, not a misclassification). Either way the new estimate must have the
        same form (lying or not) and dimensions within 30 % or 1 cm: in clutter two touching
        objects are sometimes seen as one, and acting on that would aim the hand between them.
        Uncertain objects are not used: one of the same form nearby is as often a neighbour
        (a box beside a box) as the target seen badly. Nor are the objects tracked as others
        when the target was chosen: with the arm over the target the overhead frame may miss
        it, and the nearest look-alike is then its neighbour (seen: the hand turned to the
        wood block beside the one it was sent for, and landed a finger on the first).
        """
        if getattr(est, "track_id", -1) >= 0:
            same = [o for o in scene.objects if getattr(o, "track_id", -1) == est.track_id]
            if same:
                return same[0] if _same_form(est, same[0]) else None
        return self._nearest_of(scene.objects, est, radius)

    def _nearest_of(self, objects: list[Any], est: Any, radius: float) -> Any:
        """Of ``objects``, the nearest of ``est``'s class and form within ``radius``, or None.

        Objects tracked as others when the target was chosen do not count (see :meth:`_nearest`).
        """
        best, dist = None, radius
        for other in objects:
            if other.material != est.material or not _same_form(est, other):
                continue
            if getattr(other, "track_id", -1) in self._other_tracks:
                continue
            d = float(np.linalg.norm(np.asarray(other.position)[:2] - np.asarray(est.position)[:2]))
            if d < dist:
                best, dist = other, d
        return best

    def _approach(self, est: Any, q_pre: FloatArray, alternative: bool) -> Step[Any]:
        """Follow the path to the pre-grasp while the cameras watch the object.

        The overhead camera looks first; when its frame does not show the object (arriving over
        it, the arm hides it), the next frame is the wrist camera's, and so on while that one
        sees it — the hand-over that left pushes at the end of the approach unseen for up to
        0.6 s. When the object moves by more than ``moved_threshold``, the path is abandoned
        and the MPC takes over toward the new pre-grasp at once (the first corrected command).
        """
        io = self._io
        assert io is not None
        path = self._plan_path(q_pre)
        self.arm.follow(path, io.time)
        period = max(self.config.perception_period - self.config.perception_delay, 0.0)
        camera = C.OVERHEAD_CAMERA
        while self.arm.mode == "path":
            yield from self._advance(period, lambda: self.arm.mode != "path")
            if self.arm.mode != "path":
                break
            _, scene = yield from self._perceive(camera)
            if not scene.ok:
                seen = None
            elif camera == C.WRIST_CAMERA:
                seen = self._tracked(scene, est, 0.05, nearer_than_others=True)
            else:
                seen = self._nearest(scene, est, 0.15)
            if seen is None:
                # the other camera next: the one that showed it last may have lost it
                camera = C.WRIST_CAMERA if camera == C.OVERHEAD_CAMERA else C.OVERHEAD_CAMERA
                continue
            moved = float(
                np.linalg.norm(np.asarray(seen.position)[:2] - np.asarray(est.position)[:2])
            )
            if moved > self.config.moved_threshold:
                est = seen
                self._target = est
                grasp = self._plan_grasp(est, io.sensors().q, alternative)
                self.arm.set_target(PoseTarget.from_matrix(grasp.T_pregrasp))
                self._event("target_moved", moved=moved, stage="approach", camera=camera)
                break
        return est

    def _track_over(
        self, est: Any, grasp: Grasp, alternative: bool, lost: bool = False
    ) -> Step[Any]:
        """Settle over the object while re-perceiving; follow it if it moves.

        A wrist detection within 5 cm of the estimate is the object (:meth:`_tracked`).
        ``lost``: the object left the hand and may be several centimetres off — until it is
        seen again, the same class within ``LOST_RADIUS``, and a frame that misses it is
        followed by one of the other camera (the wrist camera, close over the table, may
        have it at its image border).
        """
        io = self._io
        assert io is not None
        target_T = grasp.T_pregrasp
        self.arm.set_target(PoseTarget.from_matrix(target_T))
        last_move = None
        planned = est  # the estimate the command in force was planned from
        # lost: the overhead camera first, for where the other objects are
        camera = C.OVERHEAD_CAMERA if lost else C.WRIST_CAMERA
        others: list[FloatArray] | None = None  # the other objects, from an overhead frame
        for _ in range(int(2.0 / self.config.perception_period)):
            t_frame = io.time
            # Over the object the arm hides it from the overhead camera; the wrist camera
            # looks down at it.
            _, scene = yield from self._perceive(camera)
            seen = None
            if scene.ok and camera == C.WRIST_CAMERA and lost:
                # an unsure detection far from the estimate only once the others are known
                unsure = WRIST_MATCH if others is None else LOST_RADIUS
                seen = self._tracked(scene, est, LOST_RADIUS, unsure, tuple(others or ()))
            elif scene.ok and camera == C.WRIST_CAMERA:
                seen = self._tracked(scene, est, 0.05)
            elif scene.ok:
                seen = self._nearest(scene, est, LOST_RADIUS)
                # the others, seen surely from above: an unsure wrist detection there is not it
                others = [
                    np.asarray(o.position)[:2]
                    for o in scene.objects
                    if (o.material, o.shape) != (est.material, est.shape)
                ]
            if lost and seen is None:
                camera = C.OVERHEAD_CAMERA if camera == C.WRIST_CAMERA else C.WRIST_CAMERA
            found_lost = lost and seen is not None
            if seen is not None:
                lost, camera = False, C.WRIST_CAMERA  # found: follow it from here
                est = seen  # the latest sighting (what the refinement starts from)
                # Measured from the plan in force, not from the last frame: a push of a
                # few cm/s moves the object only 2-4 mm between frames.
                shift = np.asarray(seen.position)[:2] - np.asarray(planned.position)[:2]
                moved = float(np.linalg.norm(shift))
                if moved > self.config.moved_threshold:
                    planned = est
                    self._target = est
                    grasp = self._plan_grasp(est, io.sensors().q, alternative)
                    self.arm.set_target(PoseTarget.from_matrix(grasp.T_pregrasp))
                    latency = io.time - t_frame
                    self._outcome.reaction_latencies.append(latency)
                    # "lost": the first sighting after the rangefinder lost the object
                    stage = {"stage": "lost"} if found_lost else {}
                    self._event("target_moved", moved=moved, latency=latency, **stage)
                    last_move = io.time
                    continue
            if not lost and (last_move is None or io.time - last_move > 0.3):
                s = io.sensors()
                e = self.arm.mpc.pose_error(
                    s.q, PoseTarget.from_matrix(grasp.T_pregrasp), s.gripper_width
                )
                if np.linalg.norm(e[:3]) < 0.01 and np.linalg.norm(s.v) < 0.1:
                    return est
            yield from self._advance(
                max(self.config.perception_period - self.config.perception_delay, 0.0)
            )
        return est

    # ------------------------------------------------------------------ phase 3
    def _place_pose(self, est: Any, bin_spec: BinSpec, grasp: Grasp) -> FloatArray:
        r"""Where to release the object in its bin: TCP pose (4×4) [m].

        A search over TCP positions on a 1 cm grid inside the bin and two closing axes (the
        bin's x and y): the open hand must clear the walls (the bin is axis aligned, so they
        are bounds) and what is in the bin already
        (the objects placed this episode and those the last look into the bins saw there) by
        5 mm, and so must the object. Among the poses that clear, the one farthest from the
        bin's centre (packing from the corners leaves room for the next object); when none
        does, the object is set on top of a flat-topped object in the way instead (stacked).
        The object's bottom is ``place_clearance`` above the bin floor (or above the top it
        stacks on).

        Raises:
            InfeasibleTask: ``placement_blocked`` when the bin has no such place (it is full).
        """
        io = self._io
        assert io is not None
        s = io.sensors()
        yaw_now = closing_yaw_of(self.arm.mpc.tcp_pose(s.q, s.gripper_width).rotation)
        height = object_height(est.shape, est.size, est.lying)
        # the object hangs below the TCP as it was grasped
        tcp_above_bottom = float(grasp.T_grasp[2, 3]) - (float(est.position[2]) - 0.5 * height)
        # the object's yaw relative to the hand's closing axis stays as grasped
        relative_yaw = float(est.yaw) - closing_yaw_of(grasp.T_grasp[:3, :3])
        footprint = neighbour_of(est)
        inside = self._placed[bin_spec.name] + self._bin_seen.get(bin_spec.name, [])
        opening = min(grasp.width + 0.01, self.limits.gripper_width_max)  # as _release opens
        floor = bin_spec.wall + self.config.place_clearance
        rim = bin_spec.size[2]
        # the free interior, less the 5 mm margin, around the bin's centre (the bin is axis
        # aligned, so walls are simple bounds)
        free = 0.5 * np.asarray(bin_spec.size[:2]) - bin_spec.wall - 0.005
        steps = [np.arange(-f, f + 1e-9, 0.01) for f in free]
        best: tuple[tuple[float, ...], FloatArray] | None = None
        for axis in (0, 1):  # the closing axis along the bin's x or y
            # the half turn nearest to the hand's yaw (the least wrist motion)
            axis_yaw = 0.5 * math.pi * axis
            yaw = axis_yaw + math.pi * round((yaw_now - axis_yaw) / math.pi)
            R = top_grasp_rotation(yaw)
            obj_yaw = yaw + relative_yaw
            if footprint.half_extents is None:
                obj_half = np.full(2, footprint.radius)
            else:
                c, s_ = abs(math.cos(obj_yaw)), abs(math.sin(obj_yaw))
                hx, hy = footprint.half_extents
                obj_half = np.array([c * hx + s_ * hy, s_ * hx + c * hy])
            # the two pads' outer extents from the TCP, along (closing, other) axes
            pad_reach = np.array([0.5 * opening + PAD_THICKNESS, PAD_HALF_X])
            hand_half = pad_reach if axis == 0 else pad_reach[::-1]
            for dx in steps[0]:
                for dy in steps[1]:
                    d = np.array([dx, dy])
                    if np.any(np.abs(d) + obj_half > free):
                        continue  # the object would touch a wall
                    xy = np.asarray(bin_spec.position) + d
                    obj = dataclasses.replace(
                        footprint, position=np.array([xy[0], xy[1], 0.0]), yaw=obj_yaw
                    )
                    # what the object would land on: the tallest neighbour under it
                    under = [n for n in inside if footprint_gap(obj, n) < 0.005]
                    if not all(n.flat for n in under):
                        continue  # nothing is set on a round top: it would roll off
                    bottom = max([floor] + [n.top + self.config.place_clearance for n in under])
                    z_tcp = bottom + tcp_above_bottom
                    if z_tcp - PAD_HALF_HEIGHT < rim and np.any(np.abs(d) + hand_half > free):
                        continue  # a pad would touch a wall
                    if z_tcp + HAND_CLEARANCE < rim:
                        continue  # the hand's body would reach into the bin
                    T = np.eye(4)
                    T[:3, :3] = R
                    T[:2, 3] = xy
                    T[2, 3] = z_tcp
                    clear = hand_clearance(T, opening, inside)
                    stacked = bottom - floor
                    # clear first, then not stacked (or stacked lowest), then far from the centre
                    blocked = -clear if clear < 0.0 else 0.0
                    key = (float(clear < 0.0), blocked, stacked, -math.hypot(dx, dy))
                    if best is None or key < best[0]:
                        best = (key, T)
        if best is None:
            raise InfeasibleTask(
                "placement_blocked",
                f"{_label(est)}: no free place in {bin_spec.name} (it holds "
                f"{len(self._placed[bin_spec.name])} object(s) placed this episode and "
                f"{len(self._bin_seen.get(bin_spec.name, []))} seen there, and nothing "
                "flat-topped to set it on)",
            )
        return best[1]

    def _released_footprint(self, est: Any, grasp: Grasp) -> Neighbour:
        """Where an object released at ``self._last_place`` lies (as far as the robot knows)."""
        T = self._last_place
        height = object_height(est.shape, est.size, est.lying)
        bottom = float(T[2, 3]) - (float(grasp.T_grasp[2, 3]) - float(est.position[2]))
        bottom -= 0.5 * height + self.config.place_clearance  # it falls onto what is under it
        relative_yaw = float(est.yaw) - closing_yaw_of(grasp.T_grasp[:3, :3])
        position = np.array([T[0, 3], T[1, 3], bottom + 0.5 * height])
        return dataclasses.replace(
            neighbour_of(est),
            position=position,
            top=bottom + height,
            yaw=closing_yaw_of(T[:3, :3]) + relative_yaw,
        )

    def _transport(self, est: Any, grasp: Grasp, bin_spec: BinSpec) -> Step[bool]:
        io = self._io
        assert io is not None
        s = io.sensors()
        self._put_back = grasp  # until a path exists, a failure sets the object down again
        try:
            T_place = self._place_pose(est, bin_spec, grasp)
        except InfeasibleTask as err:
            self._report(est, err.code, str(err))
            return False
        self._event(
            "place_planned",
            bin=bin_spec.name,
            position=[round(float(x), 4) for x in T_place[:3, 3]],
            closing_yaw=round(closing_yaw_of(T_place[:3, :3]), 3),
            occupants=len(self._placed[bin_spec.name]) + len(self._bin_seen.get(bin_spec.name, [])),
        )
        T_above = T_place.copy()
        T_above[2, 3] = T_place[2, 3] + bin_spec.size[2] + self.config.above_bin
        self._last_place = T_place
        try:
            q_above = self._ik(T_above, s.q)
        except NoSolutionFound as err:
            self._report(
                est,
                "placement_blocked",
                f"{_label(est)}: no reachable pose above {bin_spec.name}: {err}",
            )
            return False
        # The held object stays attached to the checker while the path is planned and timed
        # (the timed path's own collision check must see it too).
        try:
            with self._held_in_checker(est):
                path = self._plan_path(q_above)
        except InfeasibleTask as err:
            self._report(est, err.code, f"{_label(est)}: {err}")
            return False
        self._put_back = None
        self.arm.follow(path, io.time)
        raised = False
        while self.arm.mode == "path" or self._blocked:
            yield from self._advance(self.config.decision_period, lambda: self.arm.mode != "path")
            if self._blocked:
                try:
                    yield from self._replan(q_above)
                except InfeasibleTask as err:
                    self._report(est, err.code, f"{_label(est)}: {err}")
                    self._put_back = grasp
                    return False
            s = io.sensors()
            if s.gripper_width < 0.003:
                self._event("object_lost", stage="transport")
                self._lost.append(est)
                return False
            if not raised and s.fingers_valid and self._slipping(s):
                # Slip: squeeze twice as hard (at least 5 N more), within the crush and hand
                # limits (once per transport).
                stronger = min(
                    max(2.0 * self._grip.force, self._grip.force + 5.0),
                    0.9 * self._held_crush,
                    self.limits.gripper_force_max,
                )
                if stronger > self._grip.force:
                    self._set_grip(
                        GripperCommand(width=0.0, force=stronger, speed=0.1), squeeze=True
                    )
                    self._event("slip", force=stronger)
                raised = True
        s = io.sensors()
        return self._holding(s, self._grip.force)

    def _slipping(self, s: SensorReadings) -> bool:
        """Whether the held object is sliding.

        Sliding: the fingers' mean force well below the command, or the fingers closing more
        than 4 mm past the width they held it at.
        """
        weak = float(np.mean(s.finger_forces)) < self.config.slip_ratio * self._grip.force
        return bool(weak or s.gripper_width < self._held_width - 0.004)

    def _put_back_down(self) -> Step[None]:
        """Set a held object down where it was grasped, open and retreat."""
        grasp = self._put_back
        self._put_back = None
        if grasp is not None:
            yield from self._line(grasp.T_grasp, self.config.descent_speed, tolerance=0.004)
        yield from self._retreat_open()

    # ------------------------------------------------------------------ phase 4
    def _release(self) -> Step[None]:
        """Lower into the bin, open, retreat; verification waits for the next overhead frame.

        The lowering is guarded by the wrist F/T sensor: when the force on the hand departs
        from the held load by more than ``place_contact_force`` (the object has met the floor,
        another object or a wall before its planned height: it slid in the hand, or the bin's
        contents are higher than seen), the arm holds where it is and the hand opens there.
        The last ``place_slow_height`` goes at a quarter of the lowering speed, so that the arm
        stops within a millimetre or two of the touch. Unguarded and at full speed, the arm
        pressed on to its goal: a worn arm lowering a heavy plastic box that had slid 4 cm in
        the grip crushed it against the bin floor with 116 N (its limit is 60 N).
        """
        io = self._io
        assert io is not None
        T_slow = self._last_place.copy()
        T_slow[2, 3] += self.config.place_slow_height
        fast = self.config.lift_speed
        touched = yield from self._lower_guarded(T_slow, fast, settle=0.1)
        if touched is None:
            touched = yield from self._lower_guarded(self._last_place, 0.25 * fast, settle=0.05)
        if touched is not None:
            here = self._hold_here()
            left = float(np.linalg.norm(here.translation - self._last_place[:3, 3]))
            self._event("place_contact", force=touched, above_goal=left)
        # Open only a centimetre wider than the object: the bin's walls are close.
        width = min(io.sensors().gripper_width + 0.01, self.limits.gripper_width_max)
        self._set_grip(GripperCommand(width=width, force=20.0, speed=0.1))
        self._held_crush = math.inf
        yield from self._advance(0.5, lambda: io.sensors().gripper_width > width - 0.002)
        yield from self._retreat_open()

    def _left_watch(self, est: Any) -> Callable[[], bool]:
        """A check for `_advance`: True once the rangefinder shows the object gone from the hand.

        Below the object's top the fingers hide it from the wrist camera, and the hand closes
        blind; the rangefinder looks down the approach axis from the palm and sees the object's
        top there. When for ``LEFT_STEPS`` physics steps in a row it reads deeper than that top
        by more than half the object's height (the ray passes the object: pushed away or
        rolled), the object has left the hand's reach. Invalid readings are skipped (a dropped
        rangefinder never stops a grasp).
        """
        io = self._io
        assert io is not None
        height = object_height(est.shape, est.size, est.lying)
        top = float(est.position[2]) + 0.5 * height
        margin = max(0.5 * height, 0.01)
        above_tcp = C.HAND_TCP_Z - C.RANGE_SITE_Z
        count = [0]
        zones = self._zone_watch(est, margin)
        self._zone_shift = None

        def left() -> bool:
            r = io.sensors()
            if zones(r):
                return True
            if not r.proximity_valid or not math.isfinite(r.proximity):
                return False
            origin_z = float(self.arm.mpc.tcp_pose(r.q, r.gripper_width).translation[2])
            origin_z += above_tcp
            count[0] = count[0] + 1 if r.proximity > origin_z - top + margin else 0
            return count[0] >= LEFT_STEPS

        return left

    def _zone_corrected(self, est: Any, grasp: Grasp, alternative: bool) -> tuple[Any, Grasp]:
        """The estimate moved by the palm zones' shift, and its grasp (the old ones if none)."""
        io = self._io
        assert io is not None
        shift = np.zeros(3)
        shift[:2] = np.asarray(self._zone_shift)
        moved = dataclasses.replace(est, position=np.asarray(est.position) + shift)
        try:
            regrasp = self._plan_grasp(moved, io.sensors().q, alternative)
        except (InfeasibleTask, ConfigError):
            return est, grasp
        self._target = moved
        self.arm.set_target(PoseTarget.from_matrix(regrasp.T_pregrasp))
        self._outcome.reaction_latencies.append(0.0)
        self._event("target_moved", moved=float(np.linalg.norm(shift)), latency=0.0, stage="zones")
        return moved, regrasp

    def _zone_watch(self, est: Any, margin: float) -> Callable[[Any], bool]:
        """A check on each reading: True once the palm's zones show the object leaving.

        The multizone sensor beside the rangefinder looks down through the open hand with a
        4 × 4 grid of rays (60° across). A zone that has seen the object's top (a hit
        ``ZONE_FOOTPRINT_INSET`` inside its footprint, no deeper than the rangefinder's margin
        below its top) and then reads past it, deeper by more than that margin, has lost it:
        the object's edge has crossed that ray. Descending only moves the rays inward, toward
        the hand's axis over the object, so a still object never makes a zone lose it. The
        centre ray's rangefinder needs the object to move half its width; a zone near the
        edge sees 0.5–2 cm of motion, at the zones' 60 Hz. On True, ``self._zone_shift`` is the
        ``ZONE_SHIFT`` step away from the zones that lost it, toward those that still see it.
        ``margin`` [m] is the rangefinder watch's (`_left_watch`).
        """
        dirs = palm_zone_directions()
        footprint = neighbour_of(est)
        top = footprint.top
        centre = footprint.position[:2]
        seen: dict[int, FloatArray] = {}  # zone → its latest hit on the object (xy)
        last = [-math.inf]

        def check(r: Any) -> bool:
            if not getattr(r, "zones_valid", False) or r.zones_time == last[0]:
                return False
            last[0] = r.zones_time
            pose = self.arm.mpc.tcp_pose(r.q, r.gripper_width)
            R = pose.rotation
            origin = pose.translation + R[:, 2] * (C.RANGE_SITE_Z - C.HAND_TCP_Z)
            hits = origin + r.zones[:, None] * (dirs @ R.T)
            on = (hits[:, 2] > top - margin) & _in_footprint(
                footprint, hits[:, :2], -ZONE_FOOTPRINT_INSET
            )
            lost = [i for i in seen if hits[i, 2] < top - margin]
            for i in np.flatnonzero(on):
                seen[int(i)] = hits[i, :2].copy()
            if not lost:
                return False
            still = hits[on, :2]
            away = (still.mean(axis=0) if len(still) else centre) - np.mean(
                [seen[i] for i in lost], axis=0
            )
            norm = float(np.linalg.norm(away))
            self._zone_shift = ZONE_SHIFT * away / norm if norm > 1e-6 else np.zeros(2)
            return True

        return check

    def _touch_watch(self, settle: float, threshold: float) -> Callable[[], float | None]:
        """A check for `_advance`: the wrist force change [N] once it shows a touch, else None.

        The end of a path leaves the F/T reading swinging by ±10 N for ~30 ms, so the held
        load is the mean of the first 10 ms of readings from ``settle`` [s] after this call.
        From then on the mean of the last 10 ms is compared with it: a touch is a difference of
        more than ``threshold`` [N], or six standard errors of that difference where the
        readings of the first window are noisier (injected F/T noise of 3 N per axis stopped
        a descent and a lowering 19 cm above the bin with the fixed threshold).
        """
        io = self._io
        assert io is not None
        settle_until = io.time + settle
        window = max(round(0.01 / io.timestep), 1)
        load: list[FloatArray] = []
        limit: list[float] = []
        recent: deque[tuple[float, ...]] = deque(maxlen=window)

        def touched() -> float | None:
            r = io.sensors()
            if not r.ft_valid or io.time < settle_until:
                return None
            recent.append(tuple(np.asarray(r.wrist_force, dtype=np.float64).tolist()))
            if len(recent) < window:
                return None
            # np.mean(recent, axis=0) to the bit (it sums the rows in order), in plain floats:
            # this runs every physics step of a guarded motion.
            sx = sy = sz = 0.0
            for x, y, z in recent:
                sx += x
                sy += y
                sz += z
            mean = np.array([sx / window, sy / window, sz / window])
            if not load:
                load.append(mean)
                # Six standard errors of the difference of two window means: a noisy sensor
                # raises the threshold instead of stopping the arm on noise.
                spread = float(np.linalg.norm(np.std(recent, axis=0)))
                limit.append(max(threshold, 6.0 * spread * math.sqrt(2.0 / window)))
                return None
            change = float(np.linalg.norm(mean - load[0]))
            return change if change > limit[0] else None

        return touched

    def _lower_guarded(self, goal_T: FloatArray, speed: float, settle: float) -> Step[float | None]:
        """A straight line to ``goal_T`` that stops on touch; returns the force change or None."""
        line = self._line_from_here(goal_T, speed)
        arrived = self._arrival(line, 0.004)
        touch = self._touch_watch(settle, self.config.place_contact_force)
        touched: list[float] = []

        def done() -> bool:
            force = touch()
            if force is not None:
                touched.append(force)
                return True
            return arrived()

        self.arm.set_target(line, min(self._speed(), 1.0))
        yield from self._advance(line.duration + 1.5, done)
        return touched[0] if touched else None

    def _retreat_open(self) -> Step[None]:
        """Open the hand and move straight up 10 cm."""
        io = self._io
        assert io is not None
        self._set_grip(GripperCommand(width=self.limits.gripper_width_max, force=20.0, speed=0.1))
        s = io.sensors()
        T = np.asarray(self.arm.mpc.tcp_pose(s.q, s.gripper_width).homogeneous)
        T[2, 3] += 0.1
        yield from self._line(T, self.config.lift_speed, tolerance=0.01)
