"""Watchdogs: freshness and sanity checks on every sensor stream, the commands and the loop.

:class:`Watchdog` sits between the supervisor and the robot (:class:`GuardedRobot`) and between
the supervisor and perception (:class:`GuardedPerception`). What it checks, and what it does:

========================  ===================================  =================================
stream                    check (detection code)               response
========================  ===================================  =================================
camera frame              no data: black and no depth          ask for a fresh frame; then the
                          (``W_FRAME_DROPPED``); time stamp    last good frame of that camera if
                          not advancing, or the same pixels    younger than ``frame_max_age``;
                          while the arm moved                  then a frame of the other camera;
                          (``W_FRAME_FROZEN``); mean colour    else perception reports the scene
                          near zero (``W_FRAME_BLACK``)        not perceivable (the supervisor
                                                               re-perceives, then reports)
depth image               isolated holes (NaN pixels with      each hole filled with the median
                          ≥ 5 of 8 neighbours seen) on more    of its neighbours (a depth
                          than ``hole_fraction`` of the frame  driver's hole filter); large
                          (``W_DEPTH_HOLES``)                  unseen regions stay NaN
joint encoders            non-finite (``W_JOINTS_NONFINITE``)  last good reading; persistent:
                                                               safe stop
wrist F/T, fingertips     non-finite, out of range, or the     the reading is marked invalid
                          same value while the arm moves       (``ft_valid``/``fingers_valid``
                          (``W_FT_*``, ``W_FINGERS_*``)        False): the supervisor skips
                                                               weighing / trusts the width
fingertips                no force while the hand squeezes     invalid for the rest of the
                          something (width steady above 3 mm   episode: the width decides
                          for ``squeeze_time``)
                          (``W_FINGERS_IMPLAUSIBLE``)
proximity, palm zones     non-finite (``W_PROXIMITY_*``)       marked invalid
torque command            non-finite or beyond 2 τmax          the last good command for this
                          (``W_COMMAND_INVALID``)              tick; persistent: safe stop
joint tracking            reference − measured > limit for     safe stop
                          ``tracking_time`` (``W_TRACKING``)
actuator gains            the arm controller's fitted gain     the arm controller compensates
                          (measured on commanded torque) off   the gain; below ``gain_stop``
                          nominal by > ``gain_tolerance``      for ``gain_time``: safe stop
                          (``W_ACTUATOR_GAIN``)                (``W_ACTUATOR_FAILED``)
torque saturation         the command clipped to τmax for      safe stop
                          ``saturation_time``
                          (``W_TORQUE_SATURATED``)
joint limits              the arm controller's limit brake     the brake itself (damping on the
                          acting: a joint could no longer      excess speed, a spring past its
                          stop inside its limit                stop point); reported
                          (``W_LIMIT_BRAKE``)
MPC                       holding after repeated failures for  safe stop
                          ``mpc_hold_time`` (``W_MPC_HOLD``)
IK                        a solver failure (any status but     retried ``ik_retries`` times from
                          ``"unreachable"``: a failed QP, a    other seeds; then safe stop. An
                          singular projector)                  ``"unreachable"`` verdict is
                          (``W_IK_FAILED``)                    passed on (the object's reach)
control-loop deadline     an MPC solve longer than the tick    counted (``deadline_misses``)
                          (``W_DEADLINE``)
========================  ===================================  =================================

A safe stop (:class:`~adaptarm.errors.SafeStop`, then :meth:`Watchdog.safe_hold`) holds the arm
at its measured position with zero velocity and leaves the hand as it is: a held object is
never let go over the floor. Every detection is an event ``fault_detected`` with its code (once
per onset: a fault that flickers is one onset), every return to health ``recovered`` (once the
stream has stayed healthy for 0.1 s, counting the onsets folded into it as ``repeats``), every
safe stop ``safe_stop``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from adaptarm._schema import all_finite, as_float, as_int
from adaptarm.errors import NoSolutionFound, SafeStop, SimulationError
from adaptarm.models.constants import CAMERAS

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class WatchdogConfig:
    """Thresholds of the watchdogs.

    Attributes:
        black_level: Mean colour [0-255] below which a frame is black.
        frame_max_age: Oldest last-good frame reused instead of a bad one [s]; it is reused
            only while no joint has moved more than ``frozen_motion`` since it was taken.
        frame_retries: Fresh frames asked for before falling back.
        frozen_motion: Joint motion [rad] between two identical wrist frames that shows the
            camera is frozen.
        stuck_readings: Identical consecutive F/T or fingertip readings, while the joints move,
            after which the sensor counts as stuck.
        force_max: Largest plausible wrist force [N] (the sensor's range).
        finger_force_max: Largest plausible fingertip force [N].
        max_bad_commands: Consecutive invalid commands before a safe stop.
        max_bad_joint_readings: Consecutive non-finite encoder readings before a safe stop.
        tracking_error: Joint reference − measured [rad] that counts as not answering.
        tracking_time: How long that error must last before a safe stop [s].
        mpc_hold_time: How long the MPC may hold (after repeated solver failures) before a safe
            stop [s].
        hold_time: How long a safe stop holds the arm before the episode ends [s].
        gain_tolerance: Deviation of an estimated actuator gain from 1 that is reported when it
            lasts ``gain_time`` [-].
        gain_stop: Estimated actuator gain below which a joint counts as failed [-] (the
            compensation would need more than 1/gain_stop of the nominal torque).
        gain_time: How long a gain must stay off by ``gain_tolerance`` before it is reported,
            and below ``gain_stop`` before a safe stop [s].
        saturation_time: How long the torque command may stay clipped to τmax before a safe
            stop [s].
        ik_retries: IK solves retried from other seeds after a solver failure, before a safe
            stop.
        hole_fraction: Share of a depth image's pixels that are isolated holes (NaN with at
            least 5 of their 8 neighbours seen) above which the holes are filled [-], in (0, 1).
        squeeze_time: How long the hand may squeeze an object (its width steady above 3 mm
            while commanded narrower) with both fingertips reading under a tenth of the
            commanded force before the fingertip sensors count as implausible [s].
    """

    black_level: float = 3.0
    frame_max_age: float = 0.5  # [s]
    frame_retries: int = 1
    frozen_motion: float = 0.01  # [rad]
    stuck_readings: int = 50
    force_max: float = 300.0  # [N]
    finger_force_max: float = 300.0  # [N]
    max_bad_commands: int = 20
    max_bad_joint_readings: int = 20
    tracking_error: float = 0.15  # [rad]
    tracking_time: float = 0.3  # [s]
    mpc_hold_time: float = 1.0  # [s]
    hold_time: float = 0.5  # [s]
    gain_tolerance: float = 0.15
    gain_stop: float = 0.5
    gain_time: float = 0.1  # [s]
    saturation_time: float = 0.25  # [s]
    ik_retries: int = 2
    squeeze_time: float = 0.2  # [s]
    hole_fraction: float = 0.005

    def __post_init__(self) -> None:
        for name in (
            "black_level",
            "frame_max_age",
            "frozen_motion",
            "force_max",
            "finger_force_max",
            "tracking_error",
            "tracking_time",
            "mpc_hold_time",
            "hold_time",
            "gain_tolerance",
            "gain_stop",
            "gain_time",
            "saturation_time",
            "squeeze_time",
            "hole_fraction",
        ):
            as_float(getattr(self, name), field=name, positive=True)
        for name in (
            "frame_retries",
            "stuck_readings",
            "max_bad_commands",
            "max_bad_joint_readings",
            "ik_retries",
        ):
            as_int(getattr(self, name), field=name, lo=0)


#: A stream that fails again within this time [s] of recovering is the same fault still; a
#: recovery is reported once the stream has stayed healthy this long (or at the episode's end).
_DEBOUNCE = 0.1


def _joint_motion(q: npt.ArrayLike, q_then: FloatArray) -> float:
    """The largest joint motion [rad] from ``q_then`` to ``q``."""
    return float(np.max(np.abs(np.asarray(q) - q_then)))


@dataclass
class _Stream:
    """Health of one stream: the detection in force, and counts."""

    code: str | None = None
    detections: int = 0
    last_value: Any = None
    last_q: Any = None
    same: int = 0
    pending: float | None = None  # [s] of a recovery not yet reported (the debounce)
    last_code: str | None = None  # what it recovered from
    repeats: int = 0  # onsets of the same fault folded into the reported one


@dataclass
class WatchdogCounters:
    """What the watchdogs saw in one episode.

    Attributes:
        detections: Onsets per detection code.
        recoveries: Returns to health (a fallback that worked, a stream healthy again).
        bad_frames: Frames rejected.
        frame_fallbacks: Bad frames replaced by a fresh or the last good frame.
        commands_replaced: Invalid commands replaced by the last good one.
        deadline_misses: MPC solves longer than the tick.
        safe_stops: Safe stops.
    """

    detections: dict[str, int] = field(default_factory=dict)
    recoveries: int = 0
    bad_frames: int = 0
    frame_fallbacks: int = 0
    commands_replaced: int = 0
    deadline_misses: int = 0
    safe_stops: int = 0


class Watchdog:
    """Freshness and sanity checks of the robot's streams, with their fallbacks.

    Args:
        tau_max: The joints' torque limits (7) [N m].
        config: Thresholds.
        on_event: Called with every event dict.
        clock: Returns the simulation time [s] (for event time stamps).
    """

    def __init__(
        self,
        tau_max: npt.ArrayLike,
        config: WatchdogConfig | None = None,
        on_event: Callable[[dict[str, Any]], None] | None = None,
        clock: Callable[[], float] | None = None,
    ) -> None:
        self.config = config or WatchdogConfig()
        self.tau_max = np.asarray(tau_max, dtype=np.float64)
        self._command_max = 2.0 * self.tau_max  # a larger command is implausible
        self.on_event = on_event
        self.clock = clock or (lambda: 0.0)
        self.arm: Any = None
        self.episode = 0
        self.reset(0)

    def reset(self, episode: int) -> None:
        """Start an episode: every stream healthy, nothing remembered."""
        self.episode = episode
        self.counters = WatchdogCounters()
        self._streams: dict[str, _Stream] = {}
        self._good_frames: dict[str, Any] = {}
        self._bad: dict[int, tuple[Any, str]] = {}
        self._last_tau: FloatArray = np.zeros(7)
        self._bad_commands = 0
        self._bad_joints = 0
        self._last_s: Any = None
        self._tracking_since: float | None = None
        self._hold_since: float | None = None
        self._ticks_seen = 0
        self._weak_since: float | None = None
        self._gain_off_since: float | None = None
        self._saturated_since: float | None = None
        #: The last hand command sent (the fingertip plausibility check reads it).
        self.gripper: Any = None
        self._squeeze: tuple[float, float] | None = None  # (since [s], width [m])
        self._fingers_distrusted = False
        self._zones_checked: tuple[Any, bool] = (None, True)  # (the reading, its verdict)

    def bind(self, arm: Any) -> None:
        """Watch this :class:`~adaptarm.controller.arm.ArmController` (tracking, MPC, deadline)."""
        self.arm = arm

    # ------------------------------------------------------------------ events
    def _emit(self, event: str, **fields: Any) -> None:
        if self.on_event is not None:
            self.on_event(
                {"t": round(self.clock(), 4), "episode": self.episode, "event": event, **fields}
            )

    def _flag(self, stream: str, code: str | None, **detail: Any) -> None:
        """Set a stream's health; an onset or a recovery is an event.

        A fault that flickers (a dropout: bad, good, bad again within ``_DEBOUNCE``) is one
        onset and, once the stream stays healthy for ``_DEBOUNCE``, one recovery that counts the
        repeats; before this, each good reading between two bad ones logged a recovery of an
        onset never reported (a 50 % F/T dropout: 16 000 ``recovered`` lines an episode, for one
        ``fault_detected``).
        """
        st = self._streams.get(stream)  # not setdefault: a _Stream per call, 7 calls a step
        if st is None:
            st = self._streams[stream] = _Stream()
        if code == st.code:
            if code is None and st.pending is not None and self.clock() - st.pending >= _DEBOUNCE:
                self._report_recovery(stream, st)
            return
        now = self.clock()
        if code is None:  # healthy again: reported when it has stayed so for _DEBOUNCE
            st.pending, st.last_code, st.code = now, st.code, None
            return
        if st.pending is not None:
            if st.last_code == code and now - st.pending < _DEBOUNCE:
                st.pending, st.code = None, code  # the same fault still: no new onset
                st.repeats += 1
                return
            self._report_recovery(stream, st)  # the stream was healthy between the two
        st.detections += 1
        self.counters.detections[code] = self.counters.detections.get(code, 0) + 1
        self._emit("fault_detected", code=code, stream=stream, **detail)
        st.code = code

    def _report_recovery(self, stream: str, st: _Stream) -> None:
        assert st.pending is not None
        self.counters.recoveries += 1
        extra = {"repeats": st.repeats} if st.repeats else {}
        self._emit(
            "recovered", code=st.last_code, stream=stream, since=round(st.pending, 4), **extra
        )
        st.pending, st.repeats = None, 0

    def finish(self) -> None:
        """End an episode: report the recoveries whose debounce ran out unseen.

        A stream flagged seldom (IK, a camera) may have been healthy for longer than the
        debounce without another check; one healthy for less (a dropout still flickering at the
        end) has not recovered.
        """
        now = self.clock()
        for stream, st in self._streams.items():
            if st.pending is not None and now - st.pending >= _DEBOUNCE:
                self._report_recovery(stream, st)

    def _stop(self, code: str, message: str) -> SafeStop:
        return SafeStop(code, message, time=self.clock())

    # ------------------------------------------------------------------ sensors
    def check_sensors(self, s: Any) -> Any:
        """The readings with every implausible value marked invalid (or replaced).

        Raises:
            SafeStop: The encoders gave no finite reading ``max_bad_joint_readings`` times in a
                row.
        """
        cfg = self.config
        changes: dict[str, Any] = {}
        if not (all_finite(s.q) and all_finite(s.v)):
            self._bad_joints += 1
            self._flag("joints", "W_JOINTS_NONFINITE")
            if self._last_s is None or self._bad_joints > cfg.max_bad_joint_readings:
                raise self._stop("W_JOINTS_NONFINITE", "joint encoders give no finite reading")
            changes["q"], changes["v"] = self._last_s.q, self._last_s.v
        else:
            self._bad_joints = 0
            self._flag("joints", None)
        fresh = self._last_s is None or s.time > self._last_s.time
        q_moved = self._last_s is not None and s.q.tolist() != self._last_s.q.tolist()
        if s.ft_valid:
            ft = s.wrist_force.tolist() + s.wrist_torque.tolist()
            code = self._check_values("ft", ft, cfg.force_max, fresh, q_moved)
            if code is not None:
                changes["ft_valid"] = False
                changes["wrist_force"] = np.full(3, np.nan)
                changes["wrist_torque"] = np.full(3, np.nan)
        if s.fingers_valid:
            code = "W_FINGERS_IMPLAUSIBLE" if self._fingers_distrusted else None
            if code is None:
                code = self._check_values(
                    "fingers", s.finger_forces, cfg.finger_force_max, fresh, q_moved, low=0.0
                )
            if code is None and self._fingers_implausible(s):
                code = "W_FINGERS_IMPLAUSIBLE"
                self._fingers_distrusted = True
                self._flag(
                    "fingers",
                    code,
                    width=s.gripper_width,
                    finger_forces=s.finger_forces.tolist(),
                    commanded_force=self.gripper.force,
                )
            if code is not None:
                changes["fingers_valid"] = False
                changes["finger_forces"] = np.full(2, np.nan)
        if s.proximity_valid:
            ok = math.isfinite(s.proximity) and s.proximity >= 0.0
            self._flag("proximity", None if ok else "W_PROXIMITY_NONFINITE")
            if not ok:
                changes["proximity_valid"] = False
                changes["proximity"] = math.nan
        if getattr(s, "zones_valid", False):
            zones = s.zones
            # Each new reading is a new (read-only) array, held for several physics steps: one
            # that was checked already gets the same verdict (and its flag is already set).
            if zones is not self._zones_checked[0]:
                ok = bool(np.isfinite(zones).all() and zones.min() >= 0.0)
                self._zones_checked = (zones, ok)
                self._flag("zones", None if ok else "W_PROXIMITY_NONFINITE")
            ok = self._zones_checked[1]
            if not ok:
                changes["zones_valid"] = False
                changes["zones"] = np.full_like(zones, np.nan)
        out = replace(s, **changes) if changes else s
        if "q" not in changes:
            self._last_s = out
        return out

    def _fingers_implausible(self, s: Any) -> bool:
        """Whether the fingertips read no force although the hand is squeezing something.

        The hand's firmware presses each finger with the commanded force once the fingers meet
        an object narrower than the commanded width, so a steady width above 3 mm while the
        command is narrower means contact; fingertips that then read under a tenth of the
        commanded force are wrong (stuck at zero, or disconnected).
        """
        cmd = self.gripper
        width = float(s.gripper_width)
        squeezing = (
            cmd is not None
            and cmd.force >= 1.0
            and width > 0.003
            and cmd.width < width - 0.005
            and float(np.max(s.finger_forces)) < 0.1 * cmd.force
        )
        if not squeezing:
            self._squeeze = None
            return False
        if self._squeeze is None or abs(width - self._squeeze[1]) > 0.002:
            self._squeeze = (float(s.time), width)  # still closing: not in contact yet
            return False
        return float(s.time) - self._squeeze[0] >= self.config.squeeze_time

    def _check_values(
        self,
        stream: str,
        x: FloatArray | list[float],
        hi: float,
        fresh: bool,
        q_moved: bool,
        low: float | None = None,
    ) -> str | None:
        st = self._streams.get(stream)
        if st is None:
            st = self._streams[stream] = _Stream()
        prefix = "W_" + stream.upper()
        code: str | None = None
        # Plain floats: for a handful of values, twice per physics step, Python's comparisons
        # cost a fraction of numpy's per-call overhead.
        xs = x if isinstance(x, list) else np.asarray(x, dtype=np.float64).tolist()
        if not all(math.isfinite(v) for v in xs):
            code = prefix + "_NONFINITE"
        elif any(abs(v) > hi for v in xs) or (low is not None and any(v < low for v in xs)):
            code = prefix + "_RANGE"
        elif fresh:
            same = st.last_value is not None and xs == st.last_value
            if same and q_moved and any(v != 0.0 for v in xs):  # no contact reads 0: not stuck
                st.same += 1
            elif not same:
                st.same = 0
            st.last_value = xs
            if st.same >= self.config.stuck_readings:
                code = prefix + "_STUCK"
        elif st.same >= self.config.stuck_readings:
            code = prefix + "_STUCK"
        if code is not None and code != prefix + "_STUCK":
            st.same = 0
        self._flag(stream, code)
        return code

    # ------------------------------------------------------------------ frames
    def frame_problem(self, camera: str, frame: Any, q: FloatArray) -> str | None:
        """Why a frame cannot be used (a detection code), or None."""
        rgb = frame.rgb  # None: a depth-only frame, which has no colour to be black
        mean = float(rgb.mean()) if rgb is not None and rgb.size else 0.0
        depth_seen = bool(np.any(np.isfinite(frame.depth)))
        if mean < self.config.black_level and not depth_seen:
            return "W_FRAME_DROPPED"
        good = self._good_frames.get(camera)
        if good is not None:
            last, q_last = good
            if frame.time <= last.time and self.clock() > last.time:
                return "W_FRAME_FROZEN"
            moved = _joint_motion(q, q_last)
            moving = camera == "wrist" and moved > self.config.frozen_motion
            if moving and rgb is not None and np.array_equal(rgb, last.rgb):
                return "W_FRAME_FROZEN"
        if rgb is not None and mean < self.config.black_level:
            return "W_FRAME_BLACK"
        return None

    def guard_frame(
        self,
        camera: str,
        render: Callable[[], Any],
        q: FloatArray,
        other: tuple[str, Callable[[], Any]] | None = None,
    ) -> Any:
        """A usable frame of ``camera``: fresh, or a fallback; a bad one is remembered as bad.

        The fallbacks, in order: a fresh frame (``frame_retries``), the last good frame of
        ``camera`` if younger than ``frame_max_age``, a good frame of the other camera (the
        frame carries its own camera model, so perception reads it in that camera's geometry).

        Args:
            camera: Camera name.
            render: Takes a frame.
            q: Measured joint positions now [rad] (a wrist frame must change when they do).
            other: The other camera's name and its render, or None (no such fallback).

        Returns:
            A frame; :meth:`is_bad` tells whether perception may use it.
        """
        frame = render()
        problem = self.frame_problem(camera, frame, q)
        stream = "camera_" + camera
        if problem is None:
            self._flag(stream, None)
            frame = self._fill_depth_holes(camera, frame)
            self._good_frames[camera] = (frame, np.asarray(q).copy())
            return frame
        self.counters.bad_frames += 1
        self._flag(stream, problem)
        for _ in range(self.config.frame_retries):
            again = render()
            if self.frame_problem(camera, again, q) is None:
                again = self._fill_depth_holes(camera, again)
                self.counters.frame_fallbacks += 1
                self.counters.recoveries += 1
                self._emit("recovered", code=problem, stream=stream, fallback="fresh_frame")
                self._good_frames[camera] = (again, np.asarray(q).copy())
                return again
        good = self._good_frames.get(camera)
        # The last good frame stands in only while the arm has not moved since: perception and
        # the obstacle watch remove the arm from a frame where the joints are now, so an older
        # view of a moving arm leaves it in the picture (seen under camera_drop: the arm read
        # as tall obstacles across the transport, an object hidden by where the arm had been).
        still = good is not None and _joint_motion(q, good[1]) <= self.config.frozen_motion
        # Nor does a frame of another size or kind: the obstacle watch's 160 × 120 depth-only
        # frames are good frames of the overhead camera too, and one handed on for a dropped
        # 640 × 480 look showed no object (seen under camera_drop: the episode ended on an
        # "empty" table).
        same_size = (
            good is not None
            and good[0].depth.shape == frame.depth.shape
            and (good[0].rgb is None) == (frame.rgb is None)
        )
        if (
            good is not None
            and still
            and same_size
            and self.clock() - good[0].time <= self.config.frame_max_age
        ):
            self.counters.frame_fallbacks += 1
            self.counters.recoveries += 1
            self._emit(
                "recovered",
                code=problem,
                stream=stream,
                fallback="last_good_frame",
                age=self.clock() - good[0].time,
            )
            return good[0]
        if other is not None:
            name, render_other = other
            frame_other = render_other()
            if self.frame_problem(name, frame_other, q) is None:
                frame_other = self._fill_depth_holes(name, frame_other)
                self.counters.frame_fallbacks += 1
                self.counters.recoveries += 1
                self._emit("recovered", code=problem, stream=stream, fallback=f"camera {name}")
                self._good_frames[name] = (frame_other, np.asarray(q).copy())
                return frame_other
        if len(self._bad) > 8:
            self._bad.clear()
        self._bad[id(frame)] = (frame, problem)
        return frame

    def _fill_depth_holes(self, camera: str, frame: Any) -> Any:
        """The frame with its isolated depth holes filled, if it has many; else as it is.

        A hole is a NaN pixel with at least 5 of its 8 neighbours seen; it gets their median.
        Regions where nothing was seen (beyond range) are wider than that and stay NaN, so a
        frame without holes is handed on unchanged (bit for bit).
        """
        depth = frame.depth
        if depth.ndim != 2 or depth.size == 0:
            return frame
        holes = np.isnan(depth)
        if not np.any(holes):
            self._flag("depth_" + camera, None)
            return frame
        padded = np.pad(depth, 1, constant_values=np.nan)
        h, w = depth.shape
        rows, cols = np.nonzero(holes)
        neighbours = np.stack(
            [
                padded[rows + 1 + dr, cols + 1 + dc]
                for dr in (-1, 0, 1)
                for dc in (-1, 0, 1)
                if dr or dc
            ],
            axis=1,
        )
        seen = np.isfinite(neighbours).sum(axis=1)
        isolated = seen >= 5
        fraction = float(isolated.sum()) / (h * w)
        if fraction <= self.config.hole_fraction:
            self._flag("depth_" + camera, None)
            return frame
        self._flag("depth_" + camera, "W_DEPTH_HOLES", fraction=round(fraction, 4))
        filled = depth.copy()
        filled[rows[isolated], cols[isolated]] = np.nanmedian(neighbours[isolated], axis=1)
        return replace(frame, depth=filled)

    def is_bad(self, frame: Any) -> str | None:
        """The detection code of a frame handed on as unusable, or None."""
        entry = self._bad.get(id(frame))
        return entry[1] if entry is not None and entry[0] is frame else None

    # ------------------------------------------------------------------ commands and loop
    def check_command(self, tau: npt.ArrayLike) -> FloatArray:
        """The command to send: ``tau``, or the last good one if ``tau`` is implausible.

        Raises:
            SafeStop: ``max_bad_commands`` invalid commands in a row.
        """
        tau = np.asarray(tau, dtype=np.float64)
        ok = tau.shape == (7,) and all_finite(tau)
        ok = ok and bool((np.abs(tau) <= self._command_max).all())
        if ok:
            self._bad_commands = 0
            self._flag("command", None)
            self._last_tau = tau
            return tau
        self._bad_commands += 1
        self.counters.commands_replaced += 1
        self._flag("command", "W_COMMAND_INVALID", value=str(tau.tolist()))
        if self._bad_commands > self.config.max_bad_commands:
            raise self._stop(
                "W_COMMAND_INVALID",
                f"{self._bad_commands} invalid torque commands in a row (last {tau.tolist()})",
            )
        return self._last_tau

    def check_loop(self, s: Any) -> None:
        """Tracking, MPC health and the deadline, after a physics step.

        Raises:
            SafeStop: A joint does not follow its reference, or the MPC keeps holding.
        """
        arm, cfg, t = self.arm, self.config, float(s.time)
        if arm is None:
            return
        ref = arm.reference
        if ref is not None:
            error = float(np.abs(np.asarray(ref[0]) - s.q).max())
            if error > cfg.tracking_error:
                if self._tracking_since is None:
                    self._tracking_since = t
                    self._flag("tracking", "W_TRACKING", error=error)
                if t - self._tracking_since >= cfg.tracking_time:
                    joint = int(np.argmax(np.abs(np.asarray(ref[0]) - s.q)))
                    raise self._stop(
                        "W_TRACKING",
                        f"joint {joint + 1} is {error:.3f} rad from its reference for "
                        f"{t - self._tracking_since:.2f} s: it does not answer",
                    )
            elif self._tracking_since is not None:
                self._tracking_since = None
                self._flag("tracking", None)
        self._check_actuators(arm, t)
        counters = arm.counters
        if counters.ticks != self._ticks_seen:
            self._ticks_seen = counters.ticks
            result = arm.last_result
            status = getattr(getattr(result, "status", None), "value", "ok")
            if result is not None and result.solve_time > arm.mpc.config.tick:
                self.counters.deadline_misses += 1
            if status == "hold" and arm.mode == "tcp":
                if self._hold_since is None:
                    self._hold_since = t
                    self._flag("mpc", "W_MPC_HOLD")
                if t - self._hold_since >= cfg.mpc_hold_time:
                    raise self._stop(
                        "W_MPC_HOLD",
                        f"the MPC has held the arm for {t - self._hold_since:.2f} s after "
                        "repeated solver failures",
                    )
            elif status == "ok" and self._hold_since is not None:
                self._hold_since = None
                self._flag("mpc", None)

    def _check_actuators(self, arm: Any, t: float) -> None:
        """Actuator gains (the arm controller's estimate) and torque saturation.

        Raises:
            SafeStop: A joint's gain stays below ``gain_stop`` for ``gain_time``, or the command
                stays clipped to τmax for ``saturation_time``.
        """
        cfg = self.config
        gains = getattr(arm, "gains", None)
        if gains is not None:
            gains = np.asarray(gains, dtype=np.float64)
            off = bool((np.abs(gains - 1.0) > cfg.gain_tolerance).any())
            # Off for gain_time first: a delayed torque reading skews the fit for a moment.
            if not off:
                self._gain_off_since = None
            elif self._gain_off_since is None:
                self._gain_off_since = t
            since = self._gain_off_since
            off = since is not None and t - since >= cfg.gain_time
            code = "W_ACTUATOR_GAIN" if off else None
            if code != getattr(self._streams.get("actuators"), "code", None):
                self._flag("actuators", code, gains=[round(float(g), 3) for g in gains])
            if float(gains.min()) < cfg.gain_stop:
                if self._weak_since is None:
                    self._weak_since = t
                    self._flag(
                        "drive", "W_ACTUATOR_FAILED", gains=[round(float(g), 3) for g in gains]
                    )
                if t - self._weak_since >= cfg.gain_time:
                    joint = int(np.argmin(gains))
                    raise self._stop(
                        "W_ACTUATOR_FAILED",
                        f"joint {joint + 1} applies {gains[joint]:.2f} × its commanded torque "
                        f"(below {cfg.gain_stop}) for {t - self._weak_since:.2f} s: its drive "
                        "has failed",
                    )
            elif self._weak_since is not None:
                self._weak_since = None
                self._flag("drive", None)
        if getattr(arm, "saturated", False):
            if self._saturated_since is None:
                self._saturated_since = t
                self._flag("torque", "W_TORQUE_SATURATED")
            if t - self._saturated_since >= cfg.saturation_time:
                raise self._stop(
                    "W_TORQUE_SATURATED",
                    f"the torque command has been at τmax for {t - self._saturated_since:.2f} s",
                )
        elif self._saturated_since is not None:
            self._saturated_since = None
            self._flag("torque", None)
        # The arm controller's limit brake acting (something unplanned drives a joint toward
        # its limit): reported as an onset and a recovery; the brake itself is the response.
        self._flag("limits", "W_LIMIT_BRAKE" if getattr(arm, "limit_braking", False) else None)

    # ------------------------------------------------------------------ safe stop
    def safe_hold(self, robot: Any, arm: Any, stop: SafeStop | SimulationError) -> dict[str, Any]:
        """Hold the arm still at its measured position for ``hold_time``; report the stop.

        The hand keeps its last command (a held object stays held). Runs on the robot below
        the command faults; a second failure while holding ends the hold at once.

        Args:
            robot: The guarded robot (:class:`GuardedRobot`).
            arm: The arm controller.
            stop: Why the episode stopped.

        Returns:
            The ``safe_stop`` event's fields.
        """
        self.counters.safe_stops += 1
        code = getattr(stop, "code", None) or f"W_SIM_{getattr(stop, 'reason', '') or 'error'}"
        held = math.nan
        try:
            s = robot.sensors()
            arm.reset(s.time, s.q, np.zeros(7), keep_adaptation=True)
            end = s.time + self.config.hold_time
            while s.time < end:
                tau = arm.step(s.time, s.q, s.v, s.gripper_width, tau_measured=s.tau)
                robot.raw_step(tau)
                s = robot.sensors()
            held = float(np.max(np.abs(s.v)))
            outcome = "held"
        except (SafeStop, SimulationError) as err:
            outcome = f"hold ended: {err}"
        fields = {
            "code": code,
            "reason": str(stop),
            "outcome": outcome,
            "joint_speed_after": held,
        }
        self._emit("safe_stop", **fields)
        return fields


class GuardedRobot:
    """The robot as the supervisor sees it: every stream through the watchdog.

    Proxies every attribute of the robot it wraps; overrides :meth:`sensors`, :meth:`render`
    and :meth:`step`.

    Args:
        robot: The robot (the world, or the world with sensor faults).
        watchdog: The checks.
    """

    def __init__(self, robot: Any, watchdog: Watchdog) -> None:
        self.robot = robot
        self.watchdog = watchdog
        # One reading per physics step: the supervisor asks several times within a step (its
        # loop, its arrival checks), and a sensor samples once per tick. The key is the world's
        # counters object (new at every reset) and its step count.
        self._raw: tuple[Any, int, Any] | None = None
        self._checked: tuple[Any, int, Any] | None = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self.robot, name)

    @property
    def time(self) -> float:
        """Simulation time [s] (forwarded without ``__getattr__``: it is read every step)."""
        return float(self.robot.time)

    def _key(self) -> tuple[Any, int]:
        counters = self.robot.counters
        return counters, counters.steps

    def sensors(self) -> Any:
        """Checked sensor readings (sampled once per physics step)."""
        counters, steps = self._key()
        checked = self._checked
        if checked is not None and checked[0] is counters and checked[1] == steps:
            return checked[2]
        raw = self._raw
        if raw is not None and raw[0] is counters and raw[1] == steps:
            reading = raw[2]
        else:
            reading = self.robot.sensors()
        out = self.watchdog.check_sensors(reading)
        self._checked = (counters, steps, out)
        return out

    def render(self, camera: str, width: int = 640, height: int = 480, *, rgb: bool = True) -> Any:
        """A checked frame (or a fallback); ``rgb=False``: depth only (World.render)."""
        q = self.robot.sensors().q
        others = [c for c in CAMERAS if c != camera]
        other = None
        if len(others) == 1 and camera in CAMERAS:
            name = others[0]
            other = (name, lambda: self.robot.render(name, width, height, rgb=rgb))
        return self.watchdog.guard_frame(
            camera, lambda: self.robot.render(camera, width, height, rgb=rgb), q, other
        )

    def step(self, tau: npt.ArrayLike, gripper: Any = None, n: int = 1) -> None:
        """Send a checked command; then check the loop."""
        if gripper is not None:
            self.watchdog.gripper = gripper
        self.robot.step(self.watchdog.check_command(tau), gripper, n)
        reading = self.robot.sensors()
        self._raw = (*self._key(), reading)
        self.watchdog.check_loop(reading)

    def raw_step(self, tau: npt.ArrayLike) -> None:
        """One physics step with the hand's last command (the safe hold's own loop)."""
        self.robot.step(self.watchdog.check_command(tau), None, 1)


@dataclass(frozen=True)
class FailedScene:
    """A perception result for a frame the watchdog rejected."""

    ok: bool = False
    reason: str = ""
    objects: list[Any] = field(default_factory=list)


@dataclass(frozen=True)
class FailedVerdict:
    """A verification answer for a frame the watchdog rejected."""

    ok: bool = False
    reason: str = ""


class GuardedPerception:
    """Perception that refuses frames the watchdog rejected (the scene is not perceivable).

    Args:
        perception: The perception facade.
        watchdog: The checks.
    """

    def __init__(self, perception: Any, watchdog: Watchdog) -> None:
        self.perception = perception
        self.watchdog = watchdog

    def __getattr__(self, name: str) -> Any:
        return getattr(self.perception, name)

    def perceive(self, frame: Any, q: FloatArray, gripper_width: float = 0.08) -> Any:
        """Perceive, unless the frame is bad."""
        return self._look(self.perception.perceive, frame, q, gripper_width)

    def inspect(self, frame: Any, q: FloatArray, gripper_width: float = 0.08) -> Any:
        """The careful look (the perceiver's ``inspect``, or ``perceive``) of a good frame."""
        look = getattr(self.perception, "inspect", self.perception.perceive)
        return self._look(look, frame, q, gripper_width)

    def _look(
        self, look: Callable[..., Any], frame: Any, q: FloatArray, gripper_width: float
    ) -> Any:
        code = self.watchdog.is_bad(frame)
        if code is not None:
            return FailedScene(reason=f"camera fault ({code}): no usable frame")
        return look(frame, q, gripper_width)

    def verify(self, frame: Any, estimate: Any, bin_spec: Any, q: FloatArray) -> Any:
        """Verify, unless the frame is bad."""
        code = self.watchdog.is_bad(frame)
        if code is not None:
            return FailedVerdict(reason=f"camera fault ({code}): cannot verify")
        return self.perception.verify(frame, estimate, bin_spec, q)

    def reset(self) -> None:
        """Forget tracks."""
        self.perception.reset()


#: The status of :class:`~adaptarm.controller.ik.IkSolver`'s own verdict that a pose cannot be
#: reached (every other status is a solver failure).
IK_UNREACHABLE = "unreachable"


class GuardedIk:
    """The IK solver as the supervisor sees it: solver failures retried, then a safe stop.

    A solver that fails (a QP proxsuite did not solve, a singular projector, an injected fault)
    says nothing about the object, so its failure must not become an ``out_of_reach`` report.
    The solve is retried from the solver's own seeds and from ``q0`` again
    (``ik_retries`` in all); a retry that reaches the solver's verdict ``"unreachable"``
    passes that on, one that converges is used (a ``recovered`` event), and when every retry
    fails the episode ends in a safe stop ``W_IK_FAILED``.

    Args:
        ik: The :class:`~adaptarm.controller.ik.IkSolver` (with any injected fault installed).
        watchdog: Events, counters and the retry count.
    """

    def __init__(self, ik: Any, watchdog: Watchdog) -> None:
        self.ik = ik
        self.watchdog = watchdog

    def __getattr__(self, name: str) -> Any:
        return getattr(self.ik, name)

    def solve(self, T_target: Any, q0: Any = None, max_iters: int | None = None) -> Any:
        """Solve as :meth:`IkSolver.solve <adaptarm.controller.ik.IkSolver.solve>` does.

        Raises:
            NoSolutionFound: The pose is unreachable (status ``"unreachable"``).
            SafeStop: The solver failed on the first try and on every retry (``W_IK_FAILED``).
        """
        wd = self.watchdog
        try:
            return self.ik.solve(T_target, q0, max_iters)
        except NoSolutionFound as err:
            if err.status == IK_UNREACHABLE:
                raise
            first = err
        wd._flag("ik", "W_IK_FAILED", status=first.status, message=str(first))
        seeds = [None, q0]
        for k in range(wd.config.ik_retries):
            try:
                result = self.ik.solve(T_target, seeds[k % len(seeds)], max_iters)
            except NoSolutionFound as err:
                if err.status == IK_UNREACHABLE:
                    wd._flag("ik", None)
                    raise
                continue
            wd._flag("ik", None)  # the solver answered again: a recovery
            return result
        raise wd._stop(
            "W_IK_FAILED",
            f"the IK solver failed on {1 + wd.config.ik_retries} tries "
            f"(status {first.status!r}: {first}); no motion can be planned",
        )
