"""The safety monitor: every command and measured state checked against the Panda's limits.

:class:`SafetyMonitor` watches two streams, the *commands* (reference q, q̇, q̈ and joint torques
sent to the drives) and the *measured* state (encoders, torque sensors), plus the grip force, and
counts each limit broken in a :class:`SafetyReport`. In strict mode the first violation raises
:class:`SafetyLimitExceeded` (a :class:`~adaptarm.errors.SafetyViolation`) with the numbers.

Checked, per joint unless noted (limits from :data:`~adaptarm.models.limits.PANDA_LIMITS`):

==============  =========================================================================
kind            check
==============  =========================================================================
position        ``q inside [q_min + margin, q_max − margin]``
velocity        ``|q̇| ≤ q̇max``
acceleration    ``|q̈| ≤ q̈max; q̈ is given, or the difference of successive q̇ over their Δt``
jerk            ``|q⃛| ≤ q⃛max, the difference of successive q̈ over their Δt``
torque          ``|τ| ≤ τmax``
torque_rate     ``|τ̇| ≤ τ̇max (1000 N·m/s), the difference of successive τ over their Δt``
tcp_speed       ``‖v_TCP‖ ≤ 1.7 m/s (Pinocchio: the TCP frame's linear velocity J(q) q̇)``
workspace       ``the TCP inside a box (above the table: z ≥ −5 mm) and a radius about the base``
grip_force      ``squeeze force ≤ the hand's rating and ≤ the held object's crush limit``
nonfinite       ``a NaN or Inf anywhere in a checked signal``
==============  =========================================================================

Differences use the time stamps of successive calls of the same stream (the control period when
called every tick), and restart after :meth:`SafetyMonitor.reset` or a time that does not advance.

A finding this monitor made (``tests/test_safety.py``): with model-based feed-forward the torque
rate is ≈ M(q) q⃛, and Ruckig at the Panda's full jerk limit asks for ≈ 13× the 1000 N·m/s
torque-rate limit on a simple tour (up to ≈ 43× in the worst configurations).
:func:`torque_rate_limits` derives jerk limits that keep τ̇ within its limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from adaptarm.controller.trajectory import JointPath
from adaptarm.errors import ConfigError, SafetyViolation
from adaptarm.models import constants as C
from adaptarm.models.limits import PANDA_LIMITS, PandaLimits
from adaptarm.models.robot import arm_velocity_indices, build_pinocchio_model

FloatArray = npt.NDArray[np.float64]

KINDS = (
    "position",
    "velocity",
    "acceleration",
    "jerk",
    "torque",
    "torque_rate",
    "tcp_speed",
    "workspace",
    "grip_force",
    "nonfinite",
)
_UNITS = {
    "position": "rad",
    "velocity": "rad/s",
    "acceleration": "rad/s²",
    "jerk": "rad/s³",
    "torque": "N·m",
    "torque_rate": "N·m/s",
}


@dataclass(frozen=True, kw_only=True)
class Workspace:
    """Where the TCP may be: inside an axis-aligned box and a horizontal radius about the base.

    Attributes:
        lo: Lower corner (x, y, z) [m]; z = −0.005 keeps the TCP above the table top (z = 0).
        hi: Upper corner (x, y, z) [m].
        radius: Largest horizontal distance of the TCP from the base axis [m] (> 0).
    """

    lo: tuple[float, float, float] = (-0.9, -0.9, -0.005)  # [m]
    hi: tuple[float, float, float] = (1.1, 0.9, 1.3)  # [m]
    radius: float = 0.9  # [m]

    def __post_init__(self) -> None:
        for name in ("lo", "hi"):
            value = tuple(float(x) for x in getattr(self, name))
            if len(value) != 3 or not all(math.isfinite(x) for x in value):
                raise ConfigError(
                    "must be 3 finite numbers [m]", field=f"workspace.{name}", value=value
                )
            object.__setattr__(self, name, value)
        if any(a >= b for a, b in zip(self.lo, self.hi, strict=True)):
            raise ConfigError(
                "lower corner must lie below the upper corner on every axis",
                field="workspace.lo",
                value=self.lo,
                allowed=f"< hi = {self.hi}",
            )
        if not (math.isfinite(self.radius) and self.radius > 0):
            raise ConfigError(
                "must be finite and > 0 m", field="workspace.radius", value=self.radius
            )


@dataclass(frozen=True, kw_only=True)
class SafetyConfig:
    """How strictly the monitor reads the limits.

    Attributes:
        position_margin: Joint positions must stay this far inside their limits [rad], in
            [0, 0.2].
        rtol: Relative tolerance on every limit [-], in [0, 0.1]: references that sit exactly
            on a limit (Ruckig's) must not count from round-off.
        workspace: The TCP's allowed region.
        measured_derivatives: Also difference the *measured* velocities into accelerations and
            jerks. At 1 kHz sensor noise dominates such differences (q̇ noise σ over Δt² is
            1000 rad/s³ per 1 mrad/s), so switch it off for noisy sensors.
        max_recorded: How many violations to keep in the report's list, ≥ 0 (counts are
            always complete).
    """

    position_margin: float = 0.005  # [rad]
    rtol: float = 1e-6  # [-]
    workspace: Workspace = field(default_factory=Workspace)
    measured_derivatives: bool = True
    max_recorded: int = 100

    def __post_init__(self) -> None:
        if not (math.isfinite(self.position_margin) and 0.0 <= self.position_margin <= 0.2):
            raise ConfigError(
                "must lie in [0, 0.2] rad",
                field="position_margin",
                value=self.position_margin,
                allowed="[0, 0.2] rad",
            )
        if not (math.isfinite(self.rtol) and 0.0 <= self.rtol <= 0.1):
            raise ConfigError(
                "must lie in [0, 0.1]", field="rtol", value=self.rtol, allowed="[0, 0.1]"
            )
        if not isinstance(self.max_recorded, int) or self.max_recorded < 0:
            raise ConfigError(
                "must be an integer ≥ 0",
                field="max_recorded",
                value=self.max_recorded,
                allowed="int ≥ 0",
            )


@dataclass(frozen=True)
class Violation:
    """One broken limit.

    Attributes:
        kind: One of :data:`KINDS`.
        time: When [s].
        source: ``"command"``, ``"measured"``, ``"trajectory"`` or ``"grip"``.
        value: The offending value (the worst joint's for joint signals).
        limit: The limit it broke.
        joint: Joint number 1-7, or None for TCP and grip checks.
        message: The sentence with the numbers.
    """

    kind: str
    time: float
    source: str
    value: float
    limit: float
    joint: int | None
    message: str


@dataclass
class SafetyReport:
    """Violation counters.

    Attributes:
        counts: Violations per kind (every kind of :data:`KINDS` present); one per check call
            and kind, however many joints broke it.
        first: The first violation, or None.
        first_by_kind: The first violation of each kind that occurred.
        violations: The first ``max_recorded`` violations, in order.
        checks: Check calls made.
    """

    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(KINDS, 0))
    first: Violation | None = None
    first_by_kind: dict[str, Violation] = field(default_factory=dict)
    violations: list[Violation] = field(default_factory=list)
    checks: int = 0

    @property
    def total(self) -> int:
        """All violations counted."""
        return sum(self.counts.values())

    @property
    def ok(self) -> bool:
        """Whether no limit was broken."""
        return self.total == 0

    def summary(self) -> str:
        """One line: the counts of the kinds that occurred and the first violation."""
        if self.ok:
            return f"no safety violations in {self.checks} checks"
        parts = ", ".join(f"{k} {n}" for k, n in self.counts.items() if n)
        first = self.first.message if self.first else ""
        return f"{self.total} safety violations in {self.checks} checks ({parts}); first: {first}"


class SafetyLimitExceeded(SafetyViolation):
    """A limit was broken in strict mode.

    Attributes:
        violation: What, when, the value and the limit.
    """

    def __init__(self, violation: Violation) -> None:
        self.violation = violation
        super().__init__(violation.message)


@dataclass
class _Stream:
    """The previous sample of one differenced stream."""

    t: float = math.nan
    v: FloatArray | None = None
    a: FloatArray | None = None
    tau: FloatArray | None = None
    #: The configuration where the TCP was last computed, inside the workspace, and how far
    #: [m] it then was from the workspace's boundary (see ``SafetyMonitor._tcp_checks``).
    anchor: FloatArray | None = None
    room: float = 0.0


def _lever_arms(model: pin.Model, tcp_frame: int) -> FloatArray:
    """Each arm joint's largest distance [m] from its axis to the TCP, bounded by chain length.

    The joints are a serial chain (joint k's parent is joint k − 1) and the TCP frame hangs on
    the last arm joint: the TCP is no farther from joint j's origin, and so from its axis, than
    the sum of the joint offsets after j and the TCP's offset from the last joint.
    """
    frame = model.frames[tcp_frame]
    last = int(frame.parentJoint)
    if list(model.parents)[1 : last + 1] != list(range(last)):
        raise ConfigError("the arm is not a serial chain", field="model", value=model.name)
    length = float(np.linalg.norm(frame.placement.translation))
    lever = np.empty(last)
    for j in range(last, 0, -1):  # pinocchio's joint j is the arm's joint j
        lever[j - 1] = length
        length += float(np.linalg.norm(model.jointPlacements[j].translation))
    return lever


class SafetyMonitor:
    """Checks commands and measured states against the Panda's limits and counts violations.

    Args:
        limits: The limits to enforce.
        strict: Raise :class:`SafetyLimitExceeded` at the first violation instead of counting.
        config: Tolerances and the workspace; :class:`SafetyConfig`'s defaults if None.

    Call :meth:`check_command` with what is sent to the drives and :meth:`check_state` with what
    the sensors measured, every control tick; :meth:`check_grip` with the hand's force command.
    """

    def __init__(
        self,
        limits: PandaLimits = PANDA_LIMITS,
        strict: bool = False,
        config: SafetyConfig | None = None,
    ) -> None:
        self.limits = limits
        self.strict = strict
        self.config = config or SafetyConfig()
        self._model = build_pinocchio_model()
        self._data = self._model.createData()
        self._arm = arm_velocity_indices(self._model)
        self._tcp_frame = self._model.getFrameId(C.TCP_FRAME)
        self._lever = _lever_arms(self._model, self._tcp_frame)
        self._q = pin.neutral(self._model)
        self._v = np.zeros(self._model.nv)
        margin = self.config.position_margin
        self._q_lo = limits.q_min + margin
        self._q_hi = limits.q_max - margin
        self._scale = 1.0 + self.config.rtol
        # strictly below the limit by more than any rounding of the exact computation
        self._speed_ok = limits.tcp_speed_max * self._scale * (1.0 - 1e-9)
        self._tol = self.config.rtol * (limits.q_max - limits.q_min)
        # The fused check's rows: velocity, acceleration, torque, jerk, torque rate.
        self._rows = np.zeros((5, 7))
        self._row_limits = np.stack(
            [limits.v_max, limits.a_max, limits.tau_max, limits.j_max, limits.dtau_max]
        ).astype(np.float64)
        ws = self.config.workspace
        self._ws_box = (*(float(x) for x in ws.lo), *(float(x) for x in ws.hi))
        self.report = SafetyReport()
        self._streams = {"command": _Stream(), "measured": _Stream()}

    def reset(self) -> None:
        """Clear the counters and forget the previous samples (no differences across a reset)."""
        self.report = SafetyReport()
        self._streams = {"command": _Stream(), "measured": _Stream()}

    # ------------------------------------------------------------------ recording
    def _record(
        self,
        kind: str,
        t: float,
        source: str,
        value: float,
        limit: float,
        joint: int | None,
        message: str,
    ) -> None:
        violation = Violation(kind, t, source, value, limit, joint, message)
        report = self.report
        report.counts[kind] += 1
        if report.first is None:
            report.first = violation
        report.first_by_kind.setdefault(kind, violation)
        if len(report.violations) < self.config.max_recorded:
            report.violations.append(violation)
        if self.strict:
            raise SafetyLimitExceeded(violation)

    def _joint_limit(
        self, kind: str, t: float, source: str, x: FloatArray, limit: FloatArray
    ) -> int:
        ratio = np.abs(x) / limit
        if ratio.max() <= self._scale:  # the common case: no argmax, no message
            return 0
        j = int(np.argmax(ratio))
        unit = _UNITS[kind]
        value = float(x[j])
        self._record(
            kind,
            t,
            source,
            value,
            float(limit[j]),
            j + 1,
            f"{source} joint {j + 1} {kind.replace('_', ' ')} {abs(value):.4g} {unit} exceeds "
            f"{limit[j]:.4g} {unit} at t = {t:.3f} s",
        )
        return 1

    def _finite(self, t: float, source: str, **signals: FloatArray | None) -> bool:
        for name, x in signals.items():
            if x is not None and not np.isfinite(x).all():
                self._record(
                    "nonfinite",
                    t,
                    source,
                    math.nan,
                    math.nan,
                    None,
                    f"{source} {name} is not finite ({np.asarray(x).tolist()}) at t = {t:.3f} s",
                )
                return False
        return True

    # ------------------------------------------------------------------ checks
    def _position(self, t: float, source: str, q: FloatArray) -> int:
        below = self._q_lo - q
        above = q - self._q_hi
        excess = np.maximum(below, above)
        # The tolerance is relative to the joint's range, as elsewhere it is to the limit.
        tol = self.config.rtol * (self.limits.q_max - self.limits.q_min)
        j = int(np.argmax(excess - tol))
        if excess[j] <= tol[j]:
            return 0
        limit = float(self._q_lo[j] if below[j] > 0 else self._q_hi[j])
        m = self.config.position_margin
        self._record(
            "position",
            t,
            source,
            float(q[j]),
            limit,
            j + 1,
            f"{source} joint {j + 1} position {q[j]:.4f} rad is outside "
            f"[{self._q_lo[j]:.4f}, {self._q_hi[j]:.4f}] rad (limits less the {m} rad margin) "
            f"at t = {t:.3f} s",
        )
        return 1

    def _tcp_checks(
        self, t: float, source: str, q: FloatArray, v: FloatArray, stream: _Stream
    ) -> int:
        """TCP speed and workspace; computed only where a bound cannot rule a violation out.

        A revolute joint moves the TCP at most as fast as the TCP's distance from its axis
        times its speed, and that distance is at most the chain's length from the joint to the
        TCP (``_lever``). So the TCP is no faster than ``lever · |v|``, and it has moved no
        farther than ``lever · |q - anchor|`` from where it was last computed. While the first
        is under the limit and the second under the distance that then lay between the TCP
        and the workspace's boundary, neither check can fail, and the forward kinematics (two
        per physics step, a third of the monitor's time) is skipped; otherwise both checks
        run exactly, as always. The verdicts and the violations recorded are the same.
        """
        anchor = stream.anchor
        if anchor is not None:
            lever = self._lever
            if (
                float(lever @ np.abs(v)) < self._speed_ok
                and float(lever @ np.abs(q - anchor)) < stream.room
            ):
                return 0
        stream.anchor = None
        self._q[self._arm] = q
        self._v[self._arm] = v
        pin.forwardKinematics(self._model, self._data, self._q, self._v)
        pin.updateFramePlacement(self._model, self._data, self._tcp_frame)
        velocity = pin.getFrameVelocity(
            self._model, self._data, self._tcp_frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        ).linear
        n = 0
        speed = math.sqrt(float(velocity @ velocity))  # np.linalg.norm's own formula
        limit = self.limits.tcp_speed_max
        if speed > limit * self._scale:
            self._record(
                "tcp_speed",
                t,
                source,
                speed,
                limit,
                None,
                f"{source} TCP speed {speed:.4g} m/s exceeds {limit:.4g} m/s at t = {t:.3f} s",
            )
            n += 1
        p = self._data.oMf[self._tcp_frame].translation
        ws = self.config.workspace
        x, y, z = p.tolist()
        radius = math.hypot(x, y)
        x0, y0, z0, x1, y1, z1 = self._ws_box
        if radius <= ws.radius and x0 <= x <= x1 and y0 <= y <= y1 and z0 <= z <= z1:
            stream.anchor = q.copy()
            # less a nanometre: more than the rounding of the exact position
            stream.room = min(ws.radius - radius, x - x0, x1 - x, y - y0, y1 - y, z - z0, z1 - z)
            stream.room -= 1e-9
            return n
        outside = [
            f"{axis} {'≥' if bound == 'lo' else '≤'} {lim:.3f} m"
            for axis, x, lo, hi in zip("xyz", p, ws.lo, ws.hi, strict=True)
            for bound, lim in (("lo", lo), ("hi", hi))
            if (bound == "lo" and x < lo) or (bound == "hi" and x > hi)
        ]
        if radius > ws.radius:
            outside.append(f"radius ≤ {ws.radius:.3f} m (it is {radius:.3f} m)")
        if outside:
            self._record(
                "workspace",
                t,
                source,
                float(p[2]),
                float(ws.lo[2]),
                None,
                f"{source} TCP at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m leaves the workspace "
                f"({', '.join(outside)}) at t = {t:.3f} s",
            )
            n += 1
        return n

    def _quick(
        self,
        stream: _Stream,
        t: float,
        q: FloatArray | None,
        v: FloatArray | None,
        a: FloatArray | None,
        tau: FloatArray | None,
        derive: bool,
    ) -> bool:
        """Whether every joint check passes, decided by one fused comparison (the common case).

        The same quantities as the per-signal checks, by the same divisions, so the verdict is
        theirs at every boundary; a NaN or infinity makes its ratio fail the comparison, and
        the per-signal checks then name it. On True the stream advances as
        :meth:`_differences` would advance it; on False nothing has changed. Written out by
        hand because the checks run twice per physics step: one comparison of a (5, 7) array
        costs a fifth of the eleven separate ones.
        """
        if q is not None:
            excess = np.maximum(self._q_lo - q, q - self._q_hi)
            if not (excess - self._tol).max() <= 0.0:
                return False
        rows = self._rows
        dt = t - stream.t
        fresh = not (dt > 0.0)
        a_new = a
        if derive and a is None and v is not None and not fresh and stream.v is not None:
            a_new = (v - stream.v) / dt
        rows[0] = 0.0 if v is None else v
        rows[1] = 0.0 if a_new is None else a_new
        rows[2] = 0.0 if tau is None else tau
        if derive and a_new is not None and not fresh and stream.a is not None:
            rows[3] = (a_new - stream.a) / dt
        else:
            rows[3] = 0.0
        if tau is not None and not fresh and stream.tau is not None:
            rows[4] = (tau - stream.tau) / dt
        else:
            rows[4] = 0.0
        np.abs(rows, out=rows)
        np.divide(rows, self._row_limits, out=rows)
        if not rows.max() <= self._scale:
            return False
        stream.t = t
        stream.v = None if v is None else v.copy()
        stream.a = None if a_new is None else (a_new.copy() if a_new is a else a_new)
        stream.tau = None if tau is None else tau.copy()
        return True

    def _differences(
        self,
        stream: _Stream,
        t: float,
        source: str,
        v: FloatArray | None,
        a: FloatArray | None,
        tau: FloatArray | None,
        derive: bool,
    ) -> int:
        """Acceleration, jerk and torque rate from the previous sample of the stream."""
        n = 0
        dt = t - stream.t
        fresh = not (dt > 0.0)  # NaN (first sample) or time not advancing: restart
        if derive and a is None and v is not None and not fresh and stream.v is not None:
            a = (v - stream.v) / dt
            n += self._joint_limit("acceleration", t, source, a, self.limits.a_max)
        if derive and a is not None and not fresh and stream.a is not None:
            jerk = (a - stream.a) / dt
            n += self._joint_limit("jerk", t, source, jerk, self.limits.j_max)
        if tau is not None and not fresh and stream.tau is not None:
            rate = (tau - stream.tau) / dt
            n += self._joint_limit("torque_rate", t, source, rate, self.limits.dtau_max)
        stream.t = t
        stream.v = None if v is None else v.copy()
        stream.a = None if a is None else a.copy()
        stream.tau = None if tau is None else tau.copy()
        return n

    def check_command(
        self,
        t: float,
        *,
        q: npt.ArrayLike | None = None,
        v: npt.ArrayLike | None = None,
        a: npt.ArrayLike | None = None,
        tau: npt.ArrayLike | None = None,
    ) -> int:
        """Check what is sent to the robot at time ``t``.

        Args:
            t: Time [s].
            q: Reference positions (7) [rad].
            v: Reference velocities (7) [rad/s].
            a: Reference accelerations (7) [rad/s²]; differenced from ``v`` if None.
            tau: Commanded joint torques (7) [N m].

        Returns:
            The number of violations this call found.

        Raises:
            SafetyLimitExceeded: In strict mode, at the first violation.
        """
        return self._check("command", t, q, v, a, tau, derive=True)

    def check_state(
        self,
        t: float,
        q: npt.ArrayLike,
        v: npt.ArrayLike,
        tau: npt.ArrayLike | None = None,
    ) -> int:
        """Check the measured state at time ``t``.

        Args:
            t: Time [s].
            q: Measured positions (7) [rad].
            v: Measured velocities (7) [rad/s].
            tau: Measured joint torques (7) [N m], if available.

        Returns:
            The number of violations this call found.

        Raises:
            SafetyLimitExceeded: In strict mode, at the first violation.
        """
        return self._check("measured", t, q, v, None, tau, derive=self.config.measured_derivatives)

    def _check(
        self,
        source: str,
        t: float,
        q: npt.ArrayLike | None,
        v: npt.ArrayLike | None,
        a: npt.ArrayLike | None,
        tau: npt.ArrayLike | None,
        *,
        derive: bool,
    ) -> int:
        self.report.checks += 1
        t = float(t)
        qa = None if q is None else np.asarray(q, dtype=np.float64)
        va = None if v is None else np.asarray(v, dtype=np.float64)
        aa = None if a is None else np.asarray(a, dtype=np.float64)
        ta = None if tau is None else np.asarray(tau, dtype=np.float64)
        for name, x in (("q", qa), ("v", va), ("a", aa), ("tau", ta)):
            if x is not None and x.shape != (7,):
                raise ConfigError(f"{source} {name} must have 7 entries", field=name, value=x.shape)
        stream = self._streams[source]
        if self._quick(stream, t, qa, va, aa, ta, derive):
            if qa is not None and va is not None:
                return self._tcp_checks(t, source, qa, va, stream)
            return 0
        if not self._finite(t, source, q=qa, v=va, a=aa, tau=ta):
            self._streams[source] = _Stream()
            return 1
        n = 0
        if qa is not None:
            n += self._position(t, source, qa)
        if va is not None:
            n += self._joint_limit("velocity", t, source, va, self.limits.v_max)
        if aa is not None:
            n += self._joint_limit("acceleration", t, source, aa, self.limits.a_max)
        if ta is not None:
            n += self._joint_limit("torque", t, source, ta, self.limits.tau_max)
        n += self._differences(stream, t, source, va, aa, ta, derive)
        if qa is not None and va is not None:
            n += self._tcp_checks(t, source, qa, va, stream)
        return n

    def check_grip(self, t: float, force: float, crush_force: float | None = None) -> int:
        """Check a squeeze force against the hand's rating and the held object's crush limit.

        Args:
            t: Time [s].
            force: Commanded (or measured) squeeze force [N], ≥ 0.
            crush_force: The held object's crush limit [N] (its catalog material's), if any.

        Returns:
            The number of violations this call found (0 or 1).

        Raises:
            SafetyLimitExceeded: In strict mode, at a violation.
        """
        self.report.checks += 1
        t, force = float(t), float(force)
        if not math.isfinite(force):
            self._record(
                "nonfinite",
                t,
                "grip",
                force,
                math.nan,
                None,
                f"grip force {force} at t = {t:.3f} s",
            )
            return 1
        rating = self.limits.gripper_force_max
        if crush_force is not None and crush_force < rating:
            limit, what = float(crush_force), "the held object's crush limit"
        else:
            limit, what = rating, "the hand's rated force"
        if abs(force) <= limit * self._scale:
            return 0
        self._record(
            "grip_force",
            t,
            "grip",
            force,
            limit,
            None,
            f"grip force {abs(force):.4g} N exceeds {what} {limit:.4g} N at t = {t:.3f} s",
        )
        return 1

    def check_trajectory(self, path: JointPath, dt: float = 0.001) -> SafetyReport:
        """Check a whole :class:`JointPath` before it runs, sampled every ``dt``.

        Every sample's q, q̇, q̈ is checked as a command (q⃛ from successive q̈), together with the
        TCP speed and the workspace. The monitor's own counters are not touched.

        Args:
            path: The timed path.
            dt: Sampling period [s] (the control period), in (0, 0.1].

        Returns:
            A fresh report for the trajectory.

        Raises:
            ConfigError: If ``dt`` is out of range.
            SafetyLimitExceeded: In strict mode, at the first violation.
        """
        if not (math.isfinite(dt) and 0.0 < dt <= 0.1):
            raise ConfigError("must lie in (0, 0.1] s", field="dt", value=dt, allowed="(0, 0.1] s")
        probe = SafetyMonitor(self.limits, self.strict, self.config)
        n = math.floor(path.duration / dt + 1e-9) + 1
        for k in range(n):
            t = k * dt
            sample = path.sample(t)
            probe.check_command(t, q=sample.q, v=sample.v, a=sample.a)
        return probe.report
