"""The Gymnasium environments over the closed loop: checkers, determinism, the zero residual.

Episodes here are short (one object, a few seconds) so that the module stays cheap; the
zero-residual tests play 7.5 s of a one-object episode three times (zero action, bare
supervisor, a grip-force action).
"""

from __future__ import annotations

import dataclasses
import types

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import adaptarm.policies  # noqa: F401 (registers the environments)
from adaptarm.controller.perceiver import VisionPerceiver
from adaptarm.controller.supervisor import Residual, Supervisor
from adaptarm.errors import AdaptarmError, ConfigError
from adaptarm.policies.action import ActionConfig
from adaptarm.policies.disturbances import DISTURBANCE_NAMES, disturbance, suite
from adaptarm.policies.envs import EnvConfig, ResidualEnv, ResidualGoalEnv, RewardConfig
from adaptarm.policies.observation import ObservationBuilder
from adaptarm.sim.scenario import load_scenario
from adaptarm.sim.world import World

SHORT = EnvConfig(objects=("wood_block",), episode_time=3.0)


@pytest.fixture(scope="module")
def env():
    e = ResidualEnv(SHORT)
    yield e
    e.close()


@pytest.mark.parametrize("env_id", ["adaptarm/Residual-v0", "adaptarm/ResidualGoal-v0"])
def test_registered_envs_pass_gymnasium_and_sb3_checkers(env_id):
    """gym.make builds both envs, and both Gymnasium's and SB3's env checkers accept them."""
    e = gym.make(env_id, config=SHORT)
    try:
        gym_check_env(e.unwrapped, skip_render_check=True)
        sb3_check_env(e.unwrapped, warn=True)
    finally:
        e.close()


def _rollout(env, seed, steps):
    rng = np.random.default_rng(42)
    obs, _ = env.reset(seed=seed)
    trace = [obs]
    rewards = []
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 6).astype(np.float32))
        trace.append(obs)
        rewards.append((r, info["reward_terms"]))
        if term or trunc:
            break
    return np.array(trace), rewards


def test_same_seed_gives_the_same_observations_and_rewards(env):
    """Two resets with one seed and the same actions give identical observations and rewards."""
    obs_a, rew_a = _rollout(env, 7, 30)
    obs_b, rew_b = _rollout(env, 7, 30)
    np.testing.assert_array_equal(obs_a, obs_b)
    assert rew_a == rew_b


def test_episode_is_truncated_at_the_time_limit_with_a_success_flag(env):
    """A 3 s episode ends truncated (not terminated) with is_success and every reward term."""
    env.reset(seed=1)
    for _ in range(200):
        _, _, term, trunc, info = env.step(np.zeros(6, np.float32))
        if term or trunc:
            break
    assert trunc and not term
    assert info["is_success"] is False and info["timed_out"] is True
    assert set(info["reward_terms"]) == {
        f.name for f in dataclasses.fields(RewardConfig) if f.name != "force_margin_fraction"
    }


def test_observation_holds_no_ground_truth(env):
    """Before anything is perceived the target block is zero: the true object is not in it."""
    obs, _ = env.reset(seed=3)
    builder = env.builder
    start = 7 + 7 + 1 + 2 + 6 + 2 + 4 + 1
    assert obs.shape == (builder.size,)
    np.testing.assert_array_equal(obs[start : start + 4], 0.0)  # flag and position


def test_zero_action_is_the_plain_residual_exactly():
    """The zero action maps to Residual() bit for bit; ±1 to the configured bounds."""
    cfg = ActionConfig()
    assert cfg.residual(np.zeros(6)) == Residual()
    r = cfg.residual(np.array([1, -1, 1, -1, 1, -1]))
    assert r.tcp_offset == (cfg.max_tcp_offset, -cfg.max_tcp_offset, cfg.max_tcp_offset)
    assert (r.yaw, r.grip_force, r.speed_scale) == (-cfg.max_yaw, cfg.max_grip_force, 0.5)
    with pytest.raises(ConfigError, match="6 finite numbers"):
        cfg.residual([0.0, np.nan, 0, 0, 0, 0])


def _plain_supervisor_run(config, objects, world_seed):
    """One episode of the supervisor alone (residual None), as Session.run_episode drives it."""
    base = load_scenario(config.scenario)
    scenario = dataclasses.replace(
        base, objects=tuple(o for o in base.objects if o.name in objects)
    )
    world = World(scenario, seed=0)
    try:
        sup = Supervisor(
            base,
            VisionPerceiver(base),
            config=config.supervisor_config(),
            physics_dt=world.timestep,
        )
        world.reset(seed=world_seed, episode=0)
        builder = ObservationBuilder()
        gen = sup.episode(world, 0)
        trace = []
        try:
            point = next(gen)
            while True:
                trace.append(builder.build(point))
                point = gen.send(None)
        except StopIteration as stop:
            outcome = stop.value
        return np.array(trace), outcome, world.data.qpos.copy()
    finally:
        world.close()


@pytest.fixture(scope="module")
def zero_and_plain():
    # 7.5 s: recognise, grasp (where the residual's fields are read), transport, into delivery
    config = EnvConfig(objects=("metal_cylinder",), episode_time=7.5)
    e = ResidualEnv(config)
    try:
        obs, info = e.reset(seed=11)
        trace = [obs]
        while True:
            obs, _, term, trunc, step_info = e.step(np.zeros(6, np.float32))
            if term or trunc:
                break
            trace.append(obs)
        env_run = (np.array(trace), e.outcome, e.world.data.qpos.copy(), step_info)
        pushed = e.reset(seed=11, options={"objects": info["objects"]})
        assert pushed[1]["world_seed"] == info["world_seed"]
        while True:
            _, _, term, trunc, _ = e.step(np.array([0, 0, 0, 0, 1, 0], np.float32))
            if term or trunc:
                break
        forced = e.outcome
    finally:
        e.close()
    plain = _plain_supervisor_run(config, info["objects"], info["world_seed"])
    return env_run, plain, forced


def test_zero_residual_reproduces_the_mpc_exactly(zero_and_plain):
    """A zero action at every step gives exactly the supervisor-alone episode, to the last bit."""
    (env_obs, env_outcome, env_qpos, info), (plain_obs, plain_outcome, plain_qpos), _ = (
        zero_and_plain
    )
    assert info["phase"] == "delivery", "the 7.5 s episode should reach the release"
    assert env_obs.shape == plain_obs.shape
    differ = np.flatnonzero(np.any(env_obs != plain_obs, axis=1))
    assert differ.size == 0, (
        f"first difference at decision point {differ[0]} of {len(env_obs)}, entries "
        f"{np.flatnonzero(env_obs[differ[0]] != plain_obs[differ[0]]).tolist()}"
    )
    # The arm and the fingers end where the plain run's do, bit for bit (the IK QP's solver
    # gives the same bits for the same problem: see adaptarm.controller.ik.IkQp).
    np.testing.assert_array_equal(env_qpos, plain_qpos)
    assert env_outcome.grip_forces == plain_outcome.grip_forces


def test_grip_force_residual_reaches_the_hand(zero_and_plain):
    """A +1 grip-force action raises the commanded squeeze by max_grip_force (under the cap)."""
    (_, env_outcome, _, _), _, forced = zero_and_plain
    nominal, crush = env_outcome.grip_forces[0]
    expected = min(nominal + ActionConfig().max_grip_force, crush, 70.0)
    assert forced.grip_forces[0][0] == pytest.approx(expected)


def test_goal_reward_is_batched_and_sparse():
    """compute_reward takes (N, 3) batches and returns 0 within the threshold, else −1."""
    e = ResidualGoalEnv(SHORT)
    try:
        achieved = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
        desired = np.zeros((2, 3))
        np.testing.assert_array_equal(e.compute_reward(achieved, desired, [{}, {}]), [0.0, -1.0])
        assert e.compute_reward(achieved[1], desired[1], {}) == -1.0
    finally:
        e.close()


def test_step_before_reset_raises():
    """step() before reset() is an AdaptarmError that says to call reset()."""
    e = ResidualEnv(SHORT)
    try:
        with pytest.raises(AdaptarmError, match="call reset"):
            e.step(np.zeros(6, np.float32))
    finally:
        e.close()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"disturbances": ("nope",)}, "unknown disturbance"),
        ({"disturbances": ()}, "at least one disturbance"),
        ({"decision_period": 0.0}, "decision_period"),
        ({"objects_per_episode": 4}, "objects_per_episode"),
        ({"action_repeat": 0}, "action_repeat"),
        ({"world_episodes": 0}, "world_episodes"),
    ],
)
def test_env_config_rejects_bad_values(kwargs, match):
    """EnvConfig names the offending field."""
    with pytest.raises(ConfigError, match=match):
        EnvConfig(**kwargs)


def test_env_rejects_an_object_the_scenario_lacks():
    """An object name not in the scenario is a ConfigError listing the scenario's objects."""
    with pytest.raises(ConfigError, match="no object 'unicorn'"):
        ResidualEnv(EnvConfig(objects=("unicorn",)))


def test_reward_and_action_configs_reject_bad_values():
    """Negative reward scales and out-of-range action bounds are ConfigErrors."""
    with pytest.raises(ConfigError, match="delivery"):
        RewardConfig(delivery=-1.0)
    with pytest.raises(ConfigError, match="max_tcp_offset"):
        ActionConfig(max_tcp_offset=1.0)


def test_disturbances_change_the_world_not_the_model():
    """Each suite entry builds a valid scenario whose disturbance spec differs as named."""
    base = load_scenario("default")
    assert disturbance("nominal").apply(base) is base
    for d in suite(DISTURBANCE_NAMES[1:]):
        s = d.apply(base)
        assert s != base and s.name == f"default-{d.name}"
    assert disturbance("heavy").apply(base).disturbances.payload_mass_scale == 1.5
    assert all(o.pushes for o in disturbance("moving").apply(base).objects)
    with pytest.raises(ConfigError, match="unknown disturbance"):
        disturbance("gremlins")


def test_world_episodes_keep_the_disturbance_and_the_memory_until_it_changes():
    """The drawn disturbance holds for world_episodes resets, the memory until it changes.

    The observation carries the memory's scales of the target.
    """
    cfg = dataclasses.replace(
        SHORT, disturbances=tuple(DISTURBANCE_NAMES), world_episodes=3, adapt_grip=True
    )
    e = ResidualEnv(cfg)
    memory = e.supervisor.grip_memory
    try:
        names, kept = [], []
        for k in range(6):
            _, info = e.reset(seed=100 if k == 0 else None)
            names.append(info["disturbance"])
            kept.append(memory.weighings.get("wood", 0))
            memory.weighed("wood", 0.1, 0.15)  # as if a lift had weighed a heavy block
        assert names[0] == names[1] == names[2] != names[3] == names[4] == names[5]
        assert kept == [0, 1, 2, 0, 1, 2]
        # the supervisor hands the memory's scales of its target to the decision point ...
        e.supervisor._target = types.SimpleNamespace(material="wood")
        scales = e.supervisor._grip_scale()
        assert scales == (memory.mass_scale("wood"), memory.friction_scale("wood"))
        assert scales[0] > 1.0
        e.supervisor._target = None
        assert e.supervisor._grip_scale() == (1.0, 1.0)
        # ... and the observation carries them, minus 1, before the last residual
        obs = e.builder.build(dataclasses.replace(e._point, grip_scale=(scales[0], 0.5)))
        np.testing.assert_allclose(obs[-8:-6], [scales[0] - 1.0, -0.5], rtol=1e-6)
    finally:
        e.close()


def test_an_uncertain_low_resolution_look_is_confirmed_at_full_resolution():
    """The look before a report is taken at 640 × 480 when the camera runs at less.

    At the environment's 320 × 240 the overhead camera sees this upright metal cylinder
    (seed 131) with material confidence 0.63: uncertain. With the confirming look at the
    camera's own size (and no closer look) it is reported ``not_perceivable`` and never
    attempted; with the default 640 × 480 look (confidence 0.95) it is sorted into its bin, and
    so it is at 320 × 240 when the closer look with the wrist camera is on (the default).
    """
    outcomes = {}
    for confirm, closer in ((320, False), (640, True), (320, True)):
        env = ResidualEnv(
            EnvConfig(objects=("wood_block", "metal_cylinder", "plastic_box"), episode_time=20.0)
        )
        env.supervisor.config = dataclasses.replace(
            env.supervisor.config, confirm_width=confirm, look_closer=closer
        )
        try:
            env.reset(seed=131, options={"disturbance": "nominal", "objects": ("metal_cylinder",)})
            zero = np.zeros(env.action_space.shape, dtype=np.float32)
            while True:
                *_, terminated, truncated, info = env.step(zero)
                if terminated or truncated:
                    break
            outcomes[confirm, closer] = (env.outcome, bool(info["is_success"]))
        finally:
            env.close()
    low, low_success = outcomes[320, False]
    assert [r.code for r in low.reports] == ["not_perceivable"]
    assert not low_success and not low.delivered and not low.failed
    for key in ((640, True), (320, True)):
        full, full_success = outcomes[key]
        assert full_success and not full.reports and len(full.delivered) == 1, key
