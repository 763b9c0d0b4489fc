"""Nothing lost: a run killed with SIGKILL leaves valid files and is resumed without repeats.

The run is a subprocess on ``tests/scenarios/brief.toml`` (the one-object cell, 5 s an
episode) with the ground-truth perception (tests/oracle.py), so that the test takes well under a
minute: resume is about episodes, not deliveries.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from oracle import OraclePerception

from adaptarm.api import run
from adaptarm.benchmarks import archive
from adaptarm.cli import main
from adaptarm.errors import ConfigError
from adaptarm.runlog import read_events

TESTS = Path(__file__).parent
BRIEF = TESTS / "scenarios" / "brief.toml"

_CHILD = textwrap.dedent(
    """
    import sys
    sys.path.insert(0, {tests!r})
    import adaptarm
    from oracle import OraclePerception
    adaptarm.run({scenario!r}, episodes=3, seed=7, out={out!r},
                 perception_factory=OraclePerception)
    """
)


def _lines(path: Path) -> list[dict]:
    """Every line of a JSON-lines file, each of which must be complete, valid JSON."""
    text = path.read_text(encoding="utf-8")
    assert text == "" or text.endswith("\n"), "torn last line"
    return [json.loads(line) for line in text.splitlines()]


@pytest.fixture(scope="module")
def killed_run(tmp_path_factory):
    """A 3-episode run killed with SIGKILL in the middle of its second episode."""
    out = tmp_path_factory.mktemp("killed")
    code = _CHILD.format(tests=str(TESTS), scenario=str(BRIEF), out=str(out))
    proc = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE)
    events = out / "events.jsonl"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        # killed half a second after episode 1 has started (the last line may be half-written)
        text = events.read_text(encoding="utf-8") if events.exists() else ""
        done = text[: text.rfind("\n") + 1].splitlines()
        if any(json.loads(line).get("episode") == 1 for line in done):
            time.sleep(0.5)
            break
        time.sleep(0.05)
    assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    return out


def test_a_killed_run_leaves_valid_lines_and_files(killed_run):
    """After SIGKILL every events.jsonl and episodes.jsonl line is valid JSON; metrics parse."""
    out = killed_run
    events = _lines(out / "events.jsonl")
    records = _lines(out / "episodes.jsonl")
    assert [r["record"]["episode"] for r in records] == [0]
    assert any(e.get("episode") == 1 for e in events), "killed before episode 1 started"
    assert json.loads((out / "metrics.json").read_text())["episodes"] == 1
    assert (out / "config.toml").is_file()
    assert not list(out.glob(".*.tmp")), "a temporary file of an atomic write was left"


def test_resume_with_other_settings_is_refused(killed_run):
    """A resume whose seed differs from the stored run's names the field and changes nothing."""
    before = (killed_run / "events.jsonl").read_bytes()
    with pytest.raises(ConfigError, match=r"run\.seed.*7"):
        run(
            BRIEF,
            episodes=3,
            seed=8,
            out=killed_run,
            resume=True,
            perception_factory=OraclePerception,
        )
    assert (killed_run / "events.jsonl").read_bytes() == before


def test_cli_resume_errors_are_one_line(killed_run, tmp_path, capsys):
    """`--resume` of a folder without a run, or with other settings, exits 2 with one line."""
    assert main(["run", "--resume", str(tmp_path)]) == 2
    assert main(["run", "--resume", str(killed_run), "--seed", "9"]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 2
    assert "nothing to resume" in err[0]
    assert "seed" in err[1]


def test_resume_plays_each_missing_episode_once(killed_run):
    """Resuming plays episodes 1 and 2 only; every episode is recorded and graded exactly once.

    The interrupted episode's partial events are dropped, the first episode's record is kept
    as it was, and the metrics are recomputed from all three records.
    """
    out = killed_run
    first = _lines(out / "episodes.jsonl")[0]
    played = []
    result = run(
        BRIEF,
        episodes=3,
        seed=7,
        out=out,
        resume=True,
        perception_factory=OraclePerception,
        progress=lambda k, record: played.append(k),
    )
    assert played == [1, 2]
    records = _lines(out / "episodes.jsonl")
    assert [r["record"]["episode"] for r in records] == [0, 1, 2]
    assert records[0] == first
    events = _lines(out / "events.jsonl")
    for kind in ("graded", "episode_start"):
        episodes = [e["episode"] for e in events if e.get("event") == kind]
        assert episodes == [0, 1, 2], kind
    assert sum(e.get("event") == "resumed" for e in events) == 1
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["episodes"] == result.episodes == 3
    assert [e["episode"] for e in metrics["episodes_detail"]] == [0, 1, 2]
    assert [e["seed"] for e in metrics["episodes_detail"]] == [7, 8, 9]
    assert metrics["phases"]["grasp"]["attempts"] == sum(r["phases"]["grasp"][0] for r in records)
    assert read_events(out / "events.jsonl") == events


def test_an_archived_run_is_restored_and_resumed(killed_run, tmp_path):
    """An archived run, restored elsewhere, resumes like the original (benchmarks/archive.py).

    Solve times are dropped and events gzipped; the resume plays only the missing episodes; a
    restore never writes over a folder that holds episodes, and the CLI then exits 2.
    """
    done = len(_lines(killed_run / "episodes.jsonl"))  # 1, or 3 once resumed by another test
    saved = archive.save(killed_run, tmp_path / "archive")
    assert saved == [tmp_path / "archive"]
    kept = _lines(tmp_path / "archive" / "episodes.jsonl")
    assert [r["record"]["episode"] for r in kept] == list(range(done))
    assert "solve_times" not in kept[0]
    assert kept[0]["code"]  # the commit (or version) the episode was played with
    assert (tmp_path / "archive" / "events.jsonl.gz").is_file()
    restored = archive.restore(tmp_path / "archive", tmp_path / "run")
    assert restored == [tmp_path / "run"]
    assert (tmp_path / "run" / "events.jsonl").read_bytes() == (
        killed_run / "events.jsonl"
    ).read_bytes()
    played = []
    result = run(
        BRIEF,
        episodes=3,
        seed=7,
        out=tmp_path / "run",
        resume=True,
        perception_factory=OraclePerception,
        progress=lambda k, record: played.append(k),
    )
    assert played == list(range(done, 3))
    assert result.episodes == 3
    records = _lines(tmp_path / "run" / "episodes.jsonl")
    assert [r["record"]["episode"] for r in records] == [0, 1, 2]
    assert archive.main(["restore", str(tmp_path / "archive"), str(tmp_path / "run")]) == 2
    assert archive.main(["save", str(tmp_path / "empty"), str(tmp_path / "x")]) == 2
