r"""Joint-space impedance with model-based feed-forward: the inner loop at the physics rate.

.. math::

    \tau = \mathrm{RNEA}(q, \dot q, \ddot q_\mathrm{ref}) + D \dot q
           + K_p (q_\mathrm{ref} - q) + K_d (\dot q_\mathrm{ref} - \dot q)

RNEA (Pinocchio) gives the rigid-body torques of the reference acceleration plus Coriolis and
gravity, :math:`D` the model's viscous joint damping. The PD terms absorb what the model does not
know. Used between MPC ticks and, until the MPC lands, to track Ruckig references directly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from adaptarm.errors import ConfigError
from adaptarm.models.limits import readonly_vector
from adaptarm.models.robot import RobotConfig, arm_velocity_indices, build_pinocchio_model

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, kw_only=True, eq=False)
class ImpedanceConfig:
    """Gains of the joint impedance.

    Attributes:
        kp: Joint stiffness (7) [N m/rad].
        kd: Joint damping (7) [N m s/rad].
    """

    kp: FloatArray = field(
        default_factory=lambda: readonly_vector(600, 600, 600, 600, 250, 150, 50)
    )
    kd: FloatArray = field(default_factory=lambda: readonly_vector(50, 50, 50, 50, 30, 25, 15))

    def __post_init__(self) -> None:
        for name in ("kp", "kd"):
            arr = np.array(getattr(self, name), dtype=np.float64)
            if arr.shape != (7,) or not np.isfinite(arr).all() or np.any(arr < 0):
                raise ConfigError(
                    "must be 7 finite gains ≥ 0", field=name, value=arr, allowed="≥ 0"
                )
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)


class JointImpedance:
    """Computes arm torques that track a joint reference (q, v, a).

    Args:
        config: Gains.
        robot: The robot's nominal parameters (the controller's model of the arm).
    """

    def __init__(self, config: ImpedanceConfig | None = None, robot: RobotConfig | None = None):
        self.config = config or ImpedanceConfig()
        self.robot = robot or RobotConfig()
        self.model = build_pinocchio_model(self.robot)
        self.data = self.model.createData()
        self._arm = arm_velocity_indices(self.model)
        self._q = pin.neutral(self.model)
        self._v = np.zeros(self.model.nv)
        self._a = np.zeros(self.model.nv)

    def inverse_dynamics(
        self, q: FloatArray, v: FloatArray, a: FloatArray, finger_width: float = 0.08
    ) -> FloatArray:
        """The model's joint torques (7) [N m] for the arm state and accelerations ``a``.

        Rigid-body dynamics (RNEA, with any payload set) plus the nominal viscous damping: what
        the drives would apply on a frictionless arm of the nominal model.
        """
        arm = self._arm
        self._q[arm] = q
        self._q[-2:] = 0.5 * finger_width
        self._v[arm] = v
        self._a[arm] = a
        tau = pin.rnea(self.model, self.data, self._q, self._v, self._a)[arm]
        return np.asarray(tau + self.robot.damping * v, dtype=np.float64)

    def torque(
        self,
        q: FloatArray,
        v: FloatArray,
        q_ref: FloatArray,
        v_ref: FloatArray,
        a_ref: FloatArray,
        finger_width: float = 0.08,
    ) -> FloatArray:
        """Return the arm torques (7) [N m] for the measured state and the reference.

        Args:
            q: Measured arm positions (7) [rad].
            v: Measured arm velocities (7) [rad/s].
            q_ref: Reference positions (7) [rad].
            v_ref: Reference velocities (7) [rad/s].
            a_ref: Reference accelerations (7) [rad/s^2].
            finger_width: Measured opening [m] (the fingers' pose changes the hand's inertia).
        """
        tau = self.inverse_dynamics(q, v, a_ref, finger_width)
        tau += self.config.kp * (q_ref - q) + self.config.kd * (v_ref - v)
        return tau
