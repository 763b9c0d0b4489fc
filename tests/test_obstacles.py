"""Obstacles that appear: the scenario fields, the world, the watch, the checker, the loop.

The closed-loop test plays ``tests/scenarios/blocked.toml`` with the camera pipeline, the board
scheduled to stand up as the carry starts (``World.schedule_obstacle``), so that it is across
the path being followed: the arm must stop within 100 ms of simulated time, plan around it and
deliver, touching nothing.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from adaptarm.api import Session
from adaptarm.controller.collision import PERCEIVED_SLOTS, CollisionChecker, CollisionConfig
from adaptarm.controller.mpc import TcpMpc
from adaptarm.errors import ConfigError
from adaptarm.models.robot import Q_READY
from adaptarm.perception.obstacles import ObstacleWatch, PerceivedObstacle
from adaptarm.perception.pipeline import Perception
from adaptarm.sim.scenario import ObstacleSpec, load_scenario, scenario_from_dict
from adaptarm.sim.world import HIDDEN_OFFSET, World

BLOCKED = Path(__file__).parent / "scenarios" / "blocked.toml"


def _timed(scenario, t):
    board = dataclasses.replace(scenario.obstacles[0], appear_on_lift=False, appear_time=t)
    return dataclasses.replace(scenario, obstacles=(board,))


def test_appear_fields_validate_round_trip_and_stay_unknown():
    """appear_time is checked; the fields survive TOML; known() drops appearing obstacles."""
    s = load_scenario(BLOCKED)
    board = s.obstacles[0]
    assert board.appears and board.appear_on_lift and board.appear_time == 0.9
    assert s.known().obstacles == ()
    assert scenario_from_dict(s.to_dict()) == s
    with pytest.raises(ConfigError, match="appear_time"):
        ObstacleSpec(name="b", position=(0.4, 0.3, 0.1), size=(0.1, 0.1, 0.2), appear_time=-1.0)
    with pytest.raises(ConfigError, match="appear_on_lift"):
        ObstacleSpec(name="b", position=(0.4, 0.3, 0.1), size=(0.1, 0.1, 0.2), appear_on_lift=2)
    plain = load_scenario("cluttered")
    assert plain.known() is plain


def test_the_world_keeps_an_obstacle_out_of_sight_until_its_time():
    """Out of the cell (and of every camera) before its time, in place after; logged once."""
    scenario = _timed(load_scenario(BLOCKED), 0.05)
    with World(scenario, seed=0) as world:
        mocap = world.model.body("obstacle_board").mocapid[0]
        board = scenario.obstacles[0]
        np.testing.assert_allclose(
            world.data.mocap_pos[mocap], np.add(board.position, HIDDEN_OFFSET)
        )
        watch = ObstacleWatch(scenario)
        q = world.sensors().q
        assert watch.look(world.render("overhead", 160, 120), q) == []
        world.step(np.zeros(7), n=40)
        assert world.appeared == {}
        world.step(np.zeros(7), n=20)
        assert set(world.appeared) == {"board"}
        assert abs(world.appeared["board"] - 0.05) < 2e-3
        np.testing.assert_allclose(world.data.mocap_pos[mocap], board.position)
        assert [e["event"] for e in world.counters.events].count("obstacle_appeared") == 1
        world.reset(seed=0)
        assert world.appeared == {}


def test_the_watch_sees_the_board_and_nothing_else():
    """The box found covers the true board; the default scenario's objects are never obstacles."""
    scenario = _timed(load_scenario(BLOCKED), 0.0)
    with World(scenario, seed=0) as world:
        world.step(np.zeros(7))
        found = ObstacleWatch(scenario).look(world.render("overhead", 160, 120), world.sensors().q)
    assert len(found) == 1
    box = found[0]
    board = scenario.obstacles[0]
    assert np.linalg.norm(box.center[:2] - np.asarray(board.position[:2])) < 0.02
    extents = sorted(2 * box.half_extents[:2])
    assert extents[0] >= board.size[1] and extents[1] >= board.size[0] - 0.01
    assert 2 * box.half_extents[2] >= board.size[2]
    with World(load_scenario("default"), seed=0) as world:
        watch = ObstacleWatch(world.scenario)
        assert watch.look(world.render("overhead", 160, 120), world.sensors().q) == []


def test_perception_never_classifies_the_obstacle_as_an_object():
    """The camera pipeline reports the tall board as an obstacle, not as something to sort."""
    scenario = _timed(load_scenario(BLOCKED), 0.0)
    with World(scenario, seed=0) as world:
        world.step(np.zeros(7))
        frame = world.render("overhead", 640, 480)
        obs = Perception.from_scenario(scenario).perceive(frame, world.sensors().q)
    assert len(obs.obstacles) == 1
    assert len(obs.all) == 1 and obs.all[0].material == "wood"  # the block alone


def test_seen_obstacles_block_the_checker_until_cleared():
    """A box set in the checker collides where the arm is; clearing it frees the arm again."""
    checker = CollisionChecker(load_scenario(BLOCKED).known(), CollisionConfig())
    q = np.asarray(Q_READY)
    assert checker.is_free(q)
    p = TcpMpc().tcp_pose(q).translation
    box = PerceivedObstacle(center=np.asarray(p), half_extents=np.array([0.05, 0.05, 0.05]))
    checker.set_perceived_obstacles([box])
    assert not checker.is_free(q)
    assert checker.perceived == (box,)
    checker.set_perceived_obstacles([])
    assert checker.is_free(q)
    many = [
        PerceivedObstacle(center=np.array([2.0 + k, 2.0, 0.1]), half_extents=np.full(3, 0.01 + k))
        for k in range(PERCEIVED_SLOTS + 2)
    ]
    checker.set_perceived_obstacles(many)
    assert len(checker.perceived) == PERCEIVED_SLOTS
    with pytest.raises(ConfigError, match="obstacles"):
        checker.set_perceived_obstacles(
            [PerceivedObstacle(center=np.array([np.nan, 0, 0]), half_extents=np.ones(3))]
        )


def _play_blocked(**kwargs):
    """One episode of BLOCKED whose board stands up as the carry starts (on the path ahead).

    Its own timing (0.9 s after the lift) depends on how long the grasp takes; the test
    schedules it at the carry's first step instead.
    """
    scenario = load_scenario(BLOCKED)
    late = dataclasses.replace(scenario.obstacles[0], appear_time=60.0)
    session = Session(dataclasses.replace(scenario, obstacles=(late,)), seed=0, **kwargs)
    events = []
    log = session._log

    def keep(event):
        events.append(event)
        carry = event.get("event") == "phase" and event.get("phase") == "transport"
        if carry and "board" not in session.world.appeared:
            session.world.schedule_obstacle("board", session.world.time)
        log(event)

    session.supervisor._on_event = keep
    record = session.run_episode(0)
    return session, record, events


@pytest.fixture(scope="module")
def blocked_run():
    session, record, events = _play_blocked()
    yield session, record, events
    session.close()


def test_an_obstacle_can_be_scheduled_and_only_one_that_waits():
    """schedule_obstacle moves the appearance; unknown or already-appeared names are errors."""
    with World(load_scenario(BLOCKED), seed=0) as world:
        world.schedule_obstacle("board", 0.01)
        world.step(np.zeros(7), n=15)
        assert abs(world.appeared["board"] - 0.01) < 2e-3
        with pytest.raises(ConfigError, match="board"):
            world.schedule_obstacle("board", 1.0)
        with pytest.raises(ConfigError, match="wall"):
            world.schedule_obstacle("wall", 1.0)


def test_the_arm_stops_for_the_board_within_100_ms_and_goes_around(blocked_run):
    """Seen and stopped for within 100 ms of its appearance; replanned; delivered; untouched."""
    session, record, events = blocked_run
    appeared = session.world.appeared["board"]
    kinds = [e["event"] for e in events]
    seen = next(e for e in events if e["event"] == "obstacle_seen")
    blocked = next(e for e in events if e["event"] == "path_blocked")
    assert 0.0 <= seen["t"] - appeared <= 0.1
    assert 0.0 <= blocked["t"] - appeared <= 0.1
    assert blocked["stage"] == "transport"
    assert kinds.index("replanned") > kinds.index("path_blocked")
    assert record.delivered == 1
    assert session.world.counters.obstacle_contact_steps == 0
    assert session.supervisor.safety.report.total == 0


def test_the_board_never_becomes_an_object_to_sort(blocked_run):
    """The later overhead looks see the board but report nothing about it."""
    _, record, events = blocked_run
    assert not [e for e in events if e["event"] in ("report", "infeasible")]
    assert record.correct_reports == record.wrong_reports == 0


def test_without_the_watch_the_arm_runs_into_the_board():
    """The same episode with the watch off: the planned carry goes through the board."""
    session, _, _ = _play_blocked(supervisor_config={"watch_obstacles": False})
    try:
        assert "board" in session.world.appeared
        assert session.world.counters.obstacle_contact_steps > 0
    finally:
        session.close()


def test_a_frame_taken_before_the_arm_moved_shows_the_arm_as_an_obstacle():
    """Why the supervisor's watch skips the watchdog's stale fallback frames.

    The self-filter removes the arm where ``q`` puts it; a frame taken before the arm moved,
    read with the configuration of now, leaves the arm's old pixels as an unknown obstacle
    (`camera_drop` hands on such frames). The same frame with its own configuration is clean.
    """
    with World(load_scenario("default"), seed=0) as world:
        watch = ObstacleWatch(world.scenario)
        q_then = np.array(world.sensors().q)
        frame = world.render("overhead", 160, 120)
        q_now = q_then + np.array([0.6, 0.3, 0.0, 0.3, 0.0, 0.0, 0.0])
        assert watch.look(frame, q_then) == []
        assert watch.look(frame, q_now) != []
