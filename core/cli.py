"""The ``adaptarm`` command line.

User mistakes (an unknown scenario, a bad file, a bad argument) print one line on stderr and exit
with status 2; no traceback.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from adaptarm.errors import AdaptarmError, ConfigError

EXIT_USER_ERROR = 2


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is not ≥ 1")
    return value


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not 0 <= value < 2**31:
        raise argparse.ArgumentTypeError(f"{value} is not in 0…2147483647")
    return value


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line and exit 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        print(f"adaptarm: error: {message}", file=sys.stderr)
        raise SystemExit(EXIT_USER_ERROR)


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from adaptarm.sim.scenario import list_scenarios, load_scenario

    for name in list_scenarios():
        scenario = load_scenario(name)
        print(f"{name:12s} {len(scenario.objects):2d} objects  {scenario.description}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from adaptarm.controller.demo import run_demo
    from adaptarm.sim.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    out = Path(args.out)
    print(f"adaptarm demo: scripted tour on scenario {scenario.name!r} (seed {args.seed})")
    result = run_demo(scenario, out, seed=args.seed)
    print(
        f"  simulated {result.sim_time:.2f} s in {result.wall_time:.2f} s wall "
        f"(real-time factor {result.real_time_factor:.1f})\n"
        f"  max joint tracking error {result.max_tracking_error * 1e3:.2f} mrad, "
        f"peak speed {100 * result.max_speed_ratio:.0f} % of q̇max, "
        f"peak torque {100 * result.max_torque_ratio:.0f} % of τmax, "
        f"{result.torque_saturations} torque saturations"
    )
    print(f"  pictures: {', '.join(result.images)}")
    print(f"  summary:  {out / 'demo.json'}")
    return 0


def _resume_settings(args: argparse.Namespace) -> None:
    """Fill the settings not given on the command line from the run folder being resumed."""
    import tomllib

    folder = Path(args.resume)
    config = folder / "config.toml"
    if args.out is not None and Path(args.out) != folder:
        raise ConfigError(
            f"--out {args.out} differs from --resume {folder}",
            field="--out",
            value=args.out,
            allowed="no --out with --resume (the run continues in its own folder)",
        )
    if not config.is_file():
        raise ConfigError(
            f"nothing to resume in {folder}: no config.toml",
            field="--resume",
            value=str(folder),
            allowed="the output folder of an earlier `adaptarm run`",
        )
    try:
        stored = tomllib.loads(config.read_text(encoding="utf-8")).get("run", {})
    except (OSError, ValueError) as err:
        raise ConfigError(
            f"cannot read {config}: {err}",
            field="--resume",
            value=str(config),
            allowed="a config.toml written by adaptarm",
        ) from err
    args.out = str(folder)
    if args.scenario is None:
        args.scenario = str(folder / "scenario.toml")
    if args.seed is None:
        args.seed = stored.get("seed", 0)
    if args.controller is None:
        args.controller = stored.get("controller", "mpc")
    if args.episodes is None:
        args.episodes = stored.get("episodes", 1)
    if not args.adapt_grip:
        args.adapt_grip = bool(stored.get("supervisor", {}).get("adapt_grip", False))


def _cmd_run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from adaptarm.api import run
    from adaptarm.sim.scenario import load_scenario

    if args.resume is not None:
        _resume_settings(args)
    args.scenario = "default" if args.scenario is None else args.scenario
    args.seed = 0 if args.seed is None else args.seed
    args.controller = "mpc" if args.controller is None else args.controller
    args.episodes = 1 if args.episodes is None else args.episodes
    args.out = "runs/latest" if args.out is None else args.out
    scenario = load_scenario(args.scenario)  # a bad name or file fails here, before any output
    out = Path(args.out)
    # The bar starts with the first finished episode: an invalid setting (found by run() before
    # it plays anything) stays one line on stderr.
    bars: list[Any] = []
    t_start = time.time()  # tqdm's clock: the rate counts the first episode's time too

    def progress(k: int, record: object) -> None:
        if not bars:
            desc = f"{args.scenario} ({args.controller})"
            bar = tqdm(total=args.episodes, initial=k, unit="episode", desc=desc, smoothing=0)
            bar.start_t = t_start  # mean rate over the whole run, from its start
            bars.append(bar)
        bar = bars[0]
        bar.update(1)
        bar.set_postfix(
            delivered=f"{getattr(record, 'delivered', 0)}/{getattr(record, 'objects', 0)}"
        )

    try:
        result = run(
            scenario,
            episodes=args.episodes,
            seed=args.seed,
            controller=args.controller,
            out=out,
            video=args.video,
            viewer=args.viewer,
            progress=progress,
            resume=args.resume is not None,
            supervisor_config={"adapt_grip": True} if args.adapt_grip else None,
            learn_online=args.learn_online,
        )
    finally:
        for bar in bars:
            bar.close()
    m = result.to_dict()
    rows = [
        ("episodes", m["episodes"]),
        ("success rate", f"{m['success_rate']:.3f}"),
        ("delivered to the right bin", f"{m['delivered_rate']:.3f}"),
        *(
            (f"{name} success", f"{p['successes']}/{p['attempts']}")
            for name, p in m["phases"].items()
        ),
        (
            "reports (correct/all)",
            f"{sum(r['correct'] for r in m['infeasible'])}/{len(m['infeasible'])}",
        ),
        ("damaged / dropped", f"{m['damaged_objects']} / {m['dropped_objects']}"),
        ("safety violations", m["safety_violations"]),
        (
            "reaction latency p50 / p99 [ms]",
            f"{m['reaction_latency_ms']['p50']:.0f} / {m['reaction_latency_ms']['p99']:.0f}"
            if m["reaction_latency_ms"]["p50"] is not None
            and math.isfinite(m["reaction_latency_ms"]["p50"])
            else "none graded (no target moved)",
        ),
        ("real-time factor", f"{m['real_time_factor']:.2f}"),
    ]
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        print(f"  {key:<{width}}  {value}")
    print(f"report: {out / 'report.html'}")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from adaptarm.benchmarks.mpc_vs_rl import run

    run(args, args.parser)
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from adaptarm.policies.train import run_from_args

    return run_from_args(args)


def build_parser() -> argparse.ArgumentParser:
    """The parser of every sub-command (also used to document the CLI)."""
    parser = _Parser(prog="adaptarm", description="A simulated autonomous, adaptive robot arm.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser("scenarios", help="list the built-in scenarios")
    p.set_defaults(func=_cmd_scenarios)
    p = sub.add_parser("run", help="closed-loop episodes of a scenario; writes a report")
    # Defaults are filled in by _cmd_run: with --resume they come from the run being continued.
    p.add_argument(
        "--scenario", default=None, help="built-in name or path to a .toml file (default: default)"
    )
    p.add_argument(
        "--episodes", type=_positive_int, default=None, help="number of episodes (default: 1)"
    )
    p.add_argument(
        "--seed", type=_seed, default=None, help="seed of the first episode (default: 0)"
    )
    p.add_argument("--controller", choices=("mpc", "mpc+rl"), default=None)
    p.add_argument("--out", default=None, help="output folder (default: runs/latest)")
    p.add_argument(
        "--resume",
        metavar="DIR",
        default=None,
        help="continue the interrupted run in DIR (its settings; recorded episodes are kept)",
    )
    p.add_argument(
        "--adapt-grip",
        action="store_true",
        help="learn each material's mass and friction online, across episodes",
    )
    p.add_argument(
        "--learn-online",
        action="store_true",
        help="keep training the residual on the run's episodes (mpc+rl; writes online_policy.pt)",
    )
    p.add_argument("--video", default=None, help="write an mp4 of the overhead camera here")
    p.add_argument("--viewer", action="store_true", help="open MuJoCo's viewer (needs a display)")
    p.set_defaults(func=_cmd_run)
    p = sub.add_parser("demo", help="scripted tour of the arm in a scenario; writes pictures")
    p.add_argument("--scenario", default="default", help="built-in name or path to a .toml file")
    p.add_argument("--seed", type=_seed, default=0, help="random seed")
    p.add_argument("--out", default="runs/demo", help="output folder")
    p.set_defaults(func=_cmd_demo)
    from adaptarm.policies.train import build_parser as build_train_parser

    p = sub.add_parser("train", help="train the residual SAC policy (TensorBoard, checkpoints)")
    build_train_parser(p)
    p.set_defaults(func=_cmd_train)
    from adaptarm.benchmarks.mpc_vs_rl import build_parser as build_bench_parser

    p = sub.add_parser("bench", help="MPC alone against MPC + residual (and adaptation)")
    build_bench_parser(p)
    p.set_defaults(func=_cmd_bench, parser=p)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``adaptarm`` command."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except ConfigError as err:
        print(f"adaptarm: error: {err}", file=sys.stderr)
        return EXIT_USER_ERROR
    except AdaptarmError as err:
        print(f"adaptarm: {type(err).__name__}: {err}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
