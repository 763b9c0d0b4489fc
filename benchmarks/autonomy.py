"""Autonomy targets: success per scenario over seeded episodes the tests do not use.

Run: ``.venv/bin/python benchmarks/autonomy.py [--episodes 50] [--scenarios default,moving,...]
[--out runs/bench_autonomy] [--first K]`` (``--first`` starts at seed 1000 + K, so that two
processes can share a run: ``--episodes 25`` and ``--episodes 25 --first 25``; then
``--merge DIR,DIR`` adds up the runs recorded in those ``--out`` folders without playing any
episode, each seed once, from the last folder that has it, so that seeds played again on newer
code replace their old episodes; ``--resume`` continues a killed run in ``--out`` with the same
arguments). Prints JSON then a table against the issue's targets (MPC alone, no learning):
default ≥ 98 % delivered, moving ≥ 95 %, cluttered ≥ 95 %, dim-light ≥ 90 % delivered or
correctly reported, infeasible 100 % of bad objects reported; 0 crushed, 0 safety violations
everywhere; real-time factor ≥ 1 with the cameras on. Reaction latencies are also given per
stage of the ``target_moved`` event that closed them (``approach``, ``track``, ``descent``:
the cameras saw the change; ``retry``: the object was pushed while the fingers hid it, found
after the failed grasp).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from adaptarm.api import run
from adaptarm.benchmarks._timing import machine, print_report, print_table
from adaptarm.runlog import read_events

#: Seeds from here on are not used by any test.
SEED_BASE = 1000
TARGETS = {
    "default": 0.98,
    "moving": 0.95,
    "cluttered": 0.95,
    "dim-light": 0.90,
    "infeasible": 1.0,
    # Not named by the issue (its "obstacle appears" case): held to the bar of `moving`.
    "blocked": 0.95,
}


def _percentiles(values: list[float]) -> dict[str, float]:
    if not values:
        return {"n": 0, "p50": math.nan, "p99": math.nan}
    arr = np.asarray(values) * 1e3
    return {
        "n": len(values),
        "p50": float(np.percentile(arr, 50)),
        "p99": float(np.percentile(arr, 99)),
    }


def latency_by_stage(
    folders: list[Path], kept: set[tuple[Path, int]] | None = None
) -> dict[str, dict[str, float]]:
    """Graded reaction latencies [ms] per stage, from the runs' event logs.

    The stages of ``target_moved`` (an object moved), and ``obstacle`` (an obstacle appeared:
    to the first look that saw it). ``kept``: only these (folder, episode index) pairs (see
    :func:`kept_episodes`); None keeps every episode.
    """
    stages: dict[str, list[float]] = {}
    for folder in folders:
        path = folder / "events.jsonl"
        if not path.exists():
            continue
        for e in read_events(path):
            if kept is not None and (folder, e.get("episode")) not in kept:
                continue
            graded = e.get("reaction_latency_graded")
            if graded is None:
                continue
            if e.get("event") == "target_moved":
                stages.setdefault(str(e.get("stage") or "track"), []).append(float(graded))
            elif e.get("event") == "obstacle_seen":
                stages.setdefault("obstacle", []).append(float(graded))
    return {k: _percentiles(v) for k, v in sorted(stages.items())}


def kept_episodes(folders: list[Path]) -> tuple[list[tuple[Path, dict[str, Any]]], list[int]]:
    """The episode lines of several runs, each seed once: from the last folder that has it.

    So a seed played again on newer code (a later folder) replaces its earlier episode.
    Returns the kept (folder, line) pairs in seed order and the seeds that were replaced.
    """
    by_seed: dict[int, tuple[Path, dict[str, Any]]] = {}
    replaced: set[int] = set()
    for folder in folders:
        with open(folder / "episodes.jsonl", encoding="utf-8") as handle:
            for text in handle:
                if not text.strip():
                    continue
                line = json.loads(text)
                seed = int(line["record"]["seed"])
                if seed in by_seed:
                    replaced.add(seed)
                by_seed[seed] = (folder, line)
    return [by_seed[k] for k in sorted(by_seed)], sorted(replaced)


def merged(
    folders: list[Path],
    kept: tuple[list[tuple[Path, dict[str, Any]]], list[int]] | None = None,
) -> dict[str, Any]:
    """The metrics of several runs of one scenario, added up from their ``episodes.jsonl``.

    The same sums as the run's own metrics: success = (delivered + correct reports) / objects,
    real-time factor = simulated / wall time over all episodes. A seed in more than one
    folder counts once, from the last of them (:func:`kept_episodes`, or ``kept``, its result
    for ``folders`` when the caller has it already); ``replaced_seeds`` lists those.
    """
    pairs, replaced = kept if kept is not None else kept_episodes(folders)
    lines = [line for _, line in pairs]
    records = [line["record"] for line in lines]
    objects = sum(r["objects"] for r in records)
    sim = sum(r["sim_time"] for r in records)
    wall = sum(r["wall_time"] for r in records)
    latencies = [float(x) for line in lines for x in line.get("latencies", [])]
    return {
        "episodes": len(records),
        "seeds": sorted(r["seed"] for r in records),
        "success_rate": sum(r["delivered"] + r["correct_reports"] for r in records) / objects,
        "delivered_rate": sum(r["delivered"] for r in records) / objects,
        "infeasible": [x for line in lines for x in line.get("infeasible", [])],
        "damaged_objects": sum(r["damaged"] for r in records),
        "dropped_objects": sum(r["dropped"] for r in records),
        "safety_violations": sum(r["safety_violations"] for r in records),
        "errors": [r["error"] for r in records if r.get("error")],
        "reaction_latency_ms": {k: v for k, v in _percentiles(latencies).items() if k != "n"},
        "reactions": len(latencies),
        "real_time_factor": sim / wall if wall > 0 else math.nan,
        "wall_time_s": wall,
        "replaced_seeds": replaced,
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
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue each scenario's run in --out where it stopped (same --episodes, --first)",
    )
    parser.add_argument(
        "--merge",
        default=None,
        help="comma-separated --out folders of earlier runs to add up (nothing is played)",
    )
    args = parser.parse_args(argv)
    merge = [Path(x) for x in args.merge.split(",")] if args.merge else None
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
            "latency p50/p99 [ms]",
            "RTF",
            "pass",
        ]
    ]
    for name in args.scenarios.split(","):
        kept: set[tuple[Path, int]] | None = None
        if merge is not None:
            folders = [folder / Path(name).stem for folder in merge]
            episodes = kept_episodes(folders)  # read once, for the sums and the latencies
            m = merged(folders, episodes)
            kept = {(folder, int(line["record"]["episode"])) for folder, line in episodes[0]}
        else:
            seed = SEED_BASE + args.first
            folders = [Path(args.out) / Path(name).stem]  # a built-in name, or a file
            again = args.resume and (folders[0] / "config.toml").is_file()
            m = run(name, episodes=args.episodes, seed=seed, out=folders[0], resume=again).to_dict()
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
            "latency_by_stage_ms": latency_by_stage(folders, kept),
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
                f"{m['reaction_latency_ms']['p50']:.0f}/{m['reaction_latency_ms']['p99']:.0f}",
                f"{m['real_time_factor']:.2f}",
                "yes" if ok else "no",
            ]
        )
    stage_rows: list[list[object]] = [["scenario", "stage", "reactions", "p50 [ms]", "p99 [ms]"]]
    for name, res in results.items():
        for stage, pct in res["latency_by_stage_ms"].items():
            stage_rows.append([name, stage, pct["n"], f"{pct['p50']:.0f}", f"{pct['p99']:.0f}"])
    out = {
        "benchmark": "autonomy",
        "merged_from": None if merge is None else [str(x) for x in merge],
        "episodes": args.episodes if merge is None else None,
        "seed_base": SEED_BASE,
        "first_seed": SEED_BASE + args.first if merge is None else None,
        "scenarios": results,
        "machine": machine(),
    }
    print_report("Autonomy (MPC alone, camera perception)", out, rows)
    if len(stage_rows) > 1:
        print_table("Graded reaction latency by stage", stage_rows)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "autonomy.json").write_text(json.dumps(out, indent=2, default=str))
    return out


if __name__ == "__main__":
    main()
