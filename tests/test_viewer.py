"""Tests of ``--viewer`` without a usable display: a clear line, then the run goes on headless."""

from __future__ import annotations

import pytest

from adaptarm.api import open_viewer
from adaptarm.sim.scenario import load_scenario
from adaptarm.sim.world import World


@pytest.fixture(scope="module")
def world():
    w = World(load_scenario("default"), seed=0)
    yield w
    w.close()


def test_no_display_says_so_and_runs_headless(world, monkeypatch, capsys):
    """Without DISPLAY or WAYLAND_DISPLAY the viewer is None and stderr says why."""
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert open_viewer(world) is None
    assert "needs a display" in capsys.readouterr().err


def test_an_unusable_display_says_so_and_runs_headless(world, monkeypatch, capsys):
    """A display that cannot be opened gives a one-line reason, not a traceback."""
    monkeypatch.setenv("DISPLAY", ":1234")  # no X server there
    assert open_viewer(world) is None
    err = capsys.readouterr().err
    assert "could not open" in err and err.count("\n") == 1


def test_video_has_a_frame_every_tenth_of_a_second(tmp_path):
    """``video=`` writes an mp4 of the overhead camera: 10 frames per simulated second."""
    import cv2
    from oracle import OraclePerception

    from adaptarm.api import Session
    from adaptarm.controller.supervisor import SupervisorConfig

    path = tmp_path / "run.mp4"
    session = Session(
        "default",
        out=tmp_path / "out",
        video=path,
        perception_factory=OraclePerception,
        supervisor_config=SupervisorConfig(episode_time=2.0),
    )
    session.run_episode(0)
    capture = cv2.VideoCapture(str(path))
    frames = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    ok, image = capture.read()
    capture.release()
    assert ok and image.shape == (480, 640, 3)
    assert 19 <= frames <= 22  # 2 s at 10 frames/s (and the first one)
    assert image.std() > 5  # a picture, not a blank frame
