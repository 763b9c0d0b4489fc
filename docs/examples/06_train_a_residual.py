"""
Train a residual for a few hundred steps and plot its learning curve
====================================================================

The residual SAC policy (:mod:`adaptarm.policies`) corrects the MPC supervisor's references;
here it may only add squeeze force (up to 20 N), and it trains on a world where the plastic
box is 50 % heavier and half as grippy as the catalog says (``heavy-slippery``), so the
supervisor's own squeeze lets it slide out. The actor starts at zero (the MPC exactly) and
stays frozen while the critic warms up; each step holds the action for 12 decision points
(0.48 s). 150 steps (≈ 5 episodes, about a minute) is far too few to learn the correction —
the full run and its benchmark are in :doc:`/learning` — but it shows the loop, the logs and
the curves. Finally the shipped policy (``policies/weights/residual.pt``, trained by the command
in :doc:`/reproducing`) plays the same world once against the MPC alone.
"""

import dataclasses
import shutil
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from adaptarm.policies.action import ActionConfig
from adaptarm.policies.envs import EnvConfig, ResidualEnv
from adaptarm.policies.residual import load_default_policy
from adaptarm.policies.train import TrainConfig, train

env_config = EnvConfig(
    objects=("plastic_box",),
    disturbances=("heavy-slippery",),
    episode_time=20.0,
    action_repeat=12,
    action=ActionConfig(max_tcp_offset=0.0, max_yaw=0.0, max_grip_force=20.0, max_speed_change=0),
)
cfg = TrainConfig(
    steps=150,
    seed=0,
    gamma=0.98,
    learning_starts=30,
    freeze_actor_steps=60,
    train_freq=1,
    gradient_steps=2,
    eval_freq=10_000,  # no evaluation in so short a run
    checkpoint_freq=10_000,
)
out = Path(tempfile.mkdtemp()) / "residual"
train(env_config, cfg, out)
print("written:", sorted(p.name for p in out.iterdir()))

# %%
# The learning curves from the run's TensorBoard logs: the episode reward (SB3's moving mean
# over the episodes so far), the reward's delivery term, the critic's loss and the entropy
# coefficient SAC tunes.
events = EventAccumulator(str(next(out.glob("tb/*/events.out.tfevents.*"))))
events.Reload()
tags = [
    ("rollout/ep_rew_mean", "episode reward (moving mean)"),
    ("reward/delivery", "delivery term per episode"),
    ("train/critic_loss", "critic loss"),
    ("train/ent_coef", "entropy coefficient"),
]
fig, axes = plt.subplots(1, 4, figsize=(14, 3.2))
for ax, (tag, title) in zip(axes, tags, strict=True):
    scalars = events.Scalars(tag) if tag in events.Tags()["scalars"] else []
    ax.plot([s.step for s in scalars], [s.value for s in scalars], marker=".")
    ax.set_title(title)
    ax.set_xlabel("environment steps")
fig.tight_layout()
plt.show()

# %%
# The shipped policy against the MPC alone on one held-out episode of the same world.
# ``policy.env_config`` gives the environment the policy's own action scaling, one decision
# point a step (the policy holds each action ``action_repeat`` points itself) and, as the
# policy was trained over the supervisor's online grip memory (``policy.adapt_grip``), the
# memory on — as ``--controller mpc+rl`` runs it.
policy = load_default_policy()
for name in ("mpc", "mpc+rl"):
    if name == "mpc":
        env = ResidualEnv(dataclasses.replace(env_config, action_repeat=1))
    else:
        env = ResidualEnv(policy.env_config(env_config))
    env.reset(seed=50_200, options={"objects": ("plastic_box",)})
    policy.reset()
    while True:
        if name == "mpc":
            action = np.zeros(6, np.float32)
        else:
            action = policy.action_at(env._point).astype(np.float32)
        _, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    squeezes = [round(f, 1) for f, _ in env.outcome.grip_forces]
    print(f"{name:7s} delivered: {info['is_success']}  squeezes [N]: {squeezes}")
    env.close()

# %%
# The run folder was a temporary one.
shutil.rmtree(out.parent, ignore_errors=True)
