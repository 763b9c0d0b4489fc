"""Differential IK: reaches reachable poses, respects limits, and refuses unreachable ones."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from adaptarm.controller.ik import (
    IkConfig,
    IkProblem,
    IkQp,
    IkSolver,
    build_ik,
    pose_error,
    solve_ik,
)
from adaptarm.errors import ConfigError, NoSolutionFound
from adaptarm.models.limits import PANDA_LIMITS
from adaptarm.models.robot import Q_READY

LIM = PANDA_LIMITS
N_POSES = 60
#: Margin [rad] of the random configurations whose TCP poses serve as reachable targets.
TARGET_MARGIN = 0.3

seeds = st.integers(min_value=0, max_value=2**32 - 1)


@pytest.fixture(scope="module")
def solver(pin_model: pin.Model) -> IkSolver:
    return IkSolver(model=pin_model.copy())


def _random_q(rng: np.random.Generator, margin: float = TARGET_MARGIN) -> np.ndarray:
    return rng.uniform(LIM.q_min + margin, LIM.q_max - margin)


def _weighted_error(problem: IkProblem, config: IkConfig) -> float:
    w = np.repeat([config.position_weight, config.orientation_weight], 3)
    return float(problem.error @ (w * problem.error))


def test_reaches_random_reachable_poses(solver: IkSolver) -> None:
    """All 60 seeded reachable poses are reached to ≤ 1 mm and ≤ 0.5°.

    The poses are FK of random configurations 0.3 rad inside the limits; the solve starts from
    the default seeds, and the result's own FK confirms the error.
    """
    rng = np.random.default_rng(12345)
    for _ in range(N_POSES):
        T_target = solver.tcp_pose(_random_q(rng))
        result = solver.solve(T_target)
        assert result.converged
        position, orientation = pose_error(solver.tcp_pose(result.q), T_target)
        assert position <= 1e-3
        assert orientation <= math.radians(0.5)
        assert position == pytest.approx(result.position_error, abs=1e-12)
        assert np.all(result.q >= LIM.q_min) and np.all(result.q <= LIM.q_max)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(seed=seeds)
def test_every_iterate_respects_joint_limits(solver: IkSolver, seed: int) -> None:
    """Every iterate stays inside the joint range with the configured margin.

    Steps toward a random target from random starts; the margin holds to the QP's primal tolerance.
    """
    rng = np.random.default_rng(seed)
    margin = solver.config.limit_margin
    T_target = solver.tcp_pose(_random_q(rng, margin=0.0))
    q = _random_q(rng, margin=margin)
    for _ in range(60):
        q = solver.step(q, T_target)
        assert np.all(q >= LIM.q_min + margin - 1e-7)
        assert np.all(q <= LIM.q_max - margin + 1e-7)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(seed=seeds)
def test_one_step_respects_velocity_bound(solver: IkSolver, seed: int) -> None:
    """A single step's Δq stays within v_max·dt on every joint, even toward a far target."""
    rng = np.random.default_rng(seed)
    T_target = solver.tcp_pose(_random_q(rng))
    q = _random_q(rng)
    dq = solver.step(q, T_target) - q
    assert np.all(np.abs(dq) <= LIM.v_max * solver.config.dt + 1e-7)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(seed=seeds)
def test_hessian_is_symmetric_positive_definite(solver: IkSolver, seed: int) -> None:
    """The step's H is symmetric and its smallest eigenvalue is at least the damping λ0."""
    rng = np.random.default_rng(seed)
    problem = solver.build(_random_q(rng), solver.tcp_pose(_random_q(rng)))
    np.testing.assert_allclose(problem.H, problem.H.T, atol=1e-12)
    assert np.linalg.eigvalsh(problem.H).min() >= 0.999 * solver.config.damping


@settings(max_examples=25, deadline=None, derandomize=True)
@given(seed=seeds)
def test_single_step_decreases_task_error(solver: IkSolver, seed: int) -> None:
    """One step strictly decreases the weighted pose error eᵀWe.

    Starts at most 0.2 rad per joint away from a configuration that reaches the target.
    """
    rng = np.random.default_rng(seed)
    q_goal = _random_q(rng)
    T_target = solver.tcp_pose(q_goal)
    q = np.clip(q_goal + rng.uniform(-0.2, 0.2, 7), LIM.q_min + 0.02, LIM.q_max - 0.02)
    before = solver.build(q, T_target)
    after = solver.build(solver.step(q, T_target), T_target)
    assert _weighted_error(after, solver.config) < _weighted_error(before, solver.config)


@settings(max_examples=20, deadline=None, derandomize=True)
@given(seed=seeds)
def test_error_jacobian_matches_finite_differences(solver: IkSolver, seed: int) -> None:
    """e(q + εδ) ≈ e(q) − ε J_e δ: the sign convention of the docstring, checked numerically."""
    rng = np.random.default_rng(seed)
    q = _random_q(rng)
    T_target = solver.tcp_pose(_random_q(rng))
    problem = solver.build(q, T_target)
    delta = rng.standard_normal(7)
    eps = 1e-6
    plus = solver.build(q + eps * delta, T_target).error
    minus = solver.build(q - eps * delta, T_target).error
    np.testing.assert_allclose(
        (plus - minus) / (2 * eps), -problem.jacobian @ delta, rtol=1e-5, atol=1e-6
    )


def test_limit_rows_agree_with_bounds(solver: IkSolver) -> None:
    """G Δq ≤ h and lower ≤ Δq ≤ upper describe the same set.

    G Δq ≤ h holds on the box's corners and fails just outside it.
    """
    rng = np.random.default_rng(3)
    q = LIM.q_max - 0.05  # close to the upper limits: the position rows bind there
    problem = solver.build(q, solver.tcp_pose(Q_READY))
    for _ in range(50):
        dq = np.where(rng.random(7) < 0.5, problem.lower, problem.upper)
        assert np.all(problem.G @ dq <= problem.h + 1e-12)
    assert np.any(problem.G @ (problem.upper + 1e-6) > problem.h)
    assert np.any(problem.G @ (problem.lower - 1e-6) > problem.h)
    assert np.all(problem.upper <= LIM.q_max - solver.config.limit_margin - q + 1e-12)


def test_unreachable_pose_raises_with_residual(solver: IkSolver) -> None:
    """A pose 1.5 m from the base raises NoSolutionFound carrying the residual.

    The message and the problem give it (more than 0.5 m: the arm reaches about 0.85 m).
    """
    T_far = pin.SE3(np.eye(3), np.array([1.5, 0.0, 0.3]))
    with pytest.raises(NoSolutionFound, match=r"pose unreachable: residual \d\.\d+ m, ") as info:
        solver.solve(T_far)
    assert info.value.status == "unreachable"
    assert isinstance(info.value.problem, IkProblem)
    assert info.value.problem.position_error > 0.5
    assert f"{info.value.problem.position_error:.3g} m" in str(info.value)


def test_module_build_matches_solver(solver: IkSolver, pin_model: pin.Model) -> None:
    """build_ik + solve_ik (fresh model data and solver) give the step IkSolver takes."""
    q = np.array(Q_READY)
    T_target = solver.tcp_pose(Q_READY + 0.1)
    problem = build_ik(pin_model, pin_model.createData(), q, T_target.homogeneous, IkConfig())
    np.testing.assert_allclose(problem.H, solver.build(q, T_target).H, atol=1e-12)
    np.testing.assert_allclose(q + solve_ik(problem), solver.step(q, T_target), atol=1e-7)


def test_solve_is_deterministic(solver: IkSolver) -> None:
    """Two solves of one target give the same configuration bit for bit."""
    T_target = solver.tcp_pose(Q_READY + np.array([0.5, 0.2, -0.3, 0.3, 0.2, -0.2, 0.4]))
    first, second = solver.solve(T_target), solver.solve(T_target)
    assert np.array_equal(first.q, second.q)
    assert first.iterations == second.iterations


def test_posture_does_not_bias_the_fixed_point(pin_model: pin.Model) -> None:
    """With a strong (null-space) posture weight the target is still reached to tolerance."""
    strong = IkSolver(IkConfig(posture_weight=1e-2, damping=1e-3), model=pin_model.copy())
    T_target = strong.tcp_pose(Q_READY + np.array([0.6, 0.3, 0.2, 0.4, -0.3, -0.4, 0.5]))
    result = strong.solve(T_target)
    assert result.position_error <= strong.config.position_tolerance


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"dt": 0.0}, "dt"),
        ({"damping": 0.0}, "damping"),
        ({"position_weight": float("nan")}, "position_weight"),
        ({"max_iterations": 0}, "max_iterations"),
        ({"limit_margin": -0.1}, "limit_margin"),
        ({"q_nominal": (0.0,) * 6}, "q_nominal"),
        ({"q_nominal": (5.0,) * 7}, "q_nominal"),
    ],
)
def test_invalid_config_names_the_field(kwargs: dict, field: str) -> None:
    """Each invalid IkConfig value raises ConfigError naming its field."""
    with pytest.raises(ConfigError, match=field) as info:
        IkConfig(**kwargs)
    assert info.value.field == field


def test_invalid_inputs_raise_config_error(solver: IkSolver) -> None:
    """NaN joint positions, a wrong shape and a non-rotation target raise ConfigError."""
    T = solver.tcp_pose(Q_READY)
    with pytest.raises(ConfigError, match="q: must be 7 finite"):
        solver.step(np.full(7, np.nan), T)
    with pytest.raises(ConfigError, match="q: must be 7 finite"):
        solver.step(np.zeros(6), T)
    bad = T.homogeneous.copy()
    bad[:3, :3] *= 2.0
    with pytest.raises(ConfigError, match="T_target: rotation part is not a rotation"):
        solver.step(Q_READY, bad)
    reflection = T.homogeneous.copy()
    reflection[:3, 0] *= -1.0
    with pytest.raises(ConfigError, match="T_target: rotation part is not a rotation"):
        solver.step(Q_READY, reflection)
    with pytest.raises(ConfigError, match="T_target: must be finite"):
        solver.step(Q_READY, np.full((4, 4), np.inf))


@settings(max_examples=60, deadline=None, derandomize=True)
@given(seed=seeds)
def test_ik_qp_is_exact_and_bit_reproducible(solver: IkSolver, seed: int) -> None:
    """The step's QP meets its KKT conditions, and a fresh solver gives the same bits.

    An IK problem from a random configuration toward a random target: on the free joints the
    gradient Hx + c vanishes; at a lower bound it is ≥ 0, at an upper bound ≤ 0. Two IkQp objects
    (their buffers elsewhere in memory) return identical arrays — what the residual policy's
    zero-action test needs of two episodes with one seed.
    """
    rng = np.random.default_rng(seed)
    problem = solver.build(_random_q(rng), solver.tcp_pose(_random_q(rng, margin=0.0)))
    x, status = IkQp().solve(problem.H, problem.c, problem.lower, problem.upper)
    assert status == "optimal"
    again, _ = IkQp().solve(problem.H.copy(), problem.c.copy(), problem.lower, problem.upper)
    np.testing.assert_array_equal(x, again)
    g = problem.H @ x + problem.c
    scale = 1e-9 * (1.0 + np.abs(problem.H).max() + np.abs(problem.c).max())
    at_lower = x <= problem.lower + 1e-12
    at_upper = x >= problem.upper - 1e-12
    free = ~(at_lower | at_upper)
    assert np.all(np.abs(g[free]) <= scale)
    assert np.all(g[at_lower & ~at_upper] >= -scale)
    assert np.all(g[at_upper & ~at_lower] <= scale)
    assert np.all(x >= problem.lower - 1e-7) and np.all(x <= problem.upper + 1e-7)


def test_ik_qp_reports_an_empty_box(solver: IkSolver) -> None:
    """Bounds with lower > upper are reported as a failed step, not returned as a step."""
    problem = solver.build(np.array(Q_READY), solver.tcp_pose(np.array(Q_READY)))
    bad = problem._replace(lower=problem.upper + 0.1)
    with pytest.raises(NoSolutionFound, match="DAQP status infeasible"):
        solve_ik(bad)
