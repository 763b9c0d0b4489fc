"""Online grip adaptation: the per-material memory of mass and friction, and its use in squeezes.

The actuator-gain estimate is tested with the faults (test_faults.py); the closed-loop effect of
the grip memory on a heavy, slippery world is measured by ``benchmarks/mpc_vs_rl.py --adapt``.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from oracle import OraclePerception, supervised_episode

from adaptarm.controller.adaptation import (
    FrictionAdaptationConfig,
    GripMemory,
    GripMemoryConfig,
    JointFrictionEstimator,
)
from adaptarm.controller.supervisor import Supervisor, SupervisorConfig
from adaptarm.errors import ConfigError
from adaptarm.models import constants as C
from adaptarm.models.catalog import Shape
from adaptarm.models.robot import Payload, build_pinocchio_model
from adaptarm.sim.scenario import load_scenario
from adaptarm.sim.world import World


def test_unknown_material_is_as_the_catalog_says():
    memory = GripMemory()
    assert memory.mass_scale("metal") == 1.0 and memory.friction_scale("metal") == 1.0
    assert memory.snapshot() == {}


def test_a_slip_lowers_friction_down_to_the_floor():
    """Each slip multiplies the estimate by slip_factor; it stops at min_friction_scale."""
    memory = GripMemory(GripMemoryConfig(slip_factor=0.5, min_friction_scale=0.2))
    assert memory.slipped("plastic") == 0.5
    assert memory.slipped("plastic") == 0.25
    assert memory.slipped("plastic") == 0.2
    assert memory.friction_scale("wood") == 1.0  # other materials untouched
    assert memory.snapshot()["plastic"]["slips"] == 3


@settings(max_examples=50, deadline=None, derandomize=True)
@given(
    ratios=st.lists(st.floats(0.05, 20.0), min_size=1, max_size=12),
    weight=st.floats(0.05, 1.0),
)
def test_mass_scale_is_a_clipped_exponential_average(ratios, weight):
    """The estimate stays in mass_scale_range and equals the average of the clipped ratios."""
    cfg = GripMemoryConfig(mass_weight=weight, mass_scale_range=(0.3, 3.0))
    memory = GripMemory(cfg)
    expected = None
    for r in ratios:
        clipped = min(max(r, 0.3), 3.0)
        expected = clipped if expected is None else (1 - weight) * expected + weight * clipped
        got = memory.weighed("metal", 0.5, 0.5 * r)
        assert 0.3 - 1e-12 <= got <= 3.0 + 1e-12
    assert memory.mass_scale("metal") == pytest.approx(expected, rel=1e-9)


def test_bad_readings_are_not_evidence():
    memory = GripMemory()
    for measured in (math.nan, math.inf, -0.1, 0.0):
        assert memory.weighed("glass", 0.2, measured) == 1.0
    assert memory.weighed("glass", 0.0, 0.2) == 1.0
    assert memory.snapshot() == {}


def test_disabled_memory_reports_nominal_values():
    memory = GripMemory(GripMemoryConfig(enabled=False))
    memory.slipped("metal")
    memory.weighed("metal", 0.5, 1.0)
    assert memory.mass_scale("metal") == 1.0 and memory.friction_scale("metal") == 1.0


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("slip_factor", 1.0),
        ("slip_factor", 0.0),
        ("min_friction_scale", 1.5),
        ("mass_weight", 0.0),
        ("mass_scale_range", (1.2, 3.0)),
        ("mass_scale_range", (0.5, 20.0)),
        ("regrip_ratio", 1.0),
        ("regrip_ratio", math.nan),
        ("enabled", "yes"),
    ],
)
def test_grip_memory_config_names_the_bad_field(field, value):
    with pytest.raises(ConfigError) as err:
        GripMemoryConfig(**{field: value})
    assert err.value.field == field


@pytest.fixture(scope="module")
def adaptive_supervisor():
    scenario = load_scenario("default")
    world = World(scenario, seed=0)
    sup = Supervisor(scenario, OraclePerception(world), config=SupervisorConfig(adapt_grip=True))
    yield sup
    world.close()


def _cylinder(material: str = "metal") -> SimpleNamespace:
    return SimpleNamespace(
        material=material,
        shape=Shape.CYLINDER,
        size=(0.03, 0.1),
        lying=False,
        position=(0.4, 0, 0.05),
    )


def _grasp(width: float = 0.06) -> SimpleNamespace:
    return SimpleNamespace(width=width)


def test_learned_slip_and_weight_raise_the_squeeze(adaptive_supervisor):
    """After a slip the squeeze grows ≈ 1/μ; after a heavy weighing, in proportion to mass."""
    sup = adaptive_supervisor
    sup.grip_memory.reset()
    est, grasp = _cylinder(), _grasp()
    nominal = sup._grip_force(est, grasp)
    sup.grip_memory.slipped("metal")
    slipped = sup._grip_force(est, grasp)
    assert slipped == pytest.approx(2.0 * nominal, rel=0.15)
    sup.grip_memory.weighed("metal", sup._mass(est), 1.5 * sup._mass(est))
    heavier = sup._grip_force(est, grasp)
    assert heavier > slipped
    # Another material is sized from the catalog still.
    assert sup._grip_force(_cylinder("wood"), grasp) == pytest.approx(
        Supervisor(
            sup.scenario, sup.perception, config=SupervisorConfig(adapt_grip=False)
        )._grip_force(_cylinder("wood"), grasp)
    )
    sup.grip_memory.reset()
    assert sup._grip_force(est, grasp) == nominal


def test_adapt_grip_must_be_a_bool():
    with pytest.raises(ConfigError, match="adapt_grip"):
        SupervisorConfig(adapt_grip=np.bool_(True))  # type: ignore[arg-type]


def test_a_weighing_after_slips_keeps_the_demand_the_slips_showed():
    """Two slips (friction 0.25, demand 4×), then weighed 2× heavier: friction 0.5, demand 4×.

    Weighed 5× heavier, the mass explains more than the slips: friction back to the catalog's.
    """
    memory = GripMemory(GripMemoryConfig(mass_weight=1.0, mass_scale_range=(0.3, 10.0)))
    memory.slipped("metal")
    memory.slipped("metal")
    memory.weighed("metal", 0.5, 1.0)
    assert memory.friction_scale("metal") == pytest.approx(0.5)
    assert memory.mass_scale("metal") / memory.friction_scale("metal") == pytest.approx(4.0)
    memory.weighed("metal", 0.5, 2.5)
    assert memory.friction_scale("metal") == 1.0
    assert memory.mass_scale("metal") == pytest.approx(5.0)


@settings(max_examples=40, deadline=None)
@given(
    q=st.lists(st.floats(-1.5, 1.5), min_size=7, max_size=7),
    mass=st.floats(0.01, 3.0),
)
def test_a_payload_adds_its_weight_at_the_tcp_and_goes_away_exactly(q, mass):
    """RNEA at rest with the payload = nominal + J_tcpᵀ m g; 0 kg restores the model bit for bit."""
    model = build_pinocchio_model()
    data = model.createData()
    payload = Payload(model)
    q9 = pin.neutral(model)
    q9[:7] = q
    nominal = pin.computeGeneralizedGravity(model, data, q9).copy()
    payload.set(mass)
    loaded = pin.computeGeneralizedGravity(model, data, q9).copy()
    J = pin.computeFrameJacobian(
        model, data, q9, model.getFrameId(C.TCP_FRAME), pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    )
    weight = J[:3].T @ np.array([0.0, 0.0, mass * 9.81])
    np.testing.assert_allclose(loaded - nominal, weight, atol=1e-9)
    payload.set(0.0)
    assert np.array_equal(pin.computeGeneralizedGravity(model, data, q9), nominal)


@pytest.mark.parametrize("mass", [-0.1, math.nan, math.inf])
def test_a_bad_payload_is_refused(mass):
    with pytest.raises(ConfigError, match="payload mass"):
        Payload(build_pinocchio_model()).set(mass)


def test_the_weighed_object_rides_in_the_model_until_the_hand_opens():
    """With adaptation on, the weighed mass joins the arm's models for the carry, then leaves."""
    scenario = load_scenario(Path(__file__).parent / "scenarios" / "tiny.toml")
    events: list[dict] = []
    world = World(scenario, seed=0)
    try:
        world.reset(seed=0, episode=0)
        sup = Supervisor(
            scenario,
            OraclePerception(world),
            config=SupervisorConfig(episode_time=20.0, adapt_grip=True),
            on_event=events.append,
        )
        carried: list[float] = []
        gen = sup.episode(world, 0)
        try:
            while True:
                next(gen)
                if sup._phase.value == "transport":
                    carried.append(sup.arm.payload)
        except StopIteration:
            pass
        adapted = [e for e in events if e["event"] == "adapted" and "model_payload_kg" in e]
        weighed = [e["payload_kg"] for e in events if e["event"] == "weighed"]
        assert adapted and weighed
        assert adapted[0]["model_payload_kg"] == pytest.approx(max(weighed[0], 0.0))
        assert carried and max(carried) == pytest.approx(max(weighed[0], 0.0))
        assert sup.arm.payload == 0.0  # released
        assert sup.safety.report.total == 0
    finally:
        world.close()


def test_adapt_gains_switches_the_compensation_not_the_estimate():
    scenario = load_scenario(Path(__file__).parent / "scenarios" / "tiny.toml")
    world = World(scenario, seed=0)
    try:
        on = Supervisor(scenario, OraclePerception(world))
        off = Supervisor(
            scenario, OraclePerception(world), config=SupervisorConfig(adapt_gains=False)
        )
        assert on.arm.adaptation.config.enabled and not off.arm.adaptation.config.enabled
    finally:
        world.close()
    with pytest.raises(ConfigError, match="adapt_gains"):
        SupervisorConfig(adapt_gains=1)


@pytest.mark.parametrize(
    ("delivered", "onset", "expected"),
    [([1, 1, 0.5, 1.0], 2, 1), ([1, 1, 1, 1], 2, 0), ([1, 0.5, 0.5], 1, None), ([0.5], 0, None)],
)
def test_wear_recovery_counts_episodes_from_the_onset(delivered, onset, expected):
    from adaptarm.benchmarks.wear import recovery

    assert recovery(delivered, onset) == expected


# ------------------------------------------------------------------------------ joint friction
@settings(max_examples=40, deadline=None)
@given(
    coulomb=st.floats(0.0, 1.5),
    viscous=st.floats(0.0, 3.0),
    seed=st.integers(0, 2**31 - 1),
)
def test_friction_fit_recovers_coulomb_and_viscous_terms(coulomb, viscous, seed):
    """Residuals c·sign(v) + b·v (+ noise) at random speeds give back c and b."""
    rng = np.random.default_rng(seed)
    est = JointFrictionEstimator(0.002, n=2)
    for _ in range(4000):
        v = rng.uniform(-1.0, 1.0, 2)
        est.update(coulomb * np.sign(v) + viscous * v + rng.normal(0, 0.05, 2), v)
    np.testing.assert_allclose(est.coulomb, coulomb, atol=0.05)
    np.testing.assert_allclose(est.viscous, viscous, atol=0.1)


def test_friction_fit_skips_rest_and_bad_samples_and_can_be_off():
    """At rest, NaN or disabled: no evidence, no compensation; the estimate is clipped."""
    est = JointFrictionEstimator(0.002, n=1)
    for _ in range(1000):
        est.update([5.0], [0.001])  # slower than min_speed: the sign is not defined
        est.update([math.nan], [0.5])
    assert est.coulomb[0] == 0.0 and est.viscous[0] == 0.0
    for _ in range(5000):
        est.update([50.0], [0.5])  # beyond any friction: clipped
    cfg = est.config
    assert est.coulomb[0] <= cfg.coulomb_max and est.viscous[0] <= cfg.viscous_max
    assert est.compensation(np.array([0.3]))[0] > 0
    off = JointFrictionEstimator(0.002, FrictionAdaptationConfig(enabled=False), n=1)
    off.coulomb[:] = 1.0
    assert off.compensation(np.array([0.3]))[0] == 0.0
    with pytest.raises(ConfigError, match="min_speed"):
        FrictionAdaptationConfig(min_speed=0.0)
    with pytest.raises(ConfigError, match="adapt_friction"):
        SupervisorConfig(adapt_friction="yes")


@pytest.mark.parametrize("adapt", [True, False])
def test_a_worn_arm_reaches_its_grasp_only_with_friction_compensation(adapt):
    """3× joint friction (the wear disturbance) left the arm 9 mm short of a grasp pose.

    The MPC re-plans from the measured state, so near a target its first node is a small step
    ahead and the impedance's pull over it is below the joints' dry friction: a finger landed
    on the metal cylinder (``grasp_failed``, ``reason: contact``) on both attempts. With the
    friction fitted from the torque residuals and fed forward, the cylinder is grasped.
    """
    from adaptarm.policies.disturbances import disturbance

    base = load_scenario("default")
    cylinder = tuple(o for o in base.objects if o.name == "metal_cylinder")
    scenario = disturbance("wear").apply(dataclasses.replace(base, objects=cylinder))
    config = SupervisorConfig(episode_time=6.0, max_attempts=1, adapt_friction=adapt)
    with supervised_episode(scenario, config) as (sup, events, _):
        kinds = [(e["event"], e.get("reason")) for e in events if "grasp" in e["event"]]
        if adapt:
            assert ("grasped", None) in kinds, kinds
            # the worn 0.3 N m, roughly (model errors of the shoulder joints show up too)
            assert 0.15 < float(np.median(sup.arm.friction.coulomb)) < 0.6
        else:
            assert ("grasp_failed", "contact") in kinds, kinds
        assert sup.safety.report.total == 0, sup.safety.report.counts
