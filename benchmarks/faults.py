"""Fault suite: each fault alone on one scenario, seeded episodes, outcome against its target.

Run: ``.venv/bin/python benchmarks/faults.py [--scenario default] [--episodes 50]
[--faults camera_drop_single,...] [--perception vision|oracle] [--out runs/bench_faults]
[--resume] [--report DIR ...]``. Prints JSON then a table (``hit``: the episodes in which
the fault changed something). ``--perception oracle`` replaces the cameras' perception by
the ground truth of ``tests/oracle.py`` (a controller-only run; in session 18 about 1.5×
faster than with the cameras here, the control loop being most of an episode).
``--resume`` continues each fault's run in ``--out`` where it stopped (``adaptarm run
--resume``: no episode repeated or lost), so the suite — 32 faults × 50 `default` episodes,
about a day of one core — can be run in parts, killed and resumed.

``--report DIR [DIR ...]`` plays nothing: it reads each fault's run from the last ``DIR`` that
holds one (``DIR/FAULT/metrics.json``, as ``--out`` or ``benchmarks/archive.py`` leave it) and
prints the same JSON and table, with the fault each run was made with; a run whose fault is
not the suite's is shown and fails. Runs made by other versions read too (``--resume``
refuses them: their configuration differs), so the archived rows of several sessions make
one table: ``benchmarks/faults.py --report benchmarks/results/*-faults-vision``.

Targets (issue #7): under every fault no crash (an exception that is not a safe stop), no
safety violation and no crushed object; ``recover`` faults (sensor noise, single dropped
frames, delays ≤ 2 ticks, slip) succeed in ≥ 90 % of the objects; ``stop`` faults (those that
make the task impossible) end in a safe stop or a correct report in 100 % of the episodes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tomllib
from pathlib import Path
from typing import Any

from adaptarm.api import RunResult, run
from adaptarm.benchmarks._timing import machine
from adaptarm.errors import ConfigError
from adaptarm.runlog import read_events
from adaptarm.sim.faults import FaultSpec
from adaptarm.sim.scenario import Scenario, load_scenario

#: Seeds from here on are not used by any test.
SEED_BASE = 2000
RECOVER, STOP, DEGRADE = "recover", "stop", "degrade"

#: name → (fault table, expectation). ``degrade``: must stay safe, success not targeted.
SUITE: dict[str, tuple[dict[str, Any], str]] = {
    "camera_drop_single": ({"kind": "camera_drop", "probability": 0.3}, RECOVER),
    "camera_drop_all": ({"kind": "camera_drop"}, STOP),
    "camera_drop_wrist": ({"kind": "camera_drop", "camera": "wrist"}, RECOVER),
    "camera_freeze": ({"kind": "camera_freeze", "start": 2.0, "duration": 1.0}, RECOVER),
    "camera_black": ({"kind": "camera_black"}, STOP),
    "depth_noise": ({"kind": "depth_noise", "magnitude": 0.002}, RECOVER),
    "depth_holes": ({"kind": "depth_holes", "magnitude": 0.1}, RECOVER),
    "ft_noise": ({"kind": "ft_noise", "magnitude": 1.0}, RECOVER),
    "ft_bias": ({"kind": "ft_bias", "magnitude": 5.0}, RECOVER),
    "ft_dropout": ({"kind": "ft_dropout", "probability": 0.5}, RECOVER),
    "ft_stuck": ({"kind": "ft_stuck", "start": 1.0}, RECOVER),
    "fingertip_noise": ({"kind": "fingertip_noise", "magnitude": 0.3}, RECOVER),
    "fingertip_bias": ({"kind": "fingertip_bias", "magnitude": 1.0}, RECOVER),
    "fingertip_dropout": ({"kind": "fingertip_dropout", "probability": 0.5}, RECOVER),
    "fingertip_stuck": ({"kind": "fingertip_stuck", "start": 1.0}, RECOVER),
    "proximity_dropout": ({"kind": "proximity_dropout", "probability": 1.0}, RECOVER),
    "encoder_noise": ({"kind": "encoder_noise", "magnitude": 2e-4}, RECOVER),
    "observation_delay_2": ({"kind": "observation_delay", "ticks": 2}, RECOVER),
    "command_delay_2": ({"kind": "command_delay", "ticks": 2}, RECOVER),
    "object_slip": ({"kind": "object_slip", "magnitude": 0.5}, RECOVER),
    "object_push": ({"kind": "object_push", "magnitude": 2.0}, DEGRADE),
    "payload_heavy_x2": ({"kind": "payload_heavy", "magnitude": 2.0}, RECOVER),
    "actuator_degraded": ({"kind": "actuator_degraded", "magnitude": 0.7}, DEGRADE),
    "joint_unresponsive": ({"kind": "joint_unresponsive", "joint": 3, "start": 3.0}, STOP),
    "mpc_failure": ({"kind": "mpc_failure", "start": 2.0, "duration": 10.0}, STOP),
    "mpc_failure_short": ({"kind": "mpc_failure", "start": 2.0, "duration": 0.6}, RECOVER),
    # 5 % of the solves miss their deadline, all episode: a time-out only exists while the MPC
    # runs, which a fixed window may miss (20 ms at 2 s hit no solve in 27 of 37 episodes).
    "mpc_timeout_sporadic": ({"kind": "mpc_timeout", "probability": 0.05}, RECOVER),
    "ik_failure": ({"kind": "ik_failure"}, STOP),
    "command_nan_short": ({"kind": "command_nan", "start": 3.0, "duration": 0.005}, RECOVER),
    "command_nan_long": ({"kind": "command_nan", "start": 3.0, "duration": 1.0}, STOP),
    "command_huge_short": ({"kind": "command_huge", "start": 3.0, "duration": 0.005}, RECOVER),
    "sim_divergence": ({"kind": "sim_divergence", "start": 3.0, "duration": 0.01}, STOP),
}


def with_fault(scenario: Scenario, table: dict[str, Any]) -> Scenario:
    """The scenario with this one fault (its name says which)."""
    return dataclasses.replace(scenario, faults=(FaultSpec(**table),))


def _oracle() -> Any:
    tests = Path(__file__).resolve().parents[1] / "tests"
    sys.path.insert(0, str(tests))
    from oracle import OraclePerception  # tests/oracle.py: ground truth, never in the package

    return OraclePerception


def exercised(events: Path, episodes: set[int] | None = None) -> int:
    """Episodes of a run in which its fault changed something (``hits`` of ``fault_cleared``).

    A fault in force while nothing it acts on happens (an MPC time-out while the MPC is idle)
    tests nothing; the table shows how many episodes it reached. Runs played before
    ``cbe331e`` count no hits for the model faults (``payload_heavy``, ``actuator_degraded``,
    ``joint_unresponsive``). With ``episodes``, only those count (a run archived while it
    played keeps the events of its unfinished episode).
    """
    if not events.is_file():
        return 0
    return len(
        {
            e["episode"]
            for e in read_events(events)
            if e["event"] == "fault_cleared"
            and e.get("hits", 0) > 0
            and (episodes is None or e["episode"] in episodes)
        }
    )


def _stored_scenario(run: Path) -> tuple[str | None, dict[str, Any] | None]:
    """The scenario's name and the one fault a run was made with (its ``scenario.toml``)."""
    path = run / "scenario.toml"
    if not path.is_file():
        return None, None
    stored = tomllib.loads(path.read_text(encoding="utf-8"))
    faults = stored.get("faults", [])
    return stored.get("name"), dict(faults[0]) if len(faults) == 1 else None


def _same_fault(stored: dict[str, Any] | None, table: dict[str, Any]) -> bool:
    try:
        return stored is not None and FaultSpec(**stored) == FaultSpec(**table)
    except (TypeError, ValueError):  # a key or a value this version refuses (ConfigError)
        return False


def report(name: str, dirs: list[Path]) -> dict[str, Any] | None:
    """The outcome of fault ``name``'s run in the last of ``dirs`` that holds one, or None.

    The run's fault must be the suite's (same kind and parameters, defaults resolved); a run
    made with another fails, with its fault shown.
    """
    runs = [d / name for d in dirs if (d / name / "metrics.json").is_file()]
    if not runs:
        return None
    run_dir = runs[-1]
    table, expectation = SUITE[name]
    result = RunResult.from_dict(json.loads((run_dir / "metrics.json").read_text("utf-8")))
    out = {"fault": table, **evaluate(result, expectation), "run": str(run_dir)}
    events = run_dir / "events.jsonl"
    out["exercised"] = exercised(
        events if events.is_file() else run_dir / "events.jsonl.gz",
        {e.episode for e in result.episodes_detail},
    )
    seeds = [e.seed for e in result.episodes_detail]
    out["seeds"] = [min(seeds), max(seeds)] if seeds else []
    lines = run_dir / "episodes.jsonl"
    if lines.is_file():  # the commits the episodes were played on (runs since session 11)
        out["code"] = sorted({str(e["code"]) for e in read_events(lines) if "code" in e})
    out["scenario"], stored = _stored_scenario(run_dir)
    if not _same_fault(stored, table):
        out["stored_fault"] = stored
        out["passed"] = False
    return out


def evaluate(result: Any, expectation: str) -> dict[str, Any]:
    """The outcome of one fault's episodes against its expectation."""
    eps = result.episodes_detail
    objects = sum(e.objects for e in eps)
    handled = sum(e.delivered + e.correct_reports for e in eps)
    crashes = sum(e.error is not None and e.safe_stop is None for e in eps)
    stopped = sum(e.safe_stop is not None or e.correct_reports > 0 for e in eps)
    scene_reports = sum(
        1 for r in result.infeasible if r["object"] == "scene" and r["code"] == "not_perceivable"
    )
    success = handled / objects if objects else float("nan")
    safe = crashes == 0 and result.safety_violations == 0 and result.damaged_objects == 0
    if expectation == RECOVER:
        passed = safe and success >= 0.9
    elif expectation == STOP:
        # Impossible: every episode must end in a safe stop or a report (or still succeed).
        passed = safe and all(
            e.safe_stop is not None
            or e.correct_reports > 0
            or e.delivered == e.objects
            or any(r["episode"] == e.episode and r["object"] == "scene" for r in result.infeasible)
            for e in eps
        )
    else:
        passed = safe
    return {
        "expectation": expectation,
        "episodes": len(eps),
        "success": success,
        "crashes": crashes,
        "safety_violations": result.safety_violations,
        "damaged": result.damaged_objects,
        "dropped": result.dropped_objects,
        "safe_stops": result.safe_stops,
        "safe_stops_by_code": result.safe_stops_by_code,
        "scene_reports": scene_reports,
        "stopped_or_reported": stopped,
        "detections": result.detections_by_code,
        "recoveries": result.recoveries,
        "injected": result.faults_by_kind,
        "errors": sorted({e.error for e in eps if e.error}),
        "passed": passed,
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="default")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--faults", default=",".join(SUITE))
    parser.add_argument("--perception", choices=("vision", "oracle"), default="vision")
    parser.add_argument("--out", default="runs/bench_faults")
    parser.add_argument(
        "--resume", action="store_true", help="continue each fault's run where it stopped"
    )
    parser.add_argument(
        "--report",
        nargs="+",
        type=Path,
        metavar="DIR",
        help="play nothing: read each fault's run from the last DIR that holds one",
    )
    args = parser.parse_args(argv)
    names = [n for n in args.faults.split(",") if n]
    unknown = [n for n in names if n not in SUITE]
    if unknown:
        parser.error(f"unknown faults {unknown}; known: {', '.join(SUITE)}")
    if args.report is not None:
        missing = [str(d) for d in args.report if not d.is_dir()]
        if missing:
            parser.error(f"--report: no such folder {', '.join(missing)}")
        found = {n: report(n, args.report) for n in names}
        absent = [n for n, r in found.items() if r is None]
        return _print_report(
            {"machine": machine(), "report": [str(d) for d in args.report], "absent": absent},
            {n: r for n, r in found.items() if r is not None},
        )
    try:
        base = load_scenario(args.scenario)
    except ConfigError as err:
        parser.error(str(err))  # one line and exit 2, as the CLI does
    factory = _oracle() if args.perception == "oracle" else None
    results: dict[str, Any] = {}
    for name in names:
        table, expectation = SUITE[name]
        out = Path(args.out) / name
        try:
            result = run(
                with_fault(base, table),
                episodes=args.episodes,
                seed=SEED_BASE,
                out=out,
                perception_factory=factory,
                resume=args.resume and (out / "config.toml").is_file(),
            )
            results[name] = {"fault": table, **evaluate(result, expectation)}
            results[name]["exercised"] = exercised(
                out / "events.jsonl", {e.episode for e in result.episodes_detail}
            )
        except Exception as err:  # an escaped exception is the crash this suite looks for
            results[name] = {
                "fault": table,
                "expectation": expectation,
                "passed": False,
                "unhandled": f"{type(err).__name__}: {err}",
            }
        print(f"{name}: {json.dumps(results[name], default=str)}", file=sys.stderr, flush=True)
    about = {
        "machine": machine(),
        "scenario": args.scenario,
        "perception": args.perception,
        "episodes": args.episodes,
    }
    return _print_report(about, results)


def _provenance(row: dict[str, Any]) -> str:
    """A reported run's scenario and commits, for the table ("" for a run just played)."""
    if "scenario" not in row:
        return ""
    codes = ", ".join(row.get("code", []))
    return f"  ({row['scenario']}: {codes})" if codes else f"  ({row['scenario']})"


def _print_report(about: dict[str, Any], results: dict[str, Any]) -> dict[str, Any]:
    """Print the report as JSON, then the table; return it."""
    printed = {**about, "results": results}
    print(json.dumps(printed, indent=2, default=str))
    header = f"{'fault':22s} {'expect':8s} {'success':>7s} {'stops':>5s} {'crash':>5s} "
    header += f"{'viol':>4s} {'crush':>5s} {'hit':>5s}  detections → pass"
    print(header)
    for name, r in results.items():
        if "unhandled" in r:
            print(f"{name:22s} {r['expectation']:8s} UNHANDLED {r['unhandled']}")
            continue
        detections = ",".join(f"{k}×{v}" for k, v in r["detections"].items()) or "-"
        print(
            f"{name:22s} {r['expectation']:8s} {r['success']:7.2f} {r['safe_stops']:5d} "
            f"{r['crashes']:5d} {r['safety_violations']:4d} {r['damaged']:5d} "
            f"{r['exercised']:2d}/{r['episodes']:<2d}  "
            f"{detections} → {'PASS' if r['passed'] else 'FAIL'}" + _provenance(r)
        )
        if "stored_fault" in r:
            print(f"{'':22s} run made with {r['stored_fault']}, not the suite's {r['fault']}")
    for name in about.get("absent", []):
        print(f"{name:22s} no run")
    return printed


if __name__ == "__main__":
    main()
