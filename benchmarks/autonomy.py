"""Autonomy targets: success per scenario over seeded episodes the tests do not use.

Run: ``.venv/bin/python benchmarks/autonomy.py [--episodes 50] [--scenarios default,moving,...]
[--out runs/bench_autonomy] [--first K]`` (``--first`` starts at seed 1000 + K, so that two
processes can share a run: ``--episodes 25`` and ``--episodes 25 --first 25``). Prints JSON
then a table against the issue's targets (MPC alone, no learning): default ≥ 98 % delivered,
moving ≥ 95 %, cluttered ≥ 95 %, dim-light ≥ 90 % delivered or correctly reported, infeasible
100 % of bad objects reported; 0 crushed, 0 safety violations everywhere; real-time factor ≥ 1
with the cameras on.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from adaptarm.api import run
from adaptarm.benchmarks._timing import machine, print_report

#: Seeds from here on are not used by any test.
SEED_BASE = 1000
TARGETS = {
    "default": 0.98,
    "moving": 0.95,
    "cluttered": 0.95,
    "dim-light": 0.90,
    "infeasible": 1.0,
}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--scenarios", default=",".join(TARGETS))
    parser.add_argument("--out", default="runs/bench_autonomy")
    parser.add_argument(
        "--first",
        type=int,
        default=0,
        help="index of the first episode (seed 1000 + first): splits a run over processes",
    )
    args = parser.parse_args(argv)
    results: dict[str, Any] = {}
    rows: list[list[object]] = [
        [
            "scenario",
            "episodes",
            "success",
            "target",
            "delivered",
            "reports ok/all",
            "crushed",
            "dropped",
            "violations",
            "latency p99 [ms]",
            "RTF",
            "pass",
        ]
    ]
    for name in args.scenarios.split(","):
        seed = SEED_BASE + args.first
        r = run(name, episodes=args.episodes, seed=seed, out=Path(args.out) / name)
        m = r.to_dict()
        target = TARGETS.get(name, math.nan)
        ok = (
            m["success_rate"] >= target
            and m["damaged_objects"] == 0
            and m["safety_violations"] == 0
        )
        results[name] = {
            **{k: v for k, v in m.items() if k != "episodes_detail"},
            "target": target,
            "pass": ok,
        }
        correct = sum(x["correct"] for x in m["infeasible"])
        rows.append(
            [
                name,
                m["episodes"],
                f"{m['success_rate']:.3f}",
                f"{target:.2f}",
                f"{m['delivered_rate']:.3f}",
                f"{correct}/{len(m['infeasible'])}",
                m["damaged_objects"],
                m["dropped_objects"],
                m["safety_violations"],
                f"{m['reaction_latency_ms']['p99']:.0f}",
                f"{m['real_time_factor']:.2f}",
                "yes" if ok else "no",
            ]
        )
    out = {
        "benchmark": "autonomy",
        "episodes": args.episodes,
        "seed_base": SEED_BASE,
        "first_seed": SEED_BASE + args.first,
        "scenarios": results,
        "machine": machine(),
    }
    print_report("Autonomy (MPC alone, camera perception)", out, rows)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "autonomy.json").write_text(json.dumps(out, indent=2, default=str))
    return out


if __name__ == "__main__":
    main()
