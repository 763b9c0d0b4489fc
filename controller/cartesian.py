"""Jerk-limited straight-line TCP references (Ruckig on the path length).

The MPC tracks a TCP reference node by node. For moves that must be straight — the descent onto
an object, the lift, the lowering into a bin — the reference is a line from the start to the
goal, timed by a one-degree-of-freedom Ruckig profile of the distance travelled under Cartesian
speed, acceleration and jerk limits (state-to-state, the Community version's interface).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from ruckig import InputParameter, Result, Ruckig, Trajectory

from adaptarm.errors import ConfigError, NoSolutionFound

FloatArray = npt.NDArray[np.float64]


class LinearMove:
    """A straight TCP move with a jerk-limited time law and a fixed orientation.

    Args:
        start: Start position (3) [m].
        goal: Goal position (3) [m].
        rotation: TCP orientation during the move (3×3).
        t0: Start time [s].
        v_max: Path speed limit [m/s].
        a_max: Path acceleration limit [m/s²].
        j_max: Path jerk limit [m/s³].

    Raises:
        ConfigError: If a position is not finite or a limit is not positive.
        NoSolutionFound: If Ruckig cannot time the move.
    """

    def __init__(
        self,
        start: npt.ArrayLike,
        goal: npt.ArrayLike,
        rotation: npt.ArrayLike,
        t0: float,
        *,
        v_max: float = 0.25,
        a_max: float = 1.0,
        j_max: float = 10.0,
    ) -> None:
        self.start = np.asarray(start, dtype=np.float64)
        self.goal = np.asarray(goal, dtype=np.float64)
        self._rotation = np.asarray(rotation, dtype=np.float64)
        if not (np.all(np.isfinite(self.start)) and np.all(np.isfinite(self.goal))):
            raise ConfigError("line end points must be finite", field="goal", value=self.goal)
        for name, value in (("v_max", v_max), ("a_max", a_max), ("j_max", j_max)):
            if not (math.isfinite(value) and value > 0):
                raise ConfigError("path limit", field=name, value=value, allowed="> 0")
        self.t0 = t0
        delta = self.goal - self.start
        self.length = float(np.linalg.norm(delta))
        self._direction = delta / self.length if self.length > 0 else np.zeros(3)
        self._trajectory = Trajectory(1)
        if self.length > 0:
            inp = InputParameter(1)
            inp.current_position = [0.0]
            inp.target_position = [self.length]
            inp.max_velocity = [v_max]
            inp.max_acceleration = [a_max]
            inp.max_jerk = [j_max]
            result = Ruckig(1).calculate(inp, self._trajectory)
            if result not in (Result.Working, Result.Finished):
                raise NoSolutionFound(
                    f"Ruckig could not time a {self.length:.3f} m line ({result})",
                    problem=inp,
                    status=str(result),
                )
            self.duration = float(self._trajectory.duration)
        else:
            self.duration = 0.0

    @property
    def position(self) -> FloatArray:
        """The goal (3) [m]."""
        return self.goal

    @property
    def rotation(self) -> FloatArray:
        """The orientation (3×3)."""
        return self._rotation

    def distance(self, t: float) -> float:
        """Distance travelled along the line at time ``t`` [s]."""
        tau = t - self.t0
        if self.length == 0 or tau >= self.duration:
            return self.length
        if tau <= 0:
            return 0.0
        return float(self._trajectory.at_time(tau)[0][0])

    def positions(self, times: npt.ArrayLike) -> FloatArray:
        """Reference positions (n, 3) [m] at ``times`` [s]."""
        s = np.array([self.distance(float(t)) for t in np.atleast_1d(times)])
        return self.start + s[:, None] * self._direction

    def done(self, t: float) -> bool:
        """Whether the reference has reached the goal at time ``t``."""
        return t - self.t0 >= self.duration
