"""The command line: user errors are one line on stderr with exit status 2; runs write reports."""

from __future__ import annotations

import subprocess
import sys

import pytest

from adaptarm.cli import main


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "adaptarm.cli", *args],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("run", "--scenario", "no-such-scenario", "--out", "unused"), "unknown"),
        (("run", "--episodes", "0"), "not ≥ 1"),
        (("run", "--episodes", "two"), "not a whole number"),
        (("run", "--controller", "pid"), "invalid choice"),
        (("demo", "--scenario", "/no/such/file.toml"), "file"),
        (("frobnicate",), "invalid choice"),
        (("bench", "--methods", "mpc,pid"), "unknown method(s) pid"),
        (("bench", "--disturbances", "earthquake", "--out", "unused"), "unknown disturbance"),
    ],
)
def test_user_errors_print_one_line_and_exit_2(args, message):
    """Each user mistake gives exit status 2 and a single line on stderr, no traceback."""
    proc = _cli(*args)
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    assert message in lines[0]
    assert "Traceback" not in proc.stderr


def test_scenarios_lists_the_builtins(capsys):
    """`adaptarm scenarios` lists every built-in scenario with its object count."""
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    for name in (
        "default",
        "moving",
        "dim-light",
        "cluttered",
        "worn-arm",
        "infeasible",
        "blocked",
    ):
        assert name in out


def test_help_names_every_command(capsys):
    """`adaptarm --help` names the commands."""
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    for command in ("run", "demo", "scenarios", "train", "bench"):
        assert command in out
