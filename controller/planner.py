"""Collision-free joint-space planning: OMPL's RRT-Connect, then shortcutting.

:class:`JointPlanner` plans in the Panda's 7-D joint box (the URDF limits) with OMPL's
``RRTConnect`` (``ompl`` 2.x wheel from PyPI); every state and motion is checked by a
:class:`~adaptarm.controller.collision.CollisionChecker`. The raw tree path is shortened with
OMPL's random vertex shortcutting (``PathSimplifier.reduceVertices``) and then a greedy pass that
keeps, from each waypoint, the farthest one it sees in a straight line: every waypoint is a stop
of a rest-to-rest Ruckig segment (:class:`~adaptarm.controller.trajectory.JointPath`), so few
waypoints matter more than a slightly shorter length. If the straight line is free it is the plan.

Motions are checked by sampling the straight joint-space segment every ``resolution`` [rad]
(Euclidean norm). Between two samples a point of the arm moves at most its distance from the
joint axes (≤ ≈ 1 m) times the step, so every point between samples lies within ≈ 1 m ×
resolution / 2 of a checked one: the default 0.02 rad and 0.01 m margin keep the swept volume out
of contact. ``tests/test_planner.py`` re-checks plans 4× finer at half the margin.

OMPL was chosen over a hand-written RRT-Connect because it is the reference implementation; the
seeding and the shortcutting below are the only parts that had to be added around it.

Determinism: OMPL draws its samples from an internal generator seeded from one process-wide seed
generator (``ompl::RNG::setSeed``); the bindings expose no per-planner seed or sampler. So each
query reseeds that generator under a module lock, then builds a fresh planner and simplifier,
whose generators are created after the reseed: the same seed and inputs give the same plan.
This is OMPL's own seed, not numpy's or Python's global generator, which are never touched.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pinocchio as pin
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from adaptarm.controller.collision import (
    CollisionChecker,
    CollisionConfig,
    CollisionPair,
    validate_margin,
)
from adaptarm.controller.trajectory import JointPath
from adaptarm.errors import ConfigError, InfeasibleTask
from adaptarm.models import constants as C
from adaptarm.models.limits import PANDA_LIMITS, PandaLimits
from adaptarm.models.robot import Q_READY, build_pinocchio_model
from adaptarm.sim.scenario import load_scenario

FloatArray = npt.NDArray[np.float64]

_OMPL_LOCK = threading.Lock()
#: OMPL's own log lines (planner set-up chatter, the reseed notice) would go to stderr.
ou.setLogLevel(ou.LOG_WARN)


class NoCollisionFreePath(InfeasibleTask):
    """No collision-free path was found within the planning budget.

    Attributes:
        code: ``"no_collision_free_path"``.
        iterations: Planner iterations spent.
        planning_time: Time spent [s].
    """

    def __init__(self, message: str, *, iterations: int, planning_time: float) -> None:
        self.iterations = iterations
        self.planning_time = planning_time
        super().__init__("no_collision_free_path", message)


class ConfigurationInCollision(InfeasibleTask):
    """A start or goal configuration is in collision (or outside the joint range).

    Attributes:
        code: ``"start_in_collision"`` or ``"goal_in_collision"`` (``*_out_of_range`` for limits).
        which: ``"start"`` or ``"goal"``.
        q: The configuration [rad].
        pairs: The pairs closer than the margin, closest first.
    """

    def __init__(
        self, code: str, message: str, *, which: str, q: FloatArray, pairs: list[CollisionPair]
    ) -> None:
        self.which = which
        self.q = q
        self.pairs = pairs
        super().__init__(code, message)


@dataclass(frozen=True, kw_only=True)
class PlannerConfig:
    """Settings of the joint-space planner.

    Attributes:
        margin: Safety margin [m] every planned configuration keeps from obstacles, in [0, 0.1].
        resolution: Largest joint-space step [rad] (Euclidean) between checked configurations
            along a motion, in (0, 0.2].
        max_time: Planning time budget [s], in (0, 60].
        max_iterations: RRT-Connect iteration budget, ≥ 1.
        seed: Seed of the planner's random samples.
        shortcut_iterations: Random shortcut attempts after planning, ≥ 0.
        step: Largest RRT-Connect extension [rad]; 0 lets OMPL choose (1/5 of the joint box
            diagonal).
        trajectory_margin: Margin [m] that the Ruckig-timed trajectory must keep when sampled
            (:meth:`JointPlanner.time_plan`), in [0, margin]. Ruckig's time-synchronised segments
            bow away from the straight lines that were checked, so part of the margin is theirs.
        max_splits: Segment splits :meth:`JointPlanner.time_plan` may add to straighten a timed
            trajectory that leaves the trajectory margin, ≥ 0.
    """

    margin: float = 0.01  # [m]
    resolution: float = 0.02  # [rad]
    max_time: float = 2.0  # [s]
    max_iterations: int = 20_000
    seed: int = 0
    shortcut_iterations: int = 100
    step: float = 0.0  # [rad]
    trajectory_margin: float = 0.005  # [m]
    max_splits: int = 16

    def __post_init__(self) -> None:
        validate_margin(self.margin)
        if not (
            math.isfinite(self.trajectory_margin) and 0.0 <= self.trajectory_margin <= self.margin
        ):
            raise ConfigError(
                "must lie in [0, margin] m",
                field="trajectory_margin",
                value=self.trajectory_margin,
                allowed=f"[0, {self.margin}] m",
            )
        if not (math.isfinite(self.resolution) and 0.0 < self.resolution <= 0.2):
            raise ConfigError(
                "must lie in (0, 0.2] rad",
                field="resolution",
                value=self.resolution,
                allowed="(0, 0.2] rad",
            )
        if not (math.isfinite(self.max_time) and 0.0 < self.max_time <= 60.0):
            raise ConfigError(
                "must lie in (0, 60] s", field="max_time", value=self.max_time, allowed="(0, 60] s"
            )
        for name, lo in (
            ("max_iterations", 1),
            ("shortcut_iterations", 0),
            ("seed", 0),
            ("max_splits", 0),
        ):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < lo:
                raise ConfigError(
                    f"must be an integer ≥ {lo}", field=name, value=value, allowed=f"int ≥ {lo}"
                )
        if not (math.isfinite(self.step) and 0.0 <= self.step <= 10.0):
            raise ConfigError(
                "must lie in [0, 10] rad (0: OMPL's default)",
                field="step",
                value=self.step,
                allowed="[0, 10] rad",
            )


@dataclass(frozen=True)
class JointPlan:
    """A collision-free joint path.

    Attributes:
        waypoints: (K, 7) joint positions [rad], start first, goal last; the straight segments
            between them are free.
        length: Sum of the segments' joint-space lengths (Euclidean) [rad].
        planning_time: Wall-clock time of the query [s], shortcutting included.
        iterations: RRT-Connect iterations (0 when the straight line was free).
        straight: Whether the straight line from start to goal was free (then K = 2).
    """

    waypoints: FloatArray
    length: float
    planning_time: float
    iterations: int
    straight: bool


def path_length(waypoints: npt.ArrayLike) -> float:
    """Sum of the Euclidean joint-space lengths of a waypoint sequence's segments [rad]."""
    points = np.asarray(waypoints, dtype=np.float64)
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


class JointPlanner:
    """Plans collision-free joint paths for one checker's world.

    Args:
        checker: The collision checker (its held object and finger width apply to every query;
            the planner's ``config.margin``, not the checker's, decides what is free).
        config: Planner settings; defaults to :class:`PlannerConfig`'s defaults.
        limits: Joint position limits of the search box.

    Not thread-safe (the checker is not); queries of several planners are serialised around
    OMPL's process-wide seed.
    """

    def __init__(
        self,
        checker: CollisionChecker,
        config: PlannerConfig | None = None,
        limits: PandaLimits = PANDA_LIMITS,
    ) -> None:
        self.checker = checker
        self.config = config or PlannerConfig()
        self.limits = limits
        self._space = ob.RealVectorStateSpace(7)
        bounds = ob.RealVectorBounds(7)
        for j in range(7):
            bounds.setLow(j, float(limits.q_min[j]))
            bounds.setHigh(j, float(limits.q_max[j]))
        self._space.setBounds(bounds)
        self._si = ob.SpaceInformation(self._space)
        margin = self.config.margin
        is_free = checker.is_free

        def valid(state: ob.State) -> bool:
            return is_free([state[j] for j in range(7)], margin)

        self._si.setStateValidityChecker(valid)
        # OMPL takes the motion resolution as a fraction of the space's largest extent.
        extent = float(self._space.getMaximumExtent())
        self._si.setStateValidityCheckingResolution(self.config.resolution / extent)
        self._si.setup()

    # ------------------------------------------------------------------ helpers
    def _state(self, q: FloatArray) -> ob.State:
        state = self._space.allocState()
        for j in range(7):
            state[j] = float(q[j])
        return state

    def _validate(self, q: npt.ArrayLike, which: str) -> FloatArray:
        arr = np.asarray(q, dtype=np.float64)
        if arr.shape != (7,) or not np.all(np.isfinite(arr)):
            raise ConfigError(
                f"{which} must be 7 finite joint positions [rad]", field=which, value=arr
            )
        lo, hi = self.limits.q_min, self.limits.q_max
        outside = np.nonzero((arr < lo) | (arr > hi))[0]
        if outside.size:
            j = int(outside[0])
            raise ConfigurationInCollision(
                f"{which}_out_of_range",
                f"{which} joint {j + 1} = {arr[j]:.4f} rad is outside its range "
                f"[{lo[j]:.4f}, {hi[j]:.4f}] rad",
                which=which,
                q=arr,
                pairs=[],
            )
        margin = self.config.margin
        if not self.checker.is_free(arr, margin):
            pairs = self.checker.collisions(arr, margin)
            what = "; ".join(p.describe() for p in pairs[:3])
            raise ConfigurationInCollision(
                f"{which}_in_collision",
                f"{which} configuration {np.round(arr, 3).tolist()} is within the "
                f"{1e3 * margin:.0f} mm margin of an obstacle: {what}; move the {which} "
                "out of collision (or lower the margin)",
                which=which,
                q=arr,
                pairs=pairs,
            )
        return arr

    # ------------------------------------------------------------------ planning
    def plan(self, q_start: npt.ArrayLike, q_goal: npt.ArrayLike) -> JointPlan:
        """Plan a collision-free joint path from ``q_start`` to ``q_goal``.

        Args:
            q_start: Start configuration (7) [rad].
            q_goal: Goal configuration (7) [rad].

        Returns:
            The shortcut path; its segments are free at ``config.resolution``.

        Raises:
            ConfigError: If a configuration is not 7 finite numbers.
            ConfigurationInCollision: If the start or goal is outside the joint range or closer
                than the margin to an obstacle (the message says which link hits what).
            NoCollisionFreePath: If no path was found within the time or iteration budget.
        """
        t0 = time.perf_counter()
        cfg = self.config
        start = self._validate(q_start, "start")
        goal = self._validate(q_goal, "goal")
        if self.checker.segment_free(start, goal, cfg.resolution, cfg.margin):
            return JointPlan(
                waypoints=np.stack([start, goal]),
                length=path_length([start, goal]),
                planning_time=time.perf_counter() - t0,
                iterations=0,
                straight=True,
            )
        with _OMPL_LOCK:
            points, iterations = self._rrt_connect(start, goal, t0)
        points = self._shortcut_greedy(points)
        return JointPlan(
            waypoints=points,
            length=path_length(points),
            planning_time=time.perf_counter() - t0,
            iterations=iterations,
            straight=False,
        )

    def _rrt_connect(
        self, start: FloatArray, goal: FloatArray, t0: float
    ) -> tuple[FloatArray, int]:
        cfg = self.config
        level = ou.getLogLevel()
        # Reseeding after the first query makes OMPL log an error that only says earlier
        # generators keep their seeds; ours are all created below, after the reseed.
        ou.setLogLevel(ou.LOG_NONE)
        ou.RNG.setSeed(cfg.seed + 1)  # OMPL refuses seed 0
        ou.setLogLevel(level)
        pdef = ob.ProblemDefinition(self._si)
        pdef.setStartAndGoalStates(self._state(start), self._state(goal))
        planner = og.RRTConnect(self._si)
        if cfg.step > 0:
            planner.setRange(cfg.step)
        planner.setProblemDefinition(pdef)
        planner.setup()
        deadline = t0 + cfg.max_time
        count = [0]

        def stop() -> bool:
            count[0] += 1
            return count[0] > cfg.max_iterations or time.perf_counter() > deadline

        planner.solve(ob.PlannerTerminationCondition(stop))
        iterations = min(count[0], cfg.max_iterations)
        if not pdef.hasExactSolution():
            elapsed = time.perf_counter() - t0
            raise NoCollisionFreePath(
                f"no collision-free path from {np.round(start, 3).tolist()} to "
                f"{np.round(goal, 3).tolist()} after {iterations} iterations in {elapsed:.3f} s "
                f"(budget {cfg.max_iterations} iterations, {cfg.max_time} s; margin "
                f"{1e3 * cfg.margin:.0f} mm): raise the budget, lower the margin, or choose "
                "another goal",
                iterations=iterations,
                planning_time=elapsed,
            )
        path = pdef.getSolutionPath()
        if cfg.shortcut_iterations > 0:
            simplifier = og.PathSimplifier(self._si)
            simplifier.reduceVertices(path, cfg.shortcut_iterations, 0, 0.33)
        points = np.array(
            [[path.getState(i)[j] for j in range(7)] for i in range(path.getStateCount())]
        )
        # OMPL copies the start and goal states; pin them bit-exact.
        points[0], points[-1] = start, goal
        return points, iterations

    def _shortcut_greedy(self, points: FloatArray) -> FloatArray:
        """From each kept waypoint, jump to the farthest later one that it sees in a straight line.

        Deterministic and cheap once random shortcutting has cut the path to a few vertices;
        it removes the vertices that random attempts happened to miss.
        """
        cfg = self.config
        kept = [0]
        i, last = 0, len(points) - 1
        while i < last:
            j = last
            while j > i + 1 and not self.checker.segment_free(
                points[i], points[j], cfg.resolution, cfg.margin
            ):
                j -= 1
            kept.append(j)
            i = j
        return points[kept]

    def time_plan(
        self,
        plan: JointPlan,
        *,
        speed: float = 0.5,
        limits: PandaLimits | None = None,
        dt: float = 0.005,
    ) -> JointPath:
        """Turn a plan into a Ruckig :class:`JointPath` whose samples keep the trajectory margin.

        Ruckig synchronises the joints in time, not in phase, so a segment's executed path bows
        away from the straight line the planner checked (up to ≈ 0.1 rad for long segments).
        The timed path is sampled every ``dt``; where a sample is closer than
        ``config.trajectory_margin``, the offending segment is split at its midpoint (a point of
        the free straight segment) and the path retimed. Shorter segments bow less.

        Args:
            plan: A plan from :meth:`plan`.
            speed: Fraction (0, 1] of the velocity, acceleration and jerk limits.
            limits: Limits for Ruckig; the planner's if None.
            dt: Sampling period of the check [s].

        Returns:
            The timed path (its waypoints include any split points).

        Raises:
            NoCollisionFreePath: If ``config.max_splits`` splits do not clear the margin.
        """
        limits = limits or self.limits
        points = np.asarray(plan.waypoints, dtype=np.float64)
        cfg = self.config
        for _ in range(cfg.max_splits + 1):
            path = JointPath(points, limits, speed)
            check = check_joint_path(self.checker, path, dt=dt, margin=cfg.trajectory_margin)
            if check.free:
                return path
            t = float(check.first_collision_time or 0.0)
            k = _segment_at(path, t)
            midpoint = 0.5 * (points[k] + points[k + 1])
            points = np.insert(points, k + 1, midpoint, axis=0)
        what = "; ".join(p.describe() for p in check.pairs[:3])
        raise NoCollisionFreePath(
            f"the timed trajectory leaves the {1e3 * cfg.trajectory_margin:.1f} mm margin at "
            f"t = {check.first_collision_time:.3f} s ({what}) even after {cfg.max_splits} "
            "segment splits; lower the speed or raise max_splits",
            iterations=plan.iterations,
            planning_time=plan.planning_time,
        )


def _segment_at(path: JointPath, t: float) -> int:
    """Index of the segment of ``path`` that is running at time ``t`` [s]."""
    start = 0.0
    for k, segment in enumerate(path.segments):
        if t <= start + segment.duration:
            return k
        start += segment.duration
    return len(path.segments) - 1


# ---------------------------------------------------------------------- trajectory check
@dataclass(frozen=True)
class TrajectoryCheck:
    """Result of checking a timed trajectory sample by sample.

    Attributes:
        free: Whether every sample kept the margin.
        samples: Number of samples checked.
        dt: Sampling period [s].
        first_collision_time: Time [s] of the first sample in collision, or None.
        pairs: The pairs closer than the margin at that sample (empty when free).
        min_distance: Smallest signed distance [m] over the samples (capped at the checker's
            ``distance_cap``), or NaN when not computed.
    """

    free: bool
    samples: int
    dt: float
    first_collision_time: float | None
    pairs: list[CollisionPair]
    min_distance: float


def check_joint_path(
    checker: CollisionChecker,
    path: JointPath,
    *,
    dt: float = 0.005,
    margin: float = 0.0,
    with_distance: bool = False,
) -> TrajectoryCheck:
    """Sample a Ruckig-timed :class:`JointPath` every ``dt`` and check each configuration.

    Ruckig's time-synchronised segments do not follow the straight joint-space line between
    waypoints exactly, so this is the check that the executed motion is free, not just the plan.

    Args:
        checker: The collision checker.
        path: The timed path.
        dt: Sampling period [s], in (0, 0.1].
        margin: Margin [m] the samples must keep (0: no contact at all).
        with_distance: Also compute the smallest distance over the samples (≈ 2× slower).

    Raises:
        ConfigError: If ``dt`` or ``margin`` is out of range.
    """
    if not (math.isfinite(dt) and 0.0 < dt <= 0.1):
        raise ConfigError("must lie in (0, 0.1] s", field="dt", value=dt, allowed="(0, 0.1] s")
    validate_margin(margin)
    n = math.floor(path.duration / dt) + 1
    times = [k * dt for k in range(n)]
    if times[-1] < path.duration:
        times.append(path.duration)
    min_distance = math.inf if with_distance else math.nan
    for t in times:
        q = path.sample(t).q
        if with_distance:
            min_distance = min(min_distance, checker.distance(q))
        if not checker.is_free(q, margin):
            return TrajectoryCheck(
                free=False,
                samples=len(times),
                dt=dt,
                first_collision_time=t,
                pairs=checker.collisions(q, margin),
                min_distance=min_distance,
            )
    return TrajectoryCheck(
        free=True,
        samples=len(times),
        dt=dt,
        first_collision_time=None,
        pairs=[],
        min_distance=min_distance,
    )


# ---------------------------------------------------------------------- benchmark queries
#: Where the benchmark's task queries go: TCP heights over the pick area and over the bins [m].
_PICK_BOX = ((0.38, 0.58), (-0.12, 0.10), (0.10, 0.18))  # [m] x, y, z ranges
_BIN_HEIGHTS = (0.10, 0.18)  # [m] TCP height range over a bin's centre


def _hand_down_configuration(
    model: pin.Model,
    data: pin.Data,
    position: FloatArray,
    yaw: float,
    q_seed: FloatArray,
    limits: PandaLimits,
) -> FloatArray | None:
    """A configuration with the TCP at ``position`` [m], pointing down, turned by ``yaw`` [rad].

    A few damped least-squares steps on Pinocchio's frame Jacobian: enough to make benchmark and
    test queries. It lives here, not in ``controller/ik.py`` (the controller's QP IK), so that the
    planner's benchmark does not depend on the controller it serves.

    Returns:
        The arm configuration (7) [rad], or None if it did not converge within the joint limits.
    """
    fid = model.getFrameId(C.TCP_FRAME)
    c, s = math.cos(yaw), math.sin(yaw)
    # At Q_READY the TCP frame is Rx(π) in the world: z down. Yaw turns it about world z.
    R_target = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag([1.0, -1.0, -1.0])
    target = pin.SE3(R_target, np.asarray(position, dtype=np.float64))
    q = np.zeros(model.nq)
    q[:7] = q_seed
    q[7:] = 0.04
    for _ in range(200):
        pin.framesForwardKinematics(model, data, q)
        error = pin.log6(data.oMf[fid].actInv(target)).vector
        if np.linalg.norm(error) < 1e-6:
            arm = q[:7].copy()
            inside = np.all(arm >= limits.q_min) and np.all(arm <= limits.q_max)
            return arm if inside else None
        J = pin.computeFrameJacobian(model, data, q, fid, pin.ReferenceFrame.LOCAL)[:, :7]
        dq = J.T @ np.linalg.solve(J @ J.T + 1e-6 * np.eye(6), error)
        q[:7] = np.clip(q[:7] + dq, limits.q_min, limits.q_max)
    return None


def task_queries(
    checker: CollisionChecker,
    n: int,
    rng: np.random.Generator,
    *,
    margin: float | None = None,
    limits: PandaLimits = PANDA_LIMITS,
) -> list[tuple[FloatArray, FloatArray, str]]:
    """Draw ``n`` pick-to-bin or bin-to-pick queries that are free at both ends.

    Each query starts with the TCP pointing down over the pick area (x 0.38-0.58 m, y -0.12 to
    0.10 m, 0.10-0.18 m up) and ends over the centre of a scenario bin (0.10-0.18 m up), or the
    reverse; yaw is random. Over low heights the straight line often crosses the obstacles of
    ``cluttered``.

    Args:
        checker: The collision checker (its scenario's bins are the goals).
        n: Number of queries.
        rng: Random generator (seeded by the caller).
        margin: Margin [m] both ends must keep; the checker's if None.
        limits: Joint limits.

    Returns:
        ``(q_start, q_goal, label)`` triples, the label naming the bin.
    """
    model = build_pinocchio_model()
    data = model.createData()
    bins = checker.scenario.bins
    margin = checker.margin if margin is None else margin
    out: list[tuple[FloatArray, FloatArray, str]] = []
    (x0, x1), (y0, y1), (z0, z1) = _PICK_BOX
    while len(out) < n:
        bin_spec = bins[len(out) % len(bins)]
        pick = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(z0, z1)])
        drop = np.array([*bin_spec.position, rng.uniform(*_BIN_HEIGHTS)])
        ends = []
        for p in (pick, drop):
            seed = np.array(Q_READY)
            seed[0] = math.atan2(p[1], p[0])
            yaw = float(rng.uniform(-math.pi / 2, math.pi / 2)) + seed[0]
            q = _hand_down_configuration(model, data, p, yaw, seed, limits)
            ends.append(q if q is not None and checker.is_free(q, margin) else None)
        if ends[0] is None or ends[1] is None:
            continue
        if rng.random() < 0.5:
            out.append((ends[0], ends[1], f"pick->{bin_spec.name}"))
        else:
            out.append((ends[1], ends[0], f"{bin_spec.name}->pick"))
    return out


def bench_planner(
    n_queries: int = 50,
    seed: int = 0,
    *,
    scenario: str = "cluttered",
    config: PlannerConfig | None = None,
) -> dict[str, float]:
    """Time planner queries between pick-area and bin configurations in a scenario.

    Args:
        n_queries: Number of queries (each a fresh plan with its own seed).
        seed: Seed of the query generator and of the planner seeds.
        scenario: Built-in scenario name.
        config: Planner settings; :class:`PlannerConfig`'s defaults if None.

    Returns:
        ``median_ms``, ``p99_ms``, ``mean_ms`` and ``max_ms`` of the successful queries' planning
        time, ``rrt_median_ms`` and ``rrt_p99_ms`` over the queries whose straight line was
        blocked, ``success_rate``, ``straight_rate`` (straight line free), ``median_waypoints``,
        ``median_length_rad``, ``median_iterations``, ``timed_free_rate`` (the Ruckig-timed path,
        after :meth:`JointPlanner.time_plan`, keeps the trajectory margin), ``check_us`` (one
        collision check, median of 1000) and ``queries``.
    """
    cfg = config or PlannerConfig()
    checker = CollisionChecker(load_scenario(scenario), CollisionConfig(margin=cfg.margin))
    rng = np.random.default_rng(seed)
    queries = task_queries(checker, n_queries, rng)
    times, waypoints, lengths, iterations, rrt_times = [], [], [], [], []
    straight = timed_free = 0
    for k, (q_start, q_goal, _label) in enumerate(queries):
        planner = JointPlanner(checker, dataclasses.replace(cfg, seed=seed * 100_003 + k))
        try:
            plan = planner.plan(q_start, q_goal)
        except NoCollisionFreePath:
            continue
        times.append(plan.planning_time)
        waypoints.append(len(plan.waypoints))
        lengths.append(plan.length)
        iterations.append(plan.iterations)
        straight += plan.straight
        if not plan.straight:
            rrt_times.append(plan.planning_time)
        try:
            planner.time_plan(plan, speed=0.5)
            timed_free += 1
        except NoCollisionFreePath:
            pass
    samples = rng.uniform(PANDA_LIMITS.q_min, PANDA_LIMITS.q_max, (1000, 7))
    check_times = []
    for q in samples:
        t0 = time.perf_counter()
        checker.is_free(q)
        check_times.append(time.perf_counter() - t0)
    ms = 1e3 * np.asarray(times) if times else np.array([math.nan])
    n_ok = len(times)
    return {
        "queries": float(len(queries)),
        "success_rate": n_ok / max(len(queries), 1),
        "median_ms": float(np.median(ms)),
        "p99_ms": float(np.percentile(ms, 99)),
        "mean_ms": float(np.mean(ms)),
        "max_ms": float(np.max(ms)),
        "rrt_median_ms": float(1e3 * np.median(rrt_times)) if rrt_times else math.nan,
        "rrt_p99_ms": float(1e3 * np.percentile(rrt_times, 99)) if rrt_times else math.nan,
        "straight_rate": straight / max(n_ok, 1),
        "timed_free_rate": timed_free / max(n_ok, 1),
        "median_waypoints": float(np.median(waypoints)) if waypoints else math.nan,
        "median_length_rad": float(np.median(lengths)) if lengths else math.nan,
        "median_iterations": float(np.median(iterations)) if iterations else math.nan,
        "check_us": 1e6 * float(np.median(check_times)),
    }
