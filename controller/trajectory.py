"""Jerk-limited joint trajectories with Ruckig (Community version: state-to-state only).

Ruckig's ``intermediate_positions`` would send the problem to a remote web service in the pip
build, so waypoints are chained as state-to-state segments instead: each segment starts from the
state where the previous one ended (at rest, since every waypoint is a stop).
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin
from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

from adaptarm._schema import as_float, as_int
from adaptarm.errors import ConfigError, NoSolutionFound
from adaptarm.models.limits import PANDA_LIMITS, PandaLimits
from adaptarm.models.robot import Payload, arm_velocity_indices, build_pinocchio_model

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
        limits: Joint limits; velocity, acceleration and jerk limits bound every segment (the
            jerk also by :func:`trackable_jerk`).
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
            inp.max_jerk = np.minimum(scaled.j_max, trackable_jerk())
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


def torque_rate_limits(
    limits: PandaLimits = PANDA_LIMITS,
    *,
    fraction: float = 0.8,
    samples: int = 2000,
    seed: int = 0,
    payload: float = 1.0,
) -> PandaLimits:
    r"""Limits whose jerk bounds keep the feed-forward torque rate within τ̇max.

    With rigid-body feed-forward, :math:`\dot\tau \approx M(q)\,\dddot q`, so joint ``i`` needs
    :math:`\sum_j |M_{ij}(q)|\, s\, \dddot q_{\max,j} \le \text{fraction} \cdot \dot\tau_{\max,i}`.
    The common scale ``s`` is the largest that satisfies this at ``samples`` random
    configurations in the joint box (the worst found, ≈ 56× over for the full jerk limits with
    1 kg held); velocity and acceleration limits are unchanged.

    Args:
        limits: The limits to start from.
        fraction: Share of τ̇max the jerk may use (the rest is for feedback and Coriolis), (0, 1].
        samples: Random configurations to search, ≥ 1.
        seed: Seed of those configurations.
        payload: Mass held at the TCP [kg] (:class:`~adaptarm.models.robot.Payload`); the
            catalog's heaviest object weighs 0.42 kg.

    Returns:
        A copy of ``limits`` with ``j_max`` scaled by ``s`` (never raised).

    Raises:
        ConfigError: If ``fraction``, ``samples`` or ``payload`` is out of range.
    """
    fraction = as_float(fraction, field="fraction", positive=True, hi=1.0)
    as_int(samples, field="samples", lo=1)
    payload = as_float(payload, field="payload", lo=0.0)
    model = build_pinocchio_model()
    Payload(model).set(payload)
    data = model.createData()
    arm = arm_velocity_indices(model)
    rng = np.random.default_rng(seed)
    q = pin.neutral(model)
    worst = 0.0
    for q_arm in rng.uniform(limits.q_min, limits.q_max, (samples, 7)):
        q[arm] = q_arm
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T  # crba fills the upper triangle only
        need = np.abs(M[np.ix_(arm, arm)]) @ limits.j_max / limits.dtau_max
        worst = max(worst, float(need.max()))
    scale = min(1.0, fraction / worst)
    return dataclasses.replace(limits, j_max=limits.j_max * scale)


@functools.cache
def trackable_jerk() -> FloatArray:
    """The joint jerk limits [rad/s³] every :class:`JointPath` keeps: :func:`torque_rate_limits`'s.

    With Ruckig's full jerk (7500 rad/s³ on joint 1) a transport's acceleration stopped within
    2 ms at the cruise speed while the rate-limited torque needed 30 ms to follow: joint 1 ran
    12 % past its reference, to 2.20 rad/s against q̇max = 2.175 (``moving``, seed 1004).
    """
    j_max = torque_rate_limits().j_max.copy()
    j_max.setflags(write=False)
    return j_max
