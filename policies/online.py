"""Keep training the residual during a run (``adaptarm run --controller mpc+rl --learn-online``).

:class:`OnlineResidual` is a residual provider for the supervisor, as
:class:`~adaptarm.policies.residual.ResidualPolicy` is, that goes on learning from the run's
own episodes: a Stable-Baselines3 ``SAC`` whose actor starts as the given policy (its weights,
so the first actions are the shipped policy's, with SAC's exploration around them) and whose
critics start new. SB3's ``learn()`` drives an environment; here the closed loop drives SB3
instead, so the transitions go into the model's replay buffer by hand and ``SAC.train`` makes
the gradient steps — the same updates SB3 makes, fed from the run (SB3 has no API for an
agent that is called by its environment).

The transition reward is what the robot knows, never the simulator's truth: confirmed grasps,
completed transports, deliveries the camera verified, time, action effort and safety-monitor
interventions, with the scales of :class:`~adaptarm.policies.envs.RewardConfig`. A drop shows
as a transport that did not complete; a crush is not observable, and every squeeze stays
capped by the supervisor's crush-limit envelope whatever the actor does.

The critic is new, so the actor stays frozen for ``OnlineConfig.freeze_actor`` transitions
while the critic learns the value of the policy as it is (as in training). With
``explore=False`` the actor acts by its mean and still learns (SAC is off-policy).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from adaptarm._schema import as_bool, as_float, as_int
from adaptarm.controller.supervisor import DecisionPoint, Phase, Residual
from adaptarm.errors import ConfigError
from adaptarm.policies.envs import RewardConfig
from adaptarm.policies.observation import ACTION_SIZE, OBSERVATION_BOUND
from adaptarm.policies.residual import LOG_STD_INIT, ResidualPolicy


@dataclass(frozen=True, kw_only=True)
class OnlineConfig:
    """Settings of the online learner.

    Attributes:
        learning_starts: Transitions in the buffer before the first update, ≥ 1.
        freeze_actor: Transitions during which only the critic learns, ≥ 0.
        batch_size: Minibatch size, ≥ 1.
        gradient_steps: Gradient steps per transition, ≥ 1.
        learning_rate: Adam step size, > 0.
        gamma: Discount factor in (0, 1).
        ent_coef_init: Initial entropy coefficient (tuned automatically from there), > 0.
        buffer_size: Replay buffer capacity [transitions], ≥ batch_size.
        explore: Act with SAC's stochastic actions (True) or the actor's mean (False).
        seed: Seed of the networks and of the exploration.
        reward: Reward scales (the terms the robot can observe are used).
    """

    learning_starts: int = 64
    freeze_actor: int = 200
    batch_size: int = 64
    gradient_steps: int = 1
    learning_rate: float = 3e-4
    gamma: float = 0.98
    ent_coef_init: float = 0.01
    buffer_size: int = 100_000
    explore: bool = True
    seed: int = 0
    reward: RewardConfig = field(default_factory=RewardConfig)

    def __post_init__(self) -> None:
        as_int(self.learning_starts, field="learning_starts", lo=1)
        as_int(self.freeze_actor, field="freeze_actor", lo=0)
        as_int(self.batch_size, field="batch_size", lo=1)
        as_int(self.gradient_steps, field="gradient_steps", lo=1)
        as_int(self.buffer_size, field="buffer_size", lo=self.batch_size)
        as_int(self.seed, field="seed", lo=0)
        as_float(self.learning_rate, field="learning_rate", positive=True)
        if not 0.0 < as_float(self.gamma, field="gamma") < 1.0:
            raise ConfigError(
                f"{self.gamma:g} is out of range", field="gamma", value=self.gamma, allowed="(0, 1)"
            )
        as_float(self.ent_coef_init, field="ent_coef_init", positive=True)
        as_bool(self.explore, field="explore")
        if not isinstance(self.reward, RewardConfig):
            raise ConfigError(
                f"expected a RewardConfig, got {type(self.reward).__name__}",
                field="reward",
                value=self.reward,
                allowed="adaptarm.policies.envs.RewardConfig",
            )


class _Spaces(gym.Env[Any, Any]):
    """An environment that only carries the spaces: SB3 builds its networks from them."""

    def __init__(self, obs_size: int) -> None:
        self.observation_space = gym.spaces.Box(
            -OBSERVATION_BOUND, OBSERVATION_BOUND, (obs_size,), dtype=np.float32
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (ACTION_SIZE,), dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: Any = None) -> Any:
        raise NotImplementedError("the closed loop drives the online learner, not SB3")

    def step(self, action: Any) -> Any:
        raise NotImplementedError("the closed loop drives the online learner, not SB3")


class OnlineResidual:
    """A residual provider that keeps training ``policy`` with SAC on the run's episodes.

    Call :meth:`attach` with the supervisor before the first episode (the reward counts its
    confirmed grasps, transports and deliveries), :meth:`act` at every decision point, and
    :meth:`end_episode` when an episode ends. :meth:`policy` is the actor as it is now.

    Args:
        policy: The policy to start from (its actor, action scaling, action repeat and
            observation layout).
        config: The learner's settings.
    """

    def __init__(self, policy: ResidualPolicy, config: OnlineConfig | None = None) -> None:
        from stable_baselines3 import SAC
        from stable_baselines3.common.logger import Logger

        self.config = cfg = config or OnlineConfig()
        self.base = policy
        self.builder = policy.builder
        self.action_repeat = policy.action_repeat
        torch.set_num_threads(1)
        self.model: Any = SAC(
            "MlpPolicy",
            _Spaces(self.builder.size),
            learning_rate=cfg.learning_rate,
            buffer_size=cfg.buffer_size,
            batch_size=cfg.batch_size,
            gamma=cfg.gamma,
            learning_starts=cfg.learning_starts,
            gradient_steps=cfg.gradient_steps,
            ent_coef=f"auto_{cfg.ent_coef_init:g}",
            policy_kwargs={"net_arch": list(policy.net_arch), "log_std_init": LOG_STD_INIT},
            seed=cfg.seed,
            device="cpu",
            verbose=0,
        )
        # SAC.train records its losses there; configure() would make an empty folder in /tmp.
        self.model.set_logger(Logger(folder=None, output_formats=[]))
        actor = self.model.actor
        missing = actor.load_state_dict(policy.actor_state(), strict=False).missing_keys
        if any(not k.startswith("log_std.") for k in missing):
            raise ConfigError(
                f"the policy's actor does not fit SAC's (missing {missing})",
                field="policy",
                value=sorted(missing),
                allowed="a policy saved by adaptarm.policies.residual.save_policy",
            )
        log_std: nn.Linear = getattr(actor, "log_std")  # noqa: B009 (SB3's actor is untyped)
        with torch.no_grad():
            log_std.weight.zero_()
            log_std.bias.fill_(LOG_STD_INIT)
        self._supervisor: Any = None
        self._obs: npt.NDArray[np.float32] | None = None
        self._action = np.zeros(ACTION_SIZE)
        self._reward = 0.0
        self._held = 0
        self._counts = (0, 0, 0, 0)
        self._last_time = -math.inf
        self.transitions = 0
        self.updates = 0
        self.episode_returns: list[float] = []
        self._return = 0.0
        self.last_losses: dict[str, float] = {}

    def attach(self, supervisor: Any) -> None:
        """Count this supervisor's grasps, transports, deliveries and safety interventions."""
        self._supervisor = supervisor

    def _count(self) -> tuple[int, int, int, int]:
        sup = self._supervisor
        if sup is None:
            raise ConfigError(
                "attach(supervisor) before the first decision point",
                field="supervisor",
                value=None,
                allowed="the supervisor the residual runs in",
            )
        outcome = getattr(sup, "_outcome", None)
        return (
            sup.stats[Phase.GRASP].successes,
            sup.stats[Phase.TRANSPORT].successes,
            len(outcome.delivered) if outcome is not None else 0,
            int(sup.safety.report.total),
        )

    def _observe(self, dt: float) -> None:
        """Add the reward the robot saw since the last decision point."""
        s = self.config.reward
        now = self._count()
        grasps, transports, delivered, violations = (
            a - b for a, b in zip(now, self._counts, strict=True)
        )
        self._counts = now
        self._reward += (
            s.grasp * grasps
            + s.transport * transports
            + s.delivery * delivered
            - s.safety * violations
            - s.time * dt
            - s.effort * float(np.mean(self._action**2))
        )

    def act(self, point: DecisionPoint) -> Residual:
        """The residual from ``point`` on; the previous action's transition is stored."""
        if point.time < self._last_time:
            self._obs = None  # simulated time went back: a new episode without end_episode
        dt = 0.0 if self._obs is None else point.time - self._last_time
        self._last_time = point.time
        if self._obs is not None:
            self._observe(dt)
        if self._obs is not None and self._held > 0:
            self._held -= 1
            return self.base.action.residual(self._action)
        obs = self.builder.build(point, self._action)
        if self._obs is None:
            self._counts = self._count()
        else:
            self._store(obs, done=False)
        self._obs = obs
        self._action = self._choose(obs)
        self._reward = 0.0
        self._held = self.action_repeat - 1
        return self.base.action.residual(self._action)

    def end_episode(self, *, timed_out: bool = False) -> None:
        """Close the episode: its last transition ends it (the delivery reward lands).

        Args:
            timed_out: The episode hit its time limit: a truncation, not a terminal state
                (SB3 then bootstraps the last transition's value).
        """
        if self._obs is not None:
            self._observe(0.0)
            self._store(self._obs, done=True, truncated=timed_out)
        self.episode_returns.append(self._return)
        self._return = 0.0
        self._obs = None
        self._action = np.zeros(ACTION_SIZE)
        self._held = 0
        self._last_time = -math.inf

    def _choose(self, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.float64]:
        action, _ = self.model.predict(obs, deterministic=not self.config.explore)
        return np.clip(np.asarray(action, dtype=np.float64).reshape(ACTION_SIZE), -1.0, 1.0)

    def _store(
        self, next_obs: npt.NDArray[np.float32], *, done: bool, truncated: bool = False
    ) -> None:
        assert self._obs is not None
        self.model.replay_buffer.add(
            self._obs[None],
            next_obs[None],
            self._action[None].astype(np.float32),
            np.array([self._reward], dtype=np.float32),
            np.array([done]),
            [{"TimeLimit.truncated": truncated}],
        )
        self._return += self._reward
        self.transitions += 1
        self._learn()

    def _learn(self) -> None:
        cfg = self.config
        if self.transitions < cfg.learning_starts or self.model.replay_buffer.size() < (
            cfg.batch_size
        ):
            return
        frozen = self.transitions < cfg.freeze_actor
        for p in self.model.actor.parameters():
            p.requires_grad_(not frozen)
        self.model.train(gradient_steps=cfg.gradient_steps, batch_size=cfg.batch_size)
        self.updates += cfg.gradient_steps
        values = self.model.logger.name_to_value
        self.last_losses = {
            k.removeprefix("train/"): float(v)
            for k, v in values.items()
            if k in ("train/actor_loss", "train/critic_loss", "train/ent_coef")
        }

    def policy(self) -> ResidualPolicy:
        """The actor as it is now, as a run-time policy (save it with ``save_policy``)."""
        return ResidualPolicy.from_sb3(
            self.model,
            self.base.action,
            action_repeat=self.action_repeat,
            adapt_grip=self.base.adapt_grip,
        )

    def summary(self) -> dict[str, Any]:
        """What was learned: transitions, updates, returns per episode and the last losses."""
        return {
            "transitions": self.transitions,
            "updates": self.updates,
            "episode_returns": [round(r, 4) for r in self.episode_returns],
            "last_losses": self.last_losses,
            "config": {
                "learning_starts": self.config.learning_starts,
                "freeze_actor": self.config.freeze_actor,
                "batch_size": self.config.batch_size,
                "gradient_steps": self.config.gradient_steps,
                "explore": self.config.explore,
                "seed": self.config.seed,
            },
        }
