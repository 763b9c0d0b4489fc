"""Perception: detections match the truth, moved objects are re-found, dropouts are refused.

Also: an empty table gives nothing, placements are checked, and the shipped classifier weights
load safely and answer deterministically.
"""

from __future__ import annotations

import argparse
import dataclasses
import math

import mujoco
import numpy as np
import pytest
import torch

from adaptarm.errors import ConfigError, PerceptionError
from adaptarm.models.robot import Q_READY, Q_VIEW
from adaptarm.perception.camera import RayGrid
from adaptarm.perception.cellmap import CellMap
from adaptarm.perception.classifier import Classifier, classifier_inputs
from adaptarm.perception.dataset import (
    match_detections,
    normal_lighting,
    random_scenario,
    shape_class,
)
from adaptarm.perception.pipeline import CannotPerceive, Perception, PerceptionConfig
from adaptarm.perception.pose import estimate_pose
from adaptarm.perception.segmentation import DetectionConfig, Detector
from adaptarm.perception.tracking import Tracker, TrackerConfig
from adaptarm.perception.verify import PlacementVerifier
from adaptarm.sim.scenario import Scenario, load_scenario
from adaptarm.sim.world import World

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def classifier() -> Classifier:
    return Classifier.load()


@pytest.fixture(scope="module")
def default_world():
    world = World(load_scenario("default"), seed=0)
    yield world
    world.close()


def _move(
    world: World,
    k: int,
    xy: tuple[float, float],
    z: float | None = None,
    quat: np.ndarray | None = None,
) -> None:
    adr = world.index.object_qpos[k]
    world.data.qpos[adr : adr + 2] = xy
    if z is not None:
        world.data.qpos[adr + 2] = z
    if quat is not None:
        world.data.qpos[adr + 3 : adr + 7] = quat
    mujoco.mj_forward(world.model, world.data)


@pytest.mark.parametrize(
    "name, seed", [("default", 1), ("cluttered", 2), ("random", 3), ("random", 4)]
)
def test_detections_match_ground_truth(name: str, seed: int, classifier: Classifier) -> None:
    """Every object is detected once, nothing else is, each classified and within 1 cm.

    A detection matches an object at mask IoU ≥ 0.5 with the simulator's segmentation (used
    only to grade).
    """
    if name == "random":
        scenario = random_scenario(np.random.default_rng(10_000 + seed), lighting=normal_lighting())
    else:
        scenario = load_scenario(name)
    with World(scenario, seed=seed) as world:
        world.reset(seed=seed, q=Q_VIEW)
        frame = world.render("overhead", 640, 480)
        truth = world.segmentation("overhead", 640, 480)
        objects = world.active_scenario.objects
        poses = world.truth()
    perception = Perception.from_scenario(scenario, classifier=classifier)
    obs = perception.perceive(frame, Q_VIEW)
    found = obs.all
    labels = obs.segmentation.labels
    matches = match_detections(labels, truth, len(objects))
    assert len(matches) == len(objects) == len(found)
    by_detection = {id(e.detection): e for e in found}
    for m in matches:
        est = by_detection[id(obs.segmentation.detections[m.detection])]
        assert est.shape_class == shape_class(objects[m.object])
        assert np.linalg.norm(est.position - poses[m.object].position) < 0.01


@pytest.mark.parametrize("q", [Q_VIEW, Q_READY], ids=["q_view", "q_ready"])
def test_empty_table_gives_no_detections(q: np.ndarray, classifier: Classifier) -> None:
    """With no objects nothing is detected: not the bins, the obstacles or the robot's body.

    The robot is removed by the self-filter, whatever the arm's configuration.
    """
    scenario = dataclasses.replace(load_scenario("cluttered"), objects=())
    with World(scenario, seed=0) as world:
        world.reset(seed=0, q=q)
        frame = world.render("overhead", 640, 480)
    obs = Perception.from_scenario(scenario, classifier=classifier).perceive(frame, q)
    assert obs.all == []


def test_blacked_out_frame_cannot_perceive(default_world: World, classifier: Classifier) -> None:
    """A black, depthless or too dark frame raises CannotPerceive with the reason."""
    default_world.reset(seed=0, q=Q_VIEW)
    frame = default_world.render("overhead", 640, 480)
    perception = Perception.from_scenario(default_world.scenario, classifier=classifier)
    black = dataclasses.replace(frame, rgb=np.zeros_like(frame.rgb))
    with pytest.raises(CannotPerceive, match="camera dropout") as info:
        perception.perceive(black, Q_VIEW)
    assert info.value.reason == "camera_dropout"
    no_depth = dataclasses.replace(frame, depth=np.full_like(frame.depth, np.nan))
    with pytest.raises(PerceptionError, match="depth dropout"):
        perception.perceive(no_depth, Q_VIEW)
    dark = dataclasses.replace(frame, rgb=(frame.rgb // 50).astype(np.uint8) + 2)
    with pytest.raises(CannotPerceive, match="too dark") as info:
        perception.perceive(dark, Q_VIEW)
    assert info.value.reason == "too_dark"


def test_a_mirrored_look_averages_the_crop_and_its_mirror(classifier: Classifier) -> None:
    """``mirrored=True`` classifies each crop and its left-right mirror and averages them.

    Seed 2034 of ``default`` (the object short in the 50-episode ``observation_delay_2`` and
    ``command_delay_2`` runs): its metal cylinder reads material 0.786 in one look, under
    ``min_confidence``; mirrored the network reads 0.92, and the averaged look acts on it.
    """
    with World(load_scenario("default"), seed=2034) as world:
        world.reset(seed=2034, q=Q_VIEW)
        frame = world.render("overhead", 640, 480)
    perception = Perception.from_scenario(load_scenario("default"), classifier=classifier)
    plain = perception.perceive(frame, Q_VIEW)
    both = perception.perceive(frame, Q_VIEW, mirrored=True)
    crops, scalars = classifier_inputs(
        frame.rgb, frame.depth, frame.camera.K[0, 0], plain.segmentation
    )
    p = classifier.predict(crops, scalars)
    q = classifier.predict(crops[..., ::-1].copy(), scalars)
    by_det = {id(e.detection): e for e in both.all}
    for det, a, b in zip(both.segmentation.detections, p, q, strict=True):
        est = by_det[id(det)]
        m = 0.5 * (a.material + b.material)
        assert est.material == classifier.material_classes[int(np.argmax(m))]
        assert est.material_probability == pytest.approx(float(np.max(m)), abs=1e-5)
    metal = [e for e in plain.all if e.material == "metal" and e.shape_class == "cylinder"]
    assert len(metal) == 1 and metal[0] in plain.uncertain
    assert metal[0].reason == "material_uncertain"
    seen = [e for e in both.objects if e.material == "metal" and e.shape_class == "cylinder"]
    assert len(seen) == 1 and np.linalg.norm(seen[0].position - metal[0].position) < 1e-9
    assert len(both.objects) == len(plain.objects) + 1


def test_moved_object_redetected_in_one_frame(default_world: World, classifier: Classifier) -> None:
    """An object moved 9 cm between two frames is found at its new place in the next frame.

    Its track keeps its id, jumps there, and is flagged as moved until acknowledged.
    """
    world = default_world
    world.reset(seed=0, q=Q_VIEW)
    perception = Perception.from_scenario(world.scenario, classifier=classifier)
    tracker = Tracker()
    obs = perception.perceive(world.render("overhead", 640, 480), Q_VIEW)
    tracks = tracker.update(obs.objects, obs.time)
    k = [o.name for o in world.active_scenario.objects].index("wood_block")
    start = world.truth()[k].position
    track = min(tracks, key=lambda t: np.linalg.norm(t.position - start))
    assert not track.moved
    target = (start[0] + 0.07, start[1] + 0.055)
    _move(world, k, target)
    obs = perception.perceive(world.render("overhead", 640, 480), Q_VIEW)
    tracker.update(obs.objects, obs.time + 0.1)
    moved = next(t for t in tracker.tracks if t.id == track.id)
    assert moved.moved and moved.jumped
    assert np.linalg.norm(moved.position - world.truth()[k].position) < 0.005
    assert [t.id for t in tracker.moved()] == [track.id]
    tracker.acknowledge(track.id)
    assert tracker.moved() == []


def test_kalman_tracks_a_constant_velocity() -> None:
    """The filter's velocity converges to a 3 cm/s slide; "moved" is flagged after 1 cm."""
    from adaptarm.perception.pipeline import ObjectEstimate

    def est(t: float) -> ObjectEstimate:
        p = np.array([0.5 + 0.03 * t, -0.1, 0.025])
        return ObjectEstimate(
            detection=None,
            shape="box",
            lying=False,
            shape_class="box",  # type: ignore[arg-type]
            material="wood",
            shape_probability=1.0,
            material_probability=1.0,
            confidence=1.0,
            position=p,
            yaw=0.0,
            size=(0.05, 0.05, 0.05),
            reason="",
            time=t,
        )

    tracker = Tracker(TrackerConfig(moved_threshold=0.01))
    flags = []
    for i in range(40):
        t = 0.05 * i
        tracker.update([est(t)], t)
        flags.append(tracker.tracks[0].moved)
    assert len(tracker.tracks) == 1
    np.testing.assert_allclose(tracker.tracks[0].velocity, [0.03, 0.0], atol=2e-3)
    first = flags.index(True)
    assert 0.01 < 0.03 * 0.05 * first < 0.0125


def test_pose_of_a_synthetic_box_and_sphere() -> None:
    """From sampled box and sphere surfaces the pose has the true centre, yaw and size."""
    rng = np.random.default_rng(0)
    yaw = 0.4
    c, s = math.cos(yaw), math.sin(yaw)
    R = np.array([[c, -s], [s, c]])
    u = rng.uniform(-0.03, 0.03, 4000)
    v = rng.uniform(-0.02, 0.02, 4000)
    top = np.column_stack([np.column_stack([u, v]) @ R.T + [0.5, 0.1], np.full(4000, 0.05)])
    side = np.column_stack(
        [
            np.column_stack([np.full(500, 0.03), rng.uniform(-0.02, 0.02, 500)]) @ R.T + [0.5, 0.1],
            rng.uniform(0.005, 0.05, 500),
        ]
    )
    pose = estimate_pose(np.vstack([top, side]), "box")
    np.testing.assert_allclose(pose.position, [0.5, 0.1, 0.025], atol=1e-3)
    assert abs(((pose.yaw - yaw + math.pi / 2) % math.pi) - math.pi / 2) < 0.01
    np.testing.assert_allclose(pose.size, [0.06, 0.04, 0.05], atol=1e-3)
    d = rng.normal(size=(3000, 3))
    d[:, 2] = np.abs(d[:, 2])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    sphere = np.array([0.4, -0.2, 0.03]) + 0.03 * d
    pose = estimate_pose(sphere[sphere[:, 2] > 0.005], "sphere")
    np.testing.assert_allclose(pose.position, [0.4, -0.2, 0.03], atol=1e-3)
    assert math.isnan(pose.yaw)
    with pytest.raises(PerceptionError, match="unknown shape class"):
        estimate_pose(sphere, "cone")
    with pytest.raises(PerceptionError, match="at least 5 points"):
        estimate_pose(sphere[:3], "sphere")


@pytest.mark.parametrize("hidden", [0.0, 0.3, 0.45])
def test_an_upright_cylinder_with_part_of_its_top_hidden_keeps_its_centre(hidden: float) -> None:
    """A top disc cut by a chord (open fingers over it) still gives the true centre.

    ``hidden`` is the share of the diameter cut off on the −y side; the points' centroid
    moves by several millimetres there, the estimate by well under one.
    """
    rng = np.random.default_rng(1)
    r, centre = 0.022, np.array([0.5, 0.005])
    a, rho = rng.uniform(0, 2 * math.pi, 6000), r * np.sqrt(rng.uniform(0, 1, 6000))
    xy = centre + np.column_stack([rho * np.cos(a), rho * np.sin(a)])
    xy = xy[xy[:, 1] - centre[1] > -r + 2 * r * hidden]
    side_a = rng.uniform(0, math.pi, 800)  # the side toward +y, seen at an angle
    side = np.column_stack(
        [centre + r * np.column_stack([np.cos(side_a), np.sin(side_a)]), rng.uniform(0, 0.1, 800)]
    )
    points = np.vstack([np.column_stack([xy, np.full(len(xy), 0.1)]), side])
    pose = estimate_pose(points, "cylinder")
    assert np.linalg.norm(pose.position[:2] - centre) < 0.001
    assert pose.position[2] == pytest.approx(0.05, abs=1e-3)
    if hidden >= 0.3:  # what the centroid would have said
        assert np.linalg.norm(xy.mean(axis=0) - centre) > 0.004


def test_weights_load_safely_and_answer_deterministically(default_world: World, tmp_path) -> None:
    """The weights load with weights_only=True and two loads answer identically.

    A file holding a pickled object is refused.
    """
    default_world.reset(seed=0, q=Q_VIEW)
    frame = default_world.render("overhead", 640, 480)
    seg = Detector(CellMap.from_scenario(default_world.scenario)).detect(
        frame, RayGrid(frame.camera), Q_VIEW
    )
    crops, scalars = classifier_inputs(frame.rgb, frame.depth, frame.camera.K[0, 0], seg)
    a = Classifier.load().predict(crops, scalars)
    b = Classifier.load().predict(crops, scalars)
    assert len(a) == len(seg.detections) > 0
    for pa, pb in zip(a, b, strict=True):
        np.testing.assert_array_equal(pa.shape, pb.shape)
        np.testing.assert_array_equal(pa.material, pb.material)
    evil = tmp_path / "evil.pt"
    torch.save({"format": 1, "payload": argparse.Namespace(run="code")}, evil)
    with pytest.raises(PerceptionError, match="safely"):
        Classifier.load(evil)
    with pytest.raises(PerceptionError, match="retrain"):
        Classifier.load(tmp_path / "missing.pt")


def test_placement_verification(classifier: Classifier) -> None:
    """A correct placement passes; a wrong bin or a fallen cylinder fails, with the reason.

    The object is put in the bin that accepts its material as it was picked, then in another
    bin ("wrong_bin"), then lying in its bin (not upright).
    """
    scenario = load_scenario("default")
    with World(scenario, seed=0) as world:
        world.reset(seed=0, q=Q_VIEW, randomize=False)
        perception = Perception.from_scenario(scenario, classifier=classifier)
        verifier = PlacementVerifier(perception)
        obs = perception.perceive(world.render("overhead", 640, 480), Q_VIEW)
        names = [o.name for o in scenario.objects]
        k = names.index("metal_cylinder")
        picked = min(obs.all, key=lambda e: np.linalg.norm(e.position - world.truth()[k].position))
        assert picked.material == "metal" and picked.shape_class == "cylinder"
        bins = {b.name: b for b in scenario.bins}
        floor = bins["bin_metal"].wall
        _move(world, k, bins["bin_metal"].position, z=floor + 0.04)
        check = verifier.verify(world.render("overhead", 640, 480), Q_VIEW, picked)
        assert check.ok, check.reasons
        assert check.bin == "bin_metal"
        _move(world, k, bins["bin_plastic"].position)
        check = verifier.verify(world.render("overhead", 640, 480), Q_VIEW, picked)
        assert not check.ok and check.reasons[0] == "wrong_bin"
        lying = np.array([math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0])
        _move(world, k, bins["bin_metal"].position, z=floor + 0.025, quat=lying)
        check = verifier.verify(world.render("overhead", 640, 480), Q_VIEW, picked)
        assert check.in_right_bin and not check.upright and not check.ok


def test_a_look_into_the_bins_finds_an_object_that_fell_into_the_wrong_one(
    classifier: Classifier,
) -> None:
    """The plastic box in ``bin_metal`` beside a metal cylinder the robot put there.

    The table's detection leaves the bins out; the perceiver's look into them finds both, in
    their classes, and the box (only) is foreign (where the box fell in a ``default`` episode
    under ``object_push``).
    """
    from adaptarm.controller.perceiver import VisionPerceiver
    from adaptarm.controller.supervisor import foreign_objects, neighbour_of

    scenario = load_scenario("default")
    with World(scenario, seed=0) as world:
        world.reset(seed=0, q=Q_VIEW, randomize=False)
        bins = {b.name: b for b in scenario.bins}
        floor = bins["bin_metal"].wall
        names = [o.name for o in scenario.objects]
        box, cylinder = names.index("plastic_box"), names.index("metal_cylinder")
        quarter = np.array([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])
        _move(world, box, (0.31, 0.557), z=floor + 0.03, quat=quarter)
        _move(world, cylinder, (0.313, 0.443), z=floor + 0.04)
        perceiver = VisionPerceiver(
            scenario, perception=Perception.from_scenario(scenario, classifier=classifier)
        )
        frame = world.render("overhead", 320, 240)
        table = perceiver.perceive(frame, Q_VIEW)
        assert all(bins["bin_metal"].position[1] - o.position[1] > 0.1 for o in table.objects)
        found = perceiver.objects_in_bins(frame, Q_VIEW)
        truth = world.truth()
        by_material = {o.material: o for o in found}
        assert set(by_material) == {"plastic", "metal"}, [(o.material, o.position) for o in found]
        for material, k in (("plastic", box), ("metal", cylinder)):
            error = np.linalg.norm(by_material[material].position[:2] - truth[k].position[:2])
            assert error < 0.01, (material, error)
        placed_cylinder = by_material["metal"]
        placed = {"bin_metal": [(placed_cylinder, neighbour_of(placed_cylinder))]}
        assert foreign_objects(found, scenario.bins, placed, 0.6) == [by_material["plastic"]]


def test_a_box_leaning_on_a_neighbour_is_seen_as_a_sliver_and_pinched_where_its_faces_stand(
    classifier: Classifier,
) -> None:
    """The plastic box leaning 30° on the rubber roller (``object_push``, seed 2037).

    Seen from above it is a sliver of its top edge (≈ 41 × 12 × 89 mm), which
    `looks_leaning`; the supervisor's grasp pinches across its 40 mm, whose faces stand
    vertical: the open hand at the grasp pose touches nothing of the box. The pinch across the
    sliver (the narrowest, first before) puts the pads into the box's slanted face, where a pad
    landing crushed it (64 N against 60 N).
    """
    import dataclasses

    import mujoco

    from adaptarm.controller.grasp import looks_leaning
    from adaptarm.controller.perceiver import VisionPerceiver
    from adaptarm.controller.supervisor import Supervisor

    scenario = load_scenario("default")
    with World(scenario, seed=0) as world:
        world.reset(seed=0, q=Q_VIEW, randomize=False)
        names = [o.name for o in scenario.objects]
        box, roller = names.index("plastic_box"), names.index("rubber_roller")
        lean = np.array([0.964, 0.264, 0.005, 0.02])  # the replay's poses, at rest
        _move(world, box, (0.5258, 0.0494), z=0.0462, quat=lean / np.linalg.norm(lean))
        turn = np.array([0.666, -0.268, 0.654, 0.238])
        _move(world, roller, (0.5561, 0.1315), z=0.022, quat=turn / np.linalg.norm(turn))
        perceiver = VisionPerceiver(
            scenario, perception=Perception.from_scenario(scenario, classifier=classifier)
        )
        scene = perceiver.perceive(world.render("overhead", 320, 240), Q_VIEW)
        est = next(o for o in scene.objects if o.material == "plastic")
        assert looks_leaning(est.shape, tuple(est.size), 0.25), est.size
        sup = Supervisor(scenario, perception=None)  # type: ignore[arg-type]
        body = world.index.object_bodies[box]

        def penetration(grasp) -> float:
            """Deepest overlap [m] of the open hand at the grasp pose with the box (0: none)."""
            saved = world.data.qpos.copy()
            world.data.qpos[world._arm_qpos] = sup._ik(grasp.T_grasp, Q_VIEW)
            world.data.qpos[world._finger_qpos] = 0.5 * grasp.opening
            mujoco.mj_forward(world.model, world.data)
            d, deepest = world.data, 0.0
            for i in range(d.ncon):
                g1, g2 = d.contact.geom[i]
                b1, b2 = world.model.geom_bodyid[g1], world.model.geom_bodyid[g2]
                if (world._geom_is_robot[g1] and b2 == body) or (
                    world._geom_is_robot[g2] and b1 == body
                ):
                    deepest = max(deepest, -float(d.contact.dist[i]))
            world.data.qpos[:] = saved
            mujoco.mj_forward(world.model, world.data)
            return deepest

        chosen = sup._plan_grasp(est, Q_VIEW)
        assert chosen.width == pytest.approx(0.04, abs=0.003)
        assert penetration(chosen) == 0.0
        sup.grasp_config = dataclasses.replace(sup.grasp_config, leaning_ratio=0.0)
        across_the_sliver = sup._plan_grasp(est, Q_VIEW)
        assert across_the_sliver.width < 0.02
        assert penetration(across_the_sliver) > 0.01


def test_configs_reject_bad_values() -> None:
    """Config objects name the bad field and the allowed range."""
    with pytest.raises(ConfigError, match="min_height must be positive"):
        DetectionConfig(min_height=-0.01)
    with pytest.raises(ConfigError, match="min_core_px"):
        DetectionConfig(min_core_px=0)
    with pytest.raises(ConfigError, match=r"min_confidence must be in \[0, 1\]"):
        PerceptionConfig(min_confidence=1.5)
    with pytest.raises(ConfigError, match="gate must be positive"):
        TrackerConfig(gate=0.0)


def test_empty_scenario_cell_map_has_table_only() -> None:
    """A scenario without bins or obstacles gives a cell map with the table only."""
    cell = CellMap.from_scenario(Scenario(name="bare"))
    assert cell.fixtures == () and cell.bins == ()
    with pytest.raises(KeyError, match="no bin"):
        cell.bin("bin_metal")


def test_settle_combines_both_views_and_keeps_the_close_views_other_factors() -> None:
    """The close view's classes, the normalised product's probabilities, its occlusion kept.

    The overhead view says metal 0.61 / glass 0.39 (shape sure); the close view metal 0.89 /
    glass 0.11, 20 % occluded (confidence 0.89 × 0.8): combined metal 0.927, confidence
    0.927 × 0.8.
    """
    from adaptarm.perception.pipeline import ObjectEstimate, plausible_materials, settle

    def est(metal: float, occlusion: float) -> ObjectEstimate:
        return ObjectEstimate(
            detection=None,
            shape="box",  # type: ignore[arg-type]
            lying=False,
            shape_class="box",
            material="metal",
            shape_probability=1.0,
            material_probability=metal,
            confidence=metal * occlusion,
            position=np.array([0.5, -0.05, 0.02]),
            yaw=0.0,
            size=(0.05, 0.04, 0.04),
            reason="material_uncertain",
            time=0.0,
            shape_probabilities=(("box", 1.0), ("sphere", 0.0)),
            material_probabilities=(("metal", metal), ("glass", 1.0 - metal)),
        )

    both = settle(est(0.61, 1.0), est(0.89, 0.8))
    metal = 0.61 * 0.89 / (0.61 * 0.89 + 0.39 * 0.11)
    assert both.material == "metal" and both.material_probability == pytest.approx(metal)
    assert both.confidence == pytest.approx(metal * 0.8)
    assert dict(both.material_probabilities)["glass"] == pytest.approx(1.0 - metal)
    assert dict(both.shape_probabilities) == {"box": 1.0, "sphere": 0.0}
    sure = est(0.99, 1.0)  # glass 0.01: plausible only through the overhead view
    assert plausible_materials(sure, threshold=0.02) == ["metal"]
    assert plausible_materials(sure, est(0.61, 1.0), threshold=0.02) == ["glass", "metal"]
