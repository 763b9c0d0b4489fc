"""Controller speed: one IK step, one grip-force QP, one Ruckig update; pink as a peer for IK.

Run: ``.venv/bin/python benchmarks/controller.py [--repeats 3000]`` (from ``/tmp``, so that the
working tree does not shadow the installed package). One core, after warm-up. Prints JSON, then a
table. Goals: IK step p50 ≤ 60 µs, grip QP p50 ≤ 50 µs.

Each measured item is one ``bench_*`` function returning a result dict; :func:`main` collects them.
"""

from __future__ import annotations

import argparse
import importlib.metadata
from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin

from adaptarm.benchmarks._timing import machine, pin_one_core, print_report, time_calls
from adaptarm.controller.grip import GripQp, GripTask, build_grip_allocation, solve_grip
from adaptarm.controller.ik import IkConfig, IkSolver, solve_ik
from adaptarm.models import constants as C
from adaptarm.models.limits import PANDA_LIMITS
from adaptarm.models.robot import Q_READY, build_pinocchio_model

#: Steps of the reaching motion before it restarts from Q_READY (so every step is mid-reach).
_REACH_STEPS = 25


def _reach_target(solver: IkSolver) -> pin.SE3:
    """The reaching task: 15 cm forward-left-down of the ready pose, turned 0.4 rad about z."""
    T_ready = solver.tcp_pose(Q_READY)
    R = T_ready.rotation @ pin.utils.rpyToMatrix(0.0, 0.0, 0.4)
    return pin.SE3(R, T_ready.translation + np.array([0.15, 0.1, -0.1]))


def _reaching(step: Callable[[np.ndarray], np.ndarray]) -> Callable[[], None]:
    """Wrap ``q → q_next`` into a timed call that restarts the reach every few steps."""
    state: dict[str, Any] = {"q": np.array(Q_READY), "k": 0}

    def call() -> None:
        if state["k"] == _REACH_STEPS:
            state["q"], state["k"] = np.array(Q_READY), 0
        state["q"] = step(state["q"])
        state["k"] += 1

    return call


def bench_ik_step(repeats: int) -> dict[str, Any]:
    """One IK step (build + proxsuite solve) on the reaching task."""
    solver = IkSolver()
    target = _reach_target(solver)
    timing = time_calls(_reaching(lambda q: solver.step(q, target)), repeats=repeats, warmup=50)

    problem = solver.build(Q_READY, target)
    build = time_calls(lambda: solver.build(Q_READY, target), repeats=repeats, warmup=50)
    solve = time_calls(lambda: solve_ik(problem, qp=solver.qp), repeats=repeats, warmup=50)
    return {
        "item": "ik_step",
        "what": "IkSolver.step: FK + Jacobian + QP build + proxsuite dense solve (7 variables)",
        "config": {"dt_s": solver.config.dt, "reach_steps": _REACH_STEPS},
        "step": timing,
        "build_only": build,
        "solve_only": solve,
        "goal_median_ms": 0.060,
    }


def bench_ik_solve(repeats: int) -> dict[str, Any]:
    """IkSolver.solve to convergence (reachability check) on random reachable poses."""
    solver = IkSolver()
    rng = np.random.default_rng(0)
    lim = PANDA_LIMITS
    targets = [solver.tcp_pose(rng.uniform(lim.q_min + 0.3, lim.q_max - 0.3)) for _ in range(50)]
    iterations: list[int] = []
    index = {"i": 0}

    def call() -> None:
        result = solver.solve(targets[index["i"] % len(targets)])
        iterations.append(result.iterations)
        index["i"] += 1

    timing = time_calls(call, repeats=max(50, repeats // 30), warmup=5)
    return {
        "item": "ik_solve",
        "what": "IkSolver.solve from the default seeds to 0.1 mm / 1 mrad, random reachable poses",
        "solve": timing,
        "iterations_median": float(np.median(iterations)),
    }


def bench_pink_peer(repeats: int, ours: dict[str, Any]) -> dict[str, Any]:
    """Peer: pink's solve_ik (proxqp via qpsolvers) on the same reaching task, if installed."""
    try:
        import pink
        from pink.tasks import FrameTask, PostureTask
    except ImportError:
        return {
            "item": "pink_peer",
            "ran": False,
            "reason": (
                "pin-pink is not installed. `pip install --dry-run pin-pink` showed it adds only "
                "pin-pink and loop-rate-limiters (no pinned package changes); install it to run "
                "the peer. It is not a project dependency."
            ),
        }
    model = build_pinocchio_model()
    data = model.createData()
    q_full = np.zeros(model.nq)
    q_full[:7] = Q_READY
    configuration = pink.Configuration(model, data, q_full)
    config = IkConfig()
    frame = FrameTask(
        C.TCP_FRAME,
        position_cost=config.position_weight,
        orientation_cost=config.orientation_weight,
        lm_damping=config.lm_damping,
    )
    frame.set_target(_reach_target(IkSolver()))
    posture = PostureTask(cost=1e-3)
    posture.set_target(q_full.copy())
    dt = config.dt

    def step(q: np.ndarray) -> np.ndarray:
        q_full[:7] = q
        configuration.update(q_full)
        v = pink.solve_ik(configuration, [frame, posture], dt, solver="proxqp", damping=1e-4)
        return q + v[:7] * dt

    timing = time_calls(_reaching(step), repeats=repeats, warmup=50)
    ratio = timing["median_ms"] / ours["step"]["median_ms"]
    return {
        "item": "pink_peer",
        "ran": True,
        "version": importlib.metadata.version("pin-pink"),
        "what": (
            "pink.solve_ik (FrameTask + PostureTask, configuration and velocity limits, proxqp "
            "via qpsolvers, 9 variables incl. fingers) + Configuration.update, same reach"
        ),
        "step": timing,
        "ratio_median_pink_over_ours": ratio,
    }


def bench_grip_qp(repeats: int) -> dict[str, Any]:
    """One grip-force QP (build + solve) for varying objects and transport accelerations."""
    rng = np.random.default_rng(0)
    tasks = [
        GripTask(
            mass=float(rng.uniform(0.1, 2.0)),
            friction=float(rng.uniform(0.3, 1.0)),
            crush_force=400.0,
            acceleration=rng.uniform(-3.0, 3.0, 3),
        )
        for _ in range(64)
    ]
    qp = GripQp()
    index = {"i": 0}

    def call() -> None:
        solve_grip(build_grip_allocation(tasks[index["i"] % len(tasks)]), qp=qp)
        index["i"] += 1

    timing = time_calls(call, repeats=repeats, warmup=50)
    problems = [build_grip_allocation(t) for t in tasks]
    index["i"] = 0

    def solve_only() -> None:
        solve_grip(problems[index["i"] % len(problems)], qp=qp)
        index["i"] += 1

    solve = time_calls(solve_only, repeats=repeats, warmup=50)
    build = time_calls(lambda: build_grip_allocation(tasks[0]), repeats=repeats, warmup=50)
    return {
        "item": "grip_qp",
        "what": "build_grip_allocation + solve_grip (proxsuite dense, 6 variables, 4 facets)",
        "build_and_solve": timing,
        "solve_only": solve,
        "build_only": build,
        "goal_median_ms": 0.050,
    }


def bench_ruckig_update(repeats: int) -> dict[str, Any]:
    """One online Ruckig update with a new target every call (7 DoF, 1 kHz)."""
    from ruckig import InputParameter, OutputParameter, Result, Ruckig

    lim = PANDA_LIMITS.scaled(0.5)
    otg = Ruckig(7, 0.001)
    inp, out = InputParameter(7), OutputParameter(7)
    inp.current_position = Q_READY.tolist()
    inp.max_velocity = lim.v_max.tolist()
    inp.max_acceleration = lim.a_max.tolist()
    inp.max_jerk = lim.j_max.tolist()
    rng = np.random.default_rng(0)
    targets = [rng.uniform(lim.q_min + 0.2, lim.q_max - 0.2).tolist() for _ in range(256)]
    index = {"i": 0}
    failures = {"n": 0}

    def call() -> None:
        inp.target_position = targets[index["i"] % len(targets)]
        index["i"] += 1
        if otg.update(inp, out) not in (Result.Working, Result.Finished):
            failures["n"] += 1
        out.pass_to_input(inp)

    timing = time_calls(call, repeats=repeats, warmup=50)
    return {
        "item": "ruckig_update",
        "what": "Ruckig(7, 1 ms).update with a new target each call, then pass_to_input",
        "update": timing,
        "failed_updates": failures["n"],
    }


def _us(t: dict[str, float]) -> tuple[str, str]:
    return f"{t['median_ms'] * 1e3:.1f}", f"{t['p99_ms'] * 1e3:.1f}"


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3000)
    args = parser.parse_args(argv)
    pin_one_core()

    ik = bench_ik_step(args.repeats)
    items = [
        ik,
        bench_ik_solve(args.repeats),
        bench_pink_peer(args.repeats, ik),
        bench_grip_qp(args.repeats),
        bench_ruckig_update(args.repeats),
    ]
    result = {
        "benchmark": "controller",
        "items": {item["item"]: item for item in items},
        "peer_ran": items[2]["ran"],
        "machine": machine(),
    }
    by = result["items"]
    rows: list[list[object]] = [["measure", "median", "p99", "unit"]]
    rows.append(["IK step (build + solve)", *_us(by["ik_step"]["step"]), "µs"])
    rows.append(["  IK build only", *_us(by["ik_step"]["build_only"]), "µs"])
    rows.append(["  IK solve only (proxsuite)", *_us(by["ik_step"]["solve_only"]), "µs"])
    solve = by["ik_solve"]["solve"]
    rows.append(
        ["IK solve to convergence", f"{solve['median_ms']:.2f}", f"{solve['p99_ms']:.2f}", "ms"]
    )
    if by["pink_peer"]["ran"]:
        rows.append(["pink solve_ik step (peer)", *_us(by["pink_peer"]["step"]), "µs"])
        ratio = by["pink_peer"]["ratio_median_pink_over_ours"]
        rows.append(["  pink / ours (median)", f"{ratio:.2f}", "-", "×"])
    else:
        rows.append(["pink peer", "skipped", "-", by["pink_peer"]["reason"][:40]])
    rows.append(["grip QP (build + solve)", *_us(by["grip_qp"]["build_and_solve"]), "µs"])
    rows.append(["  grip solve only", *_us(by["grip_qp"]["solve_only"]), "µs"])
    rows.append(["  grip build only", *_us(by["grip_qp"]["build_only"]), "µs"])
    rows.append(["Ruckig update (new target)", *_us(by["ruckig_update"]["update"]), "µs"])
    print_report("Controller speed (one core)", result, rows)
    return result


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
