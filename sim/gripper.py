"""The Franka Hand's own controller: move to a width, or grasp with a force.

A real Franka Hand takes ``move(width, speed)`` and ``grasp(width, speed, force)`` and closes its
own loop in firmware. This is that firmware, run at the physics rate: the width reference moves
toward the target at the commanded speed, a PD law tracks it, and the output saturates at the
commanded force. When the fingers meet an object narrower than the target, the PD term grows
until it saturates, so each finger then presses with exactly the commanded force: position
control in free motion, force control in contact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from adaptarm.errors import ConfigError
from adaptarm.models.limits import PANDA_LIMITS, PandaLimits


@dataclass(frozen=True, kw_only=True)
class GripperCommand:
    """What the hand is asked to do.

    Attributes:
        width: Target opening between the fingers [m], in [0, gripper_width_max].
        force: Largest squeeze force per finger [N], in [0, gripper_force_max].
        speed: Speed of the width reference [m/s], in (0, gripper_speed_max].
    """

    width: float = 0.08  # [m]
    force: float = 20.0  # [N]
    speed: float = 0.1  # [m/s]

    def validate(self, limits: PandaLimits = PANDA_LIMITS) -> None:
        """Raise :class:`ConfigError` if a field is non-finite or outside the hand's range."""
        checks = (
            ("width", self.width, 0.0, limits.gripper_width_max, False),
            ("force", self.force, 0.0, limits.gripper_force_max, False),
            ("speed", self.speed, 0.0, limits.gripper_speed_max, True),
        )
        for name, value, lo, hi, open_lo in checks:
            bad = not math.isfinite(value) or value > hi or value < lo or (open_lo and value <= lo)
            if bad:
                bracket = "(" if open_lo else "["
                raise ConfigError(
                    "gripper command out of range",
                    field=f"gripper.{name}",
                    value=value,
                    allowed=f"{bracket}{lo}, {hi}]",
                )

    @staticmethod
    def open(speed: float = 0.1) -> GripperCommand:
        """Open fully."""
        return GripperCommand(width=PANDA_LIMITS.gripper_width_max, force=40.0, speed=speed)


@dataclass
class HandController:
    """PD width tracking with force saturation; one :meth:`update` per physics step.

    Attributes:
        kp: Width stiffness [N/m].
        kd: Width damping [N s/m].
        width_ref: The width reference now [m]; it moves toward the command at its speed.
    """

    kp: float = 3000.0  # [N/m]
    kd: float = 40.0  # [N s/m]
    width_ref: float = PANDA_LIMITS.gripper_width_max  # [m]

    def reset(self, width: float) -> None:
        """Start the reference at the measured width [m]."""
        self.width_ref = width

    def update(self, command: GripperCommand, width: float, width_rate: float, dt: float) -> float:
        """Return the tendon force [N] (negative closes) for one step of ``dt`` [s].

        Args:
            command: The current hand command (already validated).
            width: Measured opening [m].
            width_rate: Measured opening rate [m/s].
            dt: Physics timestep [s].
        """
        step = command.speed * dt
        self.width_ref += min(max(command.width - self.width_ref, -step), step)
        # Anti-windup: in contact the reference would run on toward the target width while the
        # fingers stop at the object; opening from there would squeeze until it came back. Keep
        # the reference within the force-saturation band below the measured width, and start an
        # opening from the measured width.
        floor = width - (command.force + 1.0) / self.kp
        if self.width_ref < floor:
            self.width_ref = floor
        if command.width > width and self.width_ref < width:
            self.width_ref = width
        u = self.kp * (self.width_ref - width) - self.kd * width_rate
        # Pushing open is limited too, so the fingers never slam the end stops.
        return min(max(u, -command.force), max(command.force, 20.0))
