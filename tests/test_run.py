"""End to end with the cameras: one default episode, perception in the loop, graded by truth."""

from __future__ import annotations

import json

import pytest

from adaptarm.api import run
from adaptarm.runlog import read_events

METRIC_KEYS = {
    "episodes",
    "success_rate",
    "phases",
    "infeasible",
    "damaged_objects",
    "dropped_objects",
    "safety_violations",
    "reaction_latency_ms",
    "real_time_factor",
    "wall_time_s",
}


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    """One seeded ``default`` episode, cameras and perception in the loop (about two minutes)."""
    out = tmp_path_factory.mktemp("default_run")
    return run("default", episodes=1, seed=0, out=out), out


def test_default_episode_sorts_every_object_safely(default_run):
    """All six objects reach their bins: nothing crushed or dropped, no limit broken.

    The robot sees the table only through its cameras; the simulator's truth only grades.
    """
    result, _ = default_run
    record = result.episodes_detail[0]
    assert record.error is None and not record.timed_out
    assert record.delivered == record.objects == 6, result.infeasible
    assert result.damaged_objects == 0
    assert result.dropped_objects == 0
    assert result.safety_violations == 0, result.safety_by_kind
    for phase in ("grasp", "transport", "delivery"):
        assert result.phases[phase].successes >= 6


def test_run_writes_config_events_metrics_and_report(default_run):
    """The output folder holds config.toml, events.jsonl, metrics.json and report.html + plots."""
    _, out = default_run
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) >= METRIC_KEYS
    assert set(metrics["phases"]) == {"grasp", "transport", "delivery"}
    assert set(metrics["reaction_latency_ms"]) == {"p50", "p99"}
    assert metrics["episodes"] == 1
    assert metrics["real_time_factor"] > 0
    config = (out / "config.toml").read_text()
    assert "[run]" in config and 'name = "default"' in config
    events = read_events(out / "events.jsonl")
    kinds = {e["event"] for e in events}
    assert {"episode_start", "phase", "grasped", "verified", "episode_end", "graded"} <= kinds
    assert all("t" in e for e in events)
    html = (out / "report.html").read_text()
    for png in ("phases.png", "episodes.png", "latency.png", "grip.png", "margins.png"):
        assert png in html
        assert (out / png).stat().st_size > 5000  # a real plot, not an empty canvas


def test_merged_runs_count_each_seed_once_from_the_last_run(tmp_path):
    """``benchmarks/autonomy.py --merge``: each seed once, from the last run that played it.

    A seed played again on newer code replaces its earlier episode, in the sums and in the
    latencies by stage.
    """
    import json

    from adaptarm.benchmarks.autonomy import latency_by_stage, merged

    def record(episode, seed, delivered, latencies):
        rec = {"episode": episode, "seed": seed, "objects": 6, "delivered": delivered}
        rec |= {"correct_reports": 0, "damaged": 6 - delivered, "dropped": 0}
        rec |= {"safety_violations": 0, "sim_time": 60.0, "wall_time": 50.0, "error": None}
        return {"record": rec, "infeasible": [], "latencies": latencies}

    def write(folder, lines, events):
        folder.mkdir(parents=True)
        (folder / "episodes.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
        (folder / "events.jsonl").write_text("".join(json.dumps(x) + "\n" for x in events))

    moved = {"event": "target_moved", "stage": "descent", "reaction_latency_graded": 0.5}
    old, new = tmp_path / "old" / "s", tmp_path / "new" / "s"
    write(old, [record(0, 1000, 6, []), record(1, 1001, 5, [0.5])], [{"episode": 1, **moved}])
    write(new, [record(0, 1001, 6, [])], [])
    m = merged([old, new])
    assert m["episodes"] == 2 and m["seeds"] == [1000, 1001]
    assert m["replaced_seeds"] == [1001]
    assert m["delivered_rate"] == 1.0 and m["damaged_objects"] == 0 and m["reactions"] == 0
    assert latency_by_stage([old, new], {(old, 0), (new, 0)}) == {}
    assert latency_by_stage([old, new])["descent"]["n"] == 1  # nothing dropped without kept
    assert merged([new, old])["delivered_rate"] == 11 / 12  # the order decides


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
