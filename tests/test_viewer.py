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
