"""The arm's motion loop: the MPC at its tick rate, the impedance inner loop at the physics rate.

One :meth:`ArmController.step` per physics step, in one of two modes:

* **TCP mode** (:meth:`ArmController.set_target`): every ``tick`` seconds the MPC replans from
  the measured state toward a fixed or moving TCP reference; in between, the joint impedance
  tracks the plan (exact double-integrator samples) with Pinocchio's inverse dynamics as
  feed-forward. While the MPC holds after solver failures, a moving reference is paused (its
  ``t0`` shifted by each tick held), so the move resumes where it stopped.
* **Joint-path mode** (:meth:`ArmController.follow`): the impedance tracks a Ruckig-timed,
  collision-checked joint path (the planner's transport paths), also with RNEA feed-forward.

The reference acceleration is jerk-limited step to step, and the command then passes a torque
rate limiter — libfranka's ``limitRate`` does the same on the real robot — so that the commanded
torque never changes faster than τ̇max, and a final clip to τmax.

Given the measured joint torques (``tau_measured``), the loop also adapts to actuators that have
lost (or gained) strength: :class:`~adaptarm.controller.adaptation.ActuatorGainEstimator` fits
each joint's gain from command and measurement, and the command is divided by it *before* the
rate limiter and the clip, so the adaptation never exceeds a limit. The torque residual over
each step (measured minus the model's inverse dynamics of the measured motion) feeds
:class:`~adaptarm.controller.adaptation.JointFrictionEstimator`, whose Coulomb and viscous
friction is added as feed-forward on the reference velocity, before the same limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from adaptarm._schema import all_finite
from adaptarm.controller.adaptation import (
    ActuatorGainEstimator,
    FrictionAdaptationConfig,
    GainAdaptationConfig,
    JointFrictionEstimator,
)
from adaptarm.controller.impedance import ImpedanceConfig, JointImpedance
from adaptarm.controller.mpc import MpcConfig, MpcResult, MpcStatus, PoseReference, TcpMpc
from adaptarm.controller.trajectory import JointPath
from adaptarm.errors import ConfigError, SimulationError
from adaptarm.models.robot import Payload, RobotConfig

FloatArray = npt.NDArray[np.float64]

#: The joint-friction fit takes every this many physics steps' residual (it costs ~30 µs).
FRICTION_EVERY = 4

# The limit brake (ArmController.step). Where a joint would stop is this far inside its limits:
# 3 mrad inside the safety monitor's 5 mrad margin.
BRAKE_STOP_INSET = 0.008  # [rad]
# Its speed profile assumes q̈max (planned motion uses at most the planner's fraction of it, so
# it never brakes a plan); it starts this early for the torque rate limit's ramp to τmax.
BRAKE_LEAD = 0.005  # [s]
BRAKE_DAMPING = 10.0  # × kd: brake torque per rad/s above the allowed speed
BRAKE_STIFFNESS = 40.0  # × kp: brake torque per rad past the stop point


@dataclass
class ArmCounters:
    """Per-run counts of the motion loop.

    Attributes:
        ticks: MPC ticks run.
        statuses: Ticks per :class:`MpcStatus` value.
        rate_limited: Physics steps on which the torque rate limiter changed the command.
        saturated: Physics steps on which the final clip to τmax changed the command.
        limit_braked: Physics steps on which the limit brake acted on some joint.
        solve_times: Wall time of each MPC tick [s].
    """

    ticks: int = 0
    statuses: dict[str, int] = field(default_factory=lambda: {s.value: 0 for s in MpcStatus})
    rate_limited: int = 0
    saturated: int = 0
    limit_braked: int = 0
    solve_times: list[float] = field(default_factory=list)


class ArmController:
    """MPC + impedance + rate limiting for the seven arm joints.

    Args:
        physics_dt: The simulation's timestep [s]; the MPC tick must be a whole multiple of it.
        mpc: MPC configuration.
        impedance: Inner-loop gains.
        robot: The controller's nominal model of the arm.
        adaptation: Settings of the actuator-gain adaptation.
        friction: Settings of the joint-friction adaptation.

    Raises:
        ConfigError: If the MPC tick is not a whole multiple of ``physics_dt``.
    """

    def __init__(
        self,
        physics_dt: float,
        mpc: MpcConfig | None = None,
        impedance: ImpedanceConfig | None = None,
        robot: RobotConfig | None = None,
        adaptation: GainAdaptationConfig | None = None,
        friction: FrictionAdaptationConfig | None = None,
    ) -> None:
        self.robot = robot or RobotConfig()
        self.mpc = TcpMpc(mpc, self.robot)
        tick = self.mpc.config.tick
        ratio = tick / physics_dt
        if not (math.isfinite(ratio) and ratio >= 1 and abs(ratio - round(ratio)) < 1e-9):
            raise ConfigError(
                f"the MPC tick {tick} s is not a whole multiple of the physics step {physics_dt} s",
                field="mpc.tick",
                value=tick,
                allowed=f"k × {physics_dt} s for an integer k ≥ 1",
            )
        self.physics_dt = physics_dt
        self.steps_per_tick = round(ratio)
        self.inner = JointImpedance(impedance, self.robot)
        self.limits = self.robot.limits
        self.target: PoseReference | None = None
        self.speed = 1.0
        self.last_result: MpcResult | None = None
        self.counters = ArmCounters()
        self._tau_prev: FloatArray | None = None
        self._step = 0
        self._path: JointPath | None = None
        self._path_t0 = 0.0
        self._t_last = 0.0  # time of the last step [s]
        #: The joint reference (positions, velocities, accelerations) of the last step.
        self.reference: tuple[FloatArray, FloatArray, FloatArray] | None = None
        self._a_prev: FloatArray | None = None
        self._jerk_step = 0.9 * self.limits.j_max * physics_dt
        self._tau_lo = -self.limits.tau_max
        #: The actuator-gain fit (fed by ``tau_measured``; :attr:`gains` reads it).
        self.adaptation = ActuatorGainEstimator(physics_dt, adaptation)
        #: The joint-friction fit (fed by ``tau_measured`` and the measured motion).
        self.friction = JointFrictionEstimator(physics_dt * FRICTION_EVERY, friction)
        self._state_prev: tuple[FloatArray, FloatArray, float] | None = None
        #: Whether the last command was clipped to τmax on some joint.
        self.saturated = False
        #: Whether the limit brake acted on the last command.
        self.limit_braking = False
        lim = self.limits
        self._stop_lo = lim.q_min + BRAKE_STOP_INSET
        self._stop_hi = lim.q_max - BRAKE_STOP_INSET
        self._brake_c = BRAKE_DAMPING * self.inner.config.kd
        self._brake_k = BRAKE_STIFFNESS * self.inner.config.kp
        self._half_inv_a_min = 0.5 / float(np.min(lim.a_max))
        self._payloads = (Payload(self.inner.model), Payload(self.mpc.model))

    @property
    def payload(self) -> float:
        """The held mass in the controller's models [kg]."""
        return self._payloads[0].mass

    def set_payload(self, mass: float) -> None:
        """Put a held mass [kg] at the TCP of the inner loop's and the MPC's Pinocchio models.

        The feed-forward (RNEA) then carries the object's weight, and the MPC's torque bounds
        see it; 0 restores the nominal models exactly.

        Raises:
            ConfigError: ``mass`` is not finite or is negative.
        """
        for payload in self._payloads:
            payload.set(mass)

    @property
    def gains(self) -> FloatArray:
        """The estimated actuator gain of each joint [-] (1: nominal)."""
        return self.adaptation.gain

    @property
    def holding(self) -> bool:
        """Whether the MPC holds the arm in TCP mode after repeated solver failures."""
        result = self.last_result
        return self.target is not None and result is not None and result.status is MpcStatus.HOLD

    def reset(
        self,
        t: float,
        q: npt.ArrayLike,
        v: npt.ArrayLike | None = None,
        *,
        keep_adaptation: bool = False,
    ) -> None:
        """Start at time ``t`` [s] from the measured state; no target: hold ``q``.

        Args:
            t: Time [s].
            q: Measured joint positions (7) [rad].
            v: Measured joint velocities (7) [rad/s], or None (at rest).
            keep_adaptation: Keep the actuator-gain estimate (a safe stop within an episode);
                otherwise every gain starts nominal again.
        """
        self.mpc.reset(q, v, t)
        if not keep_adaptation:
            self.adaptation.reset()
            self.friction.reset()
        self._state_prev = None
        self.saturated = False
        self.limit_braking = False
        self.target = None
        self.last_result = None
        self.counters = ArmCounters()
        self._tau_prev = None
        self._a_prev = None
        self._step = 0
        self._path = None

    def set_target(self, target: PoseReference, speed: float = 1.0) -> None:
        """Track a new TCP target from the next physics step (replans at once).

        Args:
            target: The TCP pose to reach: fixed (:class:`PoseTarget`) or moving (e.g. a
                :class:`~adaptarm.controller.cartesian.LinearMove`).
            speed: Scale in (0, 1] of the velocity bounds (slow approach near objects).
        """
        if not (math.isfinite(speed) and 0 < speed <= 1):
            raise ConfigError("speed scale", field="speed", value=speed, allowed="(0, 1]")
        if self._path is not None and self.reference is not None:
            # A path left before its end (the object moved during the approach): the MPC's
            # plan in force is the one from before the path, up to a metre of joint travel
            # away. Its first tick linearises about that plan and may fail; the stale plan
            # would then be the reference (seen: 0.67 rad from the arm, τmax reached). Seeded
            # with where the path's reference is now, its warm start and fallback are here.
            q_ref, v_ref, _ = self.reference
            self.mpc.reset(q_ref, v_ref, self._t_last)
        self.target = target
        self.speed = speed
        self._step = 0  # the next step runs an MPC tick: the first corrected command is now
        self._path = None

    def follow(self, path: JointPath, t0: float) -> None:
        """Track a timed joint path from time ``t0`` [s]; it ends at rest at its last point.

        The MPC is re-seeded at the path's end, so that a later TCP target starts there.
        """
        self._path = path
        self._path_t0 = t0
        self.target = None

    @property
    def path(self) -> tuple[JointPath, float] | None:
        """The joint path being followed and its start time [s], or None."""
        return None if self._path is None else (self._path, self._path_t0)

    @property
    def mode(self) -> str:
        """``"path"``, ``"tcp"`` or ``"hold"``."""
        if self._path is not None:
            return "path"
        return "tcp" if self.target is not None else "hold"

    def step(
        self,
        t: float,
        q: FloatArray,
        v: FloatArray,
        width: float = 0.08,
        tau_measured: FloatArray | None = None,
    ) -> FloatArray:
        """Joint torques (7) [N m] for this physics step.

        Args:
            t: Time [s].
            q: Measured joint positions (7) [rad].
            v: Measured joint velocities (7) [rad/s].
            width: Measured finger opening [m].
            tau_measured: The joint torques measured after the previous command (7) [N m], or
                None (no adaptation this step).

        Raises:
            SimulationError: If the measured state is not finite (no command is computed).
        """
        if not (all_finite(q) and all_finite(v)):
            raise SimulationError(
                "measured joint state is not finite", time=t, reason="nonfinite_state"
            )
        if tau_measured is not None and self._tau_prev is not None:
            self.adaptation.update(self._tau_prev, tau_measured)
            if self._state_prev is not None and self._step % FRICTION_EVERY == 0:
                # what the model does not explain of the applied torque over the last step
                q0, v0, w0 = self._state_prev
                a_meas = (v - v0) / self.physics_dt
                model = self.inner.inverse_dynamics(q0, v0, a_meas, w0)
                self.friction.update(np.asarray(tau_measured) - model, v0)
        self._state_prev = (q.copy(), v.copy(), float(width))
        self._t_last = t
        if self._step % self.steps_per_tick == 0 and self.target is not None:
            if self.holding and isinstance(getattr(self.target, "t0", None), float):
                # Re-plan after a hold: a moving target (a straight line in time) is paused
                # while the MPC holds, so that once the solver recovers the move goes on from
                # where it stopped instead of chasing a reference that ran on meanwhile.
                self.target.t0 += self.mpc.config.tick  # type: ignore[attr-defined]
            result = self.mpc.solve(t, q, v, self.target, width, speed=self.speed)
            self.last_result = result
            self.counters.ticks += 1
            self.counters.statuses[result.status.value] += 1
            self.counters.solve_times.append(result.solve_time)
        self._step += 1
        if self._path is not None:
            ref = self._path.sample(t - self._path_t0)
            q_ref, v_ref, a_ref = ref.q, ref.v, ref.a
            if t - self._path_t0 >= self._path.duration:
                # Arrived: hold the end point through the MPC (no target: it holds).
                self.mpc.reset(ref.q, None, t)
                self._path = None
        else:
            plan = self.mpc.plan
            if plan is None:
                raise ConfigError("call reset() before step()", field="plan")
            q_ref, v_ref, a_ref = plan.sample(t)
        if self._a_prev is not None:
            # The plan's acceleration is piecewise constant (it steps at node boundaries and
            # when a new plan arrives); limiting its change per step keeps the commanded jerk
            # within q⃛max — the reference stays jerk-limited by construction.
            step = self._jerk_step
            # np.minimum/np.maximum rather than np.clip (the same numbers, NaN included):
            # np.clip's wrapper costs ~4 µs a call, three calls every physics step here.
            a_ref = np.minimum(np.maximum(a_ref, self._a_prev - step), self._a_prev + step)
        self._a_prev = a_ref
        self.reference = (q_ref, v_ref, a_ref)
        tau = self.inner.torque(q, v, q_ref, v_ref, a_ref, width)
        tau = self._limit_brake(q, v, tau)
        tau = self.adaptation.compensate(tau + self.friction.compensation(v_ref))
        if self._tau_prev is not None:
            step = self.limits.dtau_max * self.physics_dt
            limited = np.minimum(np.maximum(tau, self._tau_prev - step), self._tau_prev + step)
            if (limited != tau).any():
                self.counters.rate_limited += 1
            tau = limited
        clipped = np.minimum(np.maximum(tau, self._tau_lo), self.limits.tau_max)
        self.saturated = bool((clipped != tau).any())
        self.counters.saturated += self.saturated
        tau = clipped
        self._tau_prev = tau
        return tau

    def _limit_brake(self, q: FloatArray, v: FloatArray, tau: FloatArray) -> FloatArray:
        """Add braking torque on joints that could no longer stop inside their limits.

        The MPC replans from the measured state every tick and the impedance only tracks its
        plan, so a torque the models do not know (a finger pressed on the table, a push) that
        drives a joint toward its limit is resisted by ten milliseconds' tracking error alone,
        and every plan is anchored where the arm has been pushed to — seen: joint 6 driven
        0.6 rad/s into its limit by a contact while the MPC braked at q̈max on paper. This
        brake is the inner loop's own reflex, as libfranka's position-limit reflex is the
        robot's: a joint moving toward its limit faster than ``sqrt(2 q̈max s)`` (s: distance
        to the stop point ``BRAKE_STOP_INSET`` inside the limit, less ``BRAKE_LEAD`` of
        travel) gets a damping torque on the excess speed, and one past the stop point a
        spring back; the torque rate limiter and the τmax clip still apply after it.
        """
        up = self._stop_hi - q  # distance to the upper stop point, ≥ 0 inside
        down = q - self._stop_lo
        # The common case, far from every limit for the fastest joint at the lowest q̈max:
        # nothing below can act (each joint's allowed speed exceeds its speed), and the
        # element-wise test costs ≈ 10 µs a physics step that this one saves.
        speed = float(np.abs(v).max())
        if min(float(up.min()), float(down.min())) > speed * (
            speed * self._half_inv_a_min + BRAKE_LEAD
        ):
            self.limit_braking = False
            return tau
        a = self.limits.a_max
        v_up = np.sqrt(2.0 * a * np.maximum(up - BRAKE_LEAD * np.maximum(v, 0.0), 0.0))
        v_down = np.sqrt(2.0 * a * np.maximum(down + BRAKE_LEAD * np.minimum(v, 0.0), 0.0))
        over = np.maximum(v - v_up, 0.0) - np.maximum(-v_down - v, 0.0)  # signed excess
        past = np.minimum(up, 0.0) - np.minimum(down, 0.0)  # signed, negative above
        active = (over != 0.0) | (past != 0.0)
        self.limit_braking = bool(active.any())
        if not self.limit_braking:
            return tau
        self.counters.limit_braked += 1
        return tau - self._brake_c * over + self._brake_k * past
