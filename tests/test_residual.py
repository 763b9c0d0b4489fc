"""The residual SAC policy: it starts at the MPC, its files load safely, training resumes."""

from __future__ import annotations

import subprocess
import sys
import zipfile

import numpy as np
import pytest
import torch
from stable_baselines3 import SAC

from adaptarm.controller.supervisor import Residual
from adaptarm.errors import ConfigError
from adaptarm.policies.action import ActionConfig
from adaptarm.policies.envs import EnvConfig, ResidualEnv
from adaptarm.policies.residual import (
    FreezeActorCallback,
    ResidualPolicy,
    default_policy_path,
    load_default_policy,
    load_policy,
    save_policy,
    zero_init_actor,
)
from adaptarm.policies.train import TrainConfig, newest_checkpoint, train

TINY_ENV = EnvConfig(objects=("wood_block",), episode_time=3.0)


@pytest.fixture(scope="module")
def env():
    e = ResidualEnv(TINY_ENV)
    yield e
    e.close()


@pytest.fixture(scope="module")
def zero_model(env):
    model = SAC("MlpPolicy", env, policy_kwargs={"net_arch": [16, 16]}, seed=0, device="cpu")
    zero_init_actor(model, log_std=-3.0)
    return model


def test_zero_initialised_actor_acts_as_the_mpc(env, zero_model):
    """After zero_init_actor the deterministic action is exactly 0, i.e. Residual()."""
    obs, _ = env.reset(seed=0)
    action, _ = zero_model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(action, 0.0)
    policy = ResidualPolicy.from_sb3(zero_model, TINY_ENV.action)
    assert policy.act(env._point) == Residual()
    log_std = zero_model.actor.log_std.bias.detach().numpy()
    np.testing.assert_array_equal(log_std, -3.0)


def test_policy_builds_the_observation_the_env_does(env, zero_model):
    """Stepping the env with the policy's actions, its observation equals the env's each step."""
    policy = ResidualPolicy.from_sb3(zero_model, TINY_ENV.action)
    # A non-zero actor, so that the last-action entries are exercised too.
    with torch.no_grad():
        policy._actor.mu.bias.fill_(0.3)
    obs, _ = env.reset(seed=2)
    policy.reset()
    for _ in range(15):
        np.testing.assert_array_equal(policy.builder.build(env._point, policy._last), obs)
        action = policy.action_at(env._point)
        obs, _, term, trunc, _ = env.step(action.astype(np.float32))
        assert not (term or trunc)


def test_policy_holds_each_action_for_the_action_repeat(env, zero_model):
    """With action_repeat 3 the policy decides at points 0, 3, 6 and holds in between."""
    policy = ResidualPolicy.from_sb3(zero_model, TINY_ENV.action, action_repeat=3)
    calls = []
    real = policy._actor.forward

    def counting(obs):
        calls.append(1)
        return real(obs)

    policy._actor.forward = counting  # type: ignore[method-assign]
    env.reset(seed=4)
    for _ in range(7):
        policy.act(env._point)
        env.step(np.zeros(6, np.float32))
    assert len(calls) == 3


def test_policy_file_round_trip(tmp_path, zero_model):
    """save_policy then load_policy gives a policy with the same actions."""
    policy = ResidualPolicy.from_sb3(zero_model, ActionConfig(max_grip_force=3.0), 12, True)
    path = save_policy(policy, tmp_path / "p.pt")
    loaded = load_policy(path)
    assert loaded.action == ActionConfig(max_grip_force=3.0)
    assert loaded.action_repeat == 12
    assert loaded.adapt_grip is True
    plain = load_policy(save_policy(ResidualPolicy.from_sb3(zero_model, ActionConfig()), path))
    assert plain.adapt_grip is False
    for k, v in policy._actor.state_dict().items():
        assert torch.equal(v, loaded._actor.state_dict()[k])


def test_truncated_foreign_and_missing_policy_files_are_config_errors(tmp_path, zero_model):
    """A cut file, a file of other tensors and a missing file raise ConfigError with the fix."""
    path = save_policy(ResidualPolicy.from_sb3(zero_model, ActionConfig()), tmp_path / "p.pt")
    cut = tmp_path / "cut.pt"
    cut.write_bytes(path.read_bytes()[:200])
    with pytest.raises(ConfigError, match="not a readable policy file"):
        load_policy(cut)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(ConfigError, match="not an adaptarm residual policy"):
        load_policy(foreign)
    with pytest.raises(ConfigError, match="no policy file"):
        load_policy(tmp_path / "absent.pt")
    with pytest.raises(ConfigError, match="do not fit"):
        ResidualPolicy({}, net_arch=(16, 16), action=ActionConfig(), materials=("wood",))
    # a file of an older observation layout names the size it has and the size it needs
    old = torch.load(path, weights_only=True)
    old["obs_size"] -= 2
    torch.save(old, tmp_path / "old.pt")
    with pytest.raises(ConfigError, match=r"obs_size.*retrain"):
        load_policy(tmp_path / "old.pt")


@pytest.mark.skipif(not default_policy_path().is_file(), reason="no shipped policy yet")
def test_shipped_policy_loads():
    """The shipped weights file loads through the safe loader."""
    policy = load_default_policy()
    assert policy.builder.size > 0
    # it was trained over the online grip memory, and `--controller mpc+rl` turns it on
    assert policy.adapt_grip
    from adaptarm.api import Session

    session = Session("default", episodes=1, controller="mpc+rl")
    try:
        assert session.supervisor_config.adapt_grip
        assert session.supervisor.grip_memory.config.enabled
    finally:
        session.close()


@pytest.mark.skipif(not default_policy_path().is_file(), reason="no shipped policy yet")
def test_benchmark_plays_the_policy_as_the_controller_does():
    """Through the env, the benchmark's residuals are the ones ``--controller mpc+rl`` applies.

    The shipped policy was trained with the TCP, yaw and speed dimensions off; its outputs
    there are untrained, so the env's default scaling would move the grasp (it landed a pad on
    a plastic box and crushed it).
    """
    from adaptarm.benchmarks.mpc_vs_rl import _actor, method_config

    act = _actor("mpc+rl", None)
    reference = load_default_policy()  # the API's path: policy.act at each decision point
    config = method_config("mpc+rl", act, EnvConfig(objects=("plastic_box",), episode_time=3.0))
    assert config.action == reference.action and config.action_repeat == 1
    assert config.adapt_grip == reference.adapt_grip
    # The residual alone: the same scaling, the grip memory off.
    alone = method_config("mpc+rl-nomem", act, EnvConfig(objects=("plastic_box",)))
    assert alone.action == reference.action and not alone.adapt_grip
    env = ResidualEnv(config)
    try:
        env.reset(seed=50_200)
        act.reset()
        reference.reset()
        untrained = 0.0
        for _ in range(40):
            expected = reference.act(env._point)
            action = act(env)
            untrained = max(untrained, float(np.max(np.abs(action[:4]))))
            _, _, terminated, truncated, _ = env.step(action)
            assert env.supervisor._residual == expected
            if terminated or truncated:
                break
    finally:
        env.close()
    assert untrained > 0.05  # the policy does output something on the dimensions it lacks


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("train")
    cfg = TrainConfig(
        steps=400,
        seed=0,
        batch_size=32,
        learning_starts=50,
        freeze_actor_steps=10_000,  # the whole run: the actor must not move
        net_arch=(16, 16),
        eval_freq=200,
        eval_episodes=1,
        checkpoint_freq=200,
    )
    first = train(TINY_ENV, cfg, out)
    first_steps = first.num_timesteps
    second = train(TINY_ENV, TrainConfig(**{**cfg.__dict__, "steps": 500}), out, resume=True)
    return out, first_steps, second


def test_training_writes_checkpoints_logs_and_policy(smoke_run):
    """A 400-step run leaves checkpoints with replay buffers, TensorBoard logs and policy.pt."""
    out, first_steps, _ = smoke_run
    assert first_steps == 400
    ckpt = out / "checkpoints"
    assert (ckpt / "residual_400_steps.zip").is_file()
    assert (ckpt / "residual_replay_buffer_400_steps.pkl").is_file()
    logs = list((out / "tb").rglob("events.out.tfevents.*"))
    assert logs
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags: set[str] = set()
    q_values: list[float] = []
    for f in logs:
        ea = EventAccumulator(str(f))
        ea.Reload()
        tags |= set(ea.Tags()["scalars"])
        if "train/q_value" in ea.Tags()["scalars"]:
            q_values += [e.value for e in ea.Scalars("train/q_value")]
    assert {"train/actor_loss", "train/critic_loss", "train/ent_coef"} <= tags
    assert q_values and all(np.isfinite(q_values))  # the critic's values are logged too
    assert (out / "eval" / "evaluations.npz").is_file()
    assert (out / "config.toml").is_file()
    load_policy(out / "policy.pt")


def test_q_value_logging_leaves_the_training_generator_alone(smoke_run):
    """The Q-value probe samples the replay buffer but puts NumPy's global state back.

    SB3 draws its training batches from that generator, so a probe that advanced it would
    change what a seeded run learns.
    """
    from adaptarm.policies.train import _reward_terms_callback

    _, _, model = smoke_run
    callback = _reward_terms_callback()
    callback.init_callback(model)
    _, keys, pos, *_ = np.random.get_state()  # noqa: NPY002 (the generator SB3 samples with)
    q = callback._q_value()
    assert q is not None and np.isfinite(q)
    _, keys_after, pos_after, *_ = np.random.get_state()  # noqa: NPY002
    np.testing.assert_array_equal(keys_after, keys)
    assert pos_after == pos


def test_resume_continues_without_losing_steps(smoke_run):
    """--resume goes from 400 to 500 steps with the replay buffer of all 500 transitions."""
    out, _, model = smoke_run
    assert model.num_timesteps == 500
    assert model.replay_buffer.size() == 500
    assert (out / "checkpoints" / "residual_400_steps.zip").is_file()
    found = newest_checkpoint(out)
    assert found is not None and found[0].name == "model.zip"
    with zipfile.ZipFile(found[0]) as z:
        assert b'"num_timesteps": 500' in z.read("data")


def test_frozen_actor_stays_at_the_mpc(smoke_run):
    """With the actor frozen for the whole run, its mean layer is still exactly zero."""
    _, _, model = smoke_run
    assert torch.count_nonzero(model.actor.mu.weight) == 0
    assert torch.count_nonzero(model.actor.mu.bias) == 0
    assert isinstance(FreezeActorCallback(5).steps, int)


def test_resume_without_a_run_is_a_user_error(tmp_path):
    """`adaptarm train --resume` on an empty folder: one line on stderr, exit 2."""
    proc = subprocess.run(
        [sys.executable, "-m", "adaptarm.cli", "train", "--out", str(tmp_path), "--resume"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "no checkpoint" in lines[0]


def test_train_config_rejects_bad_values():
    """TrainConfig names the offending field."""
    with pytest.raises(ConfigError, match="algo"):
        TrainConfig(algo="ppo")
    with pytest.raises(ConfigError, match="steps"):
        TrainConfig(steps=0)
    with pytest.raises(ConfigError, match="gamma"):
        TrainConfig(gamma=1.5)


@pytest.mark.expensive
def test_benchmark_quick_path_runs(tmp_path):
    """`benchmarks/mpc_vs_rl.py --quick` plays its episodes and writes the JSON and the table."""
    from adaptarm.benchmarks.mpc_vs_rl import main

    args = ["--quick", "--out", str(tmp_path)]
    if not default_policy_path().is_file():
        args.append("--no-rl")
    payload = main(args)
    assert (tmp_path / "results.json").is_file() and (tmp_path / "results.md").is_file()
    assert payload["results"]["nominal"]["mpc"]["episodes"] == 3
