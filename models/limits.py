"""The Franka Panda's published limits, in one frozen object used by every layer.

Values are libfranka's (Franka Control Interface documentation, "Robot and interface
specifications"); the joint position limits also stand in the URDF of ``example-robot-data`` and a
test checks that the two agree.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from adaptarm.errors import ConfigError

FloatArray = npt.NDArray[np.float64]


def readonly_vector(*values: float) -> FloatArray:
    """A read-only float64 vector of ``values`` (for frozen configuration defaults)."""
    out = np.array(values, dtype=np.float64)
    out.setflags(write=False)
    return out


# eq=False: the fields are arrays, for which == is elementwise; compare fields explicitly.
@dataclass(frozen=True, kw_only=True, eq=False)
class PandaLimits:
    """Joint, Cartesian, gripper and payload limits of the Panda.

    All arrays have one entry per arm joint (7) and are read-only.

    Attributes:
        q_min: Lower joint position limits [rad].
        q_max: Upper joint position limits [rad].
        v_max: Joint speed limits [rad/s].
        a_max: Joint acceleration limits [rad/s^2].
        j_max: Joint jerk limits [rad/s^3].
        tau_max: Joint torque limits [N m].
        dtau_max: Joint torque rate limit [N m/s].
        tcp_speed_max: Cartesian translational speed limit of the flange [m/s].
        tcp_accel_max: Cartesian translational acceleration limit [m/s^2].
        tcp_jerk_max: Cartesian translational jerk limit [m/s^3].
        gripper_width_max: Largest opening between the fingers [m].
        gripper_force_max: Largest continuous squeeze force of the Franka Hand [N].
        gripper_speed_max: Largest closing/opening speed of the width [m/s].
        payload_max: Largest payload the arm is rated for [kg].
    """

    q_min: FloatArray = field(
        default_factory=lambda: readonly_vector(
            -2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973
        )
    )
    q_max: FloatArray = field(
        default_factory=lambda: readonly_vector(
            2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973
        )
    )
    v_max: FloatArray = field(
        default_factory=lambda: readonly_vector(2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)
    )
    a_max: FloatArray = field(
        default_factory=lambda: readonly_vector(15, 7.5, 10, 12.5, 15, 20, 20)
    )
    j_max: FloatArray = field(
        default_factory=lambda: readonly_vector(7500, 3750, 5000, 6250, 7500, 10000, 10000)
    )
    tau_max: FloatArray = field(default_factory=lambda: readonly_vector(87, 87, 87, 87, 12, 12, 12))
    dtau_max: FloatArray = field(default_factory=lambda: readonly_vector(*([1000.0] * 7)))
    tcp_speed_max: float = 1.7  # [m/s]
    tcp_accel_max: float = 13.0  # [m/s^2]
    tcp_jerk_max: float = 6500.0  # [m/s^3]
    gripper_width_max: float = 0.08  # [m]
    gripper_force_max: float = 70.0  # [N]
    gripper_speed_max: float = 0.1  # [m/s]
    payload_max: float = 3.0  # [kg]

    def __post_init__(self) -> None:
        for name in ("q_min", "q_max", "v_max", "a_max", "j_max", "tau_max", "dtau_max"):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.shape != (7,) or not np.all(np.isfinite(arr)):
                raise ConfigError(
                    "must be 7 finite numbers", field=name, value=arr, allowed="shape (7,)"
                )
            arr = arr.copy()
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
            if name != "q_min" and name != "q_max" and np.any(arr <= 0):
                raise ConfigError("must be strictly positive", field=name, value=arr, allowed="> 0")
        if np.any(self.q_min >= self.q_max):
            raise ConfigError(
                "lower limits must lie below upper limits",
                field="q_min",
                value=self.q_min,
                allowed=f"< q_max = {self.q_max}",
            )
        for name in (
            "tcp_speed_max",
            "tcp_accel_max",
            "tcp_jerk_max",
            "gripper_width_max",
            "gripper_force_max",
            "gripper_speed_max",
            "payload_max",
        ):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError("must be finite and > 0", field=name, value=value, allowed="> 0")

    @property
    def q_mid(self) -> FloatArray:
        """Middle of the joint range [rad]."""
        return 0.5 * (self.q_min + self.q_max)

    def scaled(self, fraction: float) -> PandaLimits:
        """Return limits whose v/a/j maxima are ``fraction`` of these (0 < fraction ≤ 1).

        Planners use a fraction below one so that tracking error never reaches the hard limit.
        """
        if not 0.0 < fraction <= 1.0:
            raise ConfigError(
                "fraction must lie in (0, 1]", field="fraction", value=fraction, allowed="(0, 1]"
            )
        return PandaLimits(
            q_min=self.q_min,
            q_max=self.q_max,
            v_max=self.v_max * fraction,
            a_max=self.a_max * fraction,
            j_max=self.j_max * fraction,
            tau_max=self.tau_max,
            dtau_max=self.dtau_max,
            tcp_speed_max=self.tcp_speed_max,
            tcp_accel_max=self.tcp_accel_max,
            tcp_jerk_max=self.tcp_jerk_max,
            gripper_width_max=self.gripper_width_max,
            gripper_force_max=self.gripper_force_max,
            gripper_speed_max=self.gripper_speed_max,
            payload_max=self.payload_max,
        )


#: The limits every layer uses unless told otherwise.
PANDA_LIMITS = PandaLimits()
