"""The simulated world: physics stepping, sensors, cameras, disturbances and derived events.

:class:`World` is the only object that touches MuJoCo's state. It takes joint torques and a
hand command, steps the physics, and returns what a real robot's sensors would say (with the
scenario's noise, bias and dropouts). The ground truth (object poses, contact forces, which bin
holds what) is available through :meth:`World.truth` for grading and tests; the robot's
decisions must use :meth:`World.sensors` and :meth:`World.render` only.

Safety of the physics itself: a non-finite command never reaches ``data.ctrl`` (MuJoCo would
zero every actuator for that step), and after every step the state's finiteness and MuJoCo's
BADQACC/BADQPOS/BADQVEL warning counters are checked, so that a diverging simulation raises
:class:`~adaptarm.errors.SimulationError` instead of being silently reset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np
import numpy.typing as npt

from adaptarm._schema import all_finite, as_float
from adaptarm.errors import ConfigError, SimulationError
from adaptarm.models import constants as C
from adaptarm.models.catalog import Catalog, load_catalog
from adaptarm.models.robot import Q_READY, RobotConfig, palm_zone_directions
from adaptarm.sim.gripper import GripperCommand, HandController
from adaptarm.sim.render import CameraModel, Frame, Renderer, camera_model
from adaptarm.sim.scenario import ObstacleSpec, Scenario
from adaptarm.sim.scene import build_scene_spec, compile_scene, object_quat

FloatArray = npt.NDArray[np.float64]

_DIVERGENCE_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
)
_OBJECT_BIT, _ROBOT_BIT, _FLOOR_BIT, _OBSTACLE_BIT = 1, 2, 4, 8
#: Where an obstacle waits until it appears: far beside the cell, out of every camera's view.
HIDDEN_OFFSET = (100.0, 0.0, 0.0)  # [m]
#: Height above its resting height from which a held object counts as lifted [m].
LIFTED = 0.03
_DIVERGENCE_IDS = np.array([int(w) for w in _DIVERGENCE_WARNINGS])
#: An object slower than this [m/s] (and REST_ANGULAR_SPEED) is at rest, e.g. in a bin.
REST_SPEED = 0.01
#: Angular speed [rad/s] below which an object is at rest.
REST_ANGULAR_SPEED = 0.1
#: Velocity-loop gain [1/s] of the simulated pusher (see :class:`~adaptarm.sim.scenario.Push`).
PUSH_GAIN = 50.0
#: Physics steps with both pads on an object before it counts as held.
HOLD_STEPS = 20
#: Physics steps with no pad on a held object before it counts as lost.
LOSE_STEPS = 50
#: The rangefinder's reach [m]; farther (or nothing) reads as RANGE_MAX.
RANGE_MAX = 1.0
#: Zones of the palm's multizone distance sensor.
ZONE_COUNT = C.PALM_ZONES_PER_SIDE**2
#: Only geom group 0 (the cell and its objects) for the zones' rays: the robot's geoms are in
#: group 2.
_ZONE_GROUPS = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)


@dataclass(frozen=True)
class SensorReadings:
    """What the robot's sensors report at one instant (noise, bias and dropouts included).

    A dropped-out reading is NaN and its ``*_valid`` flag is False.

    Attributes:
        time: Simulation time [s].
        q: Arm joint positions (7) [rad].
        v: Arm joint velocities (7) [rad/s].
        tau: Arm joint torques applied by the actuators (7) [N m].
        gripper_width: Opening between the fingers [m].
        finger_forces: Normal force on the left and right pads (2) [N].
        wrist_force: Force of the hand on the flange, in the hand frame (3) [N].
        wrist_torque: Torque of the hand on the flange, in the hand frame (3) [N m].
        proximity: Distance along the approach axis to the nearest surface [m], RANGE_MAX if none.
        ft_valid: False when the wrist F/T reading dropped out.
        fingers_valid: False when the fingertip reading dropped out.
        proximity_valid: False when the rangefinder reading dropped out.
        zones: Distances [m] of the palm's multizone sensor along its zone rays
            (:func:`~adaptarm.models.robot.palm_zone_directions`), RANGE_MAX where nothing is
            in range; it sees past the robot's own body (the zones the fingers fill are masked
            in the part). Updated every ``PALM_ZONES_PERIOD`` and held in between.
        zones_time: Simulation time of the zones' latest update [s].
        zones_valid: False when the zones' reading dropped out (all NaN).
    """

    time: float
    q: FloatArray
    v: FloatArray
    tau: FloatArray
    gripper_width: float
    finger_forces: FloatArray
    wrist_force: FloatArray
    wrist_torque: FloatArray
    proximity: float
    ft_valid: bool = True
    fingers_valid: bool = True
    proximity_valid: bool = True
    zones: FloatArray = field(default_factory=lambda: np.full(ZONE_COUNT, RANGE_MAX))
    zones_time: float = 0.0
    zones_valid: bool = True


@dataclass
class ObjectState:
    """Ground truth and event flags of one scenario object (for grading, never for decisions).

    Attributes:
        name: Scenario object name.
        position: Centre of mass position [m].
        quat: Orientation (w, x, y, z).
        linear_speed: Speed [m/s].
        held: Both pads have touched it for HOLD_STEPS steps (and not left it for LOSE_STEPS).
        damaged: A robot geom once pressed it harder than its crush limit (the normal forces
            of all contact points between the object and that geom, summed).
        dropped: It left a squeezing hand (no pad on it for LOSE_STEPS steps while the last
            hand command was narrower than the fingers were when it came), or it reached the
            floor.
        peak_force: Largest normal force one robot geom has pressed it with [N].
        bin: Name of the bin it rests in, or None.
    """

    name: str
    position: FloatArray
    quat: FloatArray
    linear_speed: float
    held: bool
    damaged: bool
    dropped: bool
    peak_force: float
    bin: str | None


@dataclass
class _ObjectFlags:
    grip_steps: int = 0  # steps in a row with both pads on it
    free_steps: int = 0  # steps in a row with no pad on it, counted while held or gripped
    damaged: bool = False
    dropped: bool = False
    held: bool = False
    peak_force: float = 0.0
    pushes_done: int = 0
    pushing: bool = False
    push_integral: FloatArray = field(default_factory=lambda: np.zeros(2))


@dataclass
class WorldCounters:
    """Per-episode counts kept by the world.

    Attributes:
        steps: Physics steps taken.
        torque_saturations: Commands (calls of :meth:`World.step`) with a torque beyond τmax,
            clipped before they reached the actuators.
        crush_events: Times an object's crush limit was first exceeded.
        drop_events: Objects dropped.
        obstacle_contact_steps: Physics steps on which the robot touched an obstacle.
        events: The world's events (pushes, crushes, drops), each a dict with ``t`` [s] and
            ``event``.
    """

    steps: int = 0
    torque_saturations: int = 0
    crush_events: int = 0
    drop_events: int = 0
    obstacle_contact_steps: int = 0
    events: list[dict[str, object]] = field(default_factory=list)


class World:
    """A scenario's MuJoCo world with the Panda in it.

    Args:
        scenario: The validated scenario.
        seed: Seed of the world's random generator (object jitter, sensor noise).
        catalog: Object materials; defaults to the packaged catalog.
        robot_config: The robot's nominal joint parameters; the scenario's arm-wear disturbance
            scales them in the world (only), from ``wear_onset_episode`` on.
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        seed: int = 0,
        catalog: Catalog | None = None,
        robot_config: RobotConfig | None = None,
    ) -> None:
        self.scenario = scenario
        self.catalog = catalog or load_catalog()
        self.robot_config = robot_config or RobotConfig()
        self.limits = self.robot_config.limits
        spec = build_scene_spec(scenario, catalog=self.catalog, robot_config=self.robot_config)
        self.model, self.index = compile_scene(spec, scenario)
        self.data = mujoco.MjData(self.model)
        self.rng = np.random.default_rng(seed)
        # the zones' noise and dropouts draw from their own stream, which leaves every other
        # reading's draws as they were before the sensor existed
        self._zones_rng = np.random.default_rng([0 if seed is None else seed, 1])
        self._zone_dirs = palm_zone_directions()
        self._zone_site = self.model.site(C.RANGE_SITE).id
        self._zone_vec = np.zeros(3 * ZONE_COUNT)
        self._zone_geom = np.zeros(ZONE_COUNT, dtype=np.int32)
        self._zone_dist = np.zeros(ZONE_COUNT)
        self._zones = np.full(ZONE_COUNT, RANGE_MAX)
        self._zones.setflags(write=False)
        self._zones_valid = True
        self._zones_time = -math.inf
        self._nominal_damping = self.model.dof_damping.copy()
        self._nominal_frictionloss = self.model.dof_frictionloss.copy()
        self._nominal_gear = self.model.actuator_gear[:, 0].copy()

        m = self.model
        self._arm_qpos = np.array([m.joint(n).qposadr[0] for n in C.ARM_JOINTS])
        self._arm_dof = np.array([m.joint(n).dofadr[0] for n in C.ARM_JOINTS])
        self._arm_act = np.array([m.actuator(n).id for n in C.ARM_ACTUATORS])
        self._finger_qpos = np.array([m.joint(n).qposadr[0] for n in C.FINGER_JOINTS])
        self._grip_act = m.actuator(C.GRIPPER_ACTUATOR).id
        self._grip_tendon = m.tendon(C.GRIPPER_TENDON).id
        self._pad_geoms = (m.geom(C.LEFT_PAD_GEOM).id, m.geom(C.RIGHT_PAD_GEOM).id)
        robot_bodies = {m.body(n).id for n in C.LINKS}
        self._geom_is_robot = np.array([m.geom_bodyid[g] in robot_bodies for g in range(m.ngeom)])
        self._geom_object = np.full(m.ngeom, -1, dtype=np.int64)
        for k, g in enumerate(self.index.object_geoms):
            self._geom_object[g] = k
        # Contact classes: an object touching the robot or the floor is what the events need.
        self._geom_bits = np.zeros(m.ngeom, dtype=np.int64)
        self._geom_bits[self._geom_object >= 0] = _OBJECT_BIT
        self._geom_bits[self._geom_is_robot] = _ROBOT_BIT
        self._geom_bits[self.index.floor_geom] = _FLOOR_BIT
        self._geom_bits[list(self.index.obstacle_geoms)] = _OBSTACLE_BIT
        #: (spec, mocap id) of the obstacles that appear during an episode.
        self._appearing = [
            (o, int(m.body(f"{C.OBSTACLE_PREFIX}{o.name}").mocapid[0]))
            for o in scenario.obstacles
            if o.appears
        ]
        self._pending: list[tuple[ObstacleSpec, int]] = []
        #: Simulated time at which each appearing obstacle appeared this episode [s].
        self.appeared: dict[str, float] = {}
        self._lift_time: float | None = None  # first lift of an object this episode [s]
        self._appear_at: dict[str, float] = {}  # schedule_obstacle's times [s]
        self._touched_obstacle = False
        self._geom_bits_list = self._geom_bits.tolist()
        self._geom_object_list = self._geom_object.tolist()
        self._sensor_adr = {
            n: int(m.sensor(n).adr[0])
            for n in (
                C.SENSOR_FT_FORCE,
                C.SENSOR_FT_TORQUE,
                C.SENSOR_LEFT_TOUCH,
                C.SENSOR_RIGHT_TOUCH,
                C.SENSOR_RANGE,
                C.SENSOR_GRIPPER_WIDTH,
            )
        }
        self._crush_limits = np.array([o.crush_limit(self.catalog) for o in scenario.objects])
        self._hand = HandController()
        self._grip_cmd = GripperCommand.open()
        self._renderers: dict[tuple[int, int], Renderer] = {}
        self._flags: list[_ObjectFlags] = []
        self._any_held = False
        self._warning_counts = np.zeros(len(_DIVERGENCE_WARNINGS), dtype=np.int64)
        self._force_buf = np.zeros(6)
        self.counters = WorldCounters()
        self.episode = 0
        self.active_scenario = scenario
        self.reset()

    # ------------------------------------------------------------------ set-up
    @property
    def time(self) -> float:
        """Simulation time [s]."""
        return float(self.data.time)

    @property
    def timestep(self) -> float:
        """Physics timestep [s]."""
        return float(self.model.opt.timestep)

    def reset(
        self,
        *,
        seed: int | None = None,
        episode: int = 0,
        q: npt.ArrayLike | None = None,
        randomize: bool = True,
    ) -> None:
        """Start an episode: robot at ``q`` (default ready pose), hand open, objects placed.

        Args:
            seed: Re-seed the world's generator first (None keeps the stream going).
            episode: Episode index; arm wear applies from ``wear_onset_episode``.
            q: Arm joint positions (7) [rad]; default :data:`Q_READY`.
            randomize: Jitter object poses per the scenario's ``randomize`` section.
        """
        if seed is not None:
            self.rng = np.random.default_rng(seed)
            self._zones_rng = np.random.default_rng([seed, 1])
        self._zones_time = -math.inf
        self.episode = episode
        self._apply_wear(episode)
        mujoco.mj_resetData(self.model, self.data)  # also clears xfrc_applied
        q0 = Q_READY if q is None else np.asarray(q, dtype=np.float64)
        if q0.shape != (7,) or not np.isfinite(q0).all():
            raise SimulationError(f"initial arm configuration must be 7 finite numbers, got {q0}")
        self.data.qpos[self._arm_qpos] = q0
        self.data.qpos[self._finger_qpos] = 0.5 * self.limits.gripper_width_max
        scenario = self.scenario.randomized(self.rng) if randomize else self.scenario
        self.active_scenario = scenario
        for k, obj in enumerate(scenario.objects):
            adr = self.index.object_qpos[k]
            self.data.qpos[adr : adr + 3] = (obj.position[0], obj.position[1], obj.half_height())
            self.data.qpos[adr + 3 : adr + 7] = object_quat(obj)
        self._motions = [obj.motion() for obj in scenario.objects]
        self._pushed = any(self._motions)
        for spec, mocap in self._appearing:
            self.data.mocap_pos[mocap] = np.add(spec.position, HIDDEN_OFFSET)
        self._pending = list(self._appearing)
        self.appeared = {}
        self._appear_at = {}
        self._lift_time = None
        self._touched_obstacle = False
        mujoco.mj_forward(self.model, self.data)
        self._hand.reset(self._width())
        self._grip_cmd = GripperCommand.open()
        self._squeezing = False
        self._flags = [_ObjectFlags() for _ in scenario.objects]
        self._any_held = False
        self._warning_counts[:] = self.data.warning.number[_DIVERGENCE_IDS]
        self._warning_total = int(self._warning_counts.sum())
        self.counters = WorldCounters()

    def _apply_wear(self, episode: int) -> None:
        """Scale joint damping, friction and actuator gain per the scenario, from its onset."""
        dist = self.scenario.disturbances
        worn = episode >= dist.wear_onset_episode
        dof = self._arm_dof
        self.model.dof_damping[:] = self._nominal_damping
        self.model.dof_frictionloss[:] = self._nominal_frictionloss
        self.model.actuator_gear[:, 0] = self._nominal_gear
        if worn:
            self.model.dof_damping[dof] *= dist.joint_damping_scale
            self.model.dof_frictionloss[dof] *= dist.joint_friction_scale
            self.model.actuator_gear[self._arm_act, 0] *= dist.actuator_gain_scale

    # ------------------------------------------------------------------ stepping
    def step(self, tau: npt.ArrayLike, gripper: GripperCommand | None = None, n: int = 1) -> None:
        """Apply arm torques and a hand command, and advance the physics ``n`` steps.

        Args:
            tau: Commanded arm joint torques (7) [N m]. Values beyond ±τmax are clipped, as the
                drives would, and counted in ``counters.torque_saturations``.
            gripper: New hand command; None keeps the last one.
            n: Number of physics steps to take with this command.

        Raises:
            SimulationError: If ``tau`` is not 7 finite numbers (nothing is applied), or the
                physics diverged.
        """
        tau = np.asarray(tau, dtype=np.float64)
        if tau.shape != (7,) or not all_finite(tau):
            raise SimulationError(
                f"arm torque command must be 7 finite numbers, got {tau!r}; it was not applied",
                time=self.time,
                reason="nonfinite_command",
            )
        if gripper is not None and gripper != self._grip_cmd:
            gripper.validate(self.limits)
            # A command narrower than the fingers are now is a squeeze (until the next command).
            self._squeezing = gripper.width < self._width() - 0.001
            self._grip_cmd = gripper
        tau_max = self.limits.tau_max
        if (np.abs(tau) > tau_max).any():
            self.counters.torque_saturations += 1
            tau = np.clip(tau, -tau_max, tau_max)
        self.data.ctrl[self._arm_act] = tau
        for _ in range(n):
            if self._pending:
                self._appear()
            self._apply_pushes()
            width = self._width()
            rate = float(self.data.ten_velocity[self._grip_tendon])
            self.data.ctrl[self._grip_act] = self._hand.update(
                self._grip_cmd, width, rate, self.timestep
            )
            t_next = self.data.time + self.timestep
            mujoco.mj_step(self.model, self.data)
            self.counters.steps += 1
            self._check_divergence(t_next)
            self._update_contacts()

    def _width(self) -> float:
        return float(self.data.ten_length[self._grip_tendon])

    def schedule_obstacle(self, name: str, time: float) -> None:
        """Make an appearing obstacle appear at simulated ``time`` [s] instead (this episode).

        For tests and interactive use: put an obstacle in the way at a chosen moment.

        Raises:
            ConfigError: If ``name`` is not an obstacle still waiting to appear, or ``time`` is
                not finite.
        """
        waiting = [spec.name for spec, _ in self._pending]
        if name not in waiting:
            raise ConfigError(
                f"no obstacle {name!r} waiting to appear",
                field="name",
                value=name,
                allowed=", ".join(waiting) or "none waiting",
            )
        self._appear_at[name] = as_float(time, field="time")

    def _appear(self) -> None:
        """Move in the obstacles whose time (from the start, or from the first lift) has come."""
        t = self.time
        if self._lift_time is None and any(
            flags.held
            and self.data.qpos[self.index.object_qpos[k] + 2] > obj.half_height() + LIFTED
            for k, (flags, obj) in enumerate(
                zip(self._flags, self.active_scenario.objects, strict=True)
            )
        ):
            self._lift_time = t
        for item in list(self._pending):
            spec, mocap = item
            at = self._appear_at.get(spec.name)
            if at is None:
                if spec.appear_on_lift and self._lift_time is None:
                    continue
                start = self._lift_time if spec.appear_on_lift else 0.0
                at = (start or 0.0) + (spec.appear_time or 0.0)
            if t < at:
                continue
            self.data.mocap_pos[mocap] = spec.position
            self._pending.remove(item)
            self.appeared[spec.name] = t
            self._event("obstacle_appeared", obstacle=spec.name)

    def _apply_pushes(self) -> None:
        """Drive pushed objects at their push velocity; the pusher yields to the robot.

        The pusher is a force on the object's centre: sliding friction (μ m g, fed forward) plus
        a critically damped PI velocity loop, so the object slides at the push velocity like a
        pushed part.
        """
        if not self._pushed:
            return  # no object of this episode is ever pushed (nothing to drive or release)
        t = self.time
        g = -float(self.model.opt.gravity[2])
        for k, motion in enumerate(self._motions):
            flags = self._flags[k]
            body = self.index.object_bodies[k]
            while flags.pushes_done < len(motion) and motion[flags.pushes_done].end <= t:
                flags.pushes_done += 1
            active = flags.pushes_done < len(motion) and motion[flags.pushes_done].time <= t
            if not active or flags.held or flags.grip_steps:
                if flags.pushing:
                    self.data.xfrc_applied[body] = 0.0
                    flags.pushing = False
                continue
            push = motion[flags.pushes_done]
            if not flags.pushing:
                flags.pushing = True
                flags.push_integral = np.zeros(2)
                self._event(
                    "object_pushed",
                    object=self.index.object_names[k],
                    velocity=list(push.velocity),
                    duration=push.duration,
                )
            vadr = self.index.object_qvel[k]
            v_des = np.asarray(push.velocity)
            speed = float(np.hypot(*v_des))
            mass = float(self.model.body_mass[body])
            mu = float(self.model.geom_friction[self.index.object_geoms[k], 0])
            feedforward = mu * mass * g * v_des / speed if speed > 0 else 0.0
            error = v_des - self.data.qvel[vadr : vadr + 2]
            flags.push_integral = flags.push_integral + error * self.timestep
            force = feedforward + mass * (
                PUSH_GAIN * error + PUSH_GAIN**2 / 4.0 * flags.push_integral
            )
            self.data.xfrc_applied[body, :2] = force

    def _check_divergence(self, t: float) -> None:
        """Raise if MuJoCo flagged a diverged state in the step that should have reached ``t``.

        MuJoCo's own checks flag NaN as well as huge values in qpos, qvel and qacc (and then
        reset the state, its clock included), so the counters are the complete test, and the
        time of the divergence is the one the step was going to reach, not ``data.time``.
        """
        number = self.data.warning.number
        total = int(
            number[_DIVERGENCE_IDS[0]] + number[_DIVERGENCE_IDS[1]] + number[_DIVERGENCE_IDS[2]]
        )
        if total != self._warning_total:
            counts = number[_DIVERGENCE_IDS]
            bad = [
                w.name
                for w, c, c0 in zip(_DIVERGENCE_WARNINGS, counts, self._warning_counts, strict=True)
                if c > c0
            ]
            self._warning_counts[:] = counts
            self._warning_total = total
            reason = bad[0].removeprefix("mjWARN_").lower() if bad else "nonfinite_state"
            raise SimulationError(
                f"physics diverged at t = {t:.3f} s ({reason}); MuJoCo would have reset "
                "the state silently, so the episode stops here",
                time=t,
                reason=reason,
            )

    def _update_contacts(self) -> None:
        """Track per-object robot contact forces (crush), grasp state and drops.

        Runs after every physics step, so the common case (no object touches the robot or the
        floor, nothing held) returns after two array lookups.
        """
        d = self.data
        ncon = d.ncon
        touching: dict[int, list[int]] = {}
        touched = False
        geoms: list[list[int]] = []
        if ncon:
            # A plain loop: with ~20 contacts it is several times faster than numpy's overhead.
            bits, owner = self._geom_bits_list, self._geom_object_list
            geoms = d.contact.geom[:ncon].tolist()
            for i, (g1, g2) in enumerate(geoms):
                b = bits[g1] | bits[g2]
                if b == _ROBOT_BIT | _OBSTACLE_BIT:
                    touched = True
                if b > _OBJECT_BIT and b & _OBJECT_BIT:
                    k = owner[g1] if owner[g1] >= 0 else owner[g2]
                    touching.setdefault(k, []).append(i)
        if touched:
            self.counters.obstacle_contact_steps += 1
            if not self._touched_obstacle:
                self._event("robot_touched_obstacle")
        self._touched_obstacle = touched
        if not touching and not self._any_held:
            return
        closing = self._squeezing
        any_held = False
        pair_force: dict[int, float] = {}
        for k, flags in enumerate(self._flags):
            if not (flags.held or flags.grip_steps) and k not in touching:
                # Untouched and not in the hand: nothing below changes but its free count,
                # which is read only while it is held (and restarts when both pads are on it).
                continue
            pair_force.clear()
            pads = [False, False]
            on_floor = False
            for i in touching.get(k, ()):
                g1, g2 = geoms[i]
                other = g2 if self._geom_object[g1] == k else g1
                if other == self.index.floor_geom:
                    on_floor = True
                if not self._geom_is_robot[other]:
                    continue
                mujoco.mj_contactForce(self.model, d, i, self._force_buf)
                # A face-to-face contact is several contact points: sum them per robot geom.
                pair_force[other] = pair_force.get(other, 0.0) + abs(float(self._force_buf[0]))
                if other == self._pad_geoms[0]:
                    pads[0] = True
                elif other == self._pad_geoms[1]:
                    pads[1] = True
            force = max(pair_force.values(), default=0.0)
            flags.peak_force = max(flags.peak_force, force)
            if not flags.damaged and force > self._crush_limits[k]:
                flags.damaged = True
                self.counters.crush_events += 1
                self._event(
                    "object_crushed",
                    object=self.index.object_names[k],
                    force=force,
                    limit=float(self._crush_limits[k]),
                )
            # Hysteresis, so that contact flicker while the fingers settle is no event: held
            # after HOLD_STEPS steps with both pads on it, lost after LOSE_STEPS with neither.
            if pads[0] and pads[1]:
                flags.grip_steps += 1
                flags.free_steps = 0
            elif not (pads[0] or pads[1]):
                flags.free_steps += 1
                flags.grip_steps = 0
            if not flags.held and flags.grip_steps >= HOLD_STEPS:
                flags.held = True
            lost = flags.held and flags.free_steps >= LOSE_STEPS
            if lost:
                flags.held = False
            if not flags.dropped and ((lost and closing) or on_floor):
                flags.dropped = True
                self.counters.drop_events += 1
                self._event("object_dropped", object=self.index.object_names[k])
            any_held |= flags.held or flags.grip_steps > 0
        self._any_held = any_held

    def _event(self, kind: str, **fields: object) -> None:
        self.counters.events.append({"t": round(self.time, 4), "event": kind, **fields})

    # ------------------------------------------------------------------ sensors
    def sensors(self) -> SensorReadings:
        """The robot's sensor readings now, with the scenario's noise, bias and dropouts."""
        d, rng = self.data, self.rng
        noise = self.scenario.disturbances.sensors
        adr = self._sensor_adr
        q = d.qpos[self._arm_qpos]  # index arrays: each of these is a copy already
        v = d.qvel[self._arm_dof]
        tau = d.qfrc_actuator[self._arm_dof]
        fingers = np.array(
            [d.sensordata[adr[C.SENSOR_LEFT_TOUCH]], d.sensordata[adr[C.SENSOR_RIGHT_TOUCH]]]
        )
        f = d.sensordata[adr[C.SENSOR_FT_FORCE] : adr[C.SENSOR_FT_FORCE] + 3].copy()
        t = d.sensordata[adr[C.SENSOR_FT_TORQUE] : adr[C.SENSOR_FT_TORQUE] + 3].copy()
        rng_dist = float(d.sensordata[adr[C.SENSOR_RANGE]])
        proximity = RANGE_MAX if rng_dist < 0 or rng_dist > RANGE_MAX else rng_dist
        if noise.joint_position_std > 0:
            q += rng.normal(0.0, noise.joint_position_std, 7)
        if noise.joint_velocity_std > 0:
            v += rng.normal(0.0, noise.joint_velocity_std, 7)
        f += np.asarray(noise.ft_force_bias)
        if noise.ft_force_std > 0:
            f += rng.normal(0.0, noise.ft_force_std, 3)
        if noise.ft_torque_std > 0:
            t += rng.normal(0.0, noise.ft_torque_std, 3)
        if noise.fingertip_force_std > 0:
            fingers = np.maximum(fingers + rng.normal(0.0, noise.fingertip_force_std, 2), 0.0)
        if noise.range_std > 0:
            proximity = float(np.clip(proximity + rng.normal(0.0, noise.range_std), 0, RANGE_MAX))
        p = noise.dropout_probability
        ft_ok, fingers_ok, prox_ok = (bool(x) for x in rng.random(3) >= p) if p > 0 else (True,) * 3
        if not ft_ok:
            f[:] = np.nan
            t[:] = np.nan
        if not fingers_ok:
            fingers[:] = np.nan
        if not prox_ok:
            proximity = float("nan")
        if not self.time < self._zones_time + C.PALM_ZONES_PERIOD - 1e-9:
            self._update_zones()
        return SensorReadings(
            time=self.time,
            q=q,
            v=v,
            tau=tau,
            gripper_width=self._width(),
            finger_forces=fingers,
            wrist_force=f,
            wrist_torque=t,
            proximity=proximity,
            ft_valid=ft_ok,
            fingers_valid=fingers_ok,
            proximity_valid=prox_ok,
            zones=self._zones,  # read-only, and replaced (not changed) by each update
            zones_time=self._zones_time,
            zones_valid=self._zones_valid,
        )

    def _update_zones(self) -> None:
        """A new reading of the palm's zones: one ray per zone from the rangefinder's site."""
        d, noise = self.data, self.scenario.disturbances.sensors
        R = d.site_xmat[self._zone_site].reshape(3, 3)
        self._zone_vec[:] = (self._zone_dirs @ R.T).ravel()
        mujoco.mj_multiRay(
            self.model,
            d,
            d.site_xpos[self._zone_site],
            self._zone_vec,
            _ZONE_GROUPS,
            1,
            -1,
            self._zone_geom,
            self._zone_dist,
            None,
            ZONE_COUNT,
            RANGE_MAX,
        )
        zones = np.where(self._zone_geom < 0, RANGE_MAX, np.minimum(self._zone_dist, RANGE_MAX))
        rng = self._zones_rng
        if noise.range_std > 0:
            zones = np.clip(zones + rng.normal(0.0, noise.range_std, ZONE_COUNT), 0.0, RANGE_MAX)
        p = noise.dropout_probability
        self._zones_valid = not (p > 0 and rng.random() < p)
        if not self._zones_valid:
            zones = np.full(ZONE_COUNT, np.nan)
        zones.setflags(write=False)
        self._zones = zones
        self._zones_time = self.time

    # ------------------------------------------------------------------ cameras
    def _renderer(self, width: int, height: int) -> Renderer:
        key = (width, height)
        if key not in self._renderers:
            self._renderers[key] = Renderer(self.model, width, height)
        return self._renderers[key]

    def camera(self, name: str, width: int = 640, height: int = 480) -> CameraModel:
        """The camera model the robot believes: true intrinsics, extrinsics with the bias."""
        cam = camera_model(self.model, self.data, name, width, height)
        bias = np.asarray(self.scenario.disturbances.sensors.camera_position_bias)
        if np.any(bias):
            T = cam.T_world_cam.copy()
            T[:3, 3] += bias
            cam = CameraModel(name=cam.name, width=width, height=height, K=cam.K, T_world_cam=T)
        return cam

    def true_camera(self, name: str, width: int = 640, height: int = 480) -> CameraModel:
        """The camera's true model (for grading)."""
        return camera_model(self.model, self.data, name, width, height)

    def render(
        self,
        camera: str = C.OVERHEAD_CAMERA,
        width: int = 640,
        height: int = 480,
        *,
        rgb: bool = True,
    ) -> Frame:
        """Render an RGB-D frame as the robot's camera delivers it (noise included).

        ``rgb=False``: a depth-only frame (its ``rgb`` is None), a third of the rendering.
        """
        renderer = self._renderer(width, height)
        colour = renderer.rgb(self.data, camera) if rgb else None
        depth = renderer.depth(self.data, camera)
        noise = self.scenario.disturbances.sensors
        if noise.rgb_std > 0 and colour is not None:
            noisy = colour.astype(np.float32) + self.rng.normal(0.0, noise.rgb_std, colour.shape)
            colour = np.clip(noisy, 0, 255).astype(np.uint8)
        if noise.depth_std > 0:
            depth = depth + self.rng.normal(0.0, noise.depth_std, depth.shape).astype(np.float32)
        return Frame(
            time=self.time, rgb=colour, depth=depth, camera=self.camera(camera, width, height)
        )

    def segmentation(
        self, camera: str = C.OVERHEAD_CAMERA, width: int = 640, height: int = 480
    ) -> npt.NDArray[np.int32]:
        """Per-pixel object index (scenario order), −1 elsewhere. Ground truth, for grading."""
        geom_ids = self._renderer(width, height).segmentation(self.data, camera)
        out = np.full(geom_ids.shape, -1, dtype=np.int32)
        valid = geom_ids >= 0
        out[valid] = self._geom_object[geom_ids[valid]]
        return out

    # ------------------------------------------------------------------ truth
    def truth(self) -> list[ObjectState]:
        """Ground-truth state of every object (for grading and tests only)."""
        out = []
        for k, name in enumerate(self.index.object_names):
            body = self.index.object_bodies[k]
            vadr = self.index.object_qvel[k]
            flags = self._flags[k]
            out.append(
                ObjectState(
                    name=name,
                    position=self.data.xpos[body].copy(),
                    quat=self.data.xquat[body].copy(),
                    linear_speed=float(np.linalg.norm(self.data.qvel[vadr : vadr + 3])),
                    held=flags.held,
                    damaged=flags.damaged,
                    dropped=flags.dropped,
                    peak_force=flags.peak_force,
                    bin=self._bin_of(k),
                )
            )
        return out

    def _bin_of(self, k: int) -> str | None:
        """The bin whose inner volume holds object ``k``'s centre, if it rests there."""
        p = self.data.xpos[self.index.object_bodies[k]]
        vadr = self.index.object_qvel[k]
        qvel = self.data.qvel[vadr : vadr + 6]
        if np.linalg.norm(qvel[:3]) > REST_SPEED or np.linalg.norm(qvel[3:]) > REST_ANGULAR_SPEED:
            return None
        for b in self.scenario.bins:
            inner_x = 0.5 * b.size[0] - b.wall
            inner_y = 0.5 * b.size[1] - b.wall
            if (
                abs(p[0] - b.position[0]) <= inner_x
                and abs(p[1] - b.position[1]) <= inner_y
                and 0.0 < p[2] <= b.size[2]
            ):
                return b.name
        return None

    def tcp_pose(self) -> FloatArray:
        """True 4×4 pose of the TCP [m] (the robot knows it from its joint encoders too)."""
        site = self.model.site(C.TCP_SITE).id
        T = np.eye(4)
        T[:3, :3] = self.data.site_xmat[site].reshape(3, 3)
        T[:3, 3] = self.data.site_xpos[site]
        return T

    def close(self) -> None:
        """Release the renderers' OpenGL contexts."""
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
