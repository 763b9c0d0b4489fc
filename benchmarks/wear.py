"""Wear part-way through a run: success per episode before and after the arm wears, plotted.

Run: ``.venv/bin/python benchmarks/wear.py [--episodes 10] [--scenario worn-arm]
[--methods adaptive,fixed] [--out runs/bench_wear]``. The ``worn-arm`` scenario is ``default``
on an arm whose joints get 3× friction and damping and 0.8× actuator gain from episode 5 on
(``disturbances.wear_onset_episode``). The controllers play the same seeded episodes:

* ``adaptive``: the inner loop compensates the actuator gains and the joint friction it fits
  from the measured torques (:class:`~adaptarm.controller.adaptation.ActuatorGainEstimator`,
  :class:`~adaptarm.controller.adaptation.JointFrictionEstimator`; the default);
* ``gains-only``: the gains compensated, the friction estimated only (the controller of
  session 5);
* ``fixed``: both estimated, neither compensated (``SupervisorConfig.adapt_gains`` and
  ``adapt_friction`` False);
* ``rl``: ``adaptive`` with the shipped residual (``--controller mpc+rl``);
* ``rl-online``: ``rl`` whose residual keeps training on the run's episodes
  (``--learn-online``, :class:`~adaptarm.policies.online.OnlineResidual`).

Prints JSON and a table (per method: success before and after the onset, the episodes from the
onset until an episode delivers every object again, time per episode), and writes
``wear.json`` and ``wear.png`` (delivered fraction per episode, the onset marked) under
``--out``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from adaptarm.api import run
from adaptarm.benchmarks._timing import machine, print_report
from adaptarm.errors import ConfigError
from adaptarm.sim.scenario import load_scenario

#: Seeds from here on are not used by any test.
SEED_BASE = 7000
_ADAPTIVE = {"adapt_gains": True, "adapt_friction": True}
#: method → the settings of ``adaptarm.run`` it changes.
METHODS: dict[str, dict[str, Any]] = {
    "adaptive": {"supervisor_config": _ADAPTIVE},
    "gains-only": {"supervisor_config": {"adapt_gains": True, "adapt_friction": False}},
    "fixed": {"supervisor_config": {"adapt_gains": False, "adapt_friction": False}},
    "rl": {"supervisor_config": _ADAPTIVE, "controller": "mpc+rl"},
    "rl-online": {"supervisor_config": _ADAPTIVE, "controller": "mpc+rl", "learn_online": True},
}


def recovery(delivered: list[float], onset: int) -> int | None:
    """Episodes from ``onset`` until one delivers everything again (0: the onset episode did)."""
    for k in range(onset, len(delivered)):
        if delivered[k] >= 1.0:
            return k - onset
    return None


def plot(series: dict[str, list[float]], onset: int, path: Path) -> None:
    """Delivered fraction per episode and method, the onset marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.2))
    for (name, ys), marker in zip(series.items(), "os^v", strict=False):
        ax.plot(range(len(ys)), ys, marker=marker, label=name)
    ax.axvline(onset - 0.5, color="0.4", linestyle="--", label="wear onset")
    ax.set_xlabel("episode")
    ax.set_ylabel("objects delivered (fraction)")
    ax.set_ylim(-0.05, 1.05)
    ax.legend(loc="lower left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--scenario", default="worn-arm")
    parser.add_argument("--methods", default="adaptive,gains-only,fixed")
    parser.add_argument("--out", default="runs/bench_wear")
    args = parser.parse_args(argv)
    try:
        scenario = load_scenario(args.scenario)
    except ConfigError as err:
        parser.error(str(err))  # one line and exit 2, as the CLI does
    onset = scenario.disturbances.wear_onset_episode
    methods = args.methods.split(",")
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        parser.error(f"unknown method(s) {unknown}; choose from {', '.join(METHODS)}")
    series: dict[str, list[float]] = {}
    results: dict[str, Any] = {}
    rows: list[list[object]] = [
        ["method", "before onset", "after onset", "episodes to recover", "sim s/episode"]
    ]
    for name in methods:
        r = run(
            scenario,
            episodes=args.episodes,
            seed=SEED_BASE,
            out=Path(args.out) / name,
            **METHODS[name],
        )
        detail = r.episodes_detail
        fractions = [e.delivered / e.objects if e.objects else 0.0 for e in detail]
        series[name] = fractions
        before = fractions[:onset]
        after = fractions[onset:]
        back = recovery(fractions, onset)
        results[name] = {
            "delivered": fractions,
            "before_onset": sum(before) / len(before) if before else None,
            "after_onset": sum(after) / len(after) if after else None,
            "episodes_to_recover": back,
            "sim_time": [e.sim_time for e in detail],
            "safety_violations": r.safety_violations,
            "damaged": r.damaged_objects,
            "dropped": r.dropped_objects,
        }
        rows.append(
            [
                name,
                "–" if not before else f"{results[name]['before_onset']:.3f}",
                "–" if not after else f"{results[name]['after_onset']:.3f}",
                "never" if back is None else back,
                f"{sum(e.sim_time for e in detail) / max(len(detail), 1):.1f}",
            ]
        )
    out = {
        "benchmark": "wear",
        "scenario": scenario.name,
        "episodes": args.episodes,
        "onset": onset,
        "seed_base": SEED_BASE,
        "methods": results,
        "machine": machine(),
    }
    print_report(f"Wear from episode {onset} ({scenario.name})", out, rows)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "wear.json").write_text(json.dumps(out, indent=2, default=str))
    plot(series, onset, out_dir / "wear.png")
    return out


if __name__ == "__main__":
    main()
