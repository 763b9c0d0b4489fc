r"""Online adaptation: actuator gains, joint friction, and mass and friction per material.

The actuator gains and the joint friction are fitted from the joint torque sensors
(:class:`ActuatorGainEstimator`, :class:`JointFrictionEstimator`); the grip's mass and friction
per material from weighings and slips (:class:`GripMemory`).

**Actuator gains.**
A drive that has lost strength (a worn gear, a hot motor, a weak amplifier) applies
:math:`\tau_\mathrm{applied} = g\,\tau_\mathrm{cmd}` with an unknown gain :math:`g \ne 1` per
joint. The inner loop's feed-forward assumes :math:`g = 1`, so gravity is then under- or
over-compensated and the arm sags away from its plan (with :math:`g = 0.7`, 30 % of the holding
torque is missing). The Panda's link-side torque sensors measure :math:`\tau_\mathrm{applied}`
(the world's ``SensorReadings.tau``), so :math:`g` is observable one step after every command.

Per joint, an exponentially weighted least-squares fit of measured on commanded torque,
regularised toward the nominal gain 1:

.. math::

    S_{xy} \leftarrow \lambda S_{xy} + c\,m, \qquad
    S_{xx} \leftarrow \lambda S_{xx} + c^2, \qquad
    \hat g = \frac{S_{xy} + \rho}{S_{xx} + \rho}, \qquad
    \rho = \frac{\tau_\mathrm{floor}^2}{1 - \lambda}, \qquad
    \lambda = e^{-\Delta t / T}

with :math:`c` the command sent on the previous step and :math:`m` the torque measured after it.
:math:`\rho` is the weight of a steady command of :math:`\tau_\mathrm{floor}`: a joint that
carries less torque than that keeps an estimate near 1 (its gain is not observable, and does
not matter). The compensated command is :math:`\tau / \mathrm{clip}(\hat g, g_\min, g_\max)`;
the arm controller clips it to :math:`\tau_\max` and rate-limits it afterwards, so the
compensation never exceeds a limit. The fit uses only the commands and the measurements, never
its own output, so it cannot destabilise the loop it serves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from adaptarm._schema import all_finite, as_bool, as_float
from adaptarm.errors import ConfigError

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class GainAdaptationConfig:
    """Settings of the actuator-gain estimate.

    Attributes:
        enabled: Compensate the estimated gains (False: estimate only).
        time_constant: Forgetting time T of the fit [s] (> 0).
        torque_floor: Command [N m] below which a joint's gain is not trusted (> 0).
        gain_min: Smallest gain compensated, in (0, 1] (a weaker joint is compensated only
            this far; the watchdog stops the arm then).
        gain_max: Largest gain compensated, in [1, 10].
    """

    enabled: bool = True
    time_constant: float = 0.1  # [s]
    torque_floor: float = 2.0  # [N m]
    gain_min: float = 0.4
    gain_max: float = 1.6

    def __post_init__(self) -> None:
        as_bool(self.enabled, field="enabled")
        for name in ("time_constant", "torque_floor"):
            as_float(getattr(self, name), field=name, positive=True)
        as_float(self.gain_min, field="gain_min", positive=True, hi=1.0)
        as_float(self.gain_max, field="gain_max", lo=1.0, hi=10.0)


class ActuatorGainEstimator:
    """Per-joint actuator gains fitted from commanded and measured torques.

    Args:
        dt: Physics step [s] (one update per step).
        config: Settings.
        n: Number of joints.
    """

    def __init__(self, dt: float, config: GainAdaptationConfig | None = None, n: int = 7) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ConfigError("must be finite and > 0 s", field="dt", value=dt, allowed="> 0 s")
        self.config = config or GainAdaptationConfig()
        self.n = n
        self._lam = math.exp(-dt / self.config.time_constant)
        self._rho = self.config.torque_floor**2 / (1.0 - self._lam)
        self.reset()

    def reset(self) -> None:
        """Forget the fit: every gain nominal (1)."""
        self._sxy = np.zeros(self.n)
        self._sxx = np.zeros(self.n)
        #: The current estimate of each joint's gain [-] (unclipped).
        self.gain: FloatArray = np.ones(self.n)

    def update(self, commanded: npt.ArrayLike, measured: npt.ArrayLike) -> FloatArray:
        """Add one (command, measured torque) pair [N m]; returns the new estimate.

        A non-finite measurement is skipped (a sensor dropout is not evidence).
        """
        c = np.asarray(commanded, dtype=np.float64)
        m = np.asarray(measured, dtype=np.float64)
        lam = self._lam
        if all_finite(c) and all_finite(m):  # every physics step: the sums without the masks
            self._sxy = lam * self._sxy + c * m
            self._sxx = lam * self._sxx + c * c
            self.gain = (self._sxy + self._rho) / (self._sxx + self._rho)
            return self.gain
        ok = np.isfinite(c) & np.isfinite(m)
        if ok.any():
            self._sxy[ok] = lam * self._sxy[ok] + c[ok] * m[ok]
            self._sxx[ok] = lam * self._sxx[ok] + c[ok] * c[ok]
        else:
            return self.gain
        self.gain = (self._sxy + self._rho) / (self._sxx + self._rho)
        return self.gain

    def compensate(self, tau: FloatArray) -> FloatArray:
        """The command that makes the joints apply ``tau`` [N m] at the estimated gains."""
        if not self.config.enabled:
            return tau
        cfg = self.config
        gain = np.minimum(np.maximum(self.gain, cfg.gain_min), cfg.gain_max)  # np.clip, faster
        return np.asarray(tau / gain, dtype=np.float64)


# ----------------------------------------------------------------------------- joint friction
#: Joint speed [rad/s] at which the prior weighs the viscous term (a typical moving joint).
PRIOR_SPEED = 0.5


@dataclass(frozen=True, kw_only=True)
class FrictionAdaptationConfig:
    """Settings of the joint-friction estimate (:class:`JointFrictionEstimator`).

    Attributes:
        enabled: Compensate the estimated friction in the inner loop (False: estimate only).
        time_constant: Forgetting time of the fit [s] (> 0).
        min_speed: Joint speed [rad/s] below which a sample is not used (the sign of the
            Coulomb term is not defined at rest; > 0).
        smoothing_speed: Reference speed [rad/s] over which the compensated Coulomb term
            goes from 0 to full (tanh; > 0).
        coulomb_max: Largest Coulomb friction estimated [N m] (≥ 0).
        viscous_max: Largest extra viscous friction estimated [N m s/rad] (≥ 0).
        prior_weight: Weight of the prior (no friction) in samples' worth (≥ 0), for the
            viscous term at a speed of ``PRIOR_SPEED``.
    """

    enabled: bool = True
    time_constant: float = 2.0  # [s]
    min_speed: float = 0.02  # [rad/s]
    smoothing_speed: float = 0.01  # [rad/s]
    coulomb_max: float = 2.0  # [N m]
    viscous_max: float = 5.0  # [N m s/rad]
    prior_weight: float = 5.0

    def __post_init__(self) -> None:
        as_bool(self.enabled, field="enabled")
        for name in ("time_constant", "min_speed", "smoothing_speed"):
            as_float(getattr(self, name), field=name, positive=True)
        for name in ("coulomb_max", "viscous_max", "prior_weight"):
            as_float(getattr(self, name), field=name, lo=0.0)


class JointFrictionEstimator:
    r"""Per-joint Coulomb and viscous friction fitted from the joint torque residuals.

    The torque sensors measure what the drives apply; what the rigid-body model does not
    explain of it is the joints' friction (beyond the nominal viscous damping the model
    carries):

    .. math::

        r = \tau_\mathrm{measured} - \mathrm{RNEA}(q, \dot q, \ddot q) - d\,\dot q
          \approx c\,\mathrm{sign}(\dot q) + b\,\dot q

    with :math:`\ddot q` the finite difference of the measured velocities over the step. Per
    joint an exponentially weighted least-squares fit of :math:`(c, b)` on the samples where
    the joint moves faster than ``min_speed``, regularised toward no friction by
    ``prior_weight`` samples and clipped to ``[0, coulomb_max]``, ``[0, viscous_max]``.
    The inner loop adds :math:`\hat c \tanh(\dot q_\mathrm{ref}/v_s) + \hat b\,\dot
    q_\mathrm{ref}` to its command (feed-forward on the reference, never on the measured
    velocity, so it cannot destabilise the loop).

    Why it is needed: the MPC re-plans from the measured state every tick, so its first node
    is only a small step ahead of the arm; where the joints' dry friction exceeds the
    impedance's pull over that step, the arm stops short of its target. A worn arm (3× joint
    friction) stopped 9 mm from a grasp pose, enough for a finger to land on a metal
    cylinder (``grasp_failed``, ``reason: contact``, in every worn episode).

    Args:
        dt: Physics step [s].
        config: Settings.
        n: Number of joints.
    """

    def __init__(
        self, dt: float, config: FrictionAdaptationConfig | None = None, n: int = 7
    ) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ConfigError("must be finite and > 0 s", field="dt", value=dt, allowed="> 0 s")
        self.config = config or FrictionAdaptationConfig()
        self.n = n
        self._lam = math.exp(-dt / self.config.time_constant)
        self.reset()

    def reset(self) -> None:
        """Forget the fit: no friction."""
        w = self.config.prior_weight
        # normal equations of (c, b) per joint, with the prior's weight on the diagonal; kept
        # as arrays of their entries (a closed-form 2×2 solve: this runs every physics step)
        self._a11 = np.full(self.n, w)
        self._a12 = np.zeros(self.n)
        self._a22 = np.full(self.n, w * PRIOR_SPEED**2)
        self._y1 = np.zeros(self.n)
        self._y2 = np.zeros(self.n)
        #: Coulomb friction of each joint [N m].
        self.coulomb: FloatArray = np.zeros(self.n)
        #: Extra viscous friction of each joint [N m s/rad].
        self.viscous: FloatArray = np.zeros(self.n)

    def update(self, residual: npt.ArrayLike, v: npt.ArrayLike) -> None:
        """Add one step's torque residual [N m] at joint velocities ``v`` [rad/s].

        Non-finite samples and joints slower than ``min_speed`` are skipped.
        """
        r = np.asarray(residual, dtype=np.float64)
        vel = np.asarray(v, dtype=np.float64)
        cfg = self.config
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(r) & np.isfinite(vel) & (np.abs(vel) > cfg.min_speed)
        if not ok.any():
            return
        lam = self._lam
        keep = 1.0 - lam
        w = cfg.prior_weight
        sgn = np.where(ok, np.sign(vel), 0.0)
        vel = np.where(ok, vel, 0.0)
        r = np.where(ok, r, 0.0)
        f = np.where(ok, lam, 1.0)  # joints without a sample keep their sums
        p = np.where(ok, keep, 0.0)
        self._a11 = f * self._a11 + sgn * sgn + p * w
        self._a12 = f * self._a12 + sgn * vel
        self._a22 = f * self._a22 + vel * vel + p * w * PRIOR_SPEED**2
        self._y1 = f * self._y1 + sgn * r
        self._y2 = f * self._y2 + vel * r
        det = self._a11 * self._a22 - self._a12 * self._a12
        c = (self._a22 * self._y1 - self._a12 * self._y2) / det
        b = (self._a11 * self._y2 - self._a12 * self._y1) / det
        # np.minimum/np.maximum: np.clip's numbers (NaN included) without its wrapper's cost
        self.coulomb = np.where(ok, np.minimum(np.maximum(c, 0.0), cfg.coulomb_max), self.coulomb)
        self.viscous = np.where(ok, np.minimum(np.maximum(b, 0.0), cfg.viscous_max), self.viscous)

    def compensation(self, v_ref: FloatArray) -> FloatArray:
        """The feed-forward [N m] for the reference velocities ``v_ref`` (0 when disabled)."""
        if not self.config.enabled:
            return np.zeros(self.n)
        smooth = np.tanh(np.asarray(v_ref) / self.config.smoothing_speed)
        return np.asarray(self.coulomb * smooth + self.viscous * v_ref, dtype=np.float64)


# ------------------------------------------------------------------------------- grip memory
@dataclass(frozen=True, kw_only=True)
class GripMemoryConfig:
    """Settings of the per-material memory of mass and friction (:class:`GripMemory`).

    Attributes:
        enabled: Use the memory when sizing squeezes (False: the catalog's values, as before).
        slip_factor: Factor on a material's friction estimate each time an object of it slides
            out of the closed hand on a lift, in (0, 1).
        min_friction_scale: Lowest friction estimate, as a fraction of the catalog's, in
            (0, 1].
        mass_weight: Weight of a new weighing in the mass estimate (exponential average), in
            (0, 1].
        mass_scale_range: Range of the mass estimate, as a multiple of the catalog's
            density × volume: ``(low, high)`` with 0 < low ≤ 1 ≤ high ≤ 10.
        regrip_ratio: Weighed / expected mass above which the squeeze is raised at once, before
            the transport (> 1).
    """

    enabled: bool = True
    slip_factor: float = 0.5
    min_friction_scale: float = 0.2
    mass_weight: float = 0.5
    mass_scale_range: tuple[float, float] = (0.3, 3.0)
    regrip_ratio: float = 1.15

    def __post_init__(self) -> None:
        as_bool(self.enabled, field="enabled")
        for name in ("slip_factor", "min_friction_scale", "mass_weight"):
            as_float(getattr(self, name), field=name, positive=True, hi=1.0)
        if self.slip_factor == 1.0:
            raise ConfigError(
                "a slip must lower the estimate", field="slip_factor", value=1.0, allowed="(0, 1)"
            )
        lo_m, hi_m = (float(x) for x in self.mass_scale_range)
        if not (0.0 < lo_m <= 1.0 <= hi_m <= 10.0):
            raise ConfigError(
                "(low, high) with 0 < low ≤ 1 ≤ high ≤ 10",
                field="mass_scale_range",
                value=self.mass_scale_range,
                allowed="0 < low ≤ 1 ≤ high ≤ 10",
            )
        if as_float(self.regrip_ratio, field="regrip_ratio", lo=1.0) == 1.0:
            raise ConfigError(
                "must be > 1", field="regrip_ratio", value=self.regrip_ratio, allowed="> 1"
            )


class GripMemory:
    """What the hand has learned about each material's true mass and friction.

    The catalog gives a density and a friction coefficient per material; the world may differ
    (a wet part, a heavier batch). Two observations correct it, material by material, and are
    kept across objects and episodes for as long as the supervisor lives:

    * **weighing** — after each lift the wrist F/T sensor weighs the payload; the ratio of the
      weighed to the expected mass enters an exponential average (``mass_weight``), so the next
      squeeze of that material is sized for the mass seen;
    * **slip** — an object that slid out of the closed hand on the lift had less friction than
      assumed (the squeeze was sized for the catalog's friction with a safety factor): its
      material's friction estimate is multiplied by ``slip_factor`` (down to
      ``min_friction_scale``). The squeeze the grip model asks for grows as 1/μ, so a slip
      roughly doubles the next squeeze — what the supervisor did before for one object only, now
      remembered.

    A slip shows only the demand of the grip, mass over friction (the object was not weighed:
    it fell out). When a weighing later finds the material heavier, the friction estimate is
    raised so that the demand stays what the slips showed (at most the catalog's friction):
    booking the same evidence on both would ask for far more force than needed — or more than
    the hand has, and the object would be reported as impossible to hold.

    Nothing here raises a force past a limit: the supervisor still caps every squeeze at the
    crush limit of the held object and the hand's force limit.

    Args:
        config: Settings.
    """

    def __init__(self, config: GripMemoryConfig | None = None) -> None:
        self.config = config or GripMemoryConfig()
        self._mass: dict[str, float] = {}
        self._friction: dict[str, float] = {}
        #: Weighings and slips seen, per material.
        self.weighings: dict[str, int] = {}
        self.slips: dict[str, int] = {}

    def reset(self) -> None:
        """Forget everything: every material as the catalog says."""
        self._mass.clear()
        self._friction.clear()
        self.weighings.clear()
        self.slips.clear()

    def mass_scale(self, material: str) -> float:
        """True / catalog mass of ``material`` as estimated (1 when unknown or disabled)."""
        return self._mass.get(material, 1.0) if self.config.enabled else 1.0

    def friction_scale(self, material: str) -> float:
        """True / catalog friction of ``material`` as estimated (1 when unknown or disabled)."""
        return self._friction.get(material, 1.0) if self.config.enabled else 1.0

    def weighed(self, material: str, expected_kg: float, measured_kg: float) -> float:
        """Record a weighing; returns the new mass scale of ``material``.

        A non-finite or non-positive reading, or a non-positive expectation, is skipped (a
        sensor fault is not evidence).
        """
        if not (
            math.isfinite(expected_kg)
            and math.isfinite(measured_kg)
            and expected_kg > 0
            and measured_kg > 0
        ):
            return self.mass_scale(material)
        lo, hi = self.config.mass_scale_range
        ratio = min(max(measured_kg / expected_kg, lo), hi)
        old = self._mass.get(material)
        w = self.config.mass_weight
        new = ratio if old is None else (1.0 - w) * old + w * ratio
        self._mass[material] = new
        friction = self._friction.get(material)
        if friction is not None:
            # The slips were seen before the object could be weighed, so they measured the
            # grip's demand, mass over friction, and were booked on friction alone. Keep that
            # demand and let the mass explain its part: μ ← m_new / (m_old / μ), at most the
            # catalog's (then the weighing alone sets the demand).
            demand = (1.0 if old is None else old) / friction
            self._friction[material] = min(max(new / demand, self.config.min_friction_scale), 1.0)
        self.weighings[material] = self.weighings.get(material, 0) + 1
        return self.mass_scale(material)

    def slipped(self, material: str) -> float:
        """Record a slip-out on a lift; returns the new friction scale of ``material``."""
        cfg = self.config
        old = self._friction.get(material, 1.0)
        self._friction[material] = max(old * cfg.slip_factor, cfg.min_friction_scale)
        self.slips[material] = self.slips.get(material, 0) + 1
        return self.friction_scale(material)

    def snapshot(self) -> dict[str, dict[str, float]]:
        """Per material: the mass and friction scales and the evidence counts (for logs)."""
        names = sorted(set(self._mass) | set(self._friction))
        return {
            m: {
                "mass_scale": round(self._mass.get(m, 1.0), 4),
                "friction_scale": round(self._friction.get(m, 1.0), 4),
                "weighings": self.weighings.get(m, 0),
                "slips": self.slips.get(m, 0),
            }
            for m in names
        }
