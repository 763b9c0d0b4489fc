"""The ``adaptarm`` command line.

User mistakes (an unknown scenario, a bad file, a bad argument) print one line on stderr and exit
with status 2; no traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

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


def _cmd_run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from adaptarm.api import run
    from adaptarm.sim.scenario import load_scenario

    scenario = load_scenario(args.scenario)  # a bad name or file fails here, before any output
    out = Path(args.out)
    bar = tqdm(total=args.episodes, unit="episode", desc=f"{args.scenario} ({args.controller})")

    def progress(k: int, record: object) -> None:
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
        )
    finally:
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
            f"{m['reaction_latency_ms']['p50']:.0f} / {m['reaction_latency_ms']['p99']:.0f}",
        ),
        ("real-time factor", f"{m['real_time_factor']:.2f}"),
    ]
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        print(f"  {key:<{width}}  {value}")
    print(f"report: {out / 'report.html'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The parser of every sub-command (also used to document the CLI)."""
    parser = _Parser(prog="adaptarm", description="A simulated autonomous, adaptive robot arm.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser("scenarios", help="list the built-in scenarios")
    p.set_defaults(func=_cmd_scenarios)
    p = sub.add_parser("run", help="closed-loop episodes of a scenario; writes a report")
    p.add_argument("--scenario", default="default", help="built-in name or path to a .toml file")
    p.add_argument("--episodes", type=_positive_int, default=1, help="number of episodes")
    p.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    p.add_argument("--controller", choices=("mpc", "mpc+rl"), default="mpc")
    p.add_argument("--out", default="runs/latest", help="output folder")
    p.add_argument("--video", default=None, help="write an mp4 of the overhead camera here")
    p.add_argument("--viewer", action="store_true", help="open MuJoCo's viewer (needs a display)")
    p.set_defaults(func=_cmd_run)
    p = sub.add_parser("demo", help="scripted tour of the arm in a scenario; writes pictures")
    p.add_argument("--scenario", default="default", help="built-in name or path to a .toml file")
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument("--out", default="runs/demo", help="output folder")
    p.set_defaults(func=_cmd_demo)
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
