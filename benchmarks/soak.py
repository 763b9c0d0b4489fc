"""Soak: many episodes in one process; episodes per minute, resident memory, exceptions.

Run: ``.venv/bin/python benchmarks/soak.py [--episodes 500] [--scenario default]
[--perception vision|oracle] [--out runs/bench_soak]``. The issue's target: ≥ 500 episodes with
the cameras on (``--perception vision``, the default), resident memory growth ≤ 5 % from the
end of the first episode to the end of the last, and zero unhandled exceptions. Interrupted,
it continues where it stopped with ``--resume`` (the run's own resume).

Prints JSON: episodes, episodes per minute, RSS [MiB] after the first and the last episode and
its growth, episodes that ended in an error, and exceptions that escaped the run.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from adaptarm.api import run
from adaptarm.benchmarks._timing import machine


def rss_mib() -> float:
    """Resident set size of this process [MiB] (Linux ``/proc``; NaN elsewhere)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--scenario", default="default")
    parser.add_argument("--perception", choices=("vision", "oracle"), default="vision")
    parser.add_argument("--seed", type=int, default=5000)
    parser.add_argument("--out", default="runs/bench_soak")
    parser.add_argument("--resume", action="store_true")
    args = parser.parse_args(argv)
    factory = None
    if args.perception == "oracle":
        from adaptarm.benchmarks.faults import _oracle

        factory = _oracle()
    samples: list[tuple[int, float, float]] = []  # (episode, wall [s], RSS [MiB])
    errors: list[str] = []
    start_rss = rss_mib()
    t0 = time.perf_counter()

    def progress(k: int, record: Any) -> None:
        samples.append((k, time.perf_counter() - t0, rss_mib()))
        if record.error is not None:
            errors.append(f"episode {k}: {record.error}")
        print(f"episode {k}: RSS {samples[-1][2]:.1f} MiB", file=sys.stderr, flush=True)

    unhandled: list[str] = []
    try:
        run(
            args.scenario,
            episodes=args.episodes,
            seed=args.seed,
            out=args.out,
            perception_factory=factory,
            progress=progress,
            resume=args.resume,
        )
    except Exception as err:  # the soak counts what escapes the run
        unhandled.append(f"{type(err).__name__}: {err}")
    wall = time.perf_counter() - t0
    first = samples[0][2] if samples else float("nan")
    last = samples[-1][2] if samples else float("nan")
    played = len(samples)
    # Rate from the end of the first episode on: the first carries the start-up (model
    # compilation, renderer and perception set-up).
    rate = (played - 1) / ((samples[-1][1] - samples[0][1]) / 60.0) if played > 1 else 0.0
    report = {
        "machine": machine(),
        "scenario": args.scenario,
        "perception": args.perception,
        "episodes": played,
        "episodes_per_minute": rate,
        "wall_time_s": wall,
        "rss_mib_at_start": start_rss,
        "rss_mib_after_first_episode": first,
        "rss_mib_at_end": last,
        "rss_growth": (last - first) / first if played else float("nan"),
        "episode_errors": errors,
        "unhandled_exceptions": unhandled,
        "rss_mib_per_episode": [round(s[2], 1) for s in samples],
    }
    print(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
