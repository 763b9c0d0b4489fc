r"""Online adaptation of the arm's actuator gains from the joint torque sensors.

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
        if not isinstance(self.enabled, bool):
            raise ConfigError(
                "must be true or false", field="enabled", value=self.enabled, allowed="bool"
            )
        for name in ("time_constant", "torque_floor"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ConfigError("must be finite and > 0", field=name, value=value, allowed="> 0")
        if not (isinstance(self.gain_min, int | float) and 0.0 < self.gain_min <= 1.0):
            raise ConfigError(
                "must lie in (0, 1]", field="gain_min", value=self.gain_min, allowed="(0, 1]"
            )
        if not (isinstance(self.gain_max, int | float) and 1.0 <= self.gain_max <= 10.0):
            raise ConfigError(
                "must lie in [1, 10]", field="gain_max", value=self.gain_max, allowed="[1, 10]"
            )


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
        ok = np.isfinite(c) & np.isfinite(m)
        if not np.any(ok):
            return self.gain
        lam = self._lam
        self._sxy[ok] = lam * self._sxy[ok] + c[ok] * m[ok]
        self._sxx[ok] = lam * self._sxx[ok] + c[ok] * c[ok]
        self.gain = (self._sxy + self._rho) / (self._sxx + self._rho)
        return self.gain

    def compensate(self, tau: FloatArray) -> FloatArray:
        """The command that makes the joints apply ``tau`` [N m] at the estimated gains."""
        if not self.config.enabled:
            return tau
        cfg = self.config
        return np.asarray(tau / np.clip(self.gain, cfg.gain_min, cfg.gain_max), dtype=np.float64)
