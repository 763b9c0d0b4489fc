"""Controller speed and closed-loop tracking: MPC, IK, grip QP, Ruckig, planner; pink as a peer.

Run: ``.venv/bin/python benchmarks/controller.py [--quick] [--repeats 3000]`` from the
repository root (about 15 s; ``--quick`` about 7 s). One core, after warm-up. Prints
JSON, then a table with each target (issue 3) and whether it was met:

* one MPC solve (N = 20 intervals, 21 nodes, dt = 25 ms, HPIPM through ``casadi.conic``, one QP
  per tick) on a reaching task and on a grasp approach (a jerk-limited straight descent):
  p50 ≤ 2 ms, p99 ≤ 10 ms;
* the closed loop in MuJoCo (``ArmController`` in the ``default`` scenario) reaching seeded
  targets: MPC rate ≥ 100 Hz in simulated time, final TCP error ≤ 2 mm and ≤ 1° (as in the tests);
* one IK step p50 ≤ 60 µs; one grip-force allocation p50 ≤ 50 µs (the pinch's closed form; the
  QP path is timed too, as reference); one planner query in the ``cluttered``
  scenario p50 ≤ 200 ms; one Ruckig update (no target; reported).

``--quick`` runs fewer repeats, targets and queries; the figures are noisier.
Each measured item is one ``bench_*`` function returning a result dict; :func:`main` collects them.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.metadata
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin

from adaptarm.benchmarks._timing import machine, pin_one_core, print_report, time_calls
from adaptarm.controller.arm import ArmController
from adaptarm.controller.cartesian import LinearMove
from adaptarm.controller.grasp import top_grasp_rotation
from adaptarm.controller.grip import GripQp, GripTask, build_grip_allocation, solve_grip
from adaptarm.controller.ik import IkConfig, IkSolver, solve_ik
from adaptarm.controller.mpc import NQ, MpcConfig, PoseReference, PoseTarget, TcpMpc
from adaptarm.controller.planner import bench_planner
from adaptarm.models import constants as C
from adaptarm.models.limits import PANDA_LIMITS
from adaptarm.models.robot import Q_READY, build_pinocchio_model
from adaptarm.sim.scenario import load_scenario
from adaptarm.sim.world import World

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


def _mpc_description(mpc: TcpMpc) -> dict[str, Any]:
    cfg: MpcConfig = mpc.config
    return {
        "horizon_intervals": cfg.horizon,
        "nodes": cfg.horizon + 1,
        "dt_s": cfg.dt,
        "horizon_s": cfg.duration,
        "tick_s": cfg.tick,
        "solver": "HPIPM via casadi.conic (RTI: one QP per tick), mode 'speed'",
        "max_iter": cfg.max_iter,
        "qp_variables": int(mpc._n_var),
        "qp_constraint_rows": len(mpc._lba),
    }


def _time_mpc_ticks(
    mpc: TcpMpc,
    episode: Callable[[], tuple[np.ndarray, PoseReference, float]],
    ticks_per_episode: int,
    repeats: int,
    warmup: int,
) -> dict[str, Any]:
    """Time ``mpc.solve`` along its own plan (state = the plan sampled one tick later).

    ``episode()`` returns the start configuration, the reference and its start time; every
    ``ticks_per_episode`` ticks the MPC is reset there, so that every tick is mid-motion.
    """
    tick = mpc.config.tick
    state: dict[str, Any] = {"k": ticks_per_episode}
    iterations: list[int] = []
    statuses: dict[str, int] = {}

    def call() -> None:
        if state["k"] == ticks_per_episode:
            q0, reference, t0 = episode()
            mpc.reset(q0, None, t0)
            state.update(k=0, q=q0.copy(), v=np.zeros(NQ), ref=reference, t0=t0)
        t = state["t0"] + tick * state["k"]
        result = mpc.solve(t, state["q"], state["v"], state["ref"])
        state["q"], state["v"], _ = result.plan.sample(t + tick)
        state["k"] += 1
        iterations.append(result.iterations)
        statuses[result.status.value] = statuses.get(result.status.value, 0) + 1

    timing = time_calls(call, repeats=repeats, warmup=warmup)
    return {
        "solve": timing,
        "iterations_median": float(np.median(iterations[warmup:])),
        "iterations_max": int(np.max(iterations[warmup:])),
        "statuses": statuses,
    }


def bench_mpc_reach(repeats: int) -> dict[str, Any]:
    """One MPC solve on a reaching task: 17 cm from the ready pose, turned 0.3 rad about z."""
    mpc = TcpMpc()
    T_ready = mpc.tcp_pose(Q_READY)
    target = PoseTarget(
        position=T_ready.translation + np.array([0.1, 0.1, -0.1]),
        rotation=T_ready.rotation @ pin.utils.rpyToMatrix(0.0, 0.0, 0.3),
    )
    out = _time_mpc_ticks(
        mpc, lambda: (np.array(Q_READY), target, 0.0), 60, repeats, warmup=min(60, repeats)
    )
    return {
        "item": "mpc_reach",
        "what": "TcpMpc.solve (linearise + HPIPM) on a reach, 60 ticks (0.6 s) per episode",
        "config": _mpc_description(mpc),
        **out,
        "goal_median_ms": 2.0,
        "goal_p99_ms": 10.0,
    }


def bench_mpc_grasp_approach(repeats: int) -> dict[str, Any]:
    """One MPC solve on a grasp approach: a 12 cm jerk-limited descent onto a top grasp."""
    mpc = TcpMpc()
    R = top_grasp_rotation(0.3)
    pre = np.array([0.5, 0.1, 0.25])  # [m]
    grasp = pre - np.array([0.0, 0.0, 0.12])
    q_pre = IkSolver().solve(pin.SE3(R, pre), q0=Q_READY).q
    move = LinearMove(pre, grasp, R, 0.0)  # LinearMove's default path limits
    ticks = int(np.ceil((move.duration + 0.2) / mpc.config.tick))
    out = _time_mpc_ticks(mpc, lambda: (q_pre, move, 0.0), ticks, repeats, warmup=min(60, repeats))
    return {
        "item": "mpc_grasp_approach",
        "what": (
            f"TcpMpc.solve tracking a LinearMove descent of 0.12 m ({move.duration:.2f} s, "
            f"{ticks} ticks per episode) from an IK pre-grasp configuration"
        ),
        "config": _mpc_description(mpc),
        **out,
        "goal_median_ms": 2.0,
        "goal_p99_ms": 10.0,
    }


def _target_near(
    mpc: TcpMpc, rng: np.random.Generator, q0: np.ndarray
) -> tuple[PoseTarget, np.ndarray]:
    """A reachable pose (as in tests/test_mpc.py): a random configuration near ``q0``'s TCP."""
    lim = PANDA_LIMITS
    while True:
        q = np.clip(q0 + rng.uniform(-0.5, 0.5, NQ), lim.q_min + 0.2, lim.q_max - 0.2)
        T = mpc.tcp_pose(q)
        if T.translation[2] > 0.12 and np.linalg.norm(T.translation[:2]) > 0.3:
            return PoseTarget(position=T.translation.copy(), rotation=T.rotation.copy()), q


def bench_closed_loop(n_targets: int, steps_per_target: int = 2000) -> dict[str, Any]:
    """ArmController in MuJoCo (``default`` scenario) reaching seeded targets, one per episode."""
    world = World(load_scenario("default"), seed=0)
    arm = ArmController(world.timestep)
    rng = np.random.default_rng(12345)
    errors_mm, errors_deg, tick_walls = [], [], []
    ticks = 0
    statuses: dict[str, int] = {}
    sim_time = wall = 0.0
    for trial in range(n_targets):
        world.reset(seed=trial)
        s = world.sensors()
        arm.reset(world.time, s.q, s.v)
        target, _ = _target_near(arm.mpc, rng, s.q)
        arm.set_target(target)
        t_start, wall_start = world.time, time.perf_counter()
        for _ in range(steps_per_target):
            s = world.sensors()
            world.step(arm.step(world.time, s.q, s.v, s.gripper_width))
        wall += time.perf_counter() - wall_start
        sim_time += world.time - t_start
        ticks += arm.counters.ticks
        tick_walls += arm.counters.solve_times
        for key, value in arm.counters.statuses.items():
            statuses[key] = statuses.get(key, 0) + value
        e = arm.mpc.pose_error(world.sensors().q, target)
        errors_mm.append(1e3 * float(np.linalg.norm(e[:3])))
        errors_deg.append(float(np.degrees(np.linalg.norm(e[3:]))))
    world.close()
    walls = np.asarray(tick_walls) * 1e3
    return {
        "item": "closed_loop",
        "what": (
            f"ArmController (MPC every {arm.mpc.config.tick * 1e3:g} ms + impedance at "
            f"{world.timestep * 1e3:g} ms) in World('default'), {n_targets} seeded reachable "
            f"targets, {steps_per_target} physics steps each"
        ),
        "targets": n_targets,
        "ticks": ticks,
        "simulated_s": sim_time,
        "wall_s": wall,
        "mpc_rate_hz": ticks / sim_time,
        "real_time_factor": sim_time / wall,
        "tick_wall_ms": {
            "median_ms": float(np.median(walls)),
            "p99_ms": float(np.percentile(walls, 99)),
            "max_ms": float(walls.max()),
        },
        "final_error_mm": {
            "median": float(np.median(errors_mm)),
            "p99": float(np.percentile(errors_mm, 99)),
            "max": float(np.max(errors_mm)),
        },
        "final_error_deg": {
            "median": float(np.median(errors_deg)),
            "p99": float(np.percentile(errors_deg, 99)),
            "max": float(np.max(errors_deg)),
        },
        "statuses": statuses,
        "goal_rate_hz": 100.0,
        "goal_error_mm": 2.0,
        "goal_error_deg": 1.0,
    }


def bench_planner_query(n_queries: int) -> dict[str, Any]:
    """One OMPL RRT-Connect query (with shortcutting and checks) in the ``cluttered`` scenario."""
    result = bench_planner(n_queries, 0, scenario="cluttered")
    return {
        "item": "planner",
        "what": (
            "JointPlanner.plan between pick-area and bin configurations in 'cluttered' "
            f"({n_queries} queries, straight line tried first, then RRT-Connect + shortcutting)"
        ),
        **result,
        "goal_median_ms": 200.0,
    }


def bench_ik_step(repeats: int) -> dict[str, Any]:
    """One IK step (build + DAQP solve) on the reaching task."""
    solver = IkSolver()
    target = _reach_target(solver)
    timing = time_calls(_reaching(lambda q: solver.step(q, target)), repeats=repeats, warmup=50)

    problem = solver.build(Q_READY, target)
    build = time_calls(lambda: solver.build(Q_READY, target), repeats=repeats, warmup=50)
    solve = time_calls(lambda: solve_ik(problem, qp=solver.qp), repeats=repeats, warmup=50)
    return {
        "item": "ik_step",
        "what": "IkSolver.step: FK + Jacobian + QP build + DAQP solve (7 variables, simple bounds)",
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
    index["i"] = 0

    def qp_only() -> None:
        solve_grip(problems[index["i"] % len(problems)], qp=qp, closed_form=False)
        index["i"] += 1

    reference = time_calls(qp_only, repeats=repeats, warmup=50)
    return {
        "item": "grip_qp",
        "what": (
            "build_grip_allocation + solve_grip (pinch: exact closed form; the proxsuite dense "
            "QP, 6 variables, 4 facets, as reference)"
        ),
        "statuses": sorted({solve_grip(p, qp=qp).status for p in problems}),
        "build_and_solve": timing,
        "solve_only": solve,
        "build_only": build,
        "qp_reference_solve": reference,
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


def _ms(t: dict[str, float]) -> tuple[str, str]:
    return f"{t['median_ms']:.2f}", f"{t['p99_ms']:.2f}"


def _verdict(ok: bool) -> str:
    return "pass" if ok else "FAIL"


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3000, help="timed calls per QP item")
    parser.add_argument("--quick", action="store_true", help="short run (noisier figures)")
    args = parser.parse_args(argv)
    pin_one_core()
    repeats = min(args.repeats, 500) if args.quick else args.repeats
    mpc_repeats = 150 if args.quick else 600
    n_targets = 3 if args.quick else 10
    n_queries = 10 if args.quick else 50

    ik = bench_ik_step(repeats)
    items = [
        bench_mpc_reach(mpc_repeats),
        bench_mpc_grasp_approach(mpc_repeats),
        bench_closed_loop(n_targets),
        ik,
        bench_ik_solve(repeats),
        bench_pink_peer(repeats, ik),
        bench_grip_qp(repeats),
        bench_ruckig_update(repeats),
        bench_planner_query(n_queries),
    ]
    result = {
        "benchmark": "controller",
        "date": datetime.date.today().isoformat(),
        "quick": args.quick,
        "items": {item["item"]: item for item in items},
        "peer_ran": items[5]["ran"],
        "machine": machine(),
    }
    by = result["items"]
    rows: list[list[object]] = [["measure", "median", "p99", "unit", "target", "met"]]

    def row(
        label: str, cells: tuple[str, str], unit: str, target: str = "-", ok: bool | None = None
    ) -> None:
        rows.append([label, *cells, unit, target, "-" if ok is None else _verdict(ok)])

    mpc_items = (("mpc_reach", "MPC solve, reach"), ("mpc_grasp_approach", "MPC solve, grasp"))
    for key, label in mpc_items:
        t = by[key]["solve"]
        ok = t["median_ms"] <= 2.0 and t["p99_ms"] <= 10.0
        row(label, _ms(t), "ms", "p50 ≤ 2, p99 ≤ 10", ok)
    loop = by["closed_loop"]
    rate = loop["mpc_rate_hz"]
    row("closed loop: MPC rate (sim time)", (f"{rate:.0f}", "-"), "Hz", "≥ 100", rate >= 100.0)
    row("  wall time per MPC tick", _ms(loop["tick_wall_ms"]), "ms")
    err_mm, err_deg = loop["final_error_mm"], loop["final_error_deg"]
    cells = (f"{err_mm['median']:.3f}", f"{err_mm['p99']:.3f}")
    row("  final TCP position error", cells, "mm", "≤ 2 (every target)", err_mm["max"] <= 2.0)
    cells = (f"{err_deg['median']:.3f}", f"{err_deg['p99']:.3f}")
    row("  final TCP orientation error", cells, "deg", "≤ 1 (every target)", err_deg["max"] <= 1.0)
    row("  real-time factor", (f"{loop['real_time_factor']:.2f}", "-"), "×")
    step = by["ik_step"]["step"]
    row("IK step (build + solve)", _us(step), "µs", "p50 ≤ 60", step["median_ms"] <= 0.060)
    row("  IK build only", _us(by["ik_step"]["build_only"]), "µs")
    row("  IK solve only (DAQP)", _us(by["ik_step"]["solve_only"]), "µs")
    row("IK solve to convergence", _ms(by["ik_solve"]["solve"]), "ms")
    if by["pink_peer"]["ran"]:
        row("pink solve_ik step (peer)", _us(by["pink_peer"]["step"]), "µs")
        ratio = by["pink_peer"]["ratio_median_pink_over_ours"]
        row("  pink / ours (median)", (f"{ratio:.2f}", "-"), "×")
    else:
        row("pink peer", ("skipped", "-"), by["pink_peer"]["reason"][:40])
    grip = by["grip_qp"]["build_and_solve"]
    row("grip QP (build + solve)", _us(grip), "µs", "p50 ≤ 50", grip["median_ms"] <= 0.050)
    row("  grip solve only", _us(by["grip_qp"]["solve_only"]), "µs")
    row("  grip build only", _us(by["grip_qp"]["build_only"]), "µs")
    row("  grip QP solve (reference path)", _us(by["grip_qp"]["qp_reference_solve"]), "µs")
    row("Ruckig update (new target)", _us(by["ruckig_update"]["update"]), "µs")
    plan = by["planner"]
    cells = (f"{plan['median_ms']:.1f}", f"{plan['p99_ms']:.1f}")
    row("planner query, cluttered", cells, "ms", "p50 ≤ 200", plan["median_ms"] <= 200.0)
    print_report("Controller speed (one core) and closed-loop tracking", result, rows)
    return result


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
