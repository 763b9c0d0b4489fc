"""Fault injection: faults declared in a scenario's ``[[faults]]`` tables, scheduled in sim time.

A fault has a ``kind`` (:data:`FAULT_KINDS`), a ``start`` time [s] since the start of the
episode, a ``duration`` [s] and the parameters its kind takes (``magnitude``, ``probability``,
``ticks``, ``joint``, ``camera``; a parameter the kind does not take is an error, like an
unknown key)::

    [[faults]]
    kind = "camera_freeze"
    start = 2.0
    duration = 1.5
    camera = "overhead"

The faults are applied by two thin wrappers around the :class:`~adaptarm.sim.world.World`, both
driven by one :class:`FaultInjector`:

* :class:`SensorFaults` sits on the world (below the watchdog): camera frames dropped (no data:
  black and no depth), frozen (the last frame again) or blacked out, depth noise and holes,
  F/T and fingertip noise, bias, dropout (NaN) and stuck values, proximity dropout, encoder
  noise, observation delay and command delay (k physics steps), object slip (friction of the
  held object × ``magnitude``) and push, payload heavier than declared, an actuator's gain ×
  ``magnitude``, a joint that stops answering (its drive ignores commands and its brake holds
  it), and simulation divergence (a non-finite velocity in the state).
* :class:`CommandFaults` sits above the watchdog, where a controller bug would be: NaN or huge
  torque commands.

The controller's own faults (MPC solver failure or time-out, IK without a solution) are
installed on the controller objects by :meth:`FaultInjector.install_controller_faults` (duck
typed: this module imports nothing above ``sim``).

Every activation of a fault is an event ``fault_injected`` with its code (``F_<KIND>``); each
fault's end is ``fault_cleared`` with how many readings, frames or commands it corrupted.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt

from adaptarm._schema import as_float, as_int, as_str, set_field
from adaptarm.errors import ConfigError, NoSolutionFound
from adaptarm.models import constants as C

FloatArray = npt.NDArray[np.float64]

#: Longest fault [s]; the default duration lasts the whole of any episode.
MAX_DURATION = 3600.0


@dataclass(frozen=True)
class _Param:
    lo: float
    hi: float
    default: float
    unit: str


# Per kind, the parameters it takes with their ranges and defaults (None: takes none).
_MAG = "magnitude"
_P = "probability"
_T = "ticks"
_J = "joint"
_CAM = "camera"
_PROB = _Param(0.0, 1.0, 1.0, "")
_CAMERA_KINDS = ("camera_drop", "camera_freeze", "camera_black")
FAULT_KINDS: dict[str, dict[str, _Param]] = {
    "camera_drop": {_P: _PROB},
    "camera_freeze": {},
    "camera_black": {},
    "depth_noise": {_MAG: _Param(0.0, 0.5, 0.01, "m")},
    "depth_holes": {_MAG: _Param(0.0, 1.0, 0.2, "fraction of pixels")},
    "ft_noise": {_MAG: _Param(0.0, 100.0, 1.0, "N")},
    "ft_bias": {_MAG: _Param(-100.0, 100.0, 5.0, "N")},
    "ft_dropout": {_P: _PROB},
    "ft_stuck": {},
    "fingertip_noise": {_MAG: _Param(0.0, 100.0, 0.5, "N")},
    "fingertip_bias": {_MAG: _Param(-100.0, 100.0, 2.0, "N")},
    "fingertip_dropout": {_P: _PROB},
    "fingertip_stuck": {},
    "proximity_dropout": {_P: _PROB},
    "encoder_noise": {_MAG: _Param(0.0, 0.1, 1e-3, "rad")},
    "observation_delay": {_T: _Param(1, 100, 1, "physics steps")},
    "command_delay": {_T: _Param(1, 100, 1, "physics steps")},
    "object_slip": {_MAG: _Param(0.01, 1.0, 0.3, "× friction")},
    "object_push": {_MAG: _Param(0.0, 100.0, 5.0, "N")},
    "payload_heavy": {_MAG: _Param(1.0, 100.0, 2.0, "× mass")},
    "actuator_degraded": {_MAG: _Param(0.0, 1.5, 0.7, "× gain"), _J: _Param(-1, 6, -1, "")},
    "joint_unresponsive": {_J: _Param(0, 6, 3, "")},
    "mpc_failure": {_P: _PROB},
    "mpc_timeout": {_P: _PROB},
    "ik_failure": {},
    "command_nan": {},
    "command_huge": {_MAG: _Param(1e3, 1e12, 1e6, "N m")},
    "sim_divergence": {},
}
_CAMERA_PARAM = _CAM


def fault_code(kind: str) -> str:
    """The event code of a fault kind: ``"camera_drop"`` → ``"F_CAMERA_DROP"``."""
    return "F_" + kind.upper()


@dataclass(frozen=True, kw_only=True)
class FaultSpec:
    """One fault of a scenario, scheduled in simulated time.

    Attributes:
        kind: One of :data:`FAULT_KINDS`.
        start: Start [s] since the start of the episode, in [0, 3600].
        duration: How long it lasts [s], in (0, 3600] (the default: all episode).
        magnitude: The kind's size (noise std, bias, scale, force; see :data:`FAULT_KINDS`
            for the unit and range), or None for its default.
        probability: Chance per reading, frame or MPC solve, in [0, 1] (dropouts,
            ``mpc_failure``, ``mpc_timeout``), or None.
        ticks: Delay in physics steps, in [1, 100] (delays), or None.
        joint: Arm joint index 0…6 (``-1``: all, actuator faults), or None.
        camera: ``"overhead"`` or ``"wrist"`` (camera faults; None: both).
    """

    kind: str
    start: float = 0.0  # [s]
    duration: float = MAX_DURATION  # [s]
    magnitude: float | None = None
    probability: float | None = None
    ticks: int | None = None
    joint: int | None = None
    camera: str | None = None

    def __post_init__(self) -> None:
        kind = as_str(self.kind, field="kind", choices=list(FAULT_KINDS))
        set_field(self, "kind", kind)
        set_field(self, "start", as_float(self.start, field="start", lo=0.0, hi=MAX_DURATION))
        set_field(
            self,
            "duration",
            as_float(self.duration, field="duration", positive=True, hi=MAX_DURATION),
        )
        params = FAULT_KINDS[kind]
        takes = sorted(params) + ([_CAMERA_PARAM] if kind in _CAMERA_KINDS else [])
        for name in (_MAG, _P, _T, _J, _CAM):
            value = getattr(self, name)
            if value is None:
                continue
            if name not in takes:
                raise ConfigError(
                    f"a {kind} fault takes no {name}",
                    field=name,
                    value=value,
                    allowed=f"parameters of {kind}: {', '.join(takes) or 'none'}",
                )
            if name == _CAM:
                set_field(self, name, as_str(value, field=name, choices=list(C.CAMERAS)))
            elif name in (_T, _J):
                p = params[name]
                set_field(self, name, as_int(value, field=name, lo=int(p.lo), hi=int(p.hi)))
            else:
                p = params[name]
                set_field(self, name, as_float(value, field=name, lo=p.lo, hi=p.hi))

    @property
    def end(self) -> float:
        """End [s]."""
        return self.start + self.duration

    @property
    def code(self) -> str:
        """Event code (``F_<KIND>``)."""
        return fault_code(self.kind)

    def param(self, name: str) -> float:
        """A parameter's value, or its default for this kind."""
        value = getattr(self, name)
        if value is not None:
            return float(value)
        return float(FAULT_KINDS[self.kind][name].default)

    def active(self, t: float) -> bool:
        """Whether the fault is in force at time ``t`` [s]."""
        return self.start <= t < self.end

    def to_dict(self) -> dict[str, Any]:
        """A TOML-ready mapping (parameters left at their defaults are left out)."""
        data: dict[str, Any] = {"kind": self.kind, "start": self.start, "duration": self.duration}
        for name in (_MAG, _P, _T, _J, _CAM):
            if getattr(self, name) is not None:
                data[name] = getattr(self, name)
        return data


@dataclass
class _State:
    """Run-time state of one fault in one episode."""

    spec: FaultSpec
    on: bool = False
    hits: int = 0  # readings, frames, solves or commands it changed (model faults: 1)
    saved: Any = None  # what it replaced (restored at the end)


class FaultInjector:
    """The schedule of a scenario's faults and their events, for one world.

    Args:
        faults: The scenario's faults.
        rng: Random generator of the noise and dropouts (seed it per episode).
        on_event: Called with every event dict (``fault_injected``, ``fault_cleared``).
    """

    def __init__(
        self,
        faults: tuple[FaultSpec, ...],
        rng: np.random.Generator | None = None,
        on_event: Callable[[dict[str, Any]], None] | None = None,
    ) -> None:
        self.faults = tuple(faults)
        self.rng = rng or np.random.default_rng(0)
        self.on_event = on_event
        self.episode = 0
        self.time = 0.0
        self._states = [_State(f) for f in self.faults]
        #: Injections per kind over the run (activations).
        self.counts: dict[str, int] = {}

    def reset(self, episode: int, seed: int) -> None:
        """Start an episode: every fault off, a fresh noise stream."""
        self.episode = episode
        self.rng = np.random.default_rng([seed, 0xFA17])
        self._states = [_State(f) for f in self.faults]
        self.time = 0.0

    def _emit(self, event: str, **fields: Any) -> None:
        if self.on_event is not None:
            self.on_event(
                {"t": round(self.time, 4), "episode": self.episode, "event": event, **fields}
            )

    def update(
        self, t: float, on_start: Callable[[_State], None], on_end: Callable[[_State], None]
    ) -> None:
        """Switch faults on and off at time ``t`` [s], calling the hooks and emitting events."""
        self.time = t
        for st in self._states:
            active = st.spec.active(t)
            if active and not st.on:
                st.on = True
                self.counts[st.spec.kind] = self.counts.get(st.spec.kind, 0) + 1
                on_start(st)
                self._emit(
                    "fault_injected", code=st.spec.code, kind=st.spec.kind, **_params(st.spec)
                )
            elif st.on and not active:
                st.on = False
                on_end(st)
                self._emit("fault_cleared", code=st.spec.code, kind=st.spec.kind, hits=st.hits)

    def finish(self, on_end: Callable[[_State], None]) -> None:
        """End of the episode: every fault still on is cleared."""
        for st in self._states:
            if st.on:
                st.on = False
                on_end(st)
                self._emit(
                    "fault_cleared",
                    code=st.spec.code,
                    kind=st.spec.kind,
                    hits=st.hits,
                    at="episode_end",
                )

    def active(self, kind: str) -> _State | None:
        """The state of the first fault of ``kind`` in force now, or None."""
        for st in self._states:
            if st.on and st.spec.kind == kind:
                return st
        return None

    def install_controller_faults(self, arm: Any, ik: Any, clock: Callable[[], float]) -> None:
        """Make the controller's MPC and IK fail while their faults are in force.

        The MPC's QP call (``arm.mpc._solve_qp``) reports failure (``mpc_failure``) or a
        missed deadline (``mpc_timeout``: the answer came too late to be used); with a
        ``probability`` below 1, each solve while the fault is in force fails with that chance.
        The MPC then falls back as it does for a real failure (last plan, then hold).
        ``ik.solve`` raises :class:`~adaptarm.errors.NoSolutionFound` while ``ik_failure`` is
        in force.

        Args:
            arm: The :class:`~adaptarm.controller.arm.ArmController`.
            ik: The :class:`~adaptarm.controller.ik.IkSolver`.
            clock: Returns the simulation time [s].
        """
        kinds = {f.kind for f in self.faults}
        mpc = arm.mpc
        if kinds & {"mpc_failure", "mpc_timeout"}:
            solve_qp = mpc._solve_qp

            def failing_qp() -> tuple[FloatArray, dict[str, Any]]:
                self.time = clock()
                w, stats = solve_qp()
                for kind, status in (
                    ("mpc_failure", "injected_failure"),
                    ("mpc_timeout", "timeout"),
                ):
                    st = self.active(kind)
                    if st is None:
                        continue
                    # each solve in force fails with the fault's probability (no draw at the
                    # default 1.0: the noise stream stays as it was)
                    p = st.spec.param(_P)
                    if p < 1.0 and self.rng.random() >= p:
                        continue
                    st.hits += 1
                    return w, {**stats, "success": False, "return_status": status}
                return w, stats

            mpc._solve_qp = failing_qp
        if "ik_failure" in kinds:
            solve = ik.solve

            def failing_ik(*args: Any, **kwargs: Any) -> Any:
                st = self.active("ik_failure")
                if st is not None:
                    st.hits += 1
                    raise NoSolutionFound("IK: no solution (injected fault)", status="injected")
                return solve(*args, **kwargs)

            ik.solve = failing_ik


def _params(spec: FaultSpec) -> dict[str, Any]:
    out = spec.to_dict()
    out.pop("kind")
    return out


class SensorFaults:
    """The world as the robot's drivers see it, with the sensor and actuator faults applied.

    Proxies every attribute of the world it wraps; overrides :meth:`reset`, :meth:`step`,
    :meth:`sensors` and :meth:`render`.

    Args:
        world: The :class:`~adaptarm.sim.world.World`.
        injector: The fault schedule.
    """

    def __init__(self, world: Any, injector: FaultInjector) -> None:
        self.world = world
        self.injector = injector
        self._frames: dict[tuple[str, bool], Any] = {}  # last frame per camera and kind
        self._readings: deque[Any] = deque(maxlen=101)
        self._commands: deque[FloatArray] = deque(maxlen=101)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.world, name)

    @property
    def time(self) -> float:
        """Simulation time [s] (forwarded without ``__getattr__``: it is read every step)."""
        return float(self.world.time)

    # ------------------------------------------------------------------ schedule
    def reset(self, *, seed: int | None = None, episode: int = 0, **kwargs: Any) -> None:
        """Reset the world, then the schedule (every fault off)."""
        self.injector.finish(self._end)
        self.world.reset(seed=seed, episode=episode, **kwargs)
        self.injector.reset(episode, 0 if seed is None else seed)
        self._frames.clear()
        self._readings.clear()
        self._commands.clear()
        self._update()

    def finish(self) -> None:
        """End of the episode: clear the faults still in force (their events say so)."""
        self.injector.finish(self._end)

    def _update(self) -> None:
        self.injector.update(self.world.time, self._start, self._end)

    def _start(self, st: _State) -> None:
        w, spec = self.world, st.spec
        m = w.model
        if spec.kind == "payload_heavy":
            bodies = list(w.index.object_bodies)
            st.saved = (m.body_mass[bodies].copy(), m.body_inertia[bodies].copy())
            m.body_mass[bodies] *= spec.param(_MAG)
            m.body_inertia[bodies] *= spec.param(_MAG)
            mujoco.mj_setConst(m, mujoco.MjData(m))  # the solver's derived masses (scratch data)
            st.hits += 1
        elif spec.kind == "actuator_degraded":
            acts = _joints(w._arm_act, spec)
            st.saved = (acts, m.actuator_gear[acts, 0].copy())
            m.actuator_gear[acts, 0] *= spec.param(_MAG)
            st.hits += 1
        elif spec.kind == "joint_unresponsive":
            j = int(spec.param(_J))
            dof, act = int(w._arm_dof[j]), int(w._arm_act[j])
            st.saved = (dof, act, float(m.dof_damping[dof]), float(m.actuator_gear[act, 0]))
            # The drive ignores its commands and its brake holds the joint.
            m.dof_damping[dof] = 1e4
            m.actuator_gear[act, 0] = 0.0
            st.hits += 1
        elif spec.kind == "object_slip":
            geoms = list(w.index.object_geoms)
            st.saved = (geoms, m.geom_friction[geoms].copy())
        elif spec.kind == "sim_divergence":
            w.data.qvel[w._arm_dof[0]] = math.inf
            st.hits += 1

    def _end(self, st: _State) -> None:
        w, spec = self.world, st.spec
        m = w.model
        if st.saved is None:
            return
        if spec.kind == "payload_heavy":
            bodies = list(w.index.object_bodies)
            m.body_mass[bodies], m.body_inertia[bodies] = st.saved
            mujoco.mj_setConst(m, mujoco.MjData(m))
        elif spec.kind == "actuator_degraded":
            acts, gear = st.saved
            m.actuator_gear[acts, 0] = gear
        elif spec.kind == "joint_unresponsive":
            dof, act, damping, gear = st.saved
            m.dof_damping[dof] = damping
            m.actuator_gear[act, 0] = gear
        elif spec.kind == "object_slip":
            geoms, friction = st.saved
            m.geom_friction[geoms] = friction
        st.saved = None

    # ------------------------------------------------------------------ actuators and world
    def step(self, tau: npt.ArrayLike, gripper: Any = None, n: int = 1) -> None:
        """Step the world ``n`` physics steps with the command (delayed if a fault says so)."""
        inj, w = self.injector, self.world
        tau = np.asarray(tau, dtype=np.float64)
        for i in range(n):
            self._update()
            command = tau
            delay = inj.active("command_delay")
            self._commands.append(tau)
            if delay is not None:
                k = int(delay.spec.param(_T))
                command = self._commands[max(len(self._commands) - 1 - k, 0)]
                delay.hits += 1
            self._held_object_faults()
            w.step(command, gripper if i == 0 else None, 1)
            if inj.active("observation_delay") is not None:
                self._readings.append(w.sensors())

    def _held_object_faults(self) -> None:
        inj, w = self.injector, self.world
        slip, push = inj.active("object_slip"), inj.active("object_push")
        if slip is None and push is None:
            return
        for k, flags in enumerate(w._flags):
            body = w.index.object_bodies[k]
            if slip is not None and slip.saved is not None:
                geoms, friction = slip.saved
                g = geoms[k]
                scale = slip.spec.param(_MAG) if flags.held else 1.0
                w.model.geom_friction[g] = friction[k] * scale
                slip.hits += int(flags.held)
            # Sideways, in the world's +y: someone bumps the carried object, only while a pad
            # touches it. `held` outlasts the pads by LOSE_STEPS (the grader's hysteresis): a
            # push through that window threw a released 10 g foam ball at 200 m/s² into the
            # bin's wall and wedged it under the palm (14 N against its 8 N limit).
            if push is not None and flags.held and flags.free_steps == 0:
                w.data.xfrc_applied[body, 1] = push.spec.param(_MAG)
                push.hits += 1
            elif push is not None:
                w.data.xfrc_applied[body, 1] = 0.0

    # ------------------------------------------------------------------ sensors
    def sensors(self) -> Any:
        """The sensor readings with the sensor faults in force applied."""
        inj, w = self.injector, self.world
        self._update()
        s = w.sensors()
        delay = inj.active("observation_delay")
        if delay is not None and self._readings:
            k = int(delay.spec.param(_T))
            s = self._readings[max(len(self._readings) - 1 - k, 0)]
            delay.hits += 1
        rng = inj.rng
        changes: dict[str, Any] = {}
        st = inj.active("encoder_noise")
        if st is not None:
            changes["q"] = s.q + rng.normal(0.0, st.spec.param(_MAG), 7)
            st.hits += 1
        f, tq = s.wrist_force, s.wrist_torque
        st = inj.active("ft_noise")
        if st is not None:
            f = f + rng.normal(0.0, st.spec.param(_MAG), 3)
            tq = tq + rng.normal(0.0, 0.05 * st.spec.param(_MAG), 3)
            st.hits += 1
        st = inj.active("ft_bias")
        if st is not None:
            f = f + np.array([0.0, 0.0, st.spec.param(_MAG)])
            st.hits += 1
        st = inj.active("ft_stuck")
        if st is not None:
            if st.saved is None:
                st.saved = (f.copy(), tq.copy())
            f, tq = (x.copy() for x in st.saved)
            st.hits += 1
        st = inj.active("ft_dropout")
        if st is not None and rng.random() < st.spec.param(_P):
            f, tq = np.full(3, np.nan), np.full(3, np.nan)
            st.hits += 1
        fingers = s.finger_forces
        st = inj.active("fingertip_noise")
        if st is not None:
            fingers = np.maximum(fingers + rng.normal(0.0, st.spec.param(_MAG), 2), 0.0)
            st.hits += 1
        st = inj.active("fingertip_bias")
        if st is not None:
            fingers = np.maximum(fingers + st.spec.param(_MAG), 0.0)
            st.hits += 1
        st = inj.active("fingertip_stuck")
        if st is not None:
            if st.saved is None:
                st.saved = fingers.copy()
            fingers = st.saved.copy()
            st.hits += 1
        st = inj.active("fingertip_dropout")
        if st is not None and rng.random() < st.spec.param(_P):
            fingers = np.full(2, np.nan)
            st.hits += 1
        proximity = s.proximity
        st = inj.active("proximity_dropout")
        if st is not None and rng.random() < st.spec.param(_P):
            # the palm's rangefinder and its multizone sensor are one part: both drop out
            proximity = math.nan
            changes["zones"] = np.full_like(s.zones, np.nan)
            st.hits += 1
        if f is not s.wrist_force or tq is not s.wrist_torque:
            changes["wrist_force"], changes["wrist_torque"] = f, tq
        if fingers is not s.finger_forces:
            changes["finger_forces"] = fingers
        if proximity is not s.proximity:
            changes["proximity"] = proximity
        return replace(s, **changes) if changes else s

    def render(
        self,
        camera: str = C.OVERHEAD_CAMERA,
        width: int = 640,
        height: int = 480,
        *,
        rgb: bool = True,
    ) -> Any:
        """A camera frame with the camera faults in force applied (``rgb``: see World.render)."""
        inj = self.injector
        self._update()
        frame = self.world.render(camera, width, height, rgb=rgb)
        st = inj.active("camera_freeze")
        if st is not None and _camera_hit(st, camera) and (camera, rgb) in self._frames:
            st.hits += 1
            return self._frames[camera, rgb]  # a frozen stream repeats its last frame
        st = inj.active("camera_drop")
        if st is not None and _camera_hit(st, camera) and inj.rng.random() < st.spec.param(_P):
            st.hits += 1
            # Nothing arrived: the driver hands over an empty (black, depthless) frame.
            black = None if frame.rgb is None else np.zeros_like(frame.rgb)
            return replace(frame, rgb=black, depth=np.full_like(frame.depth, np.nan))
        st = inj.active("camera_black")
        if st is not None and _camera_hit(st, camera):
            st.hits += 1
            return frame if frame.rgb is None else replace(frame, rgb=np.zeros_like(frame.rgb))
        depth = frame.depth
        st = inj.active("depth_noise")
        if st is not None:
            noise = inj.rng.normal(0.0, st.spec.param(_MAG), depth.shape).astype(np.float32)
            depth = depth + noise
            st.hits += 1
        st = inj.active("depth_holes")
        if st is not None:
            depth = depth.copy()
            depth[inj.rng.random(depth.shape) < st.spec.param(_MAG)] = np.nan
            st.hits += 1
        if depth is not frame.depth:
            frame = replace(frame, depth=depth)
        self._frames[camera, rgb] = frame
        return frame


def _camera_hit(st: _State, camera: str) -> bool:
    return st.spec.camera is None or st.spec.camera == camera


def _joints(arm_act: Any, spec: FaultSpec) -> list[int]:
    j = int(spec.param(_J))
    return [int(a) for a in arm_act] if j < 0 else [int(arm_act[j])]


class CommandFaults:
    """The robot as the controller drives it, with NaN or huge values put into its commands.

    Sits between the supervisor and the watchdog (where a controller bug would put them), and
    proxies everything else to the object it wraps.

    Args:
        io: What the supervisor would drive otherwise (the watchdog's guarded robot).
        injector: The fault schedule.
    """

    def __init__(self, io: Any, injector: FaultInjector) -> None:
        self.io = io
        self.injector = injector

    def __getattr__(self, name: str) -> Any:
        return getattr(self.io, name)

    @property
    def time(self) -> float:
        """Simulation time [s] (forwarded without ``__getattr__``: it is read every step)."""
        return float(self.io.time)

    def step(self, tau: npt.ArrayLike, gripper: Any = None, n: int = 1) -> None:
        """Pass the command on, corrupted while a command fault is in force."""
        inj = self.injector
        inj.time = float(self.io.time)
        command = np.asarray(tau, dtype=np.float64)
        st = inj.active("command_nan")
        if st is not None:
            command = command.copy()
            command[int(inj.rng.integers(7))] = math.nan
            st.hits += 1
        st = inj.active("command_huge")
        if st is not None:
            command = command.copy()
            command[int(inj.rng.integers(7))] = st.spec.param(_MAG)
            st.hits += 1
        self.io.step(command, gripper, n)
