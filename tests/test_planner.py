"""Collision checker and joint-space planner: agreement with MuJoCo, free paths, errors."""

from __future__ import annotations

import itertools
import math

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from adaptarm.controller.collision import CollisionChecker, CollisionConfig, srdf_disabled_pairs
from adaptarm.controller.planner import (
    ConfigurationInCollision,
    JointPlanner,
    NoCollisionFreePath,
    PlannerConfig,
    _hand_down_configuration,
    bench_planner,
    check_joint_path,
    task_queries,
)
from adaptarm.controller.trajectory import JointPath, trackable_jerk
from adaptarm.errors import ConfigError, InfeasibleTask
from adaptarm.models import constants as C
from adaptarm.models.limits import PANDA_LIMITS
from adaptarm.models.robot import Q_READY, Payload, build_pinocchio_model
from adaptarm.sim.scenario import load_scenario
from adaptarm.sim.scene import build_scene_spec, compile_scene

#: Elbow folded, wrist straight: the hand folds back onto the shoulder (self-collision only).
Q_FOLDED = np.array([0.0, 0.0, 0.0, -3.0, 0.0, 0.0, 0.0])
#: A spot of bare table in `cluttered`, clear of objects, bins and obstacles [m].
BARE_X, BARE_Y = 0.65, -0.3
#: The TCP over the pick area in `cluttered`, high enough to clear every object [m].
PICK = (0.47, 0.0, 0.15)
#: Independent dense check: 4× finer than the planner's resolution.
DENSE_RESOLUTION = 0.005  # [rad]


@pytest.fixture(scope="module")
def cluttered():
    return load_scenario("cluttered")


@pytest.fixture(scope="module")
def checker(cluttered) -> CollisionChecker:
    return CollisionChecker(cluttered)


@pytest.fixture(scope="module")
def ik():
    model = build_pinocchio_model()
    data = model.createData()

    def solve(position, yaw: float = 0.0) -> np.ndarray:
        seed = np.array(Q_READY)
        seed[0] = math.atan2(position[1], position[0])
        q = _hand_down_configuration(
            model, data, np.asarray(position, float), seed[0] + yaw, seed, PANDA_LIMITS
        )
        assert q is not None, f"test set-up: no IK solution for {position}"
        return q

    return solve


def _sim_contacts(scenario, q) -> set[tuple[str, str]]:
    """(body, body) pairs in contact in the *simulation's* model at arm configuration q."""
    model, _ = compile_scene(build_scene_spec(scenario), scenario)
    data = mujoco.MjData(model)
    for j, name in enumerate(C.ARM_JOINTS):
        data.qpos[model.joint(name).qposadr[0]] = q[j]
    for name in C.FINGER_JOINTS:
        data.qpos[model.joint(name).qposadr[0]] = 0.04
    mujoco.mj_forward(model, data)
    out = set()
    for i in range(data.ncon):
        g1, g2 = data.contact.geom[i]
        names = (model.geom(g1).name, model.geom(g2).name)
        bodies = (model.body(model.geom_bodyid[g1]).name, model.body(model.geom_bodyid[g2]).name)
        out.add(tuple(n or b for n, b in zip(names, bodies, strict=True)))
    return out


def _dense_free(checker, waypoints, margin: float) -> bool:
    return all(
        checker.segment_free(a, b, DENSE_RESOLUTION, margin)
        for a, b in itertools.pairwise(waypoints)
    )


# ---------------------------------------------------------------------- checker
def test_ready_pose_is_free_and_mujoco_agrees(checker, cluttered):
    """Q_READY keeps the margin in the checker, and the simulation has no robot-world contact."""
    assert checker.is_free(Q_READY)
    assert checker.distance(Q_READY) > checker.margin
    robot = set(C.LINKS)
    assert not [p for p in _sim_contacts(cluttered, Q_READY) if p[0] in robot or p[1] in robot]


def test_hand_pushed_into_table_collides_in_both(checker, cluttered, ik):
    """With the TCP 2 cm below the table top, the checker and MuJoCo both see the hand on it."""
    q = ik([BARE_X, BARE_Y, -0.02])
    assert not checker.is_free(q)
    pairs = checker.collisions(q)
    assert any(p.part2 == C.TABLE_GEOM and p.distance < 0 for p in pairs)
    assert checker.distance(q) < 0
    sim = _sim_contacts(cluttered, q)
    assert any(C.TABLE_GEOM in pair for pair in sim)


def test_hand_above_table_keeps_margin_exactly(cluttered, ik):
    """The TCP 5 cm over bare table: free at a 1 cm margin, not at 10 cm; distance agrees."""
    checker = CollisionChecker(cluttered, CollisionConfig(margin=0.01, include_objects=False))
    q = ik([BARE_X, BARE_Y, 0.05])
    d = checker.distance(q)
    assert 0.01 < d < 0.1
    assert checker.is_free(q, 0.99 * d)
    assert not checker.is_free(q, 1.01 * d)


def test_distance_matches_mujoco_geom_distance(cluttered, ik):
    """Over bare table, distance(q) equals MuJoCo's mj_geomDistance on the simulation's model.

    The nearest robot geom is a fingertip box (a box-box pair), computed independently.
    """
    checker = CollisionChecker(cluttered, CollisionConfig(include_objects=False))
    q = ik([BARE_X, BARE_Y, 0.05])
    model, _ = compile_scene(build_scene_spec(cluttered), cluttered)
    data = mujoco.MjData(model)
    for j, name in enumerate(C.ARM_JOINTS):
        data.qpos[model.joint(name).qposadr[0]] = q[j]
    for name in C.FINGER_JOINTS:
        data.qpos[model.joint(name).qposadr[0]] = 0.04
    mujoco.mj_forward(model, data)
    robot = {model.body(n).id for n in C.LINKS}
    table = model.geom(C.TABLE_GEOM).id
    fromto = np.zeros(6)
    nearest = min(
        mujoco.mj_geomDistance(model, data, g, table, 0.2, fromto)
        for g in range(model.ngeom)
        # link0 stands on the table; MuJoCo never pairs two bodies fixed to the world.
        if model.geom_bodyid[g] in robot
        and model.geom_contype[g]
        and model.body_weldid[model.geom_bodyid[g]] != 0
    )
    assert checker.distance(q) == pytest.approx(nearest, abs=1e-6)
    assert 0.0 < nearest < 0.05  # a fingertip box, 4 cm up: the box-box pair counts


def test_is_free_agrees_with_distance(checker):
    """is_free(q) holds exactly when distance(q) ≥ margin, over random configurations."""
    rng = np.random.default_rng(3)
    for q in rng.uniform(PANDA_LIMITS.q_min, PANDA_LIMITS.q_max, (300, 7)):
        assert checker.is_free(q) == (checker.distance(q) >= checker.margin)


def test_self_collision_is_checked_and_srdf_pairs_are_not(cluttered):
    """A folded arm collides with itself; no SRDF-disabled pair is ever reported."""
    checker = CollisionChecker(cluttered, CollisionConfig(margin=0.0))
    pairs = checker.collisions(Q_FOLDED)
    robot = set(C.LINKS)
    assert pairs and all(p.part1 in robot and p.part2 in robot for p in pairs)
    no_self = CollisionChecker(cluttered, CollisionConfig(margin=0.0, self_collision=False))
    assert no_self.is_free(Q_FOLDED)
    disabled = {frozenset(p) for p in srdf_disabled_pairs()}
    rng = np.random.default_rng(4)
    for q in rng.uniform(PANDA_LIMITS.q_min, PANDA_LIMITS.q_max, (300, 7)):
        for p in checker.collisions(q):
            assert frozenset((p.part1, p.part2)) not in disabled


def test_held_object_collides_with_the_world(cluttered, ik):
    """A 20 cm rod held below the TCP hits the table where the bare hand is free."""
    checker = CollisionChecker(cluttered, CollisionConfig(include_objects=False))
    q = ik([BARE_X, BARE_Y, 0.10])
    assert checker.is_free(q)
    T = np.eye(4)
    T[2, 3] = 0.05  # the rod's centre 5 cm further along the approach axis (down)
    checker.attach("box", (0.03, 0.03, 0.2), T)
    pairs = checker.collisions(q)
    assert pairs and pairs[0].part1 == "held_object" and pairs[0].part2 == C.TABLE_GEOM
    checker.detach()
    assert checker.is_free(q)


def test_held_object_keeps_the_margin(cluttered, ik):
    """A held box 5 mm above the table is free at a 2 mm margin and not at a 10 mm one."""
    checker = CollisionChecker(cluttered, CollisionConfig(include_objects=False))
    q = ik([BARE_X, BARE_Y, 0.10])
    T = np.eye(4)
    T[2, 3] = 0.10 - 0.005 - 0.02  # box centre: 2 cm half-height + 5 mm above the table
    checker.attach("box", (0.04, 0.04, 0.04), T)
    assert checker.is_free(q, margin=0.002)
    assert not checker.is_free(q, margin=0.01)
    assert checker.distance(q) == pytest.approx(0.005, abs=1e-4)


def test_objects_are_obstacles_unless_held(cluttered, ik):
    """Over an object, a low hand collides with it; holding that object (or no objects) frees it."""
    obj = cluttered.object("foam_ball")
    q = ik([*obj.position, 2 * obj.size[0] + 0.005])  # closed fingertips 4 mm into the ball
    closed = CollisionConfig(margin=0.005, finger_width=0.0)
    checker = CollisionChecker(cluttered, closed)
    assert any(p.part2 == f"{C.OBJECT_PREFIX}foam_ball" for p in checker.collisions(q))
    checker.attach("sphere", (0.01,), object_name="foam_ball")
    assert all(p.part2 != f"{C.OBJECT_PREFIX}foam_ball" for p in checker.collisions(q))
    assert checker.holding == "foam_ball"
    checker.detach()
    without = CollisionChecker(
        cluttered, CollisionConfig(margin=0.005, finger_width=0.0, include_objects=False)
    )
    assert all(not p.part2.startswith(C.OBJECT_PREFIX) for p in without.collisions(q))


def test_set_object_pose_moves_the_obstacle(cluttered, ik):
    """Moving an object away from under the hand removes the collision."""
    obj = cluttered.object("foam_ball")
    q = ik([*obj.position, 2 * obj.size[0] + 0.005])
    checker = CollisionChecker(cluttered, CollisionConfig(margin=0.005, finger_width=0.0))
    name = f"{C.OBJECT_PREFIX}foam_ball"
    assert any(p.part2 == name for p in checker.collisions(q))
    checker.set_object_pose("foam_ball", [0.9, 0.7, 0.035], [1, 0, 0, 0])
    assert all(p.part2 != name for p in checker.collisions(q))
    with pytest.raises(ConfigError, match="unknown object 'nope'"):
        checker.set_object_pose("nope", [0, 0, 0], [1, 0, 0, 0])


def test_segment_free(checker, ik):
    """A segment through the table is blocked though both ends are free; a zero segment is free."""
    a, b = ik([BARE_X, BARE_Y, 0.15]), ik([BARE_X, BARE_Y, 0.15], yaw=1.0)
    low = ik([BARE_X, BARE_Y, -0.05])
    assert checker.segment_free(a, b)
    assert not checker.segment_free(a, low)
    assert checker.segment_free(Q_READY, Q_READY)
    with pytest.raises(ConfigError, match="resolution"):
        checker.segment_free(a, b, resolution=0.0)


def test_config_validation():
    """Out-of-range settings raise ConfigError naming the field and the allowed range."""
    with pytest.raises(ConfigError, match=r"margin.*outside \[0, 0.1\]"):
        CollisionConfig(margin=-0.01)
    with pytest.raises(ConfigError, match="distance_cap"):
        CollisionConfig(margin=0.05, distance_cap=0.01)
    with pytest.raises(ConfigError, match="finger_width"):
        CollisionConfig(finger_width=0.2)
    with pytest.raises(ConfigError, match="resolution"):
        PlannerConfig(resolution=0.0)
    with pytest.raises(ConfigError, match="max_iterations"):
        PlannerConfig(max_iterations=0)
    with pytest.raises(ConfigError, match="trajectory_margin"):
        PlannerConfig(margin=0.01, trajectory_margin=0.02)


# ---------------------------------------------------------------------- planner
def test_straight_line_when_free(checker):
    """A free straight line is returned as is: two waypoints, no iterations."""
    planner = JointPlanner(checker)
    goal = np.array(Q_READY)
    goal[0] += 0.3
    plan = planner.plan(Q_READY, goal)
    assert plan.straight and plan.iterations == 0
    np.testing.assert_array_equal(plan.waypoints, np.stack([Q_READY, goal]))
    assert plan.length == pytest.approx(0.3)


def test_random_plans_are_free_when_checked_densely(checker):
    """Plans between random free configurations (straight line blocked) are free 4× finer."""
    rng = np.random.default_rng(11)
    planner = JointPlanner(checker, PlannerConfig(seed=5))
    for _ in range(10):
        ends: list[np.ndarray] = []
        while len(ends) < 2:
            q = rng.uniform(PANDA_LIMITS.q_min, PANDA_LIMITS.q_max)
            if checker.is_free(q):
                ends.append(q)
            if len(ends) == 2 and checker.segment_free(*ends):
                ends.pop()
        plan = planner.plan(*ends)
        assert not plan.straight
        np.testing.assert_array_equal(plan.waypoints[0], ends[0])
        np.testing.assert_array_equal(plan.waypoints[-1], ends[1])
        # Samples 4× denser may fall between the planner's; half the margin is the allowance.
        assert _dense_free(checker, plan.waypoints, 0.5 * checker.margin)
        timed = check_joint_path(checker, planner.time_plan(plan, speed=1.0), margin=0.0)
        assert timed.free, timed.pairs


@pytest.mark.parametrize("bin_index", range(4))
def test_pick_to_bin_around_obstacles(checker, cluttered, ik, bin_index):
    """Low over the pick area to low over each bin: free densely, and once timed by Ruckig."""
    bin_spec = cluttered.bins[bin_index]
    start = ik(PICK)
    goal = ik([*bin_spec.position, 0.10], yaw=0.3)
    planner = JointPlanner(checker, PlannerConfig(seed=bin_index))
    plan = planner.plan(start, goal)
    assert _dense_free(checker, plan.waypoints, 0.5 * checker.margin)
    path = planner.time_plan(plan, speed=1.0)
    check = check_joint_path(checker, path, dt=0.005, margin=0.0)
    assert check.free, check.pairs
    assert check.samples > path.duration / 0.005


def test_obstacle_is_in_the_way_to_bin_metal(checker, cluttered, ik):
    """The wall blocks the straight line to bin_metal; the plan goes around it."""
    start = ik(PICK)
    goal = ik([*cluttered.bins[0].position, 0.10], yaw=0.3)
    assert not checker.segment_free(start, goal)
    blocked = {
        p.part2
        for t in np.linspace(0, 1, 200)
        for p in checker.collisions(start + t * (goal - start))
    }
    assert f"{C.OBSTACLE_PREFIX}wall" in blocked
    plan = JointPlanner(checker).plan(start, goal)
    assert not plan.straight and len(plan.waypoints) >= 3


def test_goal_inside_obstacle_is_rejected(checker, ik):
    """A goal with the hand inside the wall raises, naming the goal, the link and the wall."""
    goal = ik([0.40, 0.30, 0.10])
    with pytest.raises(ConfigurationInCollision, match=r"goal .* hits obstacle_wall") as info:
        JointPlanner(checker).plan(Q_READY, goal)
    assert info.value.code == "goal_in_collision"
    assert isinstance(info.value, InfeasibleTask)
    assert info.value.pairs[0].part2 == f"{C.OBSTACLE_PREFIX}wall"


def test_start_outside_joint_range_is_rejected(checker):
    """A start beyond a joint limit raises with the joint, the value and the range."""
    start = np.array(Q_READY)
    start[3] = 0.5
    with pytest.raises(ConfigurationInCollision, match=r"start joint 4 = 0.5000 rad") as info:
        JointPlanner(checker).plan(start, Q_READY)
    assert info.value.code == "start_out_of_range"


def test_seeded_plan_is_deterministic(checker, cluttered, ik):
    """The same seed gives the same waypoints (twice in a row, and after another query)."""
    start = ik(PICK)
    goal = ik([*cluttered.bins[0].position, 0.10], yaw=0.3)
    config = PlannerConfig(seed=7, shortcut_iterations=20)
    first = JointPlanner(checker, config).plan(start, goal)
    other = JointPlanner(checker, PlannerConfig(seed=8)).plan(start, goal)
    second = JointPlanner(checker, config).plan(start, goal)
    assert not first.straight
    np.testing.assert_array_equal(first.waypoints, second.waypoints)
    assert other.iterations >= 1


def test_budget_exhausted_raises_no_collision_free_path(checker, cluttered, ik):
    """With no time budget a blocked query raises NoCollisionFreePath with the numbers."""
    start = ik(PICK)
    goal = ik([*cluttered.bins[0].position, 0.10], yaw=0.3)
    planner = JointPlanner(checker, PlannerConfig(max_time=1e-9))
    with pytest.raises(NoCollisionFreePath, match=r"after \d+ iterations in .* s") as info:
        planner.plan(start, goal)
    assert info.value.code == "no_collision_free_path"


def test_check_joint_path_reports_the_collision(checker, ik):
    """A timed path that dips into the table is caught with its time and the pair."""
    low = ik([BARE_X, BARE_Y, -0.05])
    path = JointPath(np.stack([Q_READY, low]), speed=1.0)
    check = check_joint_path(checker, path, dt=0.005)
    assert not check.free
    assert 0.0 < check.first_collision_time <= path.duration
    assert any(p.part2 == C.TABLE_GEOM for p in check.pairs)


def test_task_queries_and_bench(checker):
    """Task queries are free at both ends and the benchmark reports its keys."""
    queries = task_queries(checker, 4, np.random.default_rng(0))
    assert len(queries) == 4
    for q_start, q_goal, label in queries:
        assert checker.is_free(q_start) and checker.is_free(q_goal)
        assert "bin_" in label
    stats = bench_planner(4, seed=1)
    assert stats["success_rate"] == 1.0
    for key in ("median_ms", "p99_ms", "check_us", "timed_free_rate"):
        assert math.isfinite(stats[key])


def test_hand_down_ik_reaches_its_target(ik):
    """The test IK puts the TCP where asked, pointing down (sanity of the fixtures)."""
    model = build_pinocchio_model()
    data = model.createData()
    q = np.concatenate([ik([0.4, 0.1, 0.2]), [0.04, 0.04]])
    pin.framesForwardKinematics(model, data, q)
    T = data.oMf[model.getFrameId(C.TCP_FRAME)]
    np.testing.assert_allclose(T.translation, [0.4, 0.1, 0.2], atol=1e-5)
    assert T.rotation[2, 2] == pytest.approx(-1.0, abs=1e-5)


def test_path_jerk_stays_within_what_the_torque_rate_allows():
    """Segments keep jerk ≤ trackable_jerk(), and that jerk needs at most τ̇max.

    The need is |M| times the jerk bounds, the mass matrix sampled over the joint range with
    1 kg held (``torque_rate_limits`` keeps 80 % of τ̇max for the empty hand).
    """
    model = build_pinocchio_model()
    data = model.createData()
    Payload(model).set(1.0)
    rng = np.random.default_rng(7)
    diag = np.zeros(7)  # the torque rate each joint needs at the path jerk [N m/s]
    for _ in range(500):
        q = pin.neutral(model)
        q[:7] = rng.uniform(PANDA_LIMITS.q_min, PANDA_LIMITS.q_max)
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        diag = np.maximum(diag, np.abs(M[:7, :7]) @ trackable_jerk())
    assert np.all(diag <= PANDA_LIMITS.dtau_max)
    a = np.asarray(Q_READY)
    b = a + np.array([1.2, -0.4, 0.5, 0.6, -0.8, 0.7, 1.0])
    path = JointPath([a, b, a], PANDA_LIMITS, speed=0.9)
    dt = 1e-3
    acc = np.array([path.sample(t).a for t in np.arange(0.0, path.duration, dt)])
    jerk = np.abs(np.diff(acc, axis=0)) / dt
    assert np.all(jerk.max(axis=0) <= trackable_jerk() * 1.001 + 1e-6)
