"""The MuJoCo world: scenes build, objects rest, sensors tell the truth, events fire, NaN stops."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from adaptarm.controller.impedance import JointImpedance
from adaptarm.errors import ConfigError, SimulationError
from adaptarm.models import constants as C
from adaptarm.models.robot import Q_READY
from adaptarm.sim.gripper import GripperCommand
from adaptarm.sim.scenario import (
    DisturbanceSpec,
    SensorNoiseSpec,
    list_scenarios,
    load_scenario,
)
from adaptarm.sim.world import World


@pytest.fixture(scope="module")
def default_world():
    world = World(load_scenario("default"), seed=0)
    yield world
    world.close()


def _hold(world: World, seconds: float, gripper: GripperCommand | None = None) -> None:
    """Hold the arm at its current reference with the impedance loop for ``seconds``."""
    controller = JointImpedance()
    q_ref = world.sensors().q
    zero = np.zeros(7)
    for _ in range(round(seconds / world.timestep)):
        s = world.sensors()
        tau = controller.torque(s.q, s.v, q_ref, zero, zero, s.gripper_width)
        world.step(tau, gripper)
        gripper = None


def _place_at_tcp(world: World, k: int, grip: GripperCommand) -> None:
    """Teleport object ``k`` to the TCP, aligned with it, between the open fingers; close on it.

    Gravity is compensated on the object while the fingers close (as if a person held it
    there), then switched back on.
    """
    adr = world.index.object_qpos[k]
    vadr = world.index.object_qvel[k]
    T_tcp = world.tcp_pose()
    # Its top 5 mm above the TCP, i.e. below the tops of the pads and clear of the hand.
    top = world.scenario.objects[k].half_height()
    world.data.qpos[adr : adr + 3] = T_tcp[:3, 3] + T_tcp[:3, 2] * (top - 0.005)
    # Aligned with the TCP frame: a box's faces then face the pads squarely.
    mujoco.mju_mat2Quat(world.data.qpos[adr + 3 : adr + 7], T_tcp[:3, :3].ravel())
    world.data.qvel[vadr : vadr + 6] = 0.0
    mujoco.mj_forward(world.model, world.data)
    body = world.index.object_bodies[k]
    world.data.xfrc_applied[body, 2] = world.model.body_mass[body] * -world.model.opt.gravity[2]
    try:
        _hold(world, 0.5, grip)
    finally:
        world.data.xfrc_applied[body, 2] = 0.0


@pytest.mark.parametrize("name", list_scenarios())
def test_every_builtin_scenario_builds_and_rests(name):
    """Every built-in scene compiles, and its objects stay put for 0.5 s (no divergence)."""
    scenario = load_scenario(name)
    with World(scenario, seed=1) as world:
        assert world.model.opt.timestep == scenario.sim.timestep
        assert world.model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        before = [s.position.copy() for s in world.truth()]
        speeds = {o.name: np.hypot(*o.velocity) for o in scenario.objects}
        pushed = {o.name for o in scenario.objects if o.pushes}
        _hold(world, 0.5)
        for state, p0 in zip(world.truth(), before, strict=True):
            if speeds[state.name] == 0.0 and state.name not in pushed:
                assert np.linalg.norm(state.position - p0) < 0.005, state.name
            assert not state.damaged and not state.dropped


def test_arm_holds_ready_pose_and_sensors_read_truth(default_world):
    """Without noise, joint sensors equal the state and the wrist F/T reads the hand's weight."""
    world = default_world
    world.reset(seed=0)
    _hold(world, 0.3)
    s = world.sensors()
    np.testing.assert_allclose(s.q, world.data.qpos[:7])
    np.testing.assert_allclose(s.v, world.data.qvel[:7])
    np.testing.assert_allclose(s.q, Q_READY, atol=2e-3)
    hand_mass = sum(
        world.model.body_mass[world.model.body(n).id]
        for n in (C.HAND_BODY, C.LEFT_FINGER, C.RIGHT_FINGER)
    )
    assert np.linalg.norm(s.wrist_force) == pytest.approx(hand_mass * 9.81, rel=0.02)
    assert s.gripper_width == pytest.approx(0.08, abs=1e-3)
    np.testing.assert_allclose(s.finger_forces, 0.0)


def test_proximity_sees_the_table_below_the_hand(default_world):
    """The rangefinder's distance equals the height of its site above what lies below it."""
    world = default_world
    world.reset(seed=0, randomize=False)
    site = world.model.site(C.RANGE_SITE).id
    p = world.data.site_xpos[site]
    z_axis = world.data.site_xmat[site].reshape(3, 3)[:, 2]
    assert z_axis[2] < -0.99  # the hand points down at the ready pose
    s = world.sensors()
    hit_z = p[2] + s.proximity * z_axis[2]
    # It hits the table (z = 0) or the top of an object standing there.
    assert -1e-6 <= hit_z <= 0.13


def test_the_palm_zones_see_the_cell_past_the_robot_and_update_at_their_rate(default_world):
    """Each zone's distance is that of its ray from the palm to the cell, never to the hand.

    Checked against MuJoCo's own ray cast (all geoms) zone by zone: where that ray first meets
    the robot (a finger, with the hand open over the table), the zone reads farther, past it.
    Between updates (60 Hz) a reading is held; a dropout makes every zone NaN.
    """
    from adaptarm.models.robot import palm_zone_directions

    world = default_world
    world.reset(seed=0, randomize=False)
    s = world.sensors()
    site = world.model.site(C.RANGE_SITE).id
    origin = world.data.site_xpos[site].copy()
    R = world.data.site_xmat[site].reshape(3, 3)
    dirs = palm_zone_directions() @ R.T
    assert s.zones.shape == (C.PALM_ZONES_PER_SIDE**2,) and s.zones_valid
    geom = np.zeros(1, dtype=np.int32)
    for i, u in enumerate(dirs):
        d_all = mujoco.mj_ray(world.model, world.data, origin, u, None, 1, -1, geom)
        if d_all >= 0 and not world._geom_is_robot[geom[0]]:
            assert s.zones[i] == pytest.approx(d_all, abs=1e-9)
        else:
            assert s.zones[i] > max(d_all, 0.0)
        hit_z = origin[2] + s.zones[i] * u[2]
        assert -1e-6 <= hit_z <= 0.13  # the table or an object's top
    # 60 Hz: the next steps hold the reading, then a new one comes
    world.step(np.zeros(7))
    assert world.sensors().zones_time == s.zones_time
    for _ in range(int(C.PALM_ZONES_PERIOD / world.timestep) + 1):
        world.step(np.zeros(7))
    assert world.sensors().zones_time > s.zones_time
    base = load_scenario("default")
    noise = SensorNoiseSpec(dropout_probability=0.5)
    scenario = dataclasses.replace(base, disturbances=DisturbanceSpec(sensors=noise))
    with World(scenario, seed=3) as noisy:
        readings = []
        for _ in range(400):
            noisy.step(np.zeros(7))
            readings.append(noisy.sensors())
    updates = {r.zones_time: r for r in readings}.values()
    dropped = [r for r in updates if not r.zones_valid]
    assert 0.25 < len(dropped) / len(updates) < 0.75
    assert all(np.isnan(r.zones).all() for r in dropped)


def test_gripper_squeezes_with_the_commanded_force(default_world):
    """A grasp closes to the object and each pad then presses with the commanded force."""
    world = default_world
    world.reset(seed=0, randomize=False)
    k = world.index.object_names.index("wood_block")
    _place_at_tcp(world, k, GripperCommand(width=0.0, force=25.0, speed=0.1))
    _hold(world, 0.5)
    s = world.sensors()
    state = world.truth()[k]
    p_in_hand = state.position.copy()
    assert s.gripper_width == pytest.approx(0.05, abs=2e-3)  # the block is 50 mm wide
    np.testing.assert_allclose(s.finger_forces, 25.0, rtol=0.1)
    assert state.held and not state.damaged and not state.dropped
    # It hangs in the hand: it slips less than 1 mm in a further 0.5 s of gravity.
    _hold(world, 0.5)
    assert np.linalg.norm(world.truth()[k].position - p_in_hand) < 0.001


def test_squeezing_past_the_crush_limit_damages_the_object(default_world):
    """Foam (crush limit 8 N) pressed with 60 N is marked damaged, with an event."""
    world = default_world
    world.reset(seed=0, randomize=False)
    k = world.index.object_names.index("foam_ball")
    _place_at_tcp(world, k, GripperCommand(width=0.0, force=60.0, speed=0.1))
    state = world.truth()[k]
    assert state.damaged
    assert state.peak_force > world.scenario.objects[k].crush_limit(world.catalog)
    assert world.counters.crush_events == 1
    assert any(e["event"] == "object_crushed" for e in world.counters.events)


def test_a_weak_grip_drops_the_object(default_world):
    """The metal cylinder (0.42 kg, μ 0.35) held with 1 N slips out: a drop event."""
    world = default_world
    world.reset(seed=0, randomize=False)
    k = world.index.object_names.index("metal_cylinder")
    _place_at_tcp(world, k, GripperCommand(width=0.0, force=50.0, speed=0.1))
    assert world.truth()[k].held
    _hold(world, 0.8, GripperCommand(width=0.0, force=1.0, speed=0.1))
    state = world.truth()[k]
    assert state.dropped and not state.held
    assert world.counters.drop_events == 1


def test_object_in_its_bin_is_reported_delivered(default_world):
    """An object dropped into a bin and at rest is reported in that bin."""
    world = default_world
    world.reset(seed=0, randomize=False)
    k = world.index.object_names.index("wood_block")
    target = world.scenario.bin_for("wood")
    adr = world.index.object_qpos[k]
    world.data.qpos[adr : adr + 3] = (*target.position, 0.06)
    _hold(world, 1.0)
    assert world.truth()[k].bin == target.name
    assert all(s.bin is None for i, s in enumerate(world.truth()) if i != k)


def test_nonfinite_command_is_rejected_before_mujoco(default_world):
    """A NaN torque raises SimulationError and never reaches data.ctrl."""
    world = default_world
    world.reset(seed=0)
    before = world.data.ctrl.copy()
    t0 = world.time
    with pytest.raises(SimulationError, match="finite") as info:
        world.step(np.array([0, 0, np.nan, 0, 0, 0, 0]))
    assert info.value.reason == "nonfinite_command"
    np.testing.assert_array_equal(world.data.ctrl, before)
    assert world.time == t0
    with pytest.raises(SimulationError, match="7 finite"):
        world.step(np.zeros(6))


def test_bad_gripper_command_is_rejected(default_world):
    """A hand command outside the Franka Hand's range raises ConfigError naming the field."""
    world = default_world
    world.reset(seed=0)
    with pytest.raises(ConfigError, match=r"gripper\.force"):
        world.step(np.zeros(7), GripperCommand(width=0.02, force=500.0))
    with pytest.raises(ConfigError, match=r"gripper\.width"):
        world.step(np.zeros(7), GripperCommand(width=float("nan")))


def test_over_limit_torque_is_clipped_and_counted(default_world):
    """A torque above τmax is applied as τmax and counted as a saturation."""
    world = default_world
    world.reset(seed=0)
    world.step(np.array([500.0, 0, 0, 0, 0, 0, 0]))
    assert world.counters.torque_saturations == 1
    assert world.data.ctrl[0] == pytest.approx(87.0)


def test_divergence_raises_instead_of_silent_reset(default_world):
    """A state MuJoCo flags (BADQVEL) stops the episode with a typed error.

    The error carries the time the diverging step was to reach, not the clock of the state
    MuJoCo reset (which restarts at zero).
    """
    world = default_world
    world.reset(seed=0)
    world.step(np.zeros(7), n=250)
    world.data.qvel[0] = 1e12
    with pytest.raises(SimulationError, match=r"diverged at t = 0\.251 s") as info:
        world.step(np.zeros(7))
    assert info.value.reason in {"badqvel", "badqacc", "badqpos"}
    assert info.value.time == pytest.approx(0.251)


def test_sensor_noise_matches_the_scenario():
    """Joint noise has the scenario's standard deviation; F/T carries its bias; dropouts are NaN."""
    base = load_scenario("default")
    noise = SensorNoiseSpec(
        joint_position_std=0.01, ft_force_bias=(1.0, -2.0, 0.5), dropout_probability=0.3
    )
    scenario = dataclasses.replace(base, disturbances=DisturbanceSpec(sensors=noise))
    with World(scenario, seed=3) as world:
        readings = [world.sensors() for _ in range(400)]
    err = np.array([r.q - world.data.qpos[:7] for r in readings])
    assert err.std() == pytest.approx(0.01, rel=0.1)
    valid = [r for r in readings if r.ft_valid]
    dropped = [r for r in readings if not r.ft_valid]
    assert 0.2 < len(dropped) / len(readings) < 0.4
    assert all(np.isnan(r.wrist_force).all() for r in dropped)
    clean = World(base, seed=3)
    f_true = clean.sensors().wrist_force
    clean.close()
    np.testing.assert_allclose(valid[0].wrist_force - f_true, (1.0, -2.0, 0.5), atol=1e-6)


def test_same_seed_same_world():
    """Two worlds with one seed place the objects identically and read the same noise."""
    scenario = load_scenario("default")
    noisy = dataclasses.replace(
        scenario,
        disturbances=DisturbanceSpec(sensors=SensorNoiseSpec(joint_position_std=0.01)),
    )
    runs = []
    for _ in range(2):
        with World(noisy, seed=11) as world:
            runs.append(([s.position for s in world.truth()], world.sensors().q))
    for a, b in zip(runs[0][0], runs[1][0], strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    with World(noisy, seed=12) as world:
        other = [s.position for s in world.truth()]
    assert any(np.linalg.norm(a - b) > 1e-6 for a, b in zip(runs[0][0], other, strict=True))


def test_arm_wear_applies_from_its_onset_episode():
    """worn-arm scales joint damping/friction and actuator gain only from wear_onset_episode."""
    scenario = load_scenario("worn-arm")
    dist = scenario.disturbances
    with World(scenario, seed=0) as world:
        nominal = world.model.dof_damping[:7].copy(), world.model.actuator_gear[:7, 0].copy()
        world.reset(episode=dist.wear_onset_episode)
        np.testing.assert_allclose(
            world.model.dof_damping[:7], nominal[0] * dist.joint_damping_scale
        )
        np.testing.assert_allclose(
            world.model.actuator_gear[:7, 0], nominal[1] * dist.actuator_gain_scale
        )
        world.reset(episode=0)
        np.testing.assert_allclose(world.model.dof_damping[:7], nominal[0])


def test_payload_and_friction_mismatch_change_the_world_only():
    """payload_mass_scale and friction_scale change the simulated objects, not the catalog."""
    base = load_scenario("default")
    scenario = dataclasses.replace(
        base, disturbances=DisturbanceSpec(payload_mass_scale=1.5, friction_scale=0.5)
    )
    with World(base) as w0, World(scenario) as w1:
        for k, obj in enumerate(base.objects):
            g = w0.index.object_geoms[k]
            b = w0.index.object_bodies[k]
            assert w1.model.body_mass[b] == pytest.approx(1.5 * w0.model.body_mass[b])
            assert w1.model.geom_friction[g, 0] == pytest.approx(0.5 * w0.model.geom_friction[g, 0])
            assert w0.model.body_mass[b] == pytest.approx(obj.mass_kg(w0.catalog))


def test_pushes_drive_the_object_for_their_duration():
    """In `moving`, a push slides its object at the push velocity (on average), then it stops.

    A sliding box chatters on the table in MuJoCo (±20 % in instantaneous speed), so the test
    checks the mean velocity over the push and the distance travelled.
    """
    scenario = load_scenario("moving")
    k, obj = next((k, o) for k, o in enumerate(scenario.objects) if o.pushes)
    push = obj.pushes[0]
    with World(scenario, seed=0) as world:
        world.reset(seed=0, randomize=False)
        _hold(world, push.time - 0.1)
        start = world.truth()[k].position.copy()
        _hold(world, 0.3)
        assert any(e["event"] == "object_pushed" for e in world.counters.events)
        p0, t0 = world.truth()[k].position.copy(), world.time
        _hold(world, push.duration - 0.4)
        mean_velocity = (world.truth()[k].position - p0)[:2] / (world.time - t0)
        _hold(world, 0.5)
        vadr = world.index.object_qvel[k]
        assert np.linalg.norm(world.data.qvel[vadr : vadr + 2]) < 1e-3
        moved = world.truth()[k].position - start
    np.testing.assert_allclose(mean_velocity, push.velocity, atol=0.1 * np.hypot(*push.velocity))
    np.testing.assert_allclose(moved[:2], push.displacement(), atol=0.01)
