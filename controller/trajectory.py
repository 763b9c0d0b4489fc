"""Jerk-limited joint trajectories with Ruckig (Community version: state-to-state only).

Ruckig's ``intermediate_positions`` would send the problem to a remote web service in the pip
build, so waypoints are chained as state-to-state segments instead: each segment starts from the
state where the previous one ended (at rest, since every waypoint is a stop).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

from adaptarm.errors import ConfigError, NoSolutionFound
from adaptarm.models.limits import PANDA_LIMITS, PandaLimits

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class TrajectorySample:
    """Reference state at one instant.

    Attributes:
        q: Positions (7) [rad].
        v: Velocities (7) [rad/s].
        a: Accelerations (7) [rad/s^2].
    """

    q: FloatArray
    v: FloatArray
    a: FloatArray


class JointPath:
    """Rest-to-rest jerk-limited segments through joint waypoints.

    Args:
        waypoints: (K, 7) joint positions [rad], the first being the start.
        limits: Joint limits; velocity, acceleration and jerk limits bound every segment.
        speed: Fraction (0, 1] of the limits to use; tracking needs a margin below the hard limits.

    Raises:
        ConfigError: If a waypoint lies outside the joint range or the shapes are wrong.
        NoSolutionFound: If Ruckig rejects a segment.
    """

    def __init__(
        self, waypoints: npt.ArrayLike, limits: PandaLimits = PANDA_LIMITS, speed: float = 0.5
    ) -> None:
        points = np.asarray(waypoints, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 7 or len(points) < 2:
            raise ConfigError(
                "waypoints must be a (K ≥ 2, 7) array", field="waypoints", value=points.shape
            )
        outside = (points < limits.q_min) | (points > limits.q_max)
        if np.any(outside) or not np.all(np.isfinite(points)):
            k, j = np.argwhere(outside | ~np.isfinite(points))[0]
            raise ConfigError(
                "waypoint outside the joint range",
                field=f"waypoints[{k}][{j}]",
                value=float(points[k, j]),
                allowed=f"[{limits.q_min[j]}, {limits.q_max[j]}] rad",
            )
        scaled = limits.scaled(speed)
        self.segments: list[Trajectory] = []
        otg = Ruckig(7)
        for k in range(len(points) - 1):
            inp = InputParameter(7)
            inp.current_position = points[k]
            inp.target_position = points[k + 1]
            inp.max_velocity = scaled.v_max
            inp.max_acceleration = scaled.a_max
            inp.max_jerk = scaled.j_max
            # Phase synchronisation keeps a rest-to-rest segment on the straight joint-space
            # line between its waypoints — the line the planner checked for collisions.
            inp.synchronization = Synchronization.Phase
            traj = Trajectory(7)
            result = otg.calculate(inp, traj)
            if result not in (Result.Working, Result.Finished):
                raise NoSolutionFound(
                    f"Ruckig could not plan segment {k} ({result})", problem=inp, status=str(result)
                )
            self.segments.append(traj)
        self._starts = np.concatenate([[0.0], np.cumsum([s.duration for s in self.segments])])

    @property
    def duration(self) -> float:
        """Total duration [s]."""
        return float(self._starts[-1])

    def sample(self, t: float) -> TrajectorySample:
        """The reference at time ``t`` [s] from the start (held at the ends)."""
        t = min(max(t, 0.0), self.duration)
        k = min(int(np.searchsorted(self._starts, t, side="right")) - 1, len(self.segments) - 1)
        q, v, a = self.segments[k].at_time(t - self._starts[k])
        return TrajectorySample(q=np.asarray(q), v=np.asarray(v), a=np.asarray(a))
