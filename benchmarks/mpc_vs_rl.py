"""MPC alone against MPC + residual SAC (and from-scratch baselines) on the disturbance suite.

Run: ``.venv/bin/python benchmarks/mpc_vs_rl.py [--quick] [--policy FILE] [--baseline NAME=ZIP]
[--disturbances nominal,heavy,...] [--seeds 5] [--curves RUN_DIR] [--out runs/bench_mpc_vs_rl]``.

Every method plays the same episodes: for each disturbance, each training object alone on the
table and each held-out seed (from :data:`SEED_BASE`, which no training run or test uses), the
environment is reset with that seed and that draw fixed, so the world, the object jitter and the
sensor noise are the same for every method. Methods:

* ``mpc`` — the zero action (the MPC alone, exactly);
* ``mpc+rl`` — the residual policy file (default: the shipped one), with the grip memory
  where the policy was trained over it (as ``--controller mpc+rl`` runs it: the residual with
  online adaptation);
* ``mpc+rl-nomem`` — the same policy with the grip memory off (the residual alone);
* ``mpc+adapt``, ``mpc+rl+adapt`` — the method with the grip memory on;
* ``--baseline NAME=ZIP`` — a from-scratch SB3 model zip (``sac``, ``sac-her`` or
  ``ddpg-her``, trained by ``adaptarm train --algo ...``) acting deterministically on the
  direct-control environment (:mod:`adaptarm.policies.direct`: the policy drives the arm
  itself, the seed's setting), on the same worlds; a zip whose path names ``ddpg`` loads as
  DDPG. These zips are our own training outputs; SB3 zips hold pickled objects, so never pass
  one from elsewhere.

Per method and disturbance: success rate with a Wilson 95 % interval, per-phase success, time
per delivery, placement error (object centre to the release point the supervisor chose, in
the plane), peak contact
force over the crush limit, damaged and dropped objects, safety violations. Prints JSON and a
table, writes ``results.json`` and ``results.md`` into ``--out``; with ``--curves RUN_DIR`` also
the training curves of that run (``curves.png``, ``curves.json``) from its TensorBoard logs.
``--quick`` plays one seed of three disturbances (a smoke test, a few minutes).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from adaptarm.controller.supervisor import Phase
from adaptarm.policies.direct import DirectConfig, DirectEnv, DirectGoalEnv
from adaptarm.policies.disturbances import DISTURBANCE_NAMES
from adaptarm.policies.envs import TRAINING_OBJECTS, EnvConfig, ResidualEnv

#: Seeds from here on are used by no test and no training run.
SEED_BASE = 50_000


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % for z = 1.96)."""
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def _actor(method: str, spec: str | None) -> Any:
    """act(env) -> action for a method over the supervisor."""
    if method == "mpc":
        return lambda env: np.zeros(6, np.float32)
    if method == "mpc+rl":
        from adaptarm.policies.residual import load_default_policy, load_policy

        policy = load_policy(spec) if spec else load_default_policy()

        def act(env: Any) -> Any:
            return policy.action_at(env._point).astype(np.float32)

        act.reset = policy.reset  # type: ignore[attr-defined]
        act.policy = policy  # type: ignore[attr-defined]
        return act
    raise ValueError(f"unknown method {method!r}")


def _baseline(spec: str, config: DirectConfig) -> tuple[Any, DirectEnv]:
    """(SB3 model, its direct environment) of a from-scratch baseline zip (SAC or DDPG).

    The algorithm and the replay buffer are read from the zip's own record of its classes
    (DDPG's policies are TD3's; a HER model needs the goal-conditioned environment to load).
    """
    import zipfile

    from stable_baselines3 import DDPG, SAC

    with zipfile.ZipFile(spec) as z:
        data = json.loads(z.read("data"))
    module = str(data["policy_class"].get("__module__", ""))
    goal = "HerReplayBuffer" in json.dumps(data.get("replay_buffer_class", ""))
    cls = DDPG if ".td3." in module else SAC
    env = (DirectGoalEnv if goal else DirectEnv)(config)
    return cls.load(spec, env=env, device="cpu"), env


def _record(
    method: str,
    env: Any,
    episode: tuple[str, str, int],
    info: dict[str, Any],
    wall: float,
    steps: int,
    *,
    phases: dict[str, list[int]],
    place_xy: Any,
    violations: int,
    **extra: Any,
) -> dict[str, Any]:
    """Grade one played episode from the world's truth, print its line, return its record.

    ``place_xy`` is the release point the placement error is measured from (None: the
    bin's centre).
    """
    name, obj, seed = episode
    truth = env.world.truth()[0]
    spec_obj = env.world.active_scenario.objects[0]
    bin_spec = next(b for b in env.base.bins if spec_obj.material in b.accepts)
    ref = np.asarray(bin_spec.position if place_xy is None else place_xy)
    record = {
        "disturbance": name,
        "object": obj,
        "seed": seed,
        "success": bool(info["is_success"]),
        "sim_time": float(env.world.time),
        "wall_time": wall,
        "steps": steps,
        "phases": phases,
        "placement_error": float(np.linalg.norm(truth.position[:2] - ref))
        if truth.bin == bin_spec.name
        else None,
        "peak_force_ratio": float(truth.peak_force / spec_obj.crush_limit(env.world.catalog)),
        "damaged": bool(truth.damaged),
        "dropped": bool(truth.dropped),
        "safety_violations": violations,
        "error": info.get("error"),
        **extra,
    }
    print(
        f"  {method:10s} {name:12s} {obj:15s} seed {seed}: "
        f"{'ok ' if info['is_success'] else 'FAIL'} {env.world.time:5.1f} s sim, "
        f"{wall:5.1f} s wall",
        flush=True,
    )
    return record


def play_direct(
    method: str, spec: str, config: DirectConfig, episodes: list[tuple[str, str, int]]
) -> list[dict[str, Any]]:
    """Play ``episodes`` with a from-scratch baseline that drives the arm itself.

    The direct environment draws the same worlds for the same seeds and options as the
    residual one. Phases are graded from ground truth: a grasp is attempted when the hand
    first closes and succeeds when the object is held; the transport succeeds when the
    object ends in its bin; the delivery when it is also undamaged.
    """
    model, env = _baseline(spec, config)
    records = []
    try:
        for name, obj, seed in episodes:
            obs, _ = env.reset(seed=seed, options={"disturbance": name, "objects": (obj,)})
            wall0 = time.perf_counter()
            steps = 0
            closed = held = False
            while True:
                action, _ = model.predict(obs, deterministic=True)
                obs, _, term, trunc, info = env.step(action)
                steps += 1
                closed = closed or env._closed
                held = held or bool(env.world.truth()[0].held)
                if term or trunc:
                    break
            spec_obj = env.world.active_scenario.objects[0]
            bin_spec = next(b for b in env.base.bins if spec_obj.material in b.accepts)
            in_bin = env.world.truth()[0].bin == bin_spec.name
            records.append(
                _record(
                    method,
                    env,
                    (name, obj, seed),
                    info,
                    time.perf_counter() - wall0,
                    steps,
                    phases={
                        "grasp": [int(closed), int(held)],
                        "transport": [int(held), int(held and in_bin)],
                        "delivery": [int(held and in_bin), int(info["is_success"])],
                    },
                    place_xy=None,
                    violations=int(env.safety.report.total),
                )
            )
    finally:
        env.close()
    return records


def method_config(method: str, act: Any, config: EnvConfig) -> EnvConfig:
    """The environment a method plays in: a policy's own action scaling, and the memory."""
    if method.endswith("+adapt"):
        config = dataclasses.replace(config, adapt_grip=True)
    policy = getattr(act, "policy", None)
    if policy is not None:
        config = policy.env_config(config)
    if method.endswith("-nomem"):
        config = dataclasses.replace(config, adapt_grip=False)
    return config


def play(method: str, spec: str | None, config: EnvConfig, episodes: list[tuple[str, str, int]]):
    """Play ``episodes`` (disturbance, object, seed) with one method; one record each.

    A method named ``...+adapt`` runs with the supervisor's online grip adaptation, and so
    does ``mpc+rl`` with a policy trained over it (as ``--controller mpc+rl`` runs it): the
    environment keeps the memory from episode to episode and forgets it where the
    disturbance changes (each disturbance is a world the robot works in for its episodes).
    A policy plays with the action scaling it was trained with (:meth:`ResidualPolicy.env_config
    <adaptarm.policies.residual.ResidualPolicy.env_config>`).
    """
    act = _actor(method.removesuffix("+adapt").removesuffix("-nomem"), spec)
    env = ResidualEnv(method_config(method, act, config))
    records = []
    try:
        for name, obj, seed in episodes:
            env.reset(seed=seed, options={"disturbance": name, "objects": (obj,)})
            if hasattr(act, "reset"):
                act.reset()
            before = {
                p: (env.supervisor.stats[p].attempts, env.supervisor.stats[p].successes)
                for p in Phase
            }
            wall0 = time.perf_counter()
            steps = 0
            while True:
                _, _, term, trunc, info = env.step(act(env))
                steps += 1
                if term or trunc:
                    break
            stats = env.supervisor.stats
            records.append(
                _record(
                    method,
                    env,
                    (name, obj, seed),
                    info,
                    time.perf_counter() - wall0,
                    steps,
                    phases={
                        p.value: [
                            stats[p].attempts - before[p][0],
                            stats[p].successes - before[p][1],
                        ]
                        for p in (Phase.GRASP, Phase.TRANSPORT, Phase.DELIVERY)
                    },
                    # where the object lies against the release point the supervisor chose
                    place_xy=env.supervisor._last_place[:2, 3],
                    violations=int(env.supervisor.safety.report.total),
                    grip_memory=env.supervisor.grip_memory.snapshot(),
                )
            )
    finally:
        env.close()
    return records


def summarise(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Aggregate episode records of one method and disturbance."""
    n = len(records)
    k = sum(r["success"] for r in records)
    lo, hi = wilson(k, n)
    phases = {}
    for p in ("grasp", "transport", "delivery"):
        att = sum(r["phases"][p][0] for r in records)
        suc = sum(r["phases"][p][1] for r in records)
        phases[p] = suc / att if att else math.nan
    ok = [r for r in records if r["success"]]
    placement = [r["placement_error"] for r in records if r["placement_error"] is not None]
    return {
        "episodes": n,
        "success_rate": k / n if n else math.nan,
        "ci95": [lo, hi],
        "phases": phases,
        "time_per_delivery_s": float(np.mean([r["sim_time"] for r in ok])) if ok else math.nan,
        "placement_error_m": float(np.mean(placement)) if placement else math.nan,
        "peak_force_over_crush": max((r["peak_force_ratio"] for r in records), default=math.nan),
        "damaged": sum(r["damaged"] for r in records),
        "dropped": sum(r["dropped"] for r in records),
        "safety_violations": sum(r["safety_violations"] for r in records),
        "steps_per_s": sum(r["steps"] for r in records)
        / max(sum(r["wall_time"] for r in records), 1e-9),
    }


def table(results: dict[str, dict[str, Any]]) -> str:
    """A markdown table of the summaries, one row per method and disturbance."""
    head = (
        "| disturbance | method | success | 95 % CI | grasp | transport | delivery "
        "| time/delivery [s] | placement [mm] | peak F/crush | damaged | dropped | violations |"
    )
    lines = [head, "|" + "---|" * 13]
    for name, methods in results.items():
        for method, s in methods.items():
            ph = s["phases"]
            lines.append(
                f"| {name} | {method} | {s['success_rate']:.2f} | "
                f"[{s['ci95'][0]:.2f}, {s['ci95'][1]:.2f}] | {ph['grasp']:.2f} | "
                f"{ph['transport']:.2f} | {ph['delivery']:.2f} | "
                f"{s['time_per_delivery_s']:.1f} | {1e3 * s['placement_error_m']:.0f} | "
                f"{s['peak_force_over_crush']:.2f} | {s['damaged']} | {s['dropped']} | "
                f"{s['safety_violations']} |"
            )
    return "\n".join(lines)


def curves(run_dir: Path, out: Path) -> dict[str, Any]:
    """Training curves of a run from its TensorBoard logs: ``curves.json`` and ``curves.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    series: dict[str, list[list[float]]] = {}
    for f in sorted(run_dir.glob("tb/*/events.out.tfevents.*")):
        ea = EventAccumulator(str(f))
        ea.Reload()
        for tag in ea.Tags()["scalars"]:
            series.setdefault(tag, []).extend([[e.step, e.value] for e in ea.Scalars(tag)])
    for v in series.values():
        v.sort()
    wanted = [
        ("rollout/ep_rew_mean", "episode reward (moving mean of 100)"),
        ("rollout/success_rate", "success rate (moving mean of 100)"),
        ("eval/mean_reward", "evaluation reward"),
        ("train/actor_loss", "actor loss"),
        ("train/critic_loss", "critic loss"),
        ("train/ent_coef", "entropy coefficient"),
        ("train/q_value", "Q-value of the policy's actions"),
        ("episode/delivered", "objects delivered per episode"),
    ]
    fig, axes = plt.subplots(2, 4, figsize=(17, 7))
    for ax, (tag, title) in zip(axes.flat, wanted, strict=True):
        data = np.asarray(series.get(tag, []))
        if len(data):
            ax.plot(data[:, 0], data[:, 1])
        ax.set_title(title)
        ax.set_xlabel("environment steps")
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    fig.savefig(out / "curves.png", dpi=90)
    (out / "curves.json").write_text(json.dumps(series))
    return series


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    """The benchmark's options (shared with ``adaptarm bench``)."""
    parser = parser or argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="1 seed, 3 disturbances")
    parser.add_argument("--seeds", type=int, default=5, help="held-out seeds per object")
    parser.add_argument("--disturbances", default=",".join(DISTURBANCE_NAMES))
    parser.add_argument("--objects", default=",".join(TRAINING_OBJECTS))
    parser.add_argument("--policy", default=None, help="residual policy file (default: shipped)")
    parser.add_argument("--no-rl", action="store_true", help="MPC alone only")
    parser.add_argument(
        "--adapt", action="store_true", help="also each method with online grip adaptation"
    )
    parser.add_argument(
        "--methods",
        default=None,
        help="comma-separated subset of mpc, mpc+rl, mpc+rl-nomem, mpc+adapt, mpc+rl+adapt, "
        "or '' for the --baseline models alone (overrides --no-rl and --adapt)",
    )
    parser.add_argument("--baseline", action="append", default=[], help="NAME=ZIP (SB3 model)")
    parser.add_argument("--curves", default=None, help="a training run folder to plot")
    parser.add_argument("--out", default="runs/bench_mpc_vs_rl")
    return parser


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Parse ``argv`` and run the benchmark."""
    parser = build_parser()
    return run(parser.parse_args(argv), parser)


def run(args: argparse.Namespace, parser: argparse.ArgumentParser) -> dict[str, Any]:
    """Play every method on the same episodes; print and write the results."""
    names = args.disturbances.split(",")
    seeds = args.seeds
    if args.quick:
        names, seeds = ["nominal", "heavy", "slippery"], 1
    objects = args.objects.split(",")
    # Per disturbance, the objects take turns (a mixed stream, as on a real line).
    episodes = [
        (n, o, SEED_BASE + 100 * i + s)
        for n in names
        for s in range(seeds)
        for i, o in enumerate(objects)
    ]
    config = EnvConfig(objects=tuple(objects), disturbances=tuple(names), episode_time=20.0)
    methods: list[tuple[str, str | None]] = [("mpc", None)]
    if not args.no_rl:
        methods.append(("mpc+rl", args.policy))
    if args.adapt:
        methods += [(f"{m}+adapt", spec) for m, spec in methods]
    if args.methods is not None:
        known = {
            "mpc": None,
            "mpc+rl": args.policy,
            "mpc+rl-nomem": args.policy,
            "mpc+adapt": None,
            "mpc+rl+adapt": args.policy,
        }
        wanted = [m for m in args.methods.split(",") if m]  # "": the baselines alone
        unknown = [m for m in wanted if m not in known]
        if unknown:
            parser.error(f"unknown method(s) {', '.join(unknown)}; from {', '.join(known)}")
        methods = [(m, known[m]) for m in wanted]
    records = {m: play(m, spec, config, episodes) for m, spec in methods}
    direct = DirectConfig(objects=tuple(objects), disturbances=tuple(names))
    for b in args.baseline:
        name, _, path = b.partition("=")
        if not path or not Path(path).is_file():
            parser.error(f"--baseline {b!r}: expected NAME=ZIP with an existing SB3 zip")
        methods.append((name, path))
        records[name] = play_direct(name, path, direct, episodes)
    results: dict[str, dict[str, Any]] = {}
    for n in names:
        results[n] = {
            m: summarise([r for r in recs if r["disturbance"] == n]) for m, recs in records.items()
        }
    results["suite (all but nominal)"] = {
        m: summarise([r for r in recs if r["disturbance"] != "nominal"])
        for m, recs in records.items()
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    payload = {"config": {"episodes": episodes, "methods": methods}, "results": results}
    (out / "results.json").write_text(json.dumps(payload, indent=1))
    (out / "episodes.json").write_text(json.dumps(records, indent=1))
    md = table(results)
    (out / "results.md").write_text(md + "\n")
    if args.curves:
        curves(Path(args.curves), out)
    print(json.dumps(results, indent=1))
    print(md)
    return payload


if __name__ == "__main__":
    main()
