"""The MPC: its dynamics are Pinocchio's, its plans are feasible, and it reaches poses in MuJoCo."""

from __future__ import annotations

import gc

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from adaptarm.controller.arm import ArmController
from adaptarm.controller.mpc import (
    NQ,
    MpcConfig,
    MpcStatus,
    PoseTarget,
    TcpMpc,
    double_integrator,
)
from adaptarm.errors import ConfigError
from adaptarm.models.limits import PANDA_LIMITS
from adaptarm.models.robot import Q_READY
from adaptarm.sim.scenario import load_scenario
from adaptarm.sim.world import World


@pytest.fixture(scope="module")
def mpc() -> TcpMpc:
    return TcpMpc()


def _target_near(
    mpc: TcpMpc, rng: np.random.Generator, q0=Q_READY
) -> tuple[PoseTarget, np.ndarray]:
    """A reachable pose: the TCP pose of a random configuration near ``q0``, above the table."""
    while True:
        q = np.clip(
            q0 + rng.uniform(-0.5, 0.5, NQ), PANDA_LIMITS.q_min + 0.2, PANDA_LIMITS.q_max - 0.2
        )
        T = mpc.tcp_pose(q)
        if T.translation[2] > 0.12 and np.linalg.norm(T.translation[:2]) > 0.3:
            return PoseTarget(position=T.translation.copy(), rotation=T.rotation.copy()), q


def test_torque_is_pinocchio_inverse_dynamics(mpc):
    """τ(q, v, a) is Pinocchio's RNEA plus the model's damping, and ABA(q, v, τ) gives back a."""
    rng = np.random.default_rng(0)
    model, data = mpc.model, mpc.model.createData()
    for _ in range(50):
        q = rng.uniform(PANDA_LIMITS.q_min, PANDA_LIMITS.q_max)
        v = rng.normal(0, 1, NQ)
        a = rng.normal(0, 5, NQ)
        tau = mpc.torque(q, v, a)
        q9, v9, a9 = np.r_[q, 0.04, 0.04], np.r_[v, 0, 0], np.r_[a, 0, 0]
        expected = pin.rnea(model, data, q9, v9, a9)[:NQ] + mpc.robot.damping * v
        np.testing.assert_allclose(tau, expected, atol=1e-12)
        # Forward dynamics of the full model with these torques (fingers held by their own
        # torques) reproduces the planned acceleration.
        tau9 = pin.rnea(model, data, q9, v9, a9)
        tau9[:NQ] = tau - mpc.robot.damping * v
        np.testing.assert_allclose(pin.aba(model, data, q9, v9, tau9)[:NQ], a, atol=1e-9)


def test_linearisation_matches_finite_differences(mpc):
    """The pose-error Jacobian and the torque derivatives agree with central differences."""
    rng = np.random.default_rng(1)
    target, _ = _target_near(mpc, rng)
    N, eps = mpc.N, 1e-6
    x = np.tile(np.r_[Q_READY, np.zeros(NQ)], (N + 1, 1)) + rng.normal(0, 0.1, (N + 1, 2 * NQ))
    u = rng.normal(0, 1.0, (N, NQ))
    e, J, tau, dtau = mpc.linearize(x, u, target)
    for k in (0, N // 2, N - 1):
        q = x[k + 1, :NQ]
        J_fd = np.zeros((6, NQ))
        for i in range(NQ):
            d = np.zeros(NQ)
            d[i] = eps
            J_fd[:, i] = (mpc.pose_error(q + d, target) - mpc.pose_error(q - d, target)) / (2 * eps)
        np.testing.assert_allclose(J[k], J_fd, atol=1e-6)
        np.testing.assert_allclose(e[k], mpc.pose_error(q, target), atol=1e-12)
        z = np.r_[x[k], u[k]]
        D_fd = np.zeros((NQ, 3 * NQ))
        for i in range(3 * NQ):
            d = np.zeros(3 * NQ)
            d[i] = eps
            zp, zm = z + d, z - d
            tp = mpc.torque(zp[:NQ], zp[NQ : 2 * NQ], zp[2 * NQ :])
            tm = mpc.torque(zm[:NQ], zm[NQ : 2 * NQ], zm[2 * NQ :])
            D_fd[:, i] = (tp - tm) / (2 * eps)
        np.testing.assert_allclose(dtau[k], D_fd, atol=1e-5)
        np.testing.assert_allclose(tau[k], mpc.torque(x[k, :NQ], x[k, NQ:], u[k]), atol=1e-12)


@pytest.mark.parametrize(
    ("max_iter", "expected"), [(50, MpcStatus.OK), (3, MpcStatus.INEXACT)], ids=["solved", "capped"]
)
def test_plan_is_dynamically_exact_and_within_limits(max_iter, expected):
    """A plan has zero dynamics defects, keeps every bound, and its RNEA torques too.

    Both for a converged QP and for one stopped at the iteration cap, whose last iterate is
    rolled out through the exact dynamics and used (status INEXACT).
    """
    mpc = TcpMpc(MpcConfig(max_iter=max_iter))
    rng = np.random.default_rng(2)
    target, _ = _target_near(mpc, rng)
    mpc.reset(Q_READY)
    result = mpc.solve(0.0, Q_READY, np.zeros(NQ), target)
    assert result.status is expected, result.solver_status
    assert result.iterations <= max_iter
    assert mpc.counters.inexact == (expected is MpcStatus.INEXACT)
    plan = result.plan
    A, B = double_integrator(plan.dt)
    defect = plan.x[1:] - plan.x[:-1] @ A.T - plan.u @ B.T
    assert np.abs(defect).max() < 1e-9
    np.testing.assert_allclose(plan.x[0], np.r_[Q_READY, np.zeros(NQ)], atol=1e-8)
    assert np.all(plan.x[:, :NQ] <= mpc.x_ub[:NQ] + 1e-6)
    assert np.all(plan.x[:, :NQ] >= mpc.x_lb[:NQ] - 1e-6)
    assert np.all(np.abs(plan.x[:, NQ:]) <= mpc.x_ub[NQ:] + 1e-6)
    assert np.all(np.abs(plan.u) <= mpc.a_bound + 1e-6)
    assert np.all(np.abs(plan.u[0]) <= mpc.jerk_step + 1e-6)  # from rest: the jerk step
    taus = np.array([mpc.torque(plan.x[k, :NQ], plan.x[k, NQ:], plan.u[k]) for k in range(mpc.N)])
    # linearised constraint at the guess; the true torques stay within the hard limit
    assert np.all(np.abs(taus) <= PANDA_LIMITS.tau_max)
    # sampling integrates the double integrator exactly
    q_end, v_end, _ = plan.sample(plan.t0 + plan.dt)
    np.testing.assert_allclose(np.r_[q_end, v_end], plan.x[1], atol=1e-12)


def test_a_start_inside_the_limit_margin_is_planned_not_held():
    """Joint 2 starts 23 mrad from its limit (inside the 50 mrad band; planned paths may go there).

    The tick still finds a plan (not SHIFTED or HOLD) that brakes and never comes closer than
    15 mrad to the limit (3× the safety monitor's margin); a start outside the band keeps it.
    """
    mpc = TcpMpc()
    rng = np.random.default_rng(5)
    q0 = Q_READY.copy()
    q0[1] = PANDA_LIMITS.q_min[1] + 0.023
    v0 = np.zeros(NQ)
    v0[1] = -0.1  # still moving toward the limit
    target, _ = _target_near(mpc, rng, q0=q0)
    mpc.reset(q0)
    result = mpc.solve(0.0, q0, v0, target)
    assert result.status in (MpcStatus.OK, MpcStatus.INEXACT), result.solver_status
    assert np.all(result.plan.x[1:, 1] >= PANDA_LIMITS.q_min[1] + 0.015 - 1e-6)
    mpc.reset(Q_READY)
    plan = mpc.solve(0.0, Q_READY, np.zeros(NQ), target).plan
    assert np.all(plan.x[:, :NQ] >= mpc.x_lb[:NQ] - 1e-6)


def test_iteration_cap_keeps_the_reach_going():
    """With a cap far below what a reach needs, every tick is OK or INEXACT and the TCP converges.

    Ticks stopped at the cap use their feasible iterate, so the arm never falls back to the old
    plan or to holding, and the plan in force moves towards the target as a converged one does.
    """
    mpc = TcpMpc(MpcConfig(max_iter=3))
    reference = TcpMpc(MpcConfig(max_iter=50))
    target, _ = _target_near(mpc, np.random.default_rng(6))
    errors = {}
    for solver in (mpc, reference):
        solver.reset(Q_READY)
        q, v = Q_READY.copy(), np.zeros(NQ)
        statuses = set()
        for k in range(80):
            result = solver.solve(0.01 * k, q, v, target)
            statuses.add(result.status)
            assert result.iterations <= solver.config.max_iter
            q, v, _ = result.plan.sample(0.01 * (k + 1))
        assert statuses <= {MpcStatus.OK, MpcStatus.INEXACT}
        errors[solver.config.max_iter] = result.position_error
    assert mpc.counters.inexact > 0 and mpc.counters.failures == 0
    assert errors[3] <= 0.01 and errors[3] <= 2.0 * errors[50] + 1e-3


def test_infeasible_capped_iterate_keeps_the_old_plan(mpc):
    """An iterate stopped at the cap that breaks a bound is rejected: SHIFTED, the old plan kept."""
    rng = np.random.default_rng(7)
    target, _ = _target_near(mpc, rng)
    mpc.reset(Q_READY)
    good = mpc.solve(0.0, Q_READY, np.zeros(NQ), target)
    assert good.status in (MpcStatus.OK, MpcStatus.INEXACT)
    real_solve = mpc._solve_qp

    def capped_and_wild():
        w, stats = real_solve()
        w[mpc._u_idx] = 10.0 * mpc.a_bound.max()  # beyond every acceleration bound
        return w, {**stats, "success": False, "return_status": 1}  # HPIPM: max. iterations

    mpc._solve_qp = capped_and_wild  # type: ignore[method-assign]
    try:
        result = mpc.solve(0.01, *good.plan.sample(0.01)[:2], target)
    finally:
        del mpc._solve_qp
    assert result.status is MpcStatus.SHIFTED
    assert result.solver_status.startswith("iteration limit: iterate violates a constraint")
    assert result.plan is good.plan


def test_tick_runs_without_the_garbage_collector(mpc):
    """The cyclic GC is off during a tick and back in its previous state afterwards."""
    target, _ = _target_near(mpc, np.random.default_rng(8))
    mpc.reset(Q_READY)
    seen = []
    real_solve = mpc._solve_qp

    def spy():
        seen.append(gc.isenabled())
        return real_solve()

    mpc._solve_qp = spy  # type: ignore[method-assign]
    was = gc.isenabled()
    try:
        gc.enable()
        mpc.solve(0.0, Q_READY, np.zeros(NQ), target)
        assert gc.isenabled()
        gc.disable()
        mpc.solve(0.01, Q_READY, np.zeros(NQ), target)
        assert not gc.isenabled()
    finally:
        del mpc._solve_qp
        if was:
            gc.enable()
    assert seen == [False, False]


def test_pinocchio_forward_dynamics_follow_the_plan(mpc):
    """Integrating Pinocchio's forward dynamics (ABA) with the plan's torques reproduces it.

    The arm model with the fingers locked at the plan's opening is integrated with 0.1 ms steps
    (exact for the constant acceleration within a step); the torques are the MPC's
    τ = RNEA + D q̇ along the plan.
    """
    rng = np.random.default_rng(3)
    target, _ = _target_near(mpc, rng)
    mpc.reset(Q_READY)
    plan = mpc.solve(0.0, Q_READY, np.zeros(NQ), target).plan
    fingers = [mpc.model.getJointId(n) for n in ("panda_finger_joint1", "panda_finger_joint2")]
    q_lock = pin.neutral(mpc.model)
    q_lock[NQ:] = 0.04
    arm = pin.buildReducedModel(mpc.model, fingers, q_lock)
    data = arm.createData()
    q, v = Q_READY.copy(), np.zeros(NQ)
    h = 1e-4
    steps = round(plan.dt / h)
    for k in range(5):
        for i in range(steps):
            q_plan, v_plan, _ = plan.sample(plan.t0 + k * plan.dt + i * h)
            tau = mpc.torque(q_plan, v_plan, plan.u[k]) - mpc.robot.damping * v
            a = pin.aba(arm, data, q, v, tau)
            q = q + h * v + 0.5 * h**2 * a
            v = v + h * a
        np.testing.assert_allclose(q, plan.x[k + 1, :NQ], atol=1e-6)
        np.testing.assert_allclose(v, plan.x[k + 1, NQ:], atol=1e-4)


def test_solver_failure_shifts_then_holds():
    """A failing solver never sends garbage: the last plan is kept, then the arm holds."""
    mpc = TcpMpc(MpcConfig(max_failures=3))
    rng = np.random.default_rng(4)
    target, _ = _target_near(mpc, rng)
    mpc.reset(Q_READY)
    good = mpc.solve(0.0, Q_READY, np.zeros(NQ), target)
    assert good.status is MpcStatus.OK
    real_solve = mpc._solve_qp

    def broken():
        w, stats = real_solve()  # the solver reports success ...
        return w * np.nan, stats  # ... but hands back garbage

    mpc._solve_qp = broken  # type: ignore[method-assign]
    statuses = []
    for k in range(1, 5):
        r = mpc.solve(0.01 * k, Q_READY, np.zeros(NQ), target)
        statuses.append(r.status)
        assert np.all(np.isfinite(r.plan.x)) and np.all(np.isfinite(r.plan.u))
    assert statuses == [MpcStatus.SHIFTED, MpcStatus.SHIFTED, MpcStatus.HOLD, MpcStatus.HOLD]
    assert mpc.counters.failures == 4
    q_hold, v_hold, _ = r.plan.sample(1.0)
    np.testing.assert_allclose(q_hold, Q_READY)
    np.testing.assert_allclose(v_hold, 0.0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"horizon": 10}, "horizon"),
        ({"dt": 0.01}, "horizon × dt ≥ 0.5 s"),
        ({"tick": 0.5}, "tick"),
        ({"w_position": -1.0}, "w_position"),
        ({"limit_fraction": 1.5}, "limit_fraction"),
    ],
)
def test_config_rejects_bad_values(kwargs, match):
    """Bad MPC settings raise ConfigError naming the field."""
    with pytest.raises(ConfigError, match=match):
        MpcConfig(**kwargs)


def test_tick_must_divide_the_physics_step():
    """An MPC tick that is not a whole multiple of the physics step is rejected, not rounded."""
    with pytest.raises(ConfigError, match="whole multiple"):
        ArmController(0.003, MpcConfig(tick=0.01))


def test_target_must_be_a_rigid_transform():
    """A non-rotation or non-finite target is rejected."""
    T = np.eye(4)
    T[0, 0] = 2.0
    with pytest.raises(ConfigError, match="rotation"):
        PoseTarget.from_matrix(T)
    T = np.eye(4)
    T[0, 3] = np.nan
    with pytest.raises(ConfigError, match="finite"):
        PoseTarget.from_matrix(T)


def test_mpc_reaches_random_poses_in_mujoco():
    """In MuJoCo the MPC brings the TCP to 50 seeded reachable poses within 2 mm and 1°.

    On the way no joint position, velocity, torque or torque-rate limit is exceeded, nothing is
    clipped by the simulator, and the controller never falls back to holding. A reach ends after
    2 s, or once the arm has stood within the tolerance, all joints slower than 0.01 rad/s, for
    0.2 s on end (most reaches settle in about 1 s, and holding on proves nothing more).
    """
    world = World(load_scenario("default"), seed=0)
    arm = ArmController(world.timestep)
    rng = np.random.default_rng(12345)
    limits = world.limits
    worst_p = worst_r = 0.0
    for trial in range(50):
        world.reset(seed=trial)
        s = world.sensors()
        arm.reset(world.time, s.q, s.v)
        target, _ = _target_near(arm.mpc, rng, s.q)
        arm.set_target(target)
        tau_prev = None
        settled = 0
        for step in range(2000):
            s = world.sensors()
            tau = arm.step(world.time, s.q, s.v, s.gripper_width)
            assert np.all(s.q >= limits.q_min) and np.all(s.q <= limits.q_max)
            assert np.all(np.abs(s.v) <= limits.v_max)
            assert np.all(np.abs(tau) <= limits.tau_max)
            if tau_prev is not None:
                rate = np.abs(tau - tau_prev) / world.timestep
                assert np.all(rate <= limits.dtau_max + 1e-6)
            tau_prev = tau
            world.step(tau)
            if step % 10 == 9:
                now = world.sensors()
                e = arm.mpc.pose_error(now.q, target)
                still = np.max(np.abs(now.v)) < 0.01
                near = np.linalg.norm(e[:3]) <= 0.002 and np.linalg.norm(e[3:]) <= np.radians(1)
                settled = settled + 10 if still and near else 0
                if settled >= 200:
                    break
        e = arm.mpc.pose_error(world.sensors().q, target)
        worst_p = max(worst_p, float(np.linalg.norm(e[:3])))
        worst_r = max(worst_r, float(np.linalg.norm(e[3:])))
        assert world.counters.torque_saturations == 0
        assert arm.counters.statuses["hold"] == 0
    world.close()
    assert worst_p <= 0.002, f"worst position error {worst_p * 1e3:.2f} mm"
    assert np.degrees(worst_r) <= 1.0, f"worst orientation error {np.degrees(worst_r):.2f}°"


def test_buffered_qp_equals_a_plain_casadi_call(mpc):
    """Tick after tick, HPIPM through the zero-copy buffer returns what a plain call returns.

    The tick hands HPIPM its data through ``casadi.Function.buffer()``; one buffer re-used
    across ticks gave wrong solutions from its second call on (casadi 3.8.2), so this compares
    every tick of a reach with an ordinary ``Function`` call on the same data.
    """
    rng = np.random.default_rng(5)
    target, _ = _target_near(mpc, rng)
    mpc.reset(Q_READY)
    q, v = Q_READY.copy(), np.zeros(NQ)
    data = {
        "h": mpc._h_nz,
        "g": mpc._g,
        "a": mpc._a_nz,
        "lba": mpc._lba,
        "uba": mpc._uba,
        "lbx": mpc._lbx,
        "ubx": mpc._ubx,
        "x0": mpc._w0,
    }
    for k in range(5):
        result = mpc.solve(0.01 * k, q, v, target)
        assert result.status in (MpcStatus.OK, MpcStatus.INEXACT), result.solver_status
        args = {name: ca.DM(mpc._qp.sparsity_in(name), arr.tolist()) for name, arr in data.items()}
        plain = np.asarray(mpc._qp(**args)["x"]).ravel()
        np.testing.assert_allclose(mpc._sol_x, plain, rtol=0, atol=1e-12)
        q, v, _ = result.plan.sample(0.01 * (k + 1))


def _pushed_into_the_limit(
    joint: int, torque: float, brake: bool
) -> tuple[float, float, ArmController]:
    """Hold the TCP while an unmodelled joint torque pushes ``joint`` toward its upper limit.

    Returns the highest measured position of that joint, the highest joint speed as a share
    of its limit, and the controller. The arm starts
    0.06 rad inside the limit; the push, built up over 0.1 s as a contact's force is, stands
    for a finger pressed on the table (the DDPG + HER baseline drove joint 6 through its limit
    that way).
    """
    world = World(load_scenario("default"), seed=0)
    arm = ArmController(world.timestep)
    if not brake:
        arm._limit_brake = lambda q, v, tau: tau  # type: ignore[method-assign]
    limits = world.limits
    q0 = np.array(Q_READY, dtype=np.float64)
    q0[joint] = limits.q_max[joint] - 0.06
    dof = world._arm_dof[joint]
    world.data.qpos[world._arm_qpos] = q0
    s = world.sensors()
    arm.reset(world.time, s.q, s.v)
    T = arm.mpc.tcp_pose(q0)
    arm.set_target(PoseTarget(position=T.translation.copy(), rotation=T.rotation.copy()))
    highest, speed, tau_prev = -np.inf, 0.0, None
    for _ in range(1500):
        s = world.sensors()
        tau = arm.step(world.time, s.q, s.v, s.gripper_width, tau_measured=s.tau)
        assert np.all(np.abs(tau) <= limits.tau_max)
        if tau_prev is not None:
            assert np.all(np.abs(tau - tau_prev) <= limits.dtau_max * world.timestep + 1e-9)
        tau_prev = tau
        world.data.qfrc_applied[dof] = torque * min(world.time / 0.1, 1.0)
        world.step(tau)
        s = world.sensors()
        highest = max(highest, float(s.q[joint]))
        speed = max(speed, float(np.max(np.abs(s.v) / limits.v_max)))
    world.close()
    return highest, speed, arm


@pytest.mark.parametrize("joint, torque", [(5, 8.0), (3, 30.0)])
def test_limit_brake_stops_a_pushed_joint_inside_its_limit(joint, torque):
    """A joint pushed by a torque the models do not know stops inside the monitor's margin.

    Without the brake the same push carries the joint past its hard limit: the MPC replans
    from where the push brought the arm and the impedance resists with one tick's error.
    """
    limit = float(PANDA_LIMITS.q_max[joint])
    highest, speed, arm = _pushed_into_the_limit(joint, torque, brake=True)
    assert highest <= limit - 0.005, f"joint {joint + 1} reached {highest:.4f} (limit {limit})"
    assert speed <= 1.0
    assert arm.counters.limit_braked > 0
    unbraked, _, _ = _pushed_into_the_limit(joint, torque, brake=False)
    assert unbraked > limit - 0.005, "the push must be one the controller alone does not stop"


def test_leaving_a_path_midway_keeps_the_reference_on_the_arm():
    """A TCP target set halfway along a joint path takes over from where the path is.

    The MPC's plan from before the path is far from the arm then (the approach to an object
    that moved), and the first tick, linearised about that plan, may fail (seen in
    ``cluttered``: the stale plan became the reference, 0.67 rad from the arm). Here that
    first solve is made to fail: the reference must stay on the arm, the torque below τmax.
    """
    from adaptarm.controller.trajectory import JointPath

    world = World(load_scenario("default"), seed=0)
    arm = ArmController(world.timestep)
    s = world.sensors()
    arm.reset(world.time, s.q, s.v)
    q1 = np.array(Q_READY) + np.array([0.9, 0.3, -0.4, 0.5, 0.3, -0.4, 0.6])
    path = JointPath(np.vstack([s.q, q1]), speed=0.5)
    arm.follow(path, world.time)
    T = arm.mpc.tcp_pose(q1)
    worst = 0.0
    for k in range(int((0.5 * path.duration + 0.6) / world.timestep)):
        s = world.sensors()
        if k == int(0.5 * path.duration / world.timestep):
            arm.set_target(PoseTarget(position=T.translation.copy(), rotation=T.rotation.copy()))
            solve, failed = arm.mpc._solve_qp, [False]

            def fail_once(solve=solve, failed=failed):
                w, stats = solve()
                if not failed[0]:
                    failed[0] = True
                    return w, {**stats, "success": False, "return_status": -1}
                return w, stats

            arm.mpc._solve_qp = fail_once  # type: ignore[method-assign]
        tau = arm.step(world.time, s.q, s.v, s.gripper_width, tau_measured=s.tau)
        worst = max(worst, float(np.max(np.abs(arm.reference[0] - s.q))))
        world.step(tau)
    world.close()
    assert arm.counters.statuses["shifted"] == 1
    assert worst < 0.02, f"reference {worst:.3f} rad from the arm"
    assert arm.counters.saturated == 0
