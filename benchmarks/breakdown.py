"""Where a closed-loop episode's wall time goes: cameras, perception, control, physics, checks.

Run: ``.venv/bin/python benchmarks/breakdown.py [--scenario cluttered] [--seed 1000]
[--out runs/bench_breakdown]``. Plays one episode of ``adaptarm.run`` (cameras on, MPC alone)
with a wall-clock timer around each stage's entry point, then prints JSON and a table: calls,
total seconds, share of the episode's wall time and microseconds per call.

The stages nest (the arm controller's step contains the MPC solve; perception contains its
detector and classifier), so the shares of a stage and of its parts are not to be added; the
table names the parent of each nested stage. ``other`` is the wall time outside the top-level
stages (the supervisor's own logic, planning, IK, logging). One episode is one sample: the
figures are for reading where the time goes, not for a p99 (``benchmarks/sim.py``,
``benchmarks/controller.py`` and ``benchmarks/perception.py`` time the parts alone). Like
``benchmarks/autonomy.py`` it does not pin itself to a core (pinned beside another process,
the classifier's two torch threads share one core and wait on each other): run it alone.
"""

from __future__ import annotations

import argparse
import functools
import time
from collections.abc import Callable
from typing import Any

from adaptarm.api import run
from adaptarm.benchmarks._timing import machine, print_report
from adaptarm.controller.arm import ArmController
from adaptarm.controller.ik import IkSolver
from adaptarm.controller.mpc import TcpMpc
from adaptarm.controller.planner import JointPlanner
from adaptarm.controller.safety import SafetyMonitor
from adaptarm.controller.watchdog import Watchdog
from adaptarm.perception.classifier import Classifier
from adaptarm.perception.obstacles import ObstacleWatch
from adaptarm.perception.pipeline import Perception
from adaptarm.perception.segmentation import Detector
from adaptarm.perception.verify import PlacementVerifier
from adaptarm.sim.world import World

#: (stage, class, method, parent stage or None). Top-level stages do not nest in each other.
STAGES: tuple[tuple[str, type, str, str | None], ...] = (
    ("camera frames (render)", World, "render", None),
    ("perception", Perception, "perceive", None),
    # the placement check runs the detector and the classifier too (on the bins' images)
    ("  detection", Detector, "detect", "perception, placement check"),
    ("  classifier", Classifier, "predict", "perception, placement check"),
    ("placement check", PlacementVerifier, "verify", None),
    ("obstacle watch", ObstacleWatch, "look", None),
    ("arm controller step", ArmController, "step", None),
    ("  MPC solve", TcpMpc, "solve", "arm controller step"),
    ("physics (World.step)", World, "step", None),
    ("safety monitor", SafetyMonitor, "_check", None),
    ("watchdog: sensors", Watchdog, "check_sensors", None),
    ("watchdog: command", Watchdog, "check_command", None),
    ("watchdog: loop", Watchdog, "check_loop", None),
    ("joint planner", JointPlanner, "plan", None),
    ("IK", IkSolver, "solve", None),
)


def _instrument(totals: dict[str, list[float]]) -> Callable[[], None]:
    """Wrap each stage's method with a timer; returns the function that unwraps them."""
    undo: list[tuple[type, str, Any]] = []
    for stage, cls, name, _ in STAGES:
        original = cls.__dict__[name]
        acc = totals.setdefault(stage, [0, 0.0])

        def timed(*args: Any, _f: Any = original, _acc: list[float] = acc, **kw: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return _f(*args, **kw)
            finally:
                _acc[0] += 1
                _acc[1] += time.perf_counter() - t0

        setattr(cls, name, functools.wraps(original)(timed))
        undo.append((cls, name, original))

    def restore() -> None:
        for cls, name, original in undo:
            setattr(cls, name, original)

    return restore


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="cluttered")
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--out", default="runs/bench_breakdown")
    args = parser.parse_args(argv)
    totals: dict[str, list[float]] = {}
    restore = _instrument(totals)
    try:
        t0 = time.perf_counter()
        result = run(args.scenario, episodes=1, seed=args.seed, out=args.out)
        wall = time.perf_counter() - t0
    finally:
        restore()
    episode_wall = float(result.wall_time_s)
    sim = episode_wall * float(result.real_time_factor)
    top = sum(totals[stage][1] for stage, _, _, parent in STAGES if parent is None)
    stages: dict[str, dict[str, Any]] = {
        stage: {
            "calls": int(totals[stage][0]),
            "total_s": totals[stage][1],
            "share": totals[stage][1] / episode_wall,
            "us_per_call": 1e6 * totals[stage][1] / totals[stage][0] if totals[stage][0] else None,
            "within": parent,
        }
        for stage, _, _, parent in STAGES
    }
    stages["other"] = {
        "calls": None,
        "total_s": episode_wall - top,
        "share": (episode_wall - top) / episode_wall,
        "us_per_call": None,
        "within": None,
    }
    report = {
        "benchmark": "breakdown",
        "scenario": args.scenario,
        "seed": args.seed,
        "delivered_rate": result.success_rate,
        "sim_time_s": sim,
        "episode_wall_s": episode_wall,
        "process_wall_s": wall,
        "real_time_factor": result.real_time_factor,
        "stages": stages,
        "machine": machine(),
    }
    rows: list[list[object]] = [["stage", "calls", "total [s]", "share", "µs / call"]]
    for stage, s in stages.items():
        per = "" if s["us_per_call"] is None else f"{s['us_per_call']:.0f}"
        calls = "" if s["calls"] is None else s["calls"]
        rows.append([stage, calls, f"{s['total_s']:.2f}", f"{100 * s['share']:.1f} %", per])
    title = (
        f"Wall time of one `{args.scenario}` episode (seed {args.seed}): {episode_wall:.1f} s "
        f"for {sim:.1f} s simulated, RTF {result.real_time_factor:.2f}"
    )
    print_report(title, report, rows)
    return report


if __name__ == "__main__":
    main()
