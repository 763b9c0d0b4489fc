"""The closed loop's behaviours: bad tasks reported, re-analysis, reactions to pushes.

These tests drive the supervisor with ground-truth perception (tests/oracle.py), so a failure
here is the controller's; the camera pipeline is tested in test_perception.py, and a whole
``default`` episode with the cameras, its files and its metrics in test_run.py.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from oracle import OraclePerception, supervised_episode

from adaptarm.api import run
from adaptarm.controller.supervisor import Phase, Supervisor, SupervisorConfig
from adaptarm.errors import ConfigError
from adaptarm.models import constants as C
from adaptarm.perception.pipeline import combine_views
from adaptarm.runlog import read_events
from adaptarm.sim.scenario import load_scenario, scenario_from_dict
from adaptarm.sim.world import World

#: When the hand is over the single wood block of the push tests, fingers down [s].
PUSH_UNDER_HAND = 3.0
#: When a push of the same block drives it into an open finger during the descent [s].
PUSH_INTO_FINGER = 2.6


@pytest.fixture(scope="module")
def infeasible_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("infeasible_run")
    result = run("infeasible", episodes=1, seed=0, out=out, perception_factory=OraclePerception)
    return result, out


def test_infeasible_objects_are_reported_not_attempted(infeasible_run):
    """Each bad object gets one report with the expected code; the three good ones are sorted."""
    result, out = infeasible_run
    reports = {r["object"]: r for r in result.infeasible}
    expected = {
        o.name: o.expected for o in load_scenario("infeasible").objects if o.expected is not None
    }
    assert {name: r["code"] for name, r in reports.items()} == expected
    assert all(r["message"] for r in reports.values())
    assert result.episodes_detail[0].delivered == 3
    assert result.success_rate == 1.0
    # none was attempted: every grasp attempt is of a good object
    events = read_events(out / "events.jsonl")
    grasped = [e for e in events if e["event"] == "phase" and e.get("phase") == "grasp"]
    assert len(grasped) == 3


def test_threshold_rule_triggers_reanalysis():
    """At or below 50 % rolling success (≥ 4 attempts) a phase re-analyses.

    It then moves at half speed, and the event is logged once, with the rate.
    """
    scenario = load_scenario("default")
    world = World(scenario, seed=0)
    events = []
    sup = Supervisor(scenario, OraclePerception(world), on_event=events.append)
    sup._io = world
    assert not sup.reanalysing(Phase.GRASP)
    assert sup._speed() == 1.0
    for success in (True, False, False, False):
        sup._record(Phase.GRASP, success)
    assert sup.stats[Phase.GRASP].rolling_rate == 0.25
    assert sup.reanalysing(Phase.GRASP)
    assert sup._speed() == 0.5
    triggered = [e for e in events if e["event"] == "reanalysis"]
    assert len(triggered) == 1 and triggered[0]["phase"] == "grasp"
    for _ in range(6):
        sup._record(Phase.GRASP, True)
    assert not sup.reanalysing(Phase.GRASP)  # 6 of the last 10 succeeded
    world.close()


def test_supervisor_config_rejects_bad_values():
    """Bad supervisor settings raise ConfigError naming the field."""
    with pytest.raises(ConfigError, match="decision_period"):
        SupervisorConfig(decision_period=0.0)
    with pytest.raises(ConfigError, match="transport_speed"):
        SupervisorConfig(transport_speed=1.5)
    with pytest.raises(ConfigError, match="max_attempts"):
        SupervisorConfig(max_attempts=0)


def test_run_rejects_bad_arguments(tmp_path):
    """Bad API arguments raise ConfigError naming the field, before anything is written."""
    with pytest.raises(ConfigError, match="episodes"):
        run("default", episodes=0, out=tmp_path / "a")
    with pytest.raises(ConfigError, match="controller"):
        run("default", controller="pid", out=tmp_path / "b", perception_factory=OraclePerception)
    with pytest.raises(ConfigError, match="unknown"):
        run("no-such-scenario", out=tmp_path / "c")
    assert not (tmp_path / "a").exists()


def test_reaction_to_a_push_is_within_100_ms(tmp_path):
    """A push of the approached object is corrected for within 100 ms.

    The latency runs from the moment the object is more than the correction threshold away from
    the supervisor's belief (ground truth) to its corrected command.
    """
    data = load_scenario("default").to_dict()
    block = next(o for o in data["objects"] if o["name"] == "wood_block")
    block["pushes"] = [{"time": 1.2, "velocity": [0.04, 0.0], "duration": 1.0}]
    data["objects"] = [block]
    data["randomize"] = {"position": 0.0, "yaw": 0.0}
    scenario = scenario_from_dict(data)
    result = run(scenario, episodes=1, seed=0, out=tmp_path, perception_factory=OraclePerception)
    assert result.reactions >= 1, "the push was never corrected for"
    assert result.reaction_latency_ms["p99"] <= 100.0
    assert result.episodes_detail[0].delivered == 1


class _OverheadHidden(OraclePerception):
    """The overhead camera loses every object within 12 cm of the TCP (the arm hides it)."""

    def perceive(self, frame, q, gripper_width=0.08):
        scene = super().perceive(frame, q, gripper_width)
        if frame.camera.name != C.OVERHEAD_CAMERA:
            return scene
        tcp = self.world.data.site(C.TCP_SITE).xpos[:2]
        keep = [o for o in scene.objects if np.linalg.norm(o.position[:2] - tcp) > 0.12]
        return dataclasses.replace(scene, objects=keep)


def test_a_push_at_the_end_of_the_approach_is_seen_by_the_wrist_camera(tmp_path):
    """Arriving over the block the overhead camera loses it; the wrist camera takes over.

    The push starts after the arm hides the block (1.38 s) and before the path ends (2.0 s):
    the approach itself corrects for it from a wrist frame within 100 ms (before the hand-over
    the push was seen only once the path had ended, ~0.35 s late).
    """
    data = load_scenario("default").to_dict()
    block = next(o for o in data["objects"] if o["name"] == "wood_block")
    block["pushes"] = [{"time": 1.45, "velocity": [0.0, 0.04], "duration": 1.0}]
    data["objects"] = [block]
    data["randomize"] = {"position": 0.0, "yaw": 0.0}
    result = run(
        scenario_from_dict(data),
        episodes=1,
        seed=0,
        out=tmp_path,
        perception_factory=_OverheadHidden,
    )
    events = read_events(tmp_path / "events.jsonl")
    moved = [e for e in events if e["event"] == "target_moved"]
    assert moved and moved[0].get("stage") == "approach", moved
    assert moved[0]["camera"] == C.WRIST_CAMERA
    assert result.reaction_latency_ms["p99"] <= 100.0
    assert result.episodes_detail[0].delivered == 1
    assert result.safety_violations == 0


class _SureOnlyWhenInspecting(OraclePerception):
    """Every object uncertain (material) in a look; certain in a mirrored look (``inspect``)."""

    def perceive(self, frame, q, gripper_width=0.08):
        scene = super().perceive(frame, q, gripper_width)
        unsure = [dataclasses.replace(o, confidence=0.6) for o in scene.objects]
        return SimpleNamespace(ok=True, reason="", objects=[], uncertain=unsure, obstacles=[])

    def inspect(self, frame, q, gripper_width=0.08):
        self.inspected = getattr(self, "inspected", 0) + 1
        return super().perceive(frame, q, gripper_width)


def test_the_look_before_a_report_is_final_is_the_perceivers_careful_one(tmp_path):
    """An object uncertain in the first look is looked at with ``inspect`` before it is reported.

    Sure in that look, it is sorted; with ``confirm_mirrored`` off it is reported
    ``not_perceivable`` and never attempted.
    """
    tiny = load_scenario(Path(__file__).parent / "scenarios" / "tiny.toml")
    result = run(
        tiny, episodes=1, seed=0, out=tmp_path / "a", perception_factory=_SureOnlyWhenInspecting
    )
    assert result.episodes_detail[0].delivered == 1 and not result.infeasible
    result = run(
        tiny,
        episodes=1,
        seed=0,
        out=tmp_path / "b",
        perception_factory=_SureOnlyWhenInspecting,
        supervisor_config=SupervisorConfig(confirm_mirrored=False),
    )
    assert result.episodes_detail[0].delivered == 0
    assert [r["code"] for r in result.infeasible] == ["not_perceivable"]
    assert "confidence 0.60" in result.infeasible[0]["message"]


@dataclasses.dataclass(frozen=True)
class _Classified:
    """An estimate with the classifier's answer, as the vision pipeline gives it."""

    track_id: int
    shape: object
    material: str
    lying: bool
    position: np.ndarray
    yaw: float
    size: tuple[float, ...]
    confidence: float
    reason: str
    shape_class: str
    shape_probability: float
    material_probability: float
    shape_probabilities: tuple[tuple[str, float], ...]
    material_probabilities: tuple[tuple[str, float], ...]
    detection: object = dataclasses.field(default_factory=lambda: SimpleNamespace(confidence=1.0))


class _UnsureFromAbove(OraclePerception):
    """The wooden block is wood 0.6 / glass 0.4 from above; ``close`` from the wrist camera."""

    close = (("wood", 0.9), ("glass", 0.1))

    def perceive(self, frame, q, gripper_width=0.08):
        scene = super().perceive(frame, q, gripper_width)
        probs = dict(
            self.close if frame.camera.name == C.WRIST_CAMERA else (("wood", 0.6), ("glass", 0.4))
        )
        p_m = max(probs.values())
        est = [
            _Classified(
                **{f: getattr(o, f) for f in ("track_id", "shape", "material", "lying")},
                **{f: getattr(o, f) for f in ("position", "yaw", "size")},
                confidence=p_m,
                reason="" if p_m >= 0.8 else "material_uncertain",
                shape_class="box",
                shape_probability=1.0,
                material_probability=p_m,
                shape_probabilities=(("box", 1.0),),
                material_probabilities=tuple(probs.items()),
            )
            for o in scene.objects
        ]
        sure = [e for e in est if e.confidence >= 0.8]
        unsure = [e for e in est if e.confidence < 0.8]
        return SimpleNamespace(ok=True, reason="", objects=sure, uncertain=unsure, obstacles=[])

    inspect = perceive
    min_confidence = 0.8


class _StillUnsureUpClose(_UnsureFromAbove):
    close = (("wood", 0.5), ("glass", 0.5))


def test_an_object_uncertain_from_above_is_looked_at_closer_before_it_is_reported(tmp_path):
    """Wood 0.6 from above and 0.9 from the pre-grasp combine to wood 0.93: it is sorted.

    The squeeze stays under the crush limit of glass (25 N), still plausible at 0.07; a close
    look that leaves it uncertain (0.6 combined) ends in the report of before, and the object
    is looked at closely only once.
    """
    tiny = load_scenario(Path(__file__).parent / "scenarios" / "tiny.toml")
    out = tmp_path / "sure"
    result = run(tiny, episodes=1, seed=0, out=out, perception_factory=_UnsureFromAbove)
    assert result.episodes_detail[0].delivered == 1 and not result.infeasible
    looks = [e for e in read_events(out / "events.jsonl") if e["event"] == "looked_closer"]
    assert [e["result"] for e in looks] == ["confident"]
    assert looks[0]["material_probability"] == pytest.approx(0.54 / 0.58, abs=1e-3)
    assert sorted(looks[0]["plausible"]) == ["glass", "wood"] and looks[0]["crush_limit"] == 25.0
    assert result.damaged_objects == 0 and result.safety_violations == 0

    out = tmp_path / "unsure"
    result = run(tiny, episodes=1, seed=0, out=out, perception_factory=_StillUnsureUpClose)
    assert result.episodes_detail[0].delivered == 0
    assert [r["code"] for r in result.infeasible] == ["not_perceivable"]
    events = read_events(out / "events.jsonl")
    looks = [e for e in events if e["event"] == "looked_closer"]
    assert [e["result"] for e in looks] == ["still uncertain"]
    assert looks[0]["material_probability"] == pytest.approx(0.6, abs=1e-3)
    assert not [e for e in events if e["event"] == "phase" and e.get("phase") == "grasp"]


def test_an_object_given_up_beside_a_delivered_one_is_tried_once_more():
    """A given-up object within ``UNBLOCK_RADIUS`` of a delivery is unhandled again, once.

    Its failure is taken back (the retry decides); one farther away stays given up.
    """
    from adaptarm.controller.supervisor import UNBLOCK_RADIUS

    tiny = load_scenario(Path(__file__).parent / "scenarios" / "tiny.toml")
    events: list[dict] = []
    with World(tiny, seed=0) as world:
        sup = Supervisor(tiny, OraclePerception(world), on_event=events.append)
        near, far = np.array([0.45, 0.0, 0.02]), np.array([0.45, 0.3, 0.02])
        handled = [near, far]
        gave_up = [(near, "wood box at (0.45, 0.00) m"), (far, "wood box at (0.45, 0.30) m")]
        sup._outcome.failed.extend(label for _, label in gave_up)
        retried: list[np.ndarray] = []
        delivered_at = near + np.array([0.5 * UNBLOCK_RADIUS, 0.0, 0.0])
        sup._unblock(delivered_at, gave_up, handled, retried)
        assert [p is far for p in handled] == [True]
        assert [p is near for p in retried] == [True] and [w is far for w, _ in gave_up] == [True]
        assert sup._outcome.failed == ["wood box at (0.45, 0.30) m"]
        assert [e["event"] for e in events] == ["retry_freed"]
        sup._unblock(delivered_at, gave_up, handled, retried)  # nothing left near it
        assert len(events) == 1 and len(handled) == 1


def test_two_views_combine_as_independent_evidence():
    """The combined probabilities are the normalised product; a class one view rules out is 0."""
    both = combine_views({"metal": 0.61, "glass": 0.39}, {"metal": 0.89, "glass": 0.11})
    assert both["metal"] == pytest.approx(0.61 * 0.89 / (0.61 * 0.89 + 0.39 * 0.11))
    assert sum(both.values()) == pytest.approx(1.0)
    assert combine_views({"a": 0.5, "b": 0.5}, {"a": 1.0})["b"] == 0.0
    assert combine_views({"a": 1.0}, {"b": 1.0}) == {}


def test_a_hand_landing_on_its_object_backs_up_instead_of_pressing(tmp_path):
    """Perception 3 cm off in x and y puts a finger on the block's top.

    The wrist F/T guard stops the descent (``grasp_failed``, reason ``contact``) and the arm
    backs up: no joint limit is pressed against (before the guard, such an episode under the
    camera-bias disturbance counted 32 613 position violations) and the block is not crushed.
    """
    scenario = load_scenario(Path(__file__).parent / "scenarios" / "tiny.toml")
    config = SupervisorConfig(episode_time=8.0, max_attempts=1)
    with supervised_episode(scenario, config, bias=(0.03, 0.03, 0.0)) as (sup, events, world):
        contacts = [
            e for e in events if e["event"] == "grasp_failed" and e.get("reason") == "contact"
        ]
        assert contacts, [e["event"] for e in events]
        assert sup.safety.report.total == 0, sup.safety.report.counts
        assert not world.truth()[0].damaged


def test_after_a_descent_contact_the_hand_rises_before_it_moves_sideways():
    """A finger on the block stops the descent; the block "seen" 5 cm away is gone to from above.

    Perception 3 cm off puts a finger on the block's top; at the contact the oracle's error
    becomes 8 cm, so the look for the block finds it 5 cm from where the hand came down. The
    hand first backs up straight until its fingertips clear the block's top by ``RISE_MARGIN``
    and only then heads over: in `cluttered` seed 1042 the sideways move began at the contact
    height (0.9 cm above it) and dragged a finger over a glass cylinder (55.8 N against its
    25 N).
    """
    from adaptarm.controller.grasp import PAD_HALF_HEIGHT
    from adaptarm.controller.supervisor import RISE_MARGIN

    scenario = load_scenario(Path(__file__).parent / "scenarios" / "tiny.toml")
    world = World(scenario, seed=0)
    try:
        world.reset(seed=0, episode=0)
        perception = OraclePerception(world, bias=(0.03, 0.03, 0.0))
        events: list[dict] = []
        contact: list[np.ndarray] = []
        top: list[float] = []
        path: list[np.ndarray] = []

        def on_event(event: dict) -> None:
            events.append(event)
            if event["event"] == "descent_contact" and not contact:
                contact.append(world.tcp_pose()[:3, 3].copy())
                top.append(float(world.truth()[0].position[2]) + 0.025)  # the 5 cm block's
                perception.bias = np.array([0.08, 0.03, 0.0])

        step = world.step

        def stepped(*args, **kwargs):
            step(*args, **kwargs)
            if contact:
                path.append(world.tcp_pose()[:3, 3].copy())

        world.step = stepped  # type: ignore[method-assign]
        sup = Supervisor(
            scenario,
            perception,
            config=SupervisorConfig(episode_time=12.0, max_attempts=1),
            on_event=on_event,
            physics_dt=world.timestep,
        )
        gen = sup.episode(world, 0)
        with contextlib.suppress(StopIteration):
            while True:
                next(gen)
        assert contact, [e["event"] for e in events]
        track = np.array(path)
        sideways = np.linalg.norm(track[:, :2] - contact[0][:2], axis=1)
        first = int(np.argmax(sideways > 0.01))
        assert sideways[first] > 0.01, "the hand never headed for the new sighting"
        # the fingertips (the pads' lower edge) clear the top by the margin, less the line's
        # 3 mm arrival tolerance
        fingertips = track[first, 2] - PAD_HALF_HEIGHT
        assert fingertips > top[0] + RISE_MARGIN - 0.004, (fingertips, top[0], contact[0][2])
        assert sup.safety.report.total == 0 and not world.truth()[0].damaged
    finally:
        world.close()


def test_a_noisy_wrist_sensor_does_not_stop_the_guarded_moves(tmp_path):
    """F/T noise of 3 N per axis (3× the fault suite's default) raises the touch threshold.

    With a fixed threshold this noise stopped the descent once and the lowering 19 cm above
    the bin; now neither stops early and the block is delivered.
    """
    text = (Path(__file__).parent / "scenarios" / "tiny.toml").read_text()
    text += '\n[[faults]]\nkind = "ft_noise"\nmagnitude = 3.0\nstart = 0.0\n'
    path = tmp_path / "noisy.toml"
    path.write_text(text)
    out = tmp_path / "out"
    result = run(path, episodes=1, seed=0, out=out, perception_factory=OraclePerception)
    assert result.episodes_detail[0].delivered == 1
    events = read_events(out / "events.jsonl")
    assert not [e for e in events if e.get("event") == "place_contact"]
    assert not [e for e in events if e.get("reason") == "contact"]
    assert result.safety_violations == 0 and result.damaged_objects == 0


def _pushed_block(push_time: float, out: Path):
    """The wooden block alone, pushed at 4 cm/s along x from ``push_time`` for 1.5 s.

    One oracle-perception episode with one attempt per object: (result, events).
    """
    data = load_scenario("default").to_dict()
    block = next(o for o in data["objects"] if o["name"] == "wood_block")
    block["pushes"] = [{"time": push_time, "velocity": [0.04, 0.0], "duration": 1.5}]
    data["objects"] = [block]
    data["randomize"] = {"position": 0.0, "yaw": 0.0}
    result = run(
        scenario_from_dict(data),
        episodes=1,
        seed=0,
        out=out,
        perception_factory=OraclePerception,
        supervisor_config={"max_attempts": 1},
    )
    return result, read_events(out / "events.jsonl")


def test_an_object_pushed_away_under_the_hand_is_missed_by_the_rangefinder_and_followed(
    tmp_path,
):
    """A push while the fingers hide the block: the palm's zones see it leave.

    A zone that saw the block's top reads past it (``object_left``): in the same step the
    hand opens and goes for the pre-grasp 1.5 cm away from that zone (``target_moved``, stage
    ``zones``), and the wrist camera follows the block from there. The corrected command comes
    0.55 s after the block was 1 cm off (0.66 s when the centre rangefinder alone watched,
    which needs the block to move half its width; the look after a failed grasp took 4 s); the
    attempt goes on and the block is delivered with one attempt per object.
    """
    result, events = _pushed_block(PUSH_UNDER_HAND, tmp_path)
    left = [e for e in events if e["event"] == "object_left"]
    assert left, "the push did not happen under the hand: move PUSH_UNDER_HAND"
    moved = [e for e in events if e["event"] == "target_moved" and e["t"] >= left[0]["t"]]
    assert moved, [e["event"] for e in events]
    assert moved[0]["t"] == left[0]["t"]
    assert moved[0]["stage"] == "zones"
    assert moved[0]["reaction_latency_graded"] < 0.6
    # the camera's corrections from the pre-grasp follow within 100 ms each
    assert all(e["reaction_latency_graded"] < 0.1 for e in moved[1:4]), moved[1:4]
    assert not [e for e in events if e["event"] == "grasp_failed"]
    end = next(e for e in events if e["event"] == "episode_end")
    assert end["failed"] == 0 and end["delivered"] == 1, end
    assert result.safety_violations == 0


def test_an_object_pushed_into_a_finger_is_followed_from_the_pre_grasp(tmp_path):
    """A push that drives the block into an open finger during the descent.

    The wrist guard stops the descent (``descent_contact``); the hand backs straight up until
    its fingertips clear the tops nearby, the cameras see the block moved and the descent
    starts anew on it: no attempt fails. The correction comes after that rise, within 0.5 s
    (not the issue's 100 ms): without a rise it came within 100 ms, by moving the
    hand sideways at the fingers' height, which in clutter dragged a finger over a glass
    cylinder (`cluttered` seed 1042); with the rise to the pre-grasp (session 17) 0.84 s.
    """
    result, events = _pushed_block(PUSH_INTO_FINGER, tmp_path)
    contact = [e for e in events if e["event"] == "descent_contact"]
    assert contact, "the push did not drive the block into a finger: move PUSH_INTO_FINGER"
    moved = [e for e in events if e["event"] == "target_moved" and e["t"] >= contact[0]["t"]]
    assert moved and moved[0]["reaction_latency_graded"] < 0.5, moved[:1]  # 0.39 s
    assert not [e for e in events if e["event"] == "grasp_failed"]
    end = next(e for e in events if e["event"] == "episode_end")
    assert end["delivered"] == 1, end
    assert result.safety_violations == 0 and result.damaged_objects == 0


def _tiny_supervisor_and_block(position):
    """A supervisor of ``tiny`` (no perception) and a tracked 5 cm wood block's estimate."""
    from adaptarm.controller.perceiver import Percept
    from adaptarm.models.catalog import Shape

    scenario = load_scenario(Path(__file__).parent / "scenarios" / "tiny.toml")
    sup = Supervisor(scenario, perception=None)  # type: ignore[arg-type]
    est = Percept(
        track_id=3,
        shape=Shape.BOX,
        material="wood",
        lying=False,
        position=np.array(position),
        yaw=0.0,
        size=(0.05, 0.05, 0.05),
        confidence=0.9,
        estimate=None,
    )
    return sup, est


def test_a_box_that_may_lean_is_pinched_across_its_wider_side_in_every_attempt():
    """A sliver-like box estimate (narrower side < ¼ of its height) is pinched across the other.

    ``object_push``, seeds 2016 and 2037: the plastic box (40 × 80 × 60 mm), pushed out of
    the hand, fell back leaning 30° on the rubber roller; the overhead camera saw 40.5 × 6.8 ×
    90.5 mm; a pinch across the 6.8 mm landed a pad on its slanted face (64 N and 97 N against
    its 60 N crush limit). Across the 40.5 mm both pads meet vertical faces. An upright box
    keeps the narrower pinch first and the other as the alternative.
    """
    from adaptarm.models.robot import Q_READY

    sup, upright = _tiny_supervisor_and_block((0.45, -0.10, 0.025))
    upright = dataclasses.replace(upright, size=(0.04, 0.06, 0.05), material="plastic")
    assert sup._plan_grasp(upright, Q_READY).width == pytest.approx(0.04)
    assert sup._plan_grasp(upright, Q_READY, alternative=True).width == pytest.approx(0.06)
    sliver = dataclasses.replace(upright, size=(0.0405, 0.0068, 0.0905))
    sliver = dataclasses.replace(sliver, position=np.array([0.45, -0.10, 0.045]), yaw=0.04)
    for alternative in (False, True):
        grasp = sup._plan_grasp(sliver, Q_READY, alternative=alternative)
        assert grasp.width == pytest.approx(0.0405)
        x_axis = np.array([math.cos(0.04), math.sin(0.04), 0.0])  # the box's x: its 40.5 mm
        assert abs(float(grasp.closing_axis @ x_axis)) == pytest.approx(1.0)


def test_a_square_box_keeps_its_pinch_when_its_yaw_estimate_flips():
    """In an attempt, a re-plan of a square box keeps the pinch in force, whatever "narrower" says.

    ``cluttered`` seed 1006: the 60 mm foam cube was seen at yaw −1.56 (60.2 × 60.2 mm), then
    by the wrist camera at yaw 0.04 (60.1 × 59.9 mm, so the other side was narrower); the
    re-plan turned the pinch a quarter turn, the MPC swept the hand 14 cm sideways 8 cm over
    the table doing it, and a finger landed on the glass sphere beside (35.7 N against 25 N).
    Outside an attempt (choosing what to grasp) the narrower side still goes first, and a box
    whose sides differ by more than ``SQUARE_TOLERANCE`` is unaffected.
    """
    from adaptarm.controller.grasp import closing_yaw_of
    from adaptarm.controller.supervisor import SQUARE_TOLERANCE, _axis_turn
    from adaptarm.models.robot import Q_READY

    sup, cube = _tiny_supervisor_and_block((0.45, -0.10, 0.025))
    cube = dataclasses.replace(cube, size=(0.0601, 0.0599, 0.05), yaw=0.04)
    free = sup._plan_grasp(cube, Q_READY)  # no attempt in force: the narrower side (y)
    assert _axis_turn(closing_yaw_of(free.T_grasp[:3, :3]), 0.04 + math.pi / 2) < 1e-6
    sup._pinch_yaw = -3.13  # the attempt's pinch, planned on the first estimate
    kept = sup._plan_grasp(cube, Q_READY)
    assert _axis_turn(closing_yaw_of(kept.T_grasp[:3, :3]), -3.13) < 0.05
    assert _axis_turn(sup._pinch_yaw, -3.13) < 0.05  # and it stays the pinch in force
    oblong = dataclasses.replace(cube, size=(0.0601, 0.0599 - SQUARE_TOLERANCE, 0.05))
    sup._pinch_yaw = -3.13
    narrow = sup._plan_grasp(oblong, Q_READY)
    assert _axis_turn(closing_yaw_of(narrow.T_grasp[:3, :3]), 0.04 + math.pi / 2) < 1e-6


def test_a_class_uncertain_wrist_detection_close_to_the_target_is_the_target():
    """A shape-uncertain wrist detection within 2 cm gives its position; the class stays.

    Farther is not the target, nor is an occluded detection however close — except for an
    object that left the hand (up to ``LOST_RADIUS``), where no other object is known to be.
    """
    import dataclasses

    import numpy as np

    from adaptarm.controller.perceiver import Scene
    from adaptarm.controller.supervisor import LOST_RADIUS, WRIST_MATCH
    from adaptarm.models.catalog import Shape

    sup, est = _tiny_supervisor_and_block((0.45, -0.10, 0.025))

    def seen(offset, reason):
        inner = type("Est", (), {"reason": reason})()
        return dataclasses.replace(
            est,
            track_id=-100,
            shape=Shape.CYLINDER,  # the classifier's unsure guess
            size=(0.03, 0.05),
            position=est.position + np.array([offset, 0.0, 0.0]),
            confidence=0.3,
            estimate=inner,
        )

    near = Scene(ok=True, uncertain=[seen(0.012, "shape_uncertain")])
    found = sup._tracked(near, est, 0.05)
    assert found is not None and found.shape == Shape.BOX and found.track_id == 3
    np.testing.assert_allclose(found.position[0], 0.462)
    assert sup._tracked(Scene(ok=True, uncertain=[seen(0.012, "occluded")]), est, 0.05) is None
    far = Scene(ok=True, uncertain=[seen(WRIST_MATCH + 0.005, "shape_uncertain")])
    assert sup._tracked(far, est, 0.05) is None
    # an object that left the hand: farther, where no other object is known to be
    gone = Scene(ok=True, uncertain=[seen(0.06, "shape_uncertain"), seen(0.09, "occluded")])
    found = sup._tracked(gone, est, LOST_RADIUS, LOST_RADIUS, ())
    assert found is not None and found.shape == Shape.BOX
    np.testing.assert_allclose(found.position[0], 0.51)
    neighbour = (est.position[:2] + np.array([0.065, 0.005]),)
    assert sup._tracked(gone, est, LOST_RADIUS, LOST_RADIUS, neighbour) is None
    # nor where another object was seen when the target was chosen, even with no overhead
    # frame of it since (cluttered seed 1006: the glass sphere beside the lost foam cube)
    sup._others_xy = neighbour
    assert sup._tracked(gone, est, LOST_RADIUS, LOST_RADIUS, ()) is None
    sup._others_xy = ()
    # the last sliver of a top the fingers hide: close, unsure, far too small — not a position
    sliver = dataclasses.replace(seen(0.012, "shape_uncertain"), size=(0.008, 0.05))
    assert sup._tracked(Scene(ok=True, uncertain=[sliver]), est, 0.05) is None


def test_a_learned_residual_raises_the_squeeze_only_to_half_the_crush_limit():
    """The residual's force offset may lower a squeeze, or raise it up to 0.5 × crush limit.

    A squeeze the supervisor's own model asks for above that stays as it is.
    """
    from adaptarm.controller.supervisor import RESIDUAL_SQUEEZE_FRACTION, Residual

    scenario = load_scenario(Path(__file__).parent / "scenarios" / "tiny.toml")
    sup = Supervisor(scenario, perception=None)  # type: ignore[arg-type]
    sup._held_crush = 60.0
    ceiling = RESIDUAL_SQUEEZE_FRACTION * 60.0
    sup._residual = Residual(grip_force=20.0)
    assert sup._with_residual(9.0) == 29.0
    assert sup._with_residual(25.0) == ceiling
    assert sup._with_residual(40.0) == 40.0
    sup._residual = Residual(grip_force=-5.0)
    assert sup._with_residual(9.0) == 4.0
    sup._residual = Residual()
    assert sup._with_residual(9.0) == 9.0


def test_objects_perceived_too_poorly_to_act_on_are_still_neighbours():
    """A grasp must clear an uncertain detection too: its class is in doubt, not its place.

    ``cluttered``, seed 1001: a metal cylinder seen at confidence 0.63 was left out of the
    neighbours of the roller beside it, and a pad landed on it.
    """
    from types import SimpleNamespace

    from adaptarm.controller.perceiver import Scene
    from adaptarm.controller.supervisor import neighbours_of
    from adaptarm.models.catalog import Shape

    def thing(track_id, position, shape=Shape.CYLINDER, size=(0.025, 0.09)):
        return SimpleNamespace(
            track_id=track_id,
            shape=shape,
            size=size,
            lying=False,
            yaw=0.0,
            position=np.array(position),
        )

    roller = thing(0, (0.436, 0.058, 0.02))
    box = thing(1, (0.40, -0.05, 0.025), Shape.BOX, (0.05, 0.05, 0.05))
    unsure = thing(-100, (0.449, -0.001, 0.045))
    scene = Scene(ok=True, objects=[roller, box], uncertain=[unsure])  # type: ignore[list-item]
    found = neighbours_of(scene, roller)
    assert len(found) == 2
    assert any(np.allclose(n.position, unsure.position) and n.top == 0.09 for n in found)
    # untracked detections (track id < 0) are told apart by identity, not by their ids
    twin = thing(-100, (0.30, 0.10, 0.045))
    assert len(neighbours_of(Scene(ok=True, objects=[twin], uncertain=[unsure]), twin)) == 1


def test_a_neighbour_tracked_when_the_target_was_chosen_is_never_the_target():
    """With the target missing from a frame, the look-alike beside it is not taken for it.

    ``cluttered``, seed 1000: the arm hid the first wood block from the overhead camera, the
    second (1 cm lower, 5 cm away) was "the target moved", and a finger landed on the first.
    """
    import dataclasses

    from adaptarm.controller.perceiver import Scene
    from adaptarm.controller.supervisor import _other_tracks

    sup, a = _tiny_supervisor_and_block((0.40, -0.05, 0.025))
    b = dataclasses.replace(a, track_id=4, position=np.array([0.45, -0.05, 0.02]))
    b = dataclasses.replace(b, size=(0.05, 0.05, 0.04))
    sup._other_tracks = _other_tracks(Scene(ok=True, objects=[a, b]), a)
    assert sup._other_tracks == {4}
    assert sup._nearest(Scene(ok=True, objects=[b]), a, 0.15) is None
    # the target itself, or a new track (it was lost and found again), still is
    assert sup._nearest(Scene(ok=True, objects=[a, b]), a, 0.15) is a
    moved = dataclasses.replace(b, track_id=9)
    assert sup._nearest(Scene(ok=True, objects=[moved]), a, 0.15) is moved


def test_a_wrist_detection_where_a_neighbour_was_seen_is_not_the_target_moved():
    """On the approach and the descent, a look-alike nearer to a neighbour's place is the neighbour.

    ``cluttered``, seed 1042: the wrist camera missed the wood box the hand was descending to
    and found the one 5 cm beside it (its detections carry no track); taken for the target
    moved, it turned the descent, and a finger landed on the first box. Nearer to the
    estimate than to the neighbour's place, a detection is still the target moved; and once
    the target has been followed to a place, what was seen there does not count.
    """
    import dataclasses

    from adaptarm.controller.perceiver import Scene

    sup, a = _tiny_supervisor_and_block((0.40, -0.05, 0.025))
    b = dataclasses.replace(a, track_id=-100, position=np.array([0.45, -0.05, 0.025]))
    sup._aim_at(Scene(ok=True, objects=[a, dataclasses.replace(b, track_id=4)]), a)
    np.testing.assert_allclose(sup._others_xy, [b.position[:2]])
    wrist = Scene(ok=True, objects=[b])
    assert sup._tracked(wrist, a, 0.05) is b  # the tracker without the rule (the track stage)
    assert sup._tracked(wrist, a, 0.05, nearer_than_others=True) is None

    def at(x):
        return dataclasses.replace(b, position=np.array([x, -0.05, 0.025]))

    # pushed 2.4 cm toward the neighbour: still nearer the estimate; 2.6 cm: lost, not followed
    assert sup._tracked(Scene(ok=True, objects=[at(0.424)]), a, 0.05, nearer_than_others=True)
    near_b = Scene(ok=True, objects=[at(0.426)])
    assert sup._tracked(near_b, a, 0.05, nearer_than_others=True) is None
    # the target seen unsurely where it is, beside the sure neighbour: the target
    inner = type("Est", (), {"reason": "shape_uncertain"})()
    unsure = dataclasses.replace(at(0.405), confidence=0.4, estimate=inner)
    found = sup._tracked(
        Scene(ok=True, objects=[b], uncertain=[unsure]), a, 0.05, nearer_than_others=True
    )
    assert found is not None and found.track_id == 3
    np.testing.assert_allclose(found.position[0], 0.405)
    # followed to the neighbour's place (an earlier re-aim): what is seen there is the target
    there = dataclasses.replace(a, position=np.array([0.449, -0.05, 0.025]))
    assert sup._tracked(wrist, there, 0.05, nearer_than_others=True) is b


def _wood_block_in_bin_metal(offset: tuple[float, float]):
    """``tiny`` with a second bin (``bin_metal``), and a setup that puts the block in it."""
    data = load_scenario(Path(__file__).parent / "scenarios" / "tiny.toml").to_dict()
    data["bins"].append({"name": "bin_metal", "position": [0.35, 0.5], "accepts": ["metal"]})
    scenario = scenario_from_dict(data)
    metal = scenario.bins[1]

    def setup(world: World) -> None:
        import mujoco

        adr = world.index.object_qpos[0]
        x, y = metal.position[0] + offset[0], metal.position[1] + offset[1]
        world.data.qpos[adr : adr + 3] = (x, y, metal.wall + 0.025)
        world.data.qpos[adr + 3 : adr + 7] = (1.0, 0.0, 0.0, 0.0)
        mujoco.mj_forward(world.model, world.data)

    return scenario, setup


def test_an_object_in_a_bin_that_does_not_take_it_is_picked_out_and_sorted():
    """A wood block in ``bin_metal`` is foreign there: grasped between the walls and sorted.

    The robot did not put it there and the bin does not take wood (in a ``default`` episode
    under ``object_push``, a plastic box pushed out of the hand fell into ``bin_metal``).
    """
    scenario, setup = _wood_block_in_bin_metal((0.0, 0.0))
    config = SupervisorConfig(episode_time=25.0, look_in_bins="always")
    with supervised_episode(scenario, config, setup=setup) as (sup, events, world):
        foreign = [e for e in events if e["event"] == "foreign_object"]
        assert foreign and foreign[0]["bin"] == "bin_metal", [e["event"] for e in events]
        state = world.truth()[0]
        assert state.bin == "bin_wood" and not state.damaged, state
        assert sup.safety.report.total == 0, sup.safety.report.counts
        # once sorted, the block is the robot's own: it is not taken out again
        assert len(foreign) == 1
        end = next(e for e in events if e["event"] == "episode_end")
        assert end["delivered"] == 1 and end["reports"] == 0, end


def test_an_object_wedged_in_a_corner_of_the_wrong_bin_is_reported_not_attempted():
    """Against two walls no top grasp's open fingers clear the bin: ``no_path``, no attempt."""
    scenario, setup = _wood_block_in_bin_metal((0.066, 0.066))
    config = SupervisorConfig(episode_time=10.0, look_in_bins="always")
    with supervised_episode(scenario, config, setup=setup) as (_, events, world):
        reports = [e for e in events if e["event"] == "infeasible"]
        assert [r["code"] for r in reports] == ["no_path"], reports
        assert "bin_metal" in reports[0]["message"] and "walls" in reports[0]["message"]
        assert not [e for e in events if e["event"] == "phase" and e["phase"] == "grasp"]
        assert world.truth()[0].bin == "bin_metal"


def test_by_default_the_bins_are_searched_only_after_an_object_was_lost_on_its_way():
    """``look_in_bins="after_loss"``: nothing was lost, so the bins are not looked into."""
    scenario, setup = _wood_block_in_bin_metal((0.0, 0.0))
    config = SupervisorConfig(episode_time=10.0)
    assert config.look_in_bins == "after_loss"
    with supervised_episode(scenario, config, setup=setup) as (_, events, world):
        assert not [e for e in events if e["event"] in ("foreign_object", "infeasible")]
        assert world.truth()[0].bin == "bin_metal"
    with pytest.raises(ConfigError, match="look_in_bins"):
        SupervisorConfig(look_in_bins="sometimes")


def test_after_a_loss_only_what_can_be_the_lost_object_is_taken_out_of_a_bin():
    """``after_loss``: a foreign object must have a lost object's class and form.

    A box leaning on a wall was seen as a 7 mm sliver of a box (object_push, seed 2013): a
    grasp planned on that landed a pad on its top. Nothing lost: the bins are not looked into.
    """
    from oracle import OracleEstimate

    from adaptarm.models.catalog import Shape

    scenario, setup = _wood_block_in_bin_metal((0.0, 0.0))
    world = World(scenario, seed=0)
    try:
        world.reset(seed=0)
        setup(world)
        sup = Supervisor(scenario, OraclePerception(world))
        sup._io = world
        frame = world.render(C.OVERHEAD_CAMERA, 64, 48)
        assert sup._foreign_in_bins(frame) == []  # nothing lost
        block = OracleEstimate(
            track_id=0,
            shape=Shape.BOX,
            material="wood",
            lying=False,
            position=np.array([0.45, -0.1, 0.025]),
            yaw=0.0,
            size=(0.05, 0.05, 0.05),
        )
        sup._lost = [dataclasses.replace(block, size=(0.05, 0.01, 0.05))]  # another form
        assert sup._foreign_in_bins(frame) == []
        sup._lost = [dataclasses.replace(block, material="plastic")]  # another class
        assert sup._foreign_in_bins(frame) == []
        sup._lost = [block]
        found = sup._foreign_in_bins(frame)
        assert [e.material for e in found] == ["wood"]
        again = sup._nearest_foreign(frame, found[0], 0.1)
        np.testing.assert_array_equal(again.position, found[0].position)
        assert sup._bin_seen.keys() == {"bin_metal"}  # the place search clears it
    finally:
        world.close()


def test_what_the_robot_placed_is_never_foreign_whatever_class_it_is_seen_with():
    """An object of the robot's own, seen in its bin with another class, stays there.

    An extra one of a class that bin does not take, lying elsewhere in it, is foreign.
    """
    from oracle import OracleEstimate

    from adaptarm.controller.supervisor import foreign_objects, neighbour_of
    from adaptarm.models.catalog import Shape

    scenario = load_scenario("default")
    fragile = next(b for b in scenario.bins if b.name == "bin_fragile")
    centre = np.array([*fragile.position, 0.04])

    def seen(material, shape, size, dx, confidence=1.0):
        return OracleEstimate(
            track_id=-1,
            shape=shape,
            material=material,
            lying=False,
            position=centre + np.array([dx, 0.0, 0.0]),
            yaw=0.0,
            size=size,
            confidence=confidence,
        )

    placed_glass = seen("glass", Shape.SPHERE, (0.03,), 0.0)
    # seen now 2 cm from where it was released, as plastic (a wrong class)
    glass_now = seen("plastic", Shape.SPHERE, (0.031,), 0.02)
    box = seen("wood", Shape.BOX, (0.05, 0.04, 0.04), -0.068)  # 13 mm from the sphere
    placed = {"bin_fragile": [(placed_glass, neighbour_of(placed_glass))]}
    assert foreign_objects([glass_now, box], scenario.bins, placed) == [box]
    # The box nearer to where the glass sphere was released: the sphere's form still claims
    # the sphere, and the box, over the sphere's footprint, is taken for a part of it.
    near_box = dataclasses.replace(box, position=centre + np.array([0.005, 0.0, 0.0]))
    assert foreign_objects([glass_now, near_box], scenario.bins, placed) == []
    # Nothing placed: both are foreign (neither glass nor foam).
    assert foreign_objects([glass_now, box], scenario.bins, {}) == [glass_now, box]
    # One seen less surely than min_confidence is not acted on.
    unsure = dataclasses.replace(box, confidence=0.5)
    assert foreign_objects([glass_now, unsure], scenario.bins, placed, 0.6) == []
