"""End to end with the camera: one default episode, perception in the loop, graded by truth."""

from __future__ import annotations

import json

import pytest

from adaptarm.api import run


def test_default_episode_with_camera_perception(tmp_path):
    """With the real perception most objects reach their bins, safely.

    Nothing is crushed or dropped, no limit is violated, and the run's files are written.
    """
    result = run("default", episodes=1, seed=0, out=tmp_path)
    record = result.episodes_detail[0]
    assert record.error is None
    assert record.delivered >= 4, result.infeasible
    assert result.damaged_objects == 0
    assert result.dropped_objects == 0
    assert result.safety_violations == 0, result.safety_by_kind
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["episodes"] == 1
    assert (tmp_path / "report.html").exists()


@pytest.mark.expensive  # two camera episodes (~20 s); run resume itself is in test_resume.py
def test_autonomy_benchmark_resumes_where_it_stopped(tmp_path, capsys):
    """``benchmarks/autonomy.py --resume`` adds episodes to a run without replaying any."""
    from pathlib import Path

    from adaptarm.benchmarks.autonomy import main
    from adaptarm.runlog import read_events

    tiny = Path(__file__).parent / "scenarios" / "tiny.toml"
    args = ["--scenarios", str(tiny), "--out", str(tmp_path)]
    first = main([*args, "--episodes", "1"])
    assert first["scenarios"][str(tiny)]["episodes"] == 1
    second = main([*args, "--episodes", "2", "--resume"])
    assert second["scenarios"][str(tiny)]["episodes"] == 2
    records = read_events(tmp_path / "tiny" / "episodes.jsonl")
    assert [r["record"]["episode"] for r in records] == [0, 1]
    assert "tiny" in capsys.readouterr().out


def test_wall_time_breakdown_times_each_stage_and_leaves_nothing_wrapped(tmp_path, capsys):
    """``benchmarks/breakdown.py``: every stage of a camera episode is timed, then unwrapped.

    One ``tiny`` episode (cameras on): frames were rendered and perceived, the arm controller
    ran once per physics step, the top-level stages add up to no more than the episode's wall
    time, and afterwards every wrapped method is the original again.
    """
    from pathlib import Path

    from adaptarm.benchmarks.breakdown import STAGES, main

    originals = {(cls, name): cls.__dict__[name] for _, cls, name, _ in STAGES}
    tiny = Path(__file__).parent / "scenarios" / "tiny.toml"
    report = main(["--scenario", str(tiny), "--seed", "3", "--out", str(tmp_path)])
    stages = report["stages"]
    assert report["delivered_rate"] == 1.0
    assert stages["camera frames (render)"]["calls"] > 0
    assert stages["perception"]["calls"] > 0
    assert stages["  MPC solve"]["calls"] < stages["arm controller step"]["calls"]
    steps = report["sim_time_s"] / 0.001
    assert stages["arm controller step"]["calls"] == pytest.approx(steps, rel=0.02)
    assert stages["physics (World.step)"]["calls"] >= stages["arm controller step"]["calls"]
    assert 0.0 <= stages["other"]["share"] < 1.0
    assert {(cls, name): cls.__dict__[name] for _, cls, name, _ in STAGES} == originals
    assert "Wall time of one" in capsys.readouterr().out
