"""Online learning of the residual in a run (``--learn-online``): it learns, safely, and saves."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from oracle import OraclePerception

from adaptarm.api import run
from adaptarm.errors import ConfigError
from adaptarm.policies.online import OnlineConfig
from adaptarm.policies.residual import default_policy_path, load_default_policy, load_policy

TINY = Path(__file__).parent / "scenarios" / "tiny.toml"

pytestmark = pytest.mark.skipif(not default_policy_path().is_file(), reason="no shipped policy")


def test_online_run_trains_the_actor_safely_and_writes_it(tmp_path):
    """Transitions from the run fill the buffer, the critic then the actor learn, limits hold.

    The learned actor is written and loads; it differs from the shipped one (it was updated),
    and the run still sorts its object with no crush, drop or safety violation.
    """
    config = OnlineConfig(learning_starts=4, freeze_actor=8, batch_size=4, seed=3)
    result = run(
        TINY,
        episodes=1,
        seed=0,
        controller="mpc+rl",
        out=tmp_path,
        perception_factory=OraclePerception,
        learn_online=config,
    )
    record = result.episodes_detail[0]
    assert record.error is None
    assert result.damaged_objects == 0 and result.dropped_objects == 0
    assert result.safety_violations == 0, result.safety_by_kind
    summary = json.loads((tmp_path / "online.json").read_text())
    assert summary["transitions"] >= 10
    assert summary["updates"] == summary["transitions"] - config.learning_starts + 1
    assert len(summary["episode_returns"]) == 1
    assert np.isfinite(summary["last_losses"]["critic_loss"])
    learned = load_policy(tmp_path / "online_policy.pt")
    shipped = load_default_policy()
    changed = [
        float((learned.actor_state()[k] - v).abs().max()) for k, v in shipped.actor_state().items()
    ]
    assert max(changed) > 0.0
    assert learned.action == shipped.action and learned.adapt_grip == shipped.adapt_grip
    assert "learn_online" in (tmp_path / "config.toml").read_text()


def test_a_frozen_actor_stays_the_shipped_one(tmp_path):
    """While ``freeze_actor`` is not reached, only the critic learns: the actor is unchanged."""
    config = OnlineConfig(learning_starts=4, freeze_actor=10_000, batch_size=4, explore=False)
    run(
        TINY,
        episodes=1,
        controller="mpc+rl",
        out=tmp_path,
        perception_factory=OraclePerception,
        learn_online=config,
    )
    summary = json.loads((tmp_path / "online.json").read_text())
    assert summary["updates"] > 0
    learned = load_policy(tmp_path / "online_policy.pt").actor_state()
    for k, v in load_default_policy().actor_state().items():
        torch.testing.assert_close(learned[k], v, rtol=0, atol=0)


def test_online_learning_settings_are_checked():
    """Online learning needs mpc+rl, cannot resume, and its settings name the bad field."""
    with pytest.raises(ConfigError, match="learn_online"):
        run(TINY, controller="mpc", learn_online=True)
    with pytest.raises(ConfigError, match="learn_online"):
        run(TINY, controller="mpc+rl", learn_online="yes")
    with pytest.raises(ConfigError, match="gamma"):
        OnlineConfig(gamma=1.0)
    with pytest.raises(ConfigError, match="buffer_size"):
        OnlineConfig(batch_size=64, buffer_size=10)


def test_cli_learn_online_without_the_residual_is_a_one_line_error(tmp_path):
    """``adaptarm run --learn-online`` with the default ``mpc`` controller exits 2, one line."""
    args = ["run", "--scenario", str(TINY), "--learn-online", "--out", str(tmp_path / "run")]
    proc = subprocess.run(
        [sys.executable, "-m", "adaptarm.cli", *args],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "learn_online" in proc.stderr
