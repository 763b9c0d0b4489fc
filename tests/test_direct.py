"""The direct-control environments (the seed's from-scratch setting).

Checkers, determinism, the same worlds as the residual env, a solvable task, the robot's
knowledge only, bad settings, and a DDPG + HER training run with resume.
"""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from oracle import OracleEstimate, OracleScene
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import adaptarm.policies  # noqa: F401 (registers the environments)
from adaptarm.errors import AdaptarmError, ConfigError
from adaptarm.policies.direct import (
    DIRECT_OBSERVATION_SIZE,
    WORKSPACE,
    DirectConfig,
    DirectEnv,
    DirectGoalEnv,
    scripted_action,
)
from adaptarm.policies.envs import EnvConfig, ResidualEnv
from adaptarm.policies.train import TrainConfig, train

SHORT = DirectConfig(objects=("wood_block",), episode_time=2.0)

# Observation layout offsets (see DirectEnv._features).
TCP = slice(14, 17)
BELIEF = slice(20, 23)


@pytest.fixture(scope="module")
def env():
    e = DirectEnv(SHORT)
    yield e
    e.close()


@pytest.mark.parametrize("env_id", ["adaptarm/Direct-v0", "adaptarm/DirectGoal-v0"])
def test_registered_envs_pass_gymnasium_and_sb3_checkers(env_id):
    """gym.make builds both direct envs, and both checkers accept them."""
    e = gym.make(env_id, config=SHORT)
    try:
        gym_check_env(e.unwrapped, skip_render_check=True)
        sb3_check_env(e.unwrapped, warn=True)
    finally:
        e.close()


def _rollout(env, seed, steps):
    rng = np.random.default_rng(3)
    obs, _ = env.reset(seed=seed)
    trace, rewards = [obs], []
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        trace.append(obs)
        rewards.append((r, info["reward_terms"]))
        if term or trunc:
            break
    return np.array(trace), rewards


def test_same_seed_gives_the_same_observations_and_rewards(env):
    """Two resets with one seed and the same actions give identical observations and rewards."""
    obs_a, rew_a = _rollout(env, 11, 15)
    obs_b, rew_b = _rollout(env, 11, 15)
    np.testing.assert_array_equal(obs_a, obs_b)
    assert rew_a == rew_b


def test_episode_is_truncated_at_the_time_limit(env):
    """A 2 s episode is 20 steps of 0.1 s and ends truncated, with is_success and the terms."""
    env.reset(seed=2)
    steps = 0
    while True:
        obs, _, term, trunc, info = env.step(np.zeros(4, np.float32))
        steps += 1
        if term or trunc or steps > 100:
            break
    assert steps == 20 and trunc and not term
    assert info["is_success"] is False and info["error"] is None
    assert set(info["reward_terms"]) == {"reach", "place", "grasp", "delivery", "damage", "drop"}
    assert obs.shape == (DIRECT_OBSERVATION_SIZE,)


def test_the_same_seed_gives_the_same_world_as_the_residual_env():
    """The benchmark plays every method on the same episodes: the draws agree object by object."""
    objects = ("wood_block", "metal_cylinder", "plastic_box")
    names = ("nominal", "heavy", "wear")
    direct = DirectEnv(DirectConfig(objects=objects, disturbances=names))
    residual = ResidualEnv(EnvConfig(objects=objects, disturbances=names))
    try:
        for seed in (5, 6, 7):
            _, a = direct.reset(seed=seed)
            pose_a = direct.world.truth()[0].position.copy()
            _, b = residual.reset(seed=seed)
            pose_b = residual.world.truth()[0].position
            assert a == b
            # The residual env has run to its first decision point; the object has not moved.
            np.testing.assert_allclose(pose_a, pose_b, atol=1e-6)
    finally:
        direct.close()
        residual.close()


def test_the_task_is_solvable_in_this_interface_and_safe():
    """A hand-written policy in the same action space delivers the wood block, 0 violations."""
    e = DirectEnv(DirectConfig(objects=("wood_block",)))
    try:
        e.reset(seed=1)
        while True:
            _, _, term, trunc, info = e.step(scripted_action(e))
            if term or trunc:
                break
        assert info["is_success"], info
        assert e.safety.report.total == 0
        assert not e.world.truth()[0].damaged
    finally:
        e.close()


def test_pushing_down_keeps_the_target_in_the_workspace(env):
    """Full-down and sideways actions clip the TCP target to the box; the arm stays safe."""
    env.reset(seed=4)
    for _ in range(20):
        obs, _, term, trunc, _ = env.step(np.array([1.0, 1.0, -1.0, 1.0], np.float32))
        assert np.isfinite(obs).all()
        if term or trunc:
            break
    target = env.arm.target
    assert target is not None
    lo, hi = np.asarray(WORKSPACE).T
    assert np.all(target.position >= lo - 1e-12) and np.all(target.position <= hi + 1e-12)
    assert env.safety.report.total == 0


class _FixedPerception:
    """Sees one wooden object at a fixed, wrong place (the truth is elsewhere)."""

    POSITION = np.array([0.6, 0.3, 0.02])

    def __init__(self, world):
        self._scene = OracleScene(
            objects=[
                OracleEstimate(
                    track_id=1,
                    shape="box",
                    material="wood",
                    lying=False,
                    position=self.POSITION,
                    yaw=0.0,
                    size=(0.05, 0.05, 0.05),
                )
            ]
        )

    def reset(self):
        pass

    def perceive(self, frame, q, gripper_width=0.08):
        return self._scene


def test_the_observation_is_what_perception_says_not_the_truth():
    """The believed object is perception's (a made-up place), never the simulator's truth."""
    e = DirectEnv(SHORT, perception_factory=_FixedPerception)
    try:
        obs, _ = e.reset(seed=0)
        truth = e.world.truth()[0].position
        assert np.linalg.norm(truth - _FixedPerception.POSITION) > 0.1
        np.testing.assert_allclose(obs[BELIEF], _FixedPerception.POSITION, atol=1e-6)
        np.testing.assert_allclose(
            obs[BELIEF.stop : BELIEF.stop + 3], _FixedPerception.POSITION - obs[TCP], atol=1e-5
        )
    finally:
        e.close()


def test_goal_reward_is_batched_and_sparse():
    """compute_reward: 0 within the threshold, −1 outside, over a batch."""
    e = DirectGoalEnv(SHORT)
    try:
        obs, _ = e.reset(seed=0)
        assert set(obs) == {"observation", "achieved_goal", "desired_goal"}
        goal = obs["desired_goal"]
        achieved = goal + np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.05], [0.2, 0.0, 0.0]], np.float32)
        r = e.compute_reward(achieved, np.tile(goal, (3, 1)), [{}] * 3)
        np.testing.assert_array_equal(r, [0.0, 0.0, -1.0])
    finally:
        e.close()


def test_step_before_reset_raises():
    """step() without reset() is an error, not a silent episode."""
    e = DirectEnv(SHORT)
    try:
        with pytest.raises(AdaptarmError, match="reset"):
            e.step(np.zeros(4, np.float32))
    finally:
        e.close()


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"max_step": 0.2}, "max_step"),
        ({"grip_force": 90.0}, "grip_force"),
        ({"episode_time": float("nan")}, "episode_time"),
        ({"disturbances": ()}, "disturbances"),
        ({"control_period": 0.013}, "control_period"),
    ],
)
def test_direct_config_rejects_bad_values(kwargs, field):
    """Each bad setting is a ConfigError naming its field."""
    with pytest.raises(ConfigError, match=field):
        DirectEnv(dataclasses.replace(SHORT, **kwargs))


def test_ddpg_her_trains_on_the_goal_env_and_resumes(tmp_path):
    """The seed's DDPG + HER baseline trains on the direct goal env and resumes its steps."""
    env_config = DirectConfig(objects=("wood_block",), episode_time=1.0)
    cfg = TrainConfig(
        algo="ddpg-her",
        steps=60,
        batch_size=16,
        learning_starts=20,
        net_arch=(8, 8),
        eval_freq=1000,
        eval_episodes=1,
        checkpoint_freq=30,
    )
    first = train(env_config, cfg, tmp_path)
    assert first.num_timesteps == 60
    assert (tmp_path / "checkpoints" / "residual_60_steps.zip").is_file()
    second = train(env_config, dataclasses.replace(cfg, steps=80), tmp_path, resume=True)
    assert second.num_timesteps == 80
    assert second.replay_buffer.size() == 80
