"""Training of the residual SAC policy (and the from-scratch baselines), with resume.

``python -m adaptarm.policies.train --scenario NAME --steps N --seed S --out DIR [--resume]``
(also ``adaptarm train``) trains SB3's SAC on :class:`~adaptarm.policies.envs.ResidualEnv` and
writes into ``DIR``:

* ``config.toml`` — the environment and training settings, exactly as run;
* ``tb/`` — TensorBoard logs (SB3's losses, Q-values, entropy coefficient, episode reward and
  success rate, and each reward term as ``reward/<term>``);
* ``checkpoints/`` — ``residual_<n>_steps.zip`` with ``residual_replay_buffer_<n>_steps.pkl``
  every ``checkpoint_freq`` steps (SB3's ``CheckpointCallback``);
* ``eval/`` — ``EvalCallback``'s ``evaluations.npz`` and ``best_model.zip``;
* ``model.zip``, ``replay_buffer.pkl`` and ``policy.pt`` (:func:`~adaptarm.policies.residual.
  save_policy`: the run-time policy) at the end.

``--resume`` loads the newest checkpoint (or the final model) and its replay buffer and goes on
with ``reset_num_timesteps=False``, so step counts, the learning-rate schedule and the logs
continue where they stopped. A user's mistake is one line on stderr and exit code 2.

Algorithms (``--algo``): ``residual-sac`` (the residual: zero-initialised actor, critic burn-in,
on :class:`~adaptarm.policies.envs.ResidualEnv`), and the seed's from-scratch baselines in the
seed's own setting, where the policy drives the arm itself
(:class:`~adaptarm.policies.direct.DirectEnv`: Cartesian steps and the hand): ``sac`` (dense
reward, random warm-up), ``sac-her`` and ``ddpg-her`` (sparse reward on
:class:`~adaptarm.policies.direct.DirectGoalEnv` with ``HerReplayBuffer``).
Checkpoints are SB3 zips and pickles written by this run itself; the shipped policy is the
safe ``policy.pt``.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from adaptarm._schema import as_float, as_int
from adaptarm.errors import AdaptarmError, ConfigError
from adaptarm.policies.action import ActionConfig
from adaptarm.policies.disturbances import DISTURBANCE_NAMES

ALGOS = ("residual-sac", "sac", "sac-her", "ddpg-her")
CHECKPOINT_PREFIX = "residual"


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """Training hyperparameters (the environment's settings are :class:`EnvConfig`).

    Attributes:
        algo: One of :data:`ALGOS`.
        steps: Total environment steps.
        seed: Seed of the model, the environment and the evaluation environment (+1).
        learning_rate: Adam step size.
        buffer_size: Replay buffer capacity [transitions].
        batch_size: Minibatch size.
        gamma: Discount factor.
        tau: Target network soft-update rate.
        train_freq: Environment steps between updates.
        gradient_steps: Gradient steps per update.
        learning_starts: Steps before the first update (SB3 acts uniformly at random before
            it: kept short for the residual, whose warm-up is ``freeze_actor_steps``).
        freeze_actor_steps: Steps during which only the critic learns (residual only).
        net_arch: Hidden layer widths of the actor and the critics.
        log_std_init: Initial log-std of the residual actor.
        ent_coef_init: Initial entropy coefficient of the residual (tuned automatically from
            there; SB3's default start of 1 would drown rewards of order 0.01 per step).
        eval_freq: Steps between evaluations.
        eval_episodes: Episodes per evaluation.
        checkpoint_freq: Steps between checkpoints (model + replay buffer).
        threads: torch threads (1 is fastest on 2 cores).
    """

    algo: str = "residual-sac"
    steps: int = 100_000
    seed: int = 0
    learning_rate: float = 3e-4
    buffer_size: int = 200_000
    batch_size: int = 128
    gamma: float = 0.995
    tau: float = 0.005
    train_freq: int = 2
    gradient_steps: int = 1
    learning_starts: int = 200
    freeze_actor_steps: int = 5000
    net_arch: tuple[int, ...] = (64, 64)
    log_std_init: float = -1.2
    ent_coef_init: float = 0.01
    eval_freq: int = 5000
    eval_episodes: int = 5
    checkpoint_freq: int = 5000
    threads: int = 1

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ConfigError(
                f"unknown algorithm {self.algo!r}",
                field="algo",
                value=self.algo,
                allowed=", ".join(ALGOS),
            )
        ints = {
            "steps": 1,
            "buffer_size": 1,
            "batch_size": 1,
            "train_freq": 1,
            "gradient_steps": 1,
            "learning_starts": 0,
            "freeze_actor_steps": 0,
            "eval_freq": 1,
            "eval_episodes": 1,
            "checkpoint_freq": 1,
            "threads": 1,
            "seed": 0,
        }
        for name, lo in ints.items():
            as_int(getattr(self, name), field=name, lo=lo)
        bounds: tuple[tuple[str, float, float], ...] = (
            ("learning_rate", 0.0, 1.0),
            ("gamma", 0.0, 1.0),
            ("tau", 0.0, 1.0),
            ("log_std_init", -20.0, 2.0),
            ("ent_coef_init", 0.0, 10.0),
        )
        for name, flo, fhi in bounds:
            value = as_float(getattr(self, name), field=name, lo=flo, hi=fhi)
            if value == flo:  # the lower bound is open
                raise ConfigError(
                    "out of range", field=name, value=value, allowed=f"({flo}, {fhi}]"
                )
        if not self.net_arch or any(w < 1 for w in self.net_arch):
            raise ConfigError(
                "hidden layer widths ≥ 1", field="net_arch", value=self.net_arch, allowed="≥ 1"
            )


def make_env(env_config: Any, algo: str, seed: int) -> Any:
    """The (monitored) training or evaluation environment for ``algo``.

    A :class:`~adaptarm.policies.direct.DirectConfig` gives the direct-control environments
    (the from-scratch baselines), an :class:`~adaptarm.policies.envs.EnvConfig` the residual
    ones; ``-her`` algorithms get the goal-conditioned variant.
    """
    from stable_baselines3.common.monitor import Monitor

    from adaptarm.policies.direct import DirectConfig, DirectEnv, DirectGoalEnv
    from adaptarm.policies.envs import ResidualEnv, ResidualGoalEnv

    goal = algo.endswith("-her")
    cls: Any
    if isinstance(env_config, DirectConfig):
        cls = DirectGoalEnv if goal else DirectEnv
    else:
        cls = ResidualGoalEnv if goal else ResidualEnv
    env = Monitor(cls(env_config), info_keywords=("is_success",))
    env.reset(seed=seed)
    return env


def _build_model(cfg: TrainConfig, env: Any, out: Path) -> Any:
    from stable_baselines3 import DDPG, SAC, HerReplayBuffer
    from stable_baselines3.common.noise import NormalActionNoise

    from adaptarm.policies.residual import zero_init_actor

    common: dict[str, Any] = {
        "learning_rate": cfg.learning_rate,
        "buffer_size": cfg.buffer_size,
        "batch_size": cfg.batch_size,
        "gamma": cfg.gamma,
        "tau": cfg.tau,
        "train_freq": cfg.train_freq,
        "gradient_steps": cfg.gradient_steps,
        "learning_starts": cfg.learning_starts,
        "seed": cfg.seed,
        "tensorboard_log": str(out / "tb"),
        "verbose": 0,
        "device": "cpu",
    }
    arch = list(cfg.net_arch)
    if cfg.algo == "residual-sac":
        model = SAC(
            "MlpPolicy",
            env,
            policy_kwargs={"net_arch": arch, "log_std_init": cfg.log_std_init},
            ent_coef=f"auto_{cfg.ent_coef_init:g}",
            **common,
        )
        zero_init_actor(model, cfg.log_std_init)
        return model
    if cfg.algo == "sac":
        return SAC("MlpPolicy", env, policy_kwargs={"net_arch": arch}, **common)
    her: dict[str, Any] = {
        "replay_buffer_class": HerReplayBuffer,
        "replay_buffer_kwargs": {"n_sampled_goal": 4, "goal_selection_strategy": "future"},
    }
    if cfg.algo == "sac-her":
        return SAC("MultiInputPolicy", env, policy_kwargs={"net_arch": arch}, **common, **her)
    n = int(env.action_space.shape[0])
    noise = NormalActionNoise(np.zeros(n), 0.1 * np.ones(n))
    return DDPG(
        "MultiInputPolicy",
        env,
        action_noise=noise,
        policy_kwargs={"net_arch": arch},
        **common,
        **her,
    )


def _reward_terms_callback() -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class RewardTerms(BaseCallback):
        """Log each reward term's per-episode sum as ``reward/<term>``, and the Q-values.

        SB3's SAC and DDPG log their losses but not the critic's values: after every
        episode's end, ``train/q_value`` is the mean over 256 stored transitions of the
        critic's value of the policy's own (deterministic) action there — the smallest of the
        twin critics'. It is taken when the rollout ends, once the episode's last transition
        is in the buffer (SB3 calls ``_on_step`` before it stores the step, and a HER buffer
        cannot sample before one episode is complete).
        """

        def __init__(self) -> None:
            super().__init__()
            self._sums: dict[str, float] = {}
            self._episode_ended = False

        def _on_step(self) -> bool:
            for info, done in zip(self.locals["infos"], self.locals["dones"], strict=True):
                for k, v in info.get("reward_terms", {}).items():
                    self._sums[k] = self._sums.get(k, 0.0) + float(v)
                if done:
                    for k, v in self._sums.items():
                        self.logger.record_mean(f"reward/{k}", v)
                    if "delivered" in info:
                        self.logger.record_mean("episode/delivered", float(info["delivered"]))
                    self._sums = {}
                    self._episode_ended = True
            return True

        def _on_rollout_end(self) -> None:
            if not self._episode_ended:
                return
            self._episode_ended = False
            q = self._q_value()
            if q is not None:
                self.logger.record_mean("train/q_value", q)

        def _q_value(self) -> float | None:
            import numpy as np
            import torch as th

            model = self.model
            buffer = getattr(model, "replay_buffer", None)
            critic = getattr(model, "critic", None)
            if buffer is None or critic is None or buffer.size() < 2:
                return None
            # SB3's buffers sample with NumPy's global generator, the one that draws the
            # training batches: its state is put back, so logging never changes what a
            # seeded run learns.
            state = np.random.get_state()  # noqa: NPY002 (SB3's own generator)
            try:
                batch = buffer.sample(min(256, buffer.size()), env=model._vec_normalize_env)
            finally:
                np.random.set_state(state)  # noqa: NPY002
            with th.no_grad():
                actions = model.policy._predict(batch.observations, deterministic=True)
                values = th.cat(critic(batch.observations, actions), dim=1)
            return float(values.min(dim=1).values.mean())

    return RewardTerms()


def newest_checkpoint(out: Path) -> tuple[Path, Path | None] | None:
    """The newest (model zip, replay buffer) in ``out``, checkpoints or the final model."""
    found: list[tuple[int, Path, Path | None]] = []
    for zip_path in (out / "checkpoints").glob(f"{CHECKPOINT_PREFIX}_*_steps.zip"):
        m = re.fullmatch(rf"{CHECKPOINT_PREFIX}_(\d+)_steps\.zip", zip_path.name)
        if m:
            buf = zip_path.with_name(f"{CHECKPOINT_PREFIX}_replay_buffer_{m.group(1)}_steps.pkl")
            found.append((int(m.group(1)), zip_path, buf if buf.is_file() else None))
    final = out / "model.zip"
    if final.is_file():
        steps = _zip_steps(final)
        buf = out / "replay_buffer.pkl"
        found.append((steps, final, buf if buf.is_file() else None))
    if not found:
        return None
    _, zip_path, buf_path = max(found, key=lambda f: (f[0], f[1] == final))
    return zip_path, buf_path


def _zip_steps(path: Path) -> int:
    """``num_timesteps`` stored in an SB3 zip (its JSON ``data`` entry)."""
    import json
    import zipfile

    try:
        with zipfile.ZipFile(path) as z:
            return int(json.loads(z.read("data"))["num_timesteps"])
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return -1


def write_config(out: Path, env_config: Any, cfg: TrainConfig, extra: dict[str, Any]) -> None:
    """Save the exact settings of the run next to its outputs."""

    def plain(obj: Any) -> Any:
        if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
            return {k: plain(v) for k, v in dataclasses.asdict(obj).items()}
        if isinstance(obj, dict):
            return {k: plain(v) for k, v in obj.items() if v is not None}
        if isinstance(obj, list | tuple):
            return [plain(v) for v in obj]
        return obj

    text = "# adaptarm training configuration (as run)\n"
    text += tomli_w.dumps({"run": plain(extra), "train": plain(cfg), "env": plain(env_config)})
    (out / "config.toml").write_text(text)


def train(env_config: Any, cfg: TrainConfig, out: str | Path, *, resume: bool = False) -> Any:
    """Train (or go on training) and return the SB3 model.

    Args:
        env_config: The environment's :class:`~adaptarm.policies.envs.EnvConfig`.
        cfg: Training settings.
        out: Output folder.
        resume: Continue from the newest checkpoint in ``out``.

    Returns:
        The trained SB3 model.

    Raises:
        ConfigError: If ``resume`` finds nothing to resume, or the run has all its steps.
    """
    import torch
    from stable_baselines3 import DDPG, SAC
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback, EvalCallback

    from adaptarm.policies.residual import FreezeActorCallback, ResidualPolicy, save_policy

    torch.set_num_threads(cfg.threads)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    found = newest_checkpoint(out) if resume else None
    if resume and found is None:
        raise ConfigError(
            f"--resume: no checkpoint in {out / 'checkpoints'} and no {out / 'model.zip'}",
            field="resume",
            value=str(out),
            allowed="a folder written by an earlier `adaptarm train --out` run",
        )
    env = make_env(env_config, cfg.algo, cfg.seed)
    eval_env = make_env(env_config, cfg.algo, cfg.seed + 1)
    try:
        cls = DDPG if cfg.algo == "ddpg-her" else SAC
        if found is not None:
            zip_path, buf_path = found
            model = cls.load(zip_path, env=env, device="cpu")
            if buf_path is not None:
                model.load_replay_buffer(buf_path)
            print(f"resuming from {zip_path.name} at {model.num_timesteps} steps", file=sys.stderr)
        else:
            model = _build_model(cfg, env, out)
        remaining = cfg.steps - model.num_timesteps
        if remaining <= 0:
            raise ConfigError(
                f"the run in {out} already has {model.num_timesteps} of {cfg.steps} steps",
                field="steps",
                value=cfg.steps,
                allowed=f"> {model.num_timesteps} to train further",
            )
        write_config(
            out,
            env_config,
            cfg,
            {"out": str(out), "resumed_at": model.num_timesteps if resume else None},
        )
        callbacks = [
            CheckpointCallback(
                save_freq=cfg.checkpoint_freq,
                save_path=str(out / "checkpoints"),
                name_prefix=CHECKPOINT_PREFIX,
                save_replay_buffer=True,
            ),
            EvalCallback(
                eval_env,
                n_eval_episodes=cfg.eval_episodes,
                eval_freq=cfg.eval_freq,
                log_path=str(out / "eval"),
                best_model_save_path=str(out / "eval"),
                deterministic=True,
                verbose=0,
            ),
            _reward_terms_callback(),
        ]
        if cfg.algo == "residual-sac":
            callbacks.append(FreezeActorCallback(cfg.freeze_actor_steps))
        wall0 = time.perf_counter()
        model.learn(
            total_timesteps=remaining,
            callback=CallbackList(callbacks),
            reset_num_timesteps=not resume,
            tb_log_name=cfg.algo,
        )
        wall = time.perf_counter() - wall0
        model.save(out / "model.zip")
        model.save_replay_buffer(out / "replay_buffer.pkl")
        if cfg.algo == "residual-sac":
            policy = ResidualPolicy.from_sb3(
                model, env_config.action, env_config.action_repeat, env_config.adapt_grip
            )
            save_policy(policy, out / "policy.pt")
        print(
            f"trained {remaining} steps in {wall:.0f} s ({remaining / max(wall, 1e-9):.1f} "
            f"steps/s); {model.num_timesteps} in all; outputs in {out}",
            file=sys.stderr,
        )
        return model
    finally:
        env.close()
        eval_env.close()


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr and exit 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def export_policy(
    model_zip: str | Path,
    out: str | Path,
    action: Any = None,
    action_repeat: int = 1,
    adapt_grip: bool = False,
) -> Path:
    """Write the run-time policy (``policy.pt``) of a residual checkpoint or final model.

    Args:
        model_zip: An SB3 SAC zip written by a residual training run (our own output: SB3
            zips hold pickles, so never pass one from elsewhere).
        out: The policy file to write.
        action: The environment's :class:`~adaptarm.policies.action.ActionConfig` (default:
            the default one, as ``adaptarm train`` uses).
        action_repeat: The environment's action repeat (``--action-repeat``).
        adapt_grip: The environment's ``adapt_grip`` (``--adapt-grip``).

    Returns:
        The path written.
    """
    from stable_baselines3 import SAC

    from adaptarm.policies.action import ActionConfig
    from adaptarm.policies.residual import ResidualPolicy, save_policy

    model = SAC.load(model_zip, device="cpu")
    policy = ResidualPolicy.from_sb3(model, action or ActionConfig(), action_repeat, adapt_grip)
    return save_policy(policy, out)


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    """The command-line options (shared with ``adaptarm train``)."""
    p = parser or _Parser(
        prog="python -m adaptarm.policies.train", description="Train the residual SAC policy."
    )
    d = TrainConfig()
    p.add_argument("--scenario", default="default", help="scenario name or TOML path")
    p.add_argument("--steps", type=int, default=d.steps, help="total environment steps")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--resume", action="store_true", help="continue from the newest checkpoint")
    p.add_argument(
        "--algo",
        choices=ALGOS,
        default=d.algo,
        help="residual-sac: a residual over the supervisor; sac, sac-her, ddpg-her: from "
        "scratch, the policy drives the arm itself (adaptarm/Direct-v0, DirectGoal-v0)",
    )
    p.add_argument(
        "--disturbances",
        default="nominal",
        help=f"comma-separated, drawn per episode; from {', '.join(DISTURBANCE_NAMES)}",
    )
    p.add_argument("--objects", default=None, help="comma-separated object names to draw from")
    p.add_argument(
        "--episode-time",
        type=float,
        default=None,
        help="[s]; default 25 for the residual, 12 for the from-scratch baselines",
    )
    p.add_argument("--decision-period", type=float, default=0.04, help="[s]")
    p.add_argument("--action-repeat", type=int, default=1, help="decision points per env step")
    p.add_argument(
        "--adapt-grip",
        action="store_true",
        help="train over the supervisor's online grip memory (the policy then runs with it)",
    )
    p.add_argument(
        "--world-episodes",
        type=int,
        default=1,
        help="episodes in a row that keep the drawn disturbance (the memory's world)",
    )
    p.add_argument("--eval-freq", type=int, default=d.eval_freq)
    p.add_argument("--eval-episodes", type=int, default=d.eval_episodes)
    p.add_argument("--checkpoint-freq", type=int, default=d.checkpoint_freq)
    p.add_argument("--learning-starts", type=int, default=d.learning_starts)
    p.add_argument("--freeze-actor-steps", type=int, default=d.freeze_actor_steps)
    p.add_argument("--batch-size", type=int, default=d.batch_size)
    p.add_argument("--train-freq", type=int, default=d.train_freq)
    p.add_argument("--gradient-steps", type=int, default=d.gradient_steps)
    p.add_argument("--gamma", type=float, default=d.gamma, help="discount factor")
    p.add_argument("--log-std-init", type=float, default=d.log_std_init)
    p.add_argument("--net", default=",".join(str(w) for w in d.net_arch), help="e.g. 64,64")
    a = ActionConfig()
    p.add_argument("--max-tcp-offset", type=float, default=a.max_tcp_offset, help="[m]; 0: off")
    p.add_argument("--max-yaw", type=float, default=a.max_yaw, help="[rad]; 0: off")
    p.add_argument("--max-grip-force", type=float, default=a.max_grip_force, help="[N]; 0: off")
    p.add_argument("--max-speed-change", type=float, default=a.max_speed_change, help="0: off")
    return p


def run_from_args(args: argparse.Namespace) -> int:
    """Run the training described by parsed arguments; user errors: stderr line, exit 2."""
    from adaptarm.policies.direct import DirectConfig
    from adaptarm.policies.envs import EnvConfig

    try:
        net = tuple(int(w) for w in str(args.net).split(",") if w)
    except ValueError:
        print(f"adaptarm train: error: --net {args.net!r} is not e.g. 64,64", file=sys.stderr)
        return 2
    try:
        env_kwargs: dict[str, Any] = {
            "scenario": args.scenario,
            "disturbances": tuple(s for s in args.disturbances.split(",") if s),
            "episode_time": (25.0 if args.algo == "residual-sac" else 12.0)
            if args.episode_time is None
            else args.episode_time,
            "decision_period": args.decision_period,
            "action_repeat": args.action_repeat,
        }
        if args.adapt_grip or args.world_episodes != 1:
            if args.algo != "residual-sac":
                raise ConfigError(
                    "--adapt-grip and --world-episodes are options of the residual",
                    field="algo",
                    value=args.algo,
                    allowed="residual-sac",
                )
            env_kwargs["adapt_grip"] = args.adapt_grip
            env_kwargs["world_episodes"] = args.world_episodes
        env_kwargs["action"] = ActionConfig(
            max_tcp_offset=args.max_tcp_offset,
            max_yaw=args.max_yaw,
            max_grip_force=args.max_grip_force,
            max_speed_change=args.max_speed_change,
        )
        if args.objects is not None:
            env_kwargs["objects"] = tuple(s for s in args.objects.split(",") if s)
        env_config: Any
        if args.algo == "residual-sac":
            env_config = EnvConfig(**env_kwargs)
        else:
            # The from-scratch baselines drive the arm themselves (the seed's setting).
            keep = ("scenario", "disturbances", "episode_time", "objects")
            env_config = DirectConfig(**{k: v for k, v in env_kwargs.items() if k in keep})
        cfg = TrainConfig(
            algo=args.algo,
            steps=args.steps,
            seed=args.seed,
            eval_freq=args.eval_freq,
            eval_episodes=args.eval_episodes,
            checkpoint_freq=args.checkpoint_freq,
            learning_starts=args.learning_starts,
            freeze_actor_steps=args.freeze_actor_steps,
            batch_size=args.batch_size,
            train_freq=args.train_freq,
            gradient_steps=args.gradient_steps,
            gamma=args.gamma,
            log_std_init=args.log_std_init,
            net_arch=net,
        )
        train(env_config, cfg, args.out, resume=args.resume)
    except ConfigError as err:
        print(f"adaptarm train: error: {err}", file=sys.stderr)
        return 2
    except AdaptarmError as err:
        print(f"adaptarm train: {type(err).__name__}: {err}", file=sys.stderr)
        return 1
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m adaptarm.policies.train``."""
    args = build_parser().parse_args(argv)
    return run_from_args(args)


if __name__ == "__main__":
    sys.exit(main())
