"""Grip-force allocation: cones hold, the wrench balances, the minimum is the analytic one."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from adaptarm.controller.grip import (
    GripConfig,
    GripInfeasible,
    GripQp,
    GripSolution,
    GripTask,
    build_grip_allocation,
    required_squeeze_force,
    solve_grip,
)
from adaptarm.errors import ConfigError, InfeasibleTask, NoSolutionFound
from adaptarm.models.catalog import load_catalog

G = 9.81  # [m/s^2]

masses = st.floats(min_value=0.05, max_value=2.0)
frictions = st.floats(min_value=0.2, max_value=1.5)
accels = st.lists(st.floats(min_value=-3.0, max_value=3.0), min_size=3, max_size=3)
facets = st.sampled_from([4, 8])
offsets = st.floats(min_value=-0.015, max_value=0.015)


def _task(mass: float, mu: float, accel: list[float], offset: float = 0.0) -> GripTask:
    # Crush force high enough that only friction decides.
    return GripTask(
        mass=mass,
        friction=mu,
        crush_force=1e4,
        width=0.05,
        acceleration=accel,
        com_offset=[0.0, offset, 0.0],
    )


def _x(problem, solution) -> np.ndarray:
    """Recover the QP variables from the world-frame forces."""
    phi = [problem.frames[i].T @ solution.forces[i] for i in range(2)]
    return np.concatenate([*phi, solution.torsion] if problem.A.shape[1] == 8 else phi)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(mass=masses, mu=frictions, accel=accels, k=facets, offset=offsets)
def test_cones_and_wrench_balance_hold(
    mass: float, mu: float, accel: list[float], k: int, offset: float
) -> None:
    """Every pyramid facet holds and the wrench balances to 1e-6.

    Facets (hence the true cone) hold; forces and moments about the centre of mass balance
    s·m·(a − g), checked from the world-frame forces as well as through A.
    """
    config = GripConfig(cone_facets=k, gripper_force_max=1e4)
    task = _task(mass, mu, accel, offset)
    problem = build_grip_allocation(task, config)
    solution = solve_grip(problem, qp=GripQp())
    x = _x(problem, solution)
    assert np.all(problem.G[:-2] @ x <= 1e-6)
    assert solution.wrench_residual <= 1e-6
    np.testing.assert_allclose(problem.A @ x, problem.b, atol=1e-6)
    # The same facts from the world-frame forces, independently of A.
    load = config.safety_margin * mass * (np.asarray(accel) - np.array([0.0, 0.0, -G]))
    np.testing.assert_allclose(solution.forces.sum(axis=0), load, atol=1e-6)
    points, _ = task.contacts()
    moment = sum(np.cross(points[i], solution.forces[i]) for i in range(2))
    np.testing.assert_allclose(moment, 0.0, atol=1e-6)
    assert np.all(solution.tangential_forces <= mu * solution.normal_forces + 1e-6)
    assert np.all(solution.friction_usage <= 1.0 + 1e-6)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(mass=masses, mu=frictions, accel=accels, k=facets, offset=offsets)
def test_matches_analytic_minimum(
    mass: float, mu: float, accel: list[float], k: int, offset: float
) -> None:
    """For contacts on the grasp axis the QP's squeeze equals the closed form (1e-6 rel.).

    This holds for 4 and 8 facets: the pyramid's edge lies along the tangential load.
    """
    config = GripConfig(cone_facets=k, gripper_force_max=1e4)
    task = _task(mass, mu, accel, offset)
    solution = solve_grip(build_grip_allocation(task, config))
    expected = required_squeeze_force(task, config)
    assert expected is not None
    assert solution.squeeze_force == pytest.approx(expected, rel=1e-6, abs=1e-7)


def test_symmetric_pinch_textbook_formula() -> None:
    """Symmetric pinch, vertical load, horizontal grasp axis: f_n = s·m·|a − g| / (2μ)."""
    task = GripTask(mass=0.4, friction=0.3, crush_force=100.0, acceleration=[0.0, 0.0, 2.0])
    solution = solve_grip(build_grip_allocation(task))
    expected = 1.5 * 0.4 * (2.0 + G) / (2 * 0.3)
    np.testing.assert_allclose(solution.normal_forces, [expected, expected], rtol=1e-7)
    assert required_squeeze_force(task) == pytest.approx(expected, rel=1e-12)
    assert solution.force_margin == pytest.approx(70.0 / expected)  # the gripper limit binds


@settings(max_examples=40, deadline=None, derandomize=True)
@given(
    mass=masses,
    mu=frictions,
    accel=st.floats(min_value=0.0, max_value=3.0),
    factor=st.floats(min_value=1.05, max_value=2.0),
)
def test_force_grows_with_mass_slipperiness_and_acceleration(
    mass: float, mu: float, accel: float, factor: float
) -> None:
    """Heavier, more slippery (lower μ) or faster (upward) transport → larger squeeze."""
    config = GripConfig(gripper_force_max=1e4)
    qp = GripQp()

    def squeeze(m: float, f: float, a: float) -> float:
        task = _task(m, f, [0.0, 0.0, a])
        return solve_grip(build_grip_allocation(task, config), qp=qp).squeeze_force

    base = squeeze(mass, mu, accel)
    assert squeeze(mass * factor, mu, accel) > base
    assert squeeze(mass, mu / factor, accel) > base
    assert squeeze(mass, mu, accel + factor) > base


def test_too_fragile_raises_with_the_numbers() -> None:
    """A glass cup needing more than its crush limit raises too_fragile with the numbers.

    The message states the required force, mass, μ, margin, acceleration and the limit.
    """
    glass = load_catalog().material("glass")
    task = GripTask.from_material(glass, 1.0, acceleration=[0.0, 0.0, 2.0], name="glass_cup")
    required = 1.5 * 1.0 * (2.0 + G) / (2 * glass.friction)  # 29.5 N
    with pytest.raises(
        GripInfeasible,
        match=(
            rf"glass_cup needs {required:.1f} N per finger to hold 1 kg at μ 0\.3 with margin "
            r"1\.5 and 2 m/s² transport acceleration, but its crush limit is 25 N"
        ),
    ) as info:
        solve_grip(build_grip_allocation(task))
    assert isinstance(info.value, InfeasibleTask)
    assert info.value.code == "too_fragile"
    assert info.value.required == pytest.approx(required, rel=1e-6)
    assert info.value.limit == 25.0


def test_gripper_limit_raises_with_the_numbers() -> None:
    """A heavy slippery metal part needs more than the hand's 70 N: grip_force_limit."""
    metal = load_catalog().material("metal")
    task = GripTask.from_material(metal, 2.9, acceleration=[0.0, 0.0, 3.0])
    required = required_squeeze_force(task)
    assert required is not None and required > 70.0
    with pytest.raises(
        GripInfeasible,
        match=rf"metal needs {required:.1f} N per finger .* the gripper's force limit is 70 N",
    ) as info:
        solve_grip(build_grip_allocation(task))
    assert info.value.code == "grip_force_limit"
    assert info.value.limit == 70.0


def test_off_axis_centre_of_mass_needs_soft_fingers() -> None:
    """A CoM 1 cm off the contact line needs soft fingers.

    Point contacts raise unbalanced_moment; a 1 cm patch balances it within the torsion bound.
    """
    task = GripTask(mass=0.4, friction=0.5, crush_force=200.0, com_offset=[0.01, 0.0, 0.0])
    with pytest.raises(GripInfeasible, match=r"cannot balance a 0\.0589 N m moment") as info:
        solve_grip(build_grip_allocation(task))
    assert info.value.code == "unbalanced_moment"
    config = GripConfig(patch_radius=0.01)
    problem = build_grip_allocation(task, config)
    solution = solve_grip(problem)
    assert solution.wrench_residual <= 1e-6
    gamma = 2 / 3 * task.friction * config.patch_radius
    assert np.all(np.abs(solution.torsion) <= gamma * solution.normal_forces + 1e-9)
    assert abs(solution.torsion.sum()) == pytest.approx(0.0, abs=1e-9)  # opposite normals
    assert required_squeeze_force(task) is None


def test_problem_is_inspectable() -> None:
    """The built problem has the documented shapes and a positive definite diagonal H."""
    problem = build_grip_allocation(
        GripTask(mass=0.3, friction=0.4, crush_force=60.0), GripConfig(cone_facets=8)
    )
    assert problem.A.shape == (6, 6) and problem.G.shape == (2 * 8 + 2, 6)
    assert np.all(np.linalg.eigvalsh(problem.H) > 0)
    np.testing.assert_allclose(problem.h[-2:], 60.0)
    frames = problem.frames
    for R in frames:
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(frames[0][:, 2], [0.0, -1.0, 0.0])  # normal into the object


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"mass": -0.1}, "mass"),
        ({"mass": float("nan")}, "mass"),
        ({"friction": 0.0}, "friction"),
        ({"friction": -0.3}, "friction"),
        ({"crush_force": 0.0}, "crush_force"),
        ({"acceleration": [0.0, float("nan"), 0.0]}, "acceleration"),
        ({"gravity": [0.0, 0.0]}, "gravity"),
        ({"grasp_axis": [0.0, 0.0, 0.0]}, "grasp_axis"),
        ({"contact_points": np.zeros((2, 3))}, "contact_normals"),
    ],
)
def test_invalid_task_names_the_field(kwargs: dict, field: str) -> None:
    """Each invalid GripTask input raises ConfigError naming its field."""
    base = {"mass": 0.5, "friction": 0.4, "crush_force": 50.0}
    with pytest.raises(ConfigError, match=field) as info:
        GripTask(**(base | kwargs))
    assert info.value.field == field


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"safety_margin": 0.5}, "safety_margin"),
        ({"cone_facets": 2}, "cone_facets"),
        ({"gripper_force_max": float("inf")}, "gripper_force_max"),
        ({"patch_radius": -0.01}, "patch_radius"),
    ],
)
def test_invalid_config_names_the_field(kwargs: dict, field: str) -> None:
    """Each invalid GripConfig value raises ConfigError naming its field."""
    with pytest.raises(ConfigError, match=field):
        GripConfig(**kwargs)


def test_solver_reuse_gives_same_answer() -> None:
    """A reused GripQp gives the same forces as a fresh one, in any order of tasks."""
    tasks = [
        GripTask(mass=m, friction=0.4, crush_force=500.0, acceleration=[1.0, 0.5, -2.0])
        for m in (0.2, 1.0, 0.5)
    ]
    qp = GripQp()
    reused = [solve_grip(build_grip_allocation(t), qp=qp).forces for t in tasks]
    fresh = [solve_grip(build_grip_allocation(t)).forces for t in tasks]
    for a, b in zip(reused, fresh, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-7)
    assert math.isfinite(float(np.sum(reused)))


def _outcome(problem, closed_form: bool):
    """The solution, or the GripInfeasible raised, of one path of solve_grip."""
    try:
        return solve_grip(problem, qp=GripQp(), closed_form=closed_form)
    except (GripInfeasible, NoSolutionFound) as err:
        return err


@settings(max_examples=300, deadline=None, derandomize=True)
@given(
    mass=st.floats(min_value=0.05, max_value=3.0),
    mu=st.floats(min_value=0.1, max_value=1.5),
    crush=st.floats(min_value=2.0, max_value=150.0),
    hand=st.floats(min_value=10.0, max_value=150.0),
    accel=st.lists(st.floats(min_value=-5.0, max_value=5.0), min_size=3, max_size=3),
    axis=st.lists(st.floats(min_value=-1.0, max_value=1.0), min_size=3, max_size=3).filter(
        lambda a: np.linalg.norm(a) > 0.1
    ),
    along=st.floats(min_value=-0.4, max_value=0.4),
    width=st.floats(min_value=0.01, max_value=0.08),
    k=st.sampled_from([3, 4, 5, 8]),
    patch=st.sampled_from([0.0, 0.01]),
    margin=st.floats(min_value=1.0, max_value=2.5),
)
def test_closed_form_equals_the_qp(
    mass: float,
    mu: float,
    crush: float,
    hand: float,
    accel: list[float],
    axis: list[float],
    along: float,
    width: float,
    k: int,
    patch: float,
    margin: float,
) -> None:
    """On-axis pinches: the closed form gives the QP's forces, or the same infeasibility report.

    Random loads, frictions, limits, grasp-axis orientations, centre-of-mass positions along the
    axis, pyramids and contact models. Forces agree to 1e-5 N (the QP's own accuracy; the worst
    seen is 2e-6 N, the QP sitting slightly off the exact optimum), the normal forces and the
    squeeze to 1e-6 relative or 1e-5 N, and the closed form's cost is never above the QP's
    (beyond the 1e-9 by which the QP may overstep a facet). Where the object cannot be
    held both raise GripInfeasible with the same code, limit, required force and message,
    except at a tie (the exact squeeze equals the limit, the QP's lands 1e-8 N either side) and
    where proxsuite stalls at the pyramid's apex (then the closed form is checked on its own).
    """
    unit = np.asarray(axis) / np.linalg.norm(axis)
    task = GripTask(
        mass=mass,
        friction=mu,
        crush_force=crush,
        width=width,
        acceleration=accel,
        grasp_axis=unit,
        com_offset=along * width * unit,  # on the axis, between the contacts
    )
    config = GripConfig(
        cone_facets=k, patch_radius=patch, gripper_force_max=hand, safety_margin=margin
    )
    problem = build_grip_allocation(task, config)
    fast, reference = _outcome(problem, True), _outcome(problem, False)
    expected = required_squeeze_force(task, config)
    assert expected is not None
    if isinstance(reference, NoSolutionFound):
        # proxsuite (infeasibility detection off) can stall at the pyramid's apex, a purely
        # axial load with no friction force; the closed form is then checked on its own.
        assert not isinstance(fast, NoSolutionFound)
        if isinstance(fast, GripSolution):
            x = _x(problem, fast)
            np.testing.assert_allclose(problem.A @ x, problem.b, atol=1e-9)
            assert np.all(problem.G @ x <= problem.h + 1e-9)
            assert fast.squeeze_force == pytest.approx(expected, rel=1e-12)
        return
    if isinstance(reference, GripInfeasible) != isinstance(fast, GripInfeasible):
        # A tie at the limit: the exact squeeze equals it, the QP's lands 1e-8 N either side.
        assert expected == pytest.approx(problem.force_limit, rel=1e-6)
        return
    if isinstance(reference, GripInfeasible) or isinstance(fast, GripInfeasible):
        assert isinstance(fast, GripInfeasible) and isinstance(reference, GripInfeasible)
        assert fast.code == reference.code
        assert fast.limit == reference.limit
        assert fast.required == pytest.approx(reference.required, rel=1e-6, abs=1e-6)
        if f"{fast.required:.1f}" == f"{reference.required:.1f}":  # same rounding
            assert str(fast) == str(reference)
        return
    assert fast.status == "CLOSED_FORM" and reference.status == "PROXQP_SOLVED"
    np.testing.assert_allclose(fast.forces, reference.forces, rtol=0, atol=1e-5)
    np.testing.assert_allclose(fast.normal_forces, reference.normal_forces, rtol=1e-6, atol=1e-5)
    assert fast.squeeze_force == pytest.approx(reference.squeeze_force, rel=1e-6, abs=1e-5)
    np.testing.assert_allclose(fast.torsion, 0.0, atol=1e-9)
    np.testing.assert_allclose(reference.torsion, 0.0, atol=1e-6)
    assert fast.wrench_residual <= 1e-9
    x_fast, x_ref = _x(problem, fast), _x(problem, reference)
    assert np.all(problem.G @ x_fast <= problem.h + 1e-9)
    cost = [0.5 * x @ problem.H @ x for x in (x_fast, x_ref)]
    assert cost[0] <= cost[1] * (1 + 1e-7) + 1e-12  # the QP may overstep a facet by 1e-9
    assert fast.squeeze_force == pytest.approx(expected, rel=1e-12)


def test_off_axis_geometry_is_solved_by_the_qp() -> None:
    """Contacts off the axis through the centre of mass have no closed form: proxsuite solves."""
    task = GripTask(mass=0.4, friction=0.5, crush_force=200.0, com_offset=[0.01, 0.0, 0.0])
    solution = solve_grip(build_grip_allocation(task, GripConfig(patch_radius=0.01)))
    assert solution.status == "PROXQP_SOLVED"
    pinch = solve_grip(build_grip_allocation(GripTask(mass=0.4, friction=0.5, crush_force=200.0)))
    assert pinch.status == "CLOSED_FORM"
