"""The residual's action: a symmetric ``Box(-1, 1)`` scaled to a bounded :class:`Residual`.

The scaling is linear (the speed entry only below zero) and exact at zero: the zero action is
``Residual()``, the supervisor's own references, bit for bit. The bounds keep the safety
monitor's limits and the crush limits in force: the supervisor still caps the squeeze at the
held object's crush limit and the hand's force limit, and the speed scale at 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from adaptarm.controller.supervisor import Residual
from adaptarm.errors import ConfigError
from adaptarm.policies.observation import ACTION_SIZE


@dataclass(frozen=True, kw_only=True)
class ActionConfig:
    """Largest corrections, reached at an action of ±1.

    Attributes:
        max_tcp_offset: Largest offset of the grasp TCP position per axis [m].
        max_yaw: Largest offset of the grasp yaw [rad].
        max_grip_force: Largest offset of the squeeze force [N].
        max_speed_change: Largest reduction of the speed scale from 1 [-] (≤ 0.5: the scale
            stays in [0.5, 1]; positive actions leave it at 1).
    """

    max_tcp_offset: float = 0.015  # [m]
    max_yaw: float = 0.15  # [rad]
    max_grip_force: float = 8.0  # [N]
    max_speed_change: float = 0.5  # [-]

    def __post_init__(self) -> None:
        bounds = {
            "max_tcp_offset": 0.05,
            "max_yaw": math.pi / 4,
            "max_grip_force": 20.0,
            "max_speed_change": 0.5,
        }
        for name, hi in bounds.items():
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and 0 <= value <= hi):
                raise ConfigError("out of range", field=name, value=value, allowed=f"[0, {hi}]")

    def residual(self, action: npt.ArrayLike) -> Residual:
        """The residual of an action (clipped to [-1, 1] first).

        Args:
            action: Six numbers: TCP offset x, y, z; yaw; grip force; speed scale.

        Returns:
            The bounded residual (``Residual()`` exactly for the zero action).

        Raises:
            ConfigError: If the action is not six finite numbers.
        """
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (ACTION_SIZE,) or not np.all(np.isfinite(a)):
            raise ConfigError(
                f"an action is {ACTION_SIZE} finite numbers, got {a!r}",
                field="action",
                value=action,
                allowed=f"{ACTION_SIZE} numbers in [-1, 1]",
            )
        a = np.clip(a, -1.0, 1.0)
        offset = a[:3] * self.max_tcp_offset
        return Residual(
            tcp_offset=(float(offset[0]), float(offset[1]), float(offset[2])),
            yaw=float(a[3] * self.max_yaw),
            grip_force=float(a[4] * self.max_grip_force),
            # Only slowing down: the supervisor caps the scale at 1, where its nominal speeds
            # are the safe ones (1.5× straight-line speeds exceeded the joint speed limits).
            speed_scale=float(1.0 + min(a[5], 0.0) * self.max_speed_change),
        )
