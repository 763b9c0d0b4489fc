"""Bad input is rejected cleanly: a typed error naming the field and what is allowed.

Scenario files (malformed TOML, unknown keys, wrong types, NaN/Inf, zero or negative sizes,
masses and timesteps, targets outside the workspace, bad faults), Python API arguments,
supervisor settings (a period that is not a whole number of physics steps), CLI arguments and
weights files. A run whose configuration is invalid leaves its output folder untouched.
"""

from __future__ import annotations

import math
import pickle
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from oracle import OraclePerception

from adaptarm.api import run
from adaptarm.errors import ConfigError, PerceptionError
from adaptarm.perception.classifier import Classifier
from adaptarm.sim.faults import FAULT_KINDS, FaultSpec
from adaptarm.sim.scenario import load_scenario, scenario_from_dict

TINY = Path(__file__).parent / "scenarios" / "tiny.toml"


def _tiny() -> dict:
    return load_scenario(TINY).to_dict()


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    return path


# ------------------------------------------------------------------------ scenario files
@pytest.mark.parametrize(
    ("edit", "field", "message"),
    [
        (lambda d: d["sim"].update(timestep=-0.001), "sim.timestep", "out of range"),
        (lambda d: d["sim"].update(timestep=0.0), "sim.timestep", "out of range"),
        (lambda d: d["sim"].update(episode_time=0.0), "sim.episode_time", "0 < x"),
        (
            lambda d: d["objects"][0].update(size=[0.05, -0.05, 0.05]),
            "objects[0].size[1]",
            r"-0\.05 is out of range; allowed 0 < x <= 0\.5",
        ),
        (
            lambda d: d["objects"][0].update(size=[0.05, 0.0, 0.05]),
            "objects[0].size[1]",
            r"0 is out of range; allowed 0 < x",
        ),
        (lambda d: d["objects"][0].update(mass=0.0), "objects[0].mass", "0 < x"),
        (lambda d: d["objects"][0].update(mass=-1.0), "objects[0].mass", "0 < x"),
        (
            lambda d: d["objects"][0].update(crush_force=-5.0),
            "objects[0].crush_force",
            "-5 is out of range",
        ),
        (lambda d: d["objects"][0].update(mass="heavy"), "objects[0].mass", "expected a number"),
        (lambda d: d["objects"][0].update(colour="red"), "objects[0].colour", "unknown key"),
        (lambda d: d["bins"][0].update(position=[0.9, -0.5]), "bins[0].position", "workspace"),
        (lambda d: d["objects"][0].update(position=[5.0, 0.0]), "objects[0]", "table"),
        (lambda d: d.update(faults=[{"kind": "gremlin"}]), "faults[0].kind", "camera_drop"),
        (
            lambda d: d.update(faults=[{"kind": "ft_noise", "sigma": 1}]),
            "faults[0].sigma",
            "unknown key 'sigma'",
        ),
        (
            lambda d: d.update(faults=[{"kind": "camera_black", "magnitude": 1.0}]),
            "faults[0].magnitude",
            "takes no magnitude",
        ),
        (
            lambda d: d.update(faults=[{"kind": "command_delay", "ticks": 0}]),
            "faults[0].ticks",
            "1 <= x <= 100",
        ),
        (
            lambda d: d.update(faults=[{"kind": "ft_dropout", "probability": 1.5}]),
            "faults[0].probability",
            "0 <= x <= 1",
        ),
        (
            lambda d: d.update(faults=[{"kind": "joint_unresponsive", "joint": 7}]),
            "faults[0].joint",
            "0 <= x <= 6",
        ),
        (
            lambda d: d.update(faults=[{"kind": "camera_drop", "camera": "rear"}]),
            "faults[0].camera",
            "overhead",
        ),
        (
            lambda d: d.update(faults=[{"kind": "ft_stuck", "duration": -1.0}]),
            "faults[0].duration",
            "0 < x",
        ),
        (
            lambda d: d.update(faults=[{"kind": "ft_stuck", "start": 40.0}]),
            "faults[0].start",
            "after the episode ends",
        ),
    ],
)
def test_bad_scenario_values_name_the_field(edit, field, message):
    """Each bad value raises ConfigError whose ``.field`` is the dotted path of the value."""
    data = _tiny()
    edit(data)
    with pytest.raises(ConfigError, match=message) as info:
        scenario_from_dict(data)
    assert info.value.field.startswith(field), str(info.value)
    assert info.value.allowed


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("name = 'x'\n[sim\ntimestep = 0.001\n", "malformed TOML"),
        ("name = 'tiny'\n[sim]\ntimestep = nan\n", "not finite"),
        ("name = 'tiny'\n[sim]\nepisode_time = inf\n", "not finite"),
        ("name = 'tiny'\nbogus = 1\n", "unknown key 'bogus'"),
        ("name = 'tiny'\n[sim]\ntimestep = '1ms'\n", "expected a number"),
    ],
)
def test_bad_scenario_files_are_config_errors(tmp_path, text, message):
    """Malformed TOML, NaN/Inf, unknown keys and wrong types in a file name the file."""
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError, match=message) as info:
        load_scenario(path)
    assert info.value.source == str(path)


def test_not_utf8_is_a_config_error(tmp_path):
    """A file that is not UTF-8 text is malformed TOML, not a UnicodeDecodeError."""
    path = tmp_path / "latin.toml"
    path.write_bytes(b"name = '\xe9'\n")
    with pytest.raises(ConfigError, match="malformed TOML"):
        load_scenario(path)


_FAULT_KEYS = ("kind", "start", "duration", "magnitude", "probability", "ticks", "joint", "camera")
_VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([*FAULT_KINDS, "overhead", "wrist", ""]),
    st.text(max_size=5),
    st.lists(st.integers(), max_size=2),
)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.dictionaries(
        st.one_of(st.sampled_from(_FAULT_KEYS), st.text(max_size=6)), _VALUES, max_size=6
    )
)
def test_fault_schema_fuzz(entry):
    """Any table in ``[[faults]]`` is either a valid fault or a ConfigError naming a field."""
    data = _tiny()
    data["faults"] = [entry]
    try:
        scenario = scenario_from_dict(data)
    except ConfigError as err:
        assert err.field.startswith("faults"), str(err)
        return
    fault = scenario.faults[0]
    assert fault.kind in FAULT_KINDS
    assert math.isfinite(fault.start) and math.isfinite(fault.duration) and fault.duration > 0
    for name in ("magnitude", "probability"):
        value = getattr(fault, name)
        assert value is None or math.isfinite(value)
    # what validates also round-trips
    assert scenario_from_dict(scenario.to_dict()).faults == scenario.faults


def test_fault_spec_in_python_rejects_nan():
    """FaultSpec validates in Python as in a file: NaN magnitude names the field."""
    with pytest.raises(ConfigError, match="not finite") as info:
        FaultSpec(kind="ft_noise", magnitude=math.nan)
    assert info.value.field == "magnitude"


# ------------------------------------------------------------------------ Python API
@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"episodes": 0}, "episodes"),
        ({"episodes": True}, "episodes"),
        ({"episodes": 2.0}, "episodes"),
        ({"seed": -1}, "seed"),
        ({"seed": 1.5}, "seed"),
        ({"controller": "pid"}, "controller"),
        ({"video": "movie.avi"}, "video"),
        ({"resume": "yes"}, "resume"),
        ({"progress": 3}, "progress"),
        ({"supervisor_config": {"bogus": 1}}, "supervisor.bogus"),
        ({"supervisor_config": {"decision_period": 0.0405}}, "supervisor.decision_period"),
        ({"supervisor_config": {"perception_delay": 0.0301}}, "supervisor.perception_delay"),
        ({"supervisor_config": {"decision_period": "fast"}}, "supervisor.decision_period"),
        ({"supervisor_config": {"max_attempts": 0}}, "supervisor.max_attempts"),
        ({"supervisor_config": 5}, "supervisor_config"),
    ],
)
def test_bad_api_arguments_leave_the_out_folder_alone(tmp_path, kwargs, field):
    """A bad argument raises ConfigError naming it; an earlier run's files are not touched."""
    (tmp_path / "metrics.json").write_text("{}")
    (tmp_path / "events.jsonl").write_text('{"event": "old"}\n')
    with pytest.raises(ConfigError) as info:
        run(TINY, out=tmp_path, perception_factory=OraclePerception, **kwargs)
    assert info.value.field.startswith(field), str(info.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["events.jsonl", "metrics.json"]
    assert (tmp_path / "metrics.json").read_text() == "{}"


def test_out_that_is_a_file_is_refused(tmp_path):
    """``out`` naming an existing file is a ConfigError, and the file is kept."""
    path = tmp_path / "notes.txt"
    path.write_text("keep me")
    with pytest.raises(ConfigError, match="not a folder"):
        run(TINY, out=path, perception_factory=OraclePerception)
    assert path.read_text() == "keep me"


def test_a_timestep_that_the_mpc_tick_is_no_multiple_of(tmp_path):
    """A physics step that does not divide the MPC's control period is refused before output."""
    data = _tiny()
    data["sim"]["timestep"] = 0.0003
    with pytest.raises(ConfigError, match="whole multiple"):
        run(scenario_from_dict(data), out=tmp_path / "run", perception_factory=OraclePerception)
    assert not (tmp_path / "run").exists()


# ------------------------------------------------------------------------ the command line
def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "adaptarm.cli", *args],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("run", "--seed", "-3"), "not in 0"),
        (("run", "--seed", "1e3"), "not a whole number"),
        (("run", "--episodes", "-1"), "not ≥ 1"),
        (("run", "--video", "clip.gif"), "mp4"),
        (("run", "--scenario", "@BAD"), "malformed TOML"),
        (("run", "--scenario", "@NAN"), "not finite"),
    ],
)
def test_cli_bad_arguments_one_line_exit_2_and_no_output(tmp_path, args, message):
    """Bad CLI input: exit 2, one line on stderr, no traceback, the out folder left as it was."""
    (tmp_path / "bad.toml").write_text("name = 'x'\n[sim\n")
    (tmp_path / "nan.toml").write_text("name = 'tiny'\n[sim]\ntimestep = nan\n")
    args = tuple(
        str(tmp_path / "bad.toml")
        if a == "@BAD"
        else str(tmp_path / "nan.toml")
        if a == "@NAN"
        else a
        for a in args
    )
    out = tmp_path / "out"
    out.mkdir()
    (out / "metrics.json").write_text("{}")
    proc = _cli(*args, "--out", str(out))
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    assert message in lines[0]
    assert "Traceback" not in proc.stderr
    assert [p.name for p in out.iterdir()] == ["metrics.json"]


# ------------------------------------------------------------------------ weights files
@pytest.fixture(scope="module")
def weights(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("weights") / "good.pt"
    Classifier.load().save(path)
    return path


def test_good_weights_load(weights):
    """The fixture's file (saved by Classifier.save) loads."""
    assert Classifier.load(weights).shape_classes


@pytest.mark.parametrize("keep", [0.0, 0.1, 0.5, 0.95])
def test_truncated_weights_are_refused(tmp_path, weights, keep):
    """A truncated weights file is a PerceptionError naming the file, never a crash."""
    data = weights.read_bytes()
    path = tmp_path / "cut.pt"
    path.write_bytes(data[: int(keep * len(data))])
    with pytest.raises(PerceptionError, match=r"cut\.pt"):
        Classifier.load(path)


class _Gadget:
    """Something a pickle could smuggle in (weights_only refuses to build it)."""

    def __reduce__(self):
        return (print, ("this must never run",))


@pytest.mark.parametrize(
    "payload",
    [
        b"not a torch file at all",
        "pickle",
        {"format": "something-else"},
        {"weights": [1, 2, 3]},
        "format-but-empty",
        "format-wrong-shapes",
    ],
)
def test_foreign_weights_are_refused(tmp_path, weights, payload):
    """Foreign files (other formats, a code-running pickle, wrong keys or shapes) are refused."""
    path = tmp_path / "foreign.pt"
    blob = torch.load(weights, weights_only=True)
    if isinstance(payload, bytes):
        path.write_bytes(payload)
    elif payload == "pickle":
        path.write_bytes(pickle.dumps({"format": blob["format"], "state_dict": _Gadget()}))
    elif payload == "format-but-empty":
        torch.save({"format": blob["format"]}, path)
    elif payload == "format-wrong-shapes":
        state = {k: torch.zeros(1) for k in blob["state_dict"]}
        torch.save({**blob, "state_dict": state}, path)
    else:
        torch.save(payload, path)
    with pytest.raises(PerceptionError, match=r"foreign\.pt"):
        Classifier.load(path)
