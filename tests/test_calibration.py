"""The extrinsic self-check: the bins' rims tell a camera's position error, and it is corrected.

A believed camera position off by ``b`` shifts every perceived position by ``b``. The check
finds ``b`` from a frame of the work cell (property test over errors within its search), says
so when it cannot tell, and the perceiver's correction puts perceived objects back where they
are. End to end, under the ``camera-bias`` disturbance a plastic box that MPC alone used to crush
under a finger (137 N on a 60 N limit, at seed 7) is delivered undamaged.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from adaptarm.controller.perceiver import VisionPerceiver
from adaptarm.errors import ConfigError
from adaptarm.models import constants as C
from adaptarm.perception.calibration import CalibrationConfig, check_camera, shifted
from adaptarm.perception.cellmap import CellMap
from adaptarm.sim.render import Frame
from adaptarm.sim.scenario import load_scenario
from adaptarm.sim.world import World

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def frames() -> tuple[CellMap, dict[str, Frame], World]:
    """One true frame per camera of the default cell, the arm at rest; and the world."""
    scenario = load_scenario("default")
    world = World(scenario, seed=0)
    world.reset(seed=0)
    out = {c: world.render(c, 640, 480) for c in (C.OVERHEAD_CAMERA, C.WRIST_CAMERA)}
    yield CellMap.from_scenario(scenario), out, world
    world.close()


def believed(frame: Frame, bias: tuple[float, float, float]) -> Frame:
    """The frame as a robot whose belief of the camera's position is off by ``bias`` sees it."""
    return dataclasses.replace(frame, camera=shifted(frame.camera, -np.asarray(bias)))


@pytest.mark.parametrize("camera", [C.OVERHEAD_CAMERA, C.WRIST_CAMERA])
@settings(max_examples=6, deadline=None)
@given(
    bias=st.tuples(st.floats(-0.03, 0.03), st.floats(-0.03, 0.03), st.floats(-0.02, 0.02)).filter(
        lambda b: np.hypot(b[0], b[1]) > 0.005
    )
)
def test_the_check_finds_a_camera_position_error(frames, camera, bias) -> None:
    cell, by_camera, _ = frames
    check = check_camera(believed(by_camera[camera], bias), cell)
    assert check.trusted, check.reason
    np.testing.assert_allclose(check.offset, bias, atol=0.002)
    np.testing.assert_array_equal(check.correction, check.offset)


@pytest.mark.parametrize("camera", [C.OVERHEAD_CAMERA, C.WRIST_CAMERA])
def test_a_calibrated_camera_is_confirmed_and_left_alone(frames, camera) -> None:
    cell, by_camera, _ = frames
    check = check_camera(by_camera[camera], cell)
    assert check.trusted, check.reason
    assert np.linalg.norm(check.offset) < 0.0015, check.offset
    assert not np.any(check.correction)  # inside the deadband: nothing to correct


def test_the_check_says_when_it_cannot_tell(frames) -> None:
    cell, by_camera, _ = frames
    frame = by_camera[C.OVERHEAD_CAMERA]
    no_depth = dataclasses.replace(frame, depth=np.full_like(frame.depth, np.nan))
    assert check_camera(no_depth, cell).reason == "no depth in the frame"
    no_bins = dataclasses.replace(cell, bins=())
    assert "no bins" in check_camera(frame, no_bins).reason
    # An error beyond the search is not mistaken for a smaller one.
    far = check_camera(believed(frame, (0.07, 0.0, 0.0)), cell)
    assert not far.trusted and not np.any(far.correction), far


def test_the_perceiver_corrects_what_it_perceives(frames) -> None:
    """With a 2 cm error, objects are perceived 2 cm off; after the check, within 3 mm."""
    _, by_camera, world = frames
    bias = (0.015, -0.015, 0.0)
    perceiver = VisionPerceiver(world.scenario)
    truth = np.array([s.position[:2] for s in world.truth()])
    q = world.sensors().q

    def errors() -> np.ndarray:
        scene = perceiver.perceive(believed(by_camera[C.OVERHEAD_CAMERA], bias), q)
        assert scene.ok and len(scene.objects) >= 4
        seen = np.array([o.position[:2] for o in scene.objects])
        return np.min(np.linalg.norm(seen[:, None] - truth[None], axis=-1), axis=1)

    assert np.median(errors()) > 0.015
    for camera in (C.OVERHEAD_CAMERA, C.WRIST_CAMERA):
        assert perceiver.calibrate(believed(by_camera[camera], bias)).trusted
    assert set(perceiver.corrections) == {C.OVERHEAD_CAMERA, C.WRIST_CAMERA}
    perceiver.reset()
    assert perceiver.corrections == {}  # a new episode checks again
    perceiver.calibrate(believed(by_camera[C.OVERHEAD_CAMERA], bias))
    assert np.max(errors()) < 0.003


def test_calibration_config_rejects_bad_values() -> None:
    with pytest.raises(ConfigError, match="search"):
        CalibrationConfig(search=0.0)
    with pytest.raises(ConfigError, match="min_fraction"):
        CalibrationConfig(min_fraction=1.5)
    with pytest.raises(ConfigError, match="stride"):
        CalibrationConfig(stride=0)


@pytest.mark.parametrize("check", [True, False])
def test_a_biased_camera_no_longer_crushes_the_plastic_box(check: bool) -> None:
    """``camera-bias`` (1.5 cm in x and y), one plastic box, MPC alone, seed 7.

    Without the check a finger lands on the box during the descent (137 N on its 60 N limit);
    with it both cameras are corrected and the box is delivered undamaged.
    """
    from adaptarm.policies.envs import TRAINING_OBJECTS, EnvConfig, ResidualEnv

    env = ResidualEnv(
        EnvConfig(objects=TRAINING_OBJECTS, disturbances=("camera-bias",), episode_time=20.0)
    )
    try:
        events: list[dict] = []
        env.supervisor._on_event = events.append
        env.supervisor.config = dataclasses.replace(env.supervisor.config, check_cameras=check)
        env.reset(seed=7, options={"disturbance": "camera-bias", "objects": ("plastic_box",)})
        while True:
            _, _, term, trunc, info = env.step(np.zeros(6, np.float32))
            if term or trunc:
                break
        damaged = env.world.truth()[0].damaged
        checks = [e for e in events if e["event"] == "camera_check"]
        if check:
            assert [c["camera"] for c in checks] == [C.OVERHEAD_CAMERA, C.WRIST_CAMERA]
            for c in checks:
                assert c["trusted"] and c["corrected"], c
                np.testing.assert_allclose(c["offset"], [0.015, -0.015, 0.0], atol=0.002)
            assert info["is_success"] and not damaged
        else:
            assert not checks
            assert damaged and not info["is_success"]
    finally:
        env.close()
