"""Fault injection, watchdogs and safe stops: a fast subset of ``benchmarks/faults.py``.

Each episode case runs one episode of the one-object scenario ``tests/scenarios/tiny.toml``
with one fault and the ground-truth perception (tests/oracle.py), and checks the outcome the
fault table in docs/faults.md promises: no crash, no safety violation, no crushed object; a
recoverable fault still sorts the object; an impossible one ends in a safe stop or a report;
every injection and detection is an event with a code, counted in metrics.json. The cases
marked ``expensive`` are the rest of the suite's faults (``pytest -m expensive``).
"""

from __future__ import annotations

import dataclasses
import gzip
import json
import math
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from oracle import OraclePerception

from adaptarm.api import RunResult, run
from adaptarm.benchmarks.faults import SUITE, evaluate, exercised, with_fault
from adaptarm.controller.adaptation import ActuatorGainEstimator, GainAdaptationConfig
from adaptarm.controller.arm import ArmController
from adaptarm.controller.supervisor import SupervisorConfig
from adaptarm.controller.watchdog import GuardedIk, GuardedPerception, GuardedRobot, Watchdog
from adaptarm.errors import ConfigError, NoSolutionFound, SafeStop
from adaptarm.runlog import read_events, to_json
from adaptarm.sim.faults import FaultInjector, FaultSpec, SensorFaults
from adaptarm.sim.gripper import GripperCommand
from adaptarm.sim.scenario import load_scenario
from adaptarm.sim.world import World

TINY = Path(__file__).parent / "scenarios" / "tiny.toml"
BRIEF = Path(__file__).parent / "scenarios" / "brief.toml"  # tiny, 5 s an episode

#: (suite name, the detection codes of which one must appear, or None). The fast subset first.
FAST = [
    ("camera_black", ("W_FRAME_BLACK",)),
    ("command_nan_short", ("W_COMMAND_INVALID",)),
    ("joint_unresponsive", ("W_ACTUATOR_FAILED", "W_TRACKING")),
    ("sim_divergence", None),
    ("actuator_degraded", ("W_ACTUATOR_GAIN",)),
    ("ik_failure", ("W_IK_FAILED",)),
    ("mpc_failure_short", ("W_MPC_HOLD",)),
    # sporadic missed deadlines: the last good plan each time, never a hold
    ("mpc_timeout_sporadic", None),
    # the rangefinder watches the blind end of every grasp: lost, it must never stop one
    ("proximity_dropout", ("W_PROXIMITY_NONFINITE",)),
]
EXPENSIVE = [
    ("camera_drop_single", ("W_FRAME_DROPPED",)),
    ("camera_drop_wrist", ("W_FRAME_DROPPED",)),
    ("ft_dropout", ("W_FT_NONFINITE",)),
    ("command_delay_2", None),
    ("fingertip_stuck", ("W_FINGERS_IMPLAUSIBLE",)),
    ("object_push", None),
    ("object_slip", None),
]
CASES = FAST + [pytest.param(*case, marks=pytest.mark.expensive) for case in EXPENSIVE]


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    """One seeded episode per fault, played once per module: (outcome, events, metrics)."""
    played: dict[str, tuple[dict, list[dict], dict]] = {}

    def play(name: str) -> tuple[dict, list[dict], dict]:
        if name not in played:
            table, expectation = SUITE[name]
            out = tmp_path_factory.mktemp(name)
            result = run(
                with_fault(load_scenario(TINY), table),
                episodes=1,
                seed=11,
                out=out,
                perception_factory=OraclePerception,
            )
            events = read_events(out / "events.jsonl")
            metrics = json.loads((out / "metrics.json").read_text())
            played[name] = (evaluate(result, expectation), events, metrics)
        return played[name]

    return play


@pytest.mark.parametrize(("name", "codes"), CASES)
def test_fault_outcome(episode, name, codes):
    """The fault gets its promised outcome, and its events and counts are written.

    Every fault: no crash, no safety violation, nothing crushed; ``recover`` faults deliver
    the object, ``stop`` faults end in a safe stop or a report.
    """
    table, expectation = SUITE[name]
    outcome, events, metrics = episode(name)
    assert outcome["passed"], outcome
    assert outcome["crashes"] == 0
    assert outcome["safety_violations"] == 0 and outcome["damaged"] == 0, outcome
    injected = [e for e in events if e["event"] == "fault_injected"]
    assert [e["code"] for e in injected] == ["F_" + table["kind"].upper()]
    assert metrics["faults_by_kind"] == {table["kind"]: 1}
    # the fault was exercised: it changed readings, frames, solves, commands or the model
    cleared = [e for e in events if e["event"] == "fault_cleared"]
    assert cleared and all(e["hits"] > 0 for e in cleared), cleared
    if codes is not None:
        found = {e["code"] for e in events if e["event"] == "fault_detected"}
        assert found & set(codes), (found, codes)
        assert sum(metrics["detections_by_code"].get(c, 0) for c in codes) >= 1
    if expectation == "stop" and metrics["safe_stops"]:
        stops = [e for e in events if e["event"] == "safe_stop"]
        assert len(stops) == metrics["safe_stops"] == 1
        assert stops[0]["code"].startswith("W_")


def test_exercised_counts_the_episodes_a_fault_changed_something_in(tmp_path):
    """The suite's ``hit`` column: episodes with a ``fault_cleared`` of hits > 0.

    Torn lines and other events are ignored; a missing events file reads 0.
    """
    lines = [
        {"t": 2.0, "episode": 0, "event": "fault_cleared", "code": "F_X", "hits": 0},
        {"t": 2.0, "episode": 1, "event": "fault_cleared", "code": "F_X", "hits": 2},
        {"t": 3.0, "episode": 1, "event": "fault_cleared", "code": "F_X", "hits": 1},
        {"t": 1.0, "episode": 2, "event": "fault_detected", "code": "W_X", "hits": 5},
        {"t": 2.0, "episode": 3, "event": "fault_cleared", "code": "F_X", "hits": 7},
    ]
    path = tmp_path / "events.jsonl"
    text = "".join(json.dumps(e) + "\n" for e in lines)
    path.write_text(text + '{"t": 4.0, "episode": 4, "event": "fault_cleared", "hi')
    assert exercised(path) == 2
    assert exercised(path, episodes={0, 1, 2}) == 1  # episode 3 not recorded: unfinished
    assert exercised(tmp_path / "missing.jsonl") == 0
    gz = tmp_path / "events.jsonl.gz"  # an archived run's events
    with gzip.open(gz, "wt", encoding="utf-8") as handle:
        handle.write(text)
    assert exercised(gz) == 2


def test_divergence_stop_is_logged_at_the_time_it_happened(episode):
    """A diverged simulation's safe stop carries the time of the divergence (the fault at 3.0 s).

    Not the clock of the state MuJoCo reset, which restarts at zero (it read 0.001 s).
    """
    _, events, _ = episode("sim_divergence")
    (stop,) = [e for e in events if e["event"] == "safe_stop"]
    assert stop["code"].startswith("W_SIM_BAD")
    assert stop["t"] == pytest.approx(3.0, abs=0.005)
    assert f"at t = {stop['t']:.3f} s" in stop["reason"]


def test_injected_ik_failure_is_a_safe_stop_not_out_of_reach(episode):
    """An IK solver that keeps failing stops the episode safely (``W_IK_FAILED``).

    The object is not reported: a solver failure is not a property of the object.
    """
    outcome, events, _ = episode("ik_failure")
    assert outcome["safe_stops_by_code"] == {"W_IK_FAILED": 1}
    assert not [e for e in events if e["event"] == "infeasible"]


def test_actuator_degraded_is_compensated(episode):
    """Under gain × 0.7 the object is delivered with no safety violation, gains reported."""
    outcome, events, _ = episode("actuator_degraded")
    assert outcome["success"] == 1.0 and outcome["safe_stops"] == 0, outcome
    onset = next(e for e in events if e.get("code") == "W_ACTUATOR_GAIN")
    assert min(onset["gains"]) < 1.0 - 0.15


def test_the_push_on_a_held_object_ends_when_the_pads_leave_it():
    """``object_push`` pushes an object only while a pad touches it.

    Not through the grader's hysteresis after the hand opened: a released foam ball was thrown
    into the bin's wall.
    """
    world = World(load_scenario(TINY), seed=0)
    faulty = SensorFaults(world, FaultInjector((FaultSpec(kind="object_push", magnitude=2.0),)))
    faulty.reset(seed=0)
    body = world.index.object_bodies[0]
    flags = world._flags[0]
    flags.held, flags.free_steps = True, 0  # in the hand: a pad touched it at the last step
    world._any_held = True
    tau = world.data.qfrc_bias[world._arm_dof].copy()
    faulty.step(tau)
    assert world.data.xfrc_applied[body, 1] == 2.0
    assert flags.held and flags.free_steps == 1  # no pad on it in this world: released
    faulty.step(tau)
    assert flags.held  # still "held" for the grader (LOSE_STEPS), but no longer pushed
    assert world.data.xfrc_applied[body, 1] == 0.0
    world.close()


def test_safe_hold_stops_the_arm():
    """A safe stop holds the arm: joint speeds after the hold are ≈ 0 (< 0.05 rad/s)."""
    world = World(load_scenario(TINY), seed=0)
    from adaptarm.controller.arm import ArmController
    from adaptarm.controller.watchdog import GuardedRobot

    arm = ArmController(world.timestep)
    watchdog = Watchdog(world.limits.tau_max, clock=lambda: world.time)
    robot = GuardedRobot(world, watchdog)
    s = world.sensors()
    arm.reset(s.time, s.q, s.v)
    fields = watchdog.safe_hold(robot, arm, SafeStop("W_TEST", "test"))
    assert fields["outcome"] == "held"
    assert fields["joint_speed_after"] < 0.05
    world.close()


def test_watchdog_flags_nonfinite_and_stuck_readings():
    """Non-finite, stuck and frozen streams are each detected by their own check.

    NaN F/T is marked invalid at once; the same non-zero fingertip value while the joints move
    is stuck after ``stuck_readings`` readings; a frame with an old time stamp is frozen.
    """
    world = World(load_scenario(TINY), seed=0)
    injector = FaultInjector(
        (FaultSpec(kind="ft_dropout"), FaultSpec(kind="fingertip_bias", magnitude=1.0))
    )
    faulty = SensorFaults(world, injector)
    faulty.reset(seed=0)
    watchdog = Watchdog(world.limits.tau_max, clock=lambda: world.time)
    s = watchdog.check_sensors(faulty.sensors())
    assert not s.ft_valid and np.all(np.isnan(s.wrist_force))
    assert watchdog.counters.detections["W_FT_NONFINITE"] == 1
    stuck = None
    for _ in range(watchdog.config.stuck_readings + 2):
        world.data.qpos[0] += 1e-4  # the joints move, the fingertip reading does not
        world.data.time += world.timestep
        stuck = watchdog.check_sensors(faulty.sensors())
    assert stuck is not None and not stuck.fingers_valid
    assert "W_FINGERS_STUCK" in watchdog.counters.detections
    frame = world.render("overhead", 64, 48)
    q = world.sensors().q
    assert watchdog.frame_problem("overhead", frame, q) is None
    watchdog.guard_frame("overhead", lambda: frame, q)
    world.data.time += 0.1
    assert watchdog.frame_problem("overhead", frame, q) == "W_FRAME_FROZEN"
    world.close()


def test_command_faults_never_reach_the_world():
    """A NaN or huge command is replaced by the last good one; persistent ones stop safely."""
    watchdog = Watchdog(np.full(7, 87.0))
    good = np.ones(7)
    assert np.array_equal(watchdog.check_command(good), good)
    bad = good.copy()
    bad[2] = math.nan
    assert np.array_equal(watchdog.check_command(bad), good)
    huge = good * 1e6
    assert np.array_equal(watchdog.check_command(huge), good)
    with pytest.raises(SafeStop, match="invalid torque commands"):
        for _ in range(watchdog.config.max_bad_commands + 1):
            watchdog.check_command(bad)


def test_mpc_hold_pauses_the_move_and_recovers(episode):
    """A 0.6 s MPC outage holds the arm, then the move goes on: delivered, no safe stop.

    The paused straight-line reference (its ``t0`` shifted while held) keeps the arm from
    rushing after a reference that ran on: no safety violation either.
    """
    outcome, events, _ = episode("mpc_failure_short")
    assert outcome["success"] == 1.0 and outcome["safe_stops"] == 0, outcome
    assert any(e["event"] == "recovered" and e.get("code") == "W_MPC_HOLD" for e in events)


def test_sporadic_mpc_timeouts_shift_the_plan_without_a_hold(episode):
    """5 % of the solves missing their deadline: each uses the last good plan, none holds.

    Dozens of solves of the episode time out (the fault counts them), none five in a row (the
    MPC's ``max_failures``), so the arm never holds and the object is delivered.
    """
    outcome, events, _ = episode("mpc_timeout_sporadic")
    assert outcome["success"] == 1.0 and outcome["safe_stops"] == 0, outcome
    (cleared,) = [e for e in events if e["event"] == "fault_cleared"]
    assert cleared["hits"] >= 10, cleared
    assert not any(e.get("code") == "W_MPC_HOLD" for e in events)


def test_gain_estimator_converges_and_compensates():
    """The gain fit finds a weak drive and compensates it; a nominal drive stays exactly 1.

    Measured = 0.7 × commanded: the fit reaches 0.7 (±1 %), and the compensated command makes
    the joint apply the wanted torque. Measured = commanded keeps the gain exactly 1.
    """
    rng = np.random.default_rng(0)
    est = ActuatorGainEstimator(0.001)
    for _ in range(1000):
        c = rng.uniform(-30.0, 30.0, 7)
        est.update(c, 0.7 * c)
    assert np.allclose(est.gain, 0.7, rtol=0.01)
    tau = np.full(7, 10.0)
    assert np.allclose(0.7 * est.compensate(tau), tau, rtol=0.01)
    nominal = ActuatorGainEstimator(0.001)
    for _ in range(100):
        c = rng.uniform(-30.0, 30.0, 7)
        nominal.update(c, c)
    assert np.array_equal(nominal.gain, np.ones(7))
    nominal.update(np.ones(7), np.full(7, np.nan))  # a dropout is not evidence
    assert np.array_equal(nominal.gain, np.ones(7))


def test_gain_adaptation_config_is_validated():
    """Each setting outside its range is a ConfigError naming the field."""
    with pytest.raises(ConfigError, match="gain_min"):
        GainAdaptationConfig(gain_min=0.0)
    with pytest.raises(ConfigError, match="time_constant"):
        GainAdaptationConfig(time_constant=math.nan)
    with pytest.raises(ConfigError, match="gain_max"):
        GainAdaptationConfig(gain_max=0.5)


def test_adaptation_holds_the_arm_with_weak_actuators():
    """With the measured torques fed back, weak drives hold the pose 5× closer than without.

    Gain × 0.7 on every joint, no MPC: the impedance alone holds the start configuration.
    """
    sag = {}
    for adapt in (False, True):
        world = World(load_scenario(TINY), seed=0)
        faulty = SensorFaults(world, FaultInjector((FaultSpec(kind="actuator_degraded"),)))
        faulty.reset(seed=0)
        arm = ArmController(world.timestep)
        s = faulty.sensors()
        q0 = s.q.copy()
        arm.reset(s.time, s.q, s.v)
        for _ in range(800):
            tau = arm.step(s.time, s.q, s.v, s.gripper_width, s.tau if adapt else None)
            faulty.step(tau)
            s = faulty.sensors()
        sag[adapt] = float(np.max(np.abs(s.q - q0)))
        world.close()
    assert sag[True] < 0.2 * sag[False], sag


def _arm_stub(**fields):
    base = {"reference": None, "counters": SimpleNamespace(ticks=0), "saturated": False}
    return SimpleNamespace(**{**base, **fields})


def test_watchdog_stops_on_failed_drive_and_saturation():
    """A failed drive and a saturated command stop safely; a weak drive is only reported.

    A gain below ``gain_stop`` for ``gain_time`` is ``W_ACTUATOR_FAILED``; a command clipped
    to τmax for ``saturation_time`` is ``W_TORQUE_SATURATED``; a gain off by more than
    ``gain_tolerance`` is reported once (``W_ACTUATOR_GAIN``) without a stop.
    """
    clock = {"t": 0.0}
    wd = Watchdog(np.full(7, 87.0), clock=lambda: clock["t"])
    s = SimpleNamespace(time=0.0, q=np.zeros(7))
    wd.bind(_arm_stub(gains=np.array([1.0, 0.7, 1, 1, 1, 1, 1])))
    for k in range(300):
        clock["t"] = s.time = 0.001 * k
        wd.check_loop(s)
    assert wd.counters.detections == {"W_ACTUATOR_GAIN": 1}
    wd.bind(_arm_stub(gains=np.array([1.0, 0.3, 1, 1, 1, 1, 1])))
    with pytest.raises(SafeStop, match="drive has failed") as stop:
        for k in range(300, 600):
            clock["t"] = s.time = 0.001 * k
            wd.check_loop(s)
    assert stop.value.code == "W_ACTUATOR_FAILED"
    wd.reset(1)
    wd.bind(_arm_stub(gains=np.ones(7), saturated=True))
    with pytest.raises(SafeStop, match="τmax") as stop:
        for k in range(1000):
            clock["t"] = s.time = 0.001 * k
            wd.check_loop(s)
    assert stop.value.code == "W_TORQUE_SATURATED"
    assert clock["t"] >= wd.config.saturation_time


def test_guarded_ik_retries_then_stops():
    """IK solver failures are retried, then stop safely; ``unreachable`` passes through.

    A retry that converges is used; failures on every try are a ``W_IK_FAILED`` safe stop.
    """
    calls = []

    class FlakyIk:
        def __init__(self, statuses):
            self.statuses = list(statuses)

        def solve(self, T, q0=None, max_iters=None):
            calls.append(q0)
            status = self.statuses.pop(0) if self.statuses else "ok"
            if status != "ok":
                raise NoSolutionFound(f"no solution ({status})", status=status)
            return "solution"

    clock = {"t": 0.0}
    wd = Watchdog(np.full(7, 87.0), clock=lambda: clock["t"])
    assert GuardedIk(FlakyIk(["qp failed"]), wd).solve(np.eye(4), "q0") == "solution"
    assert calls == ["q0", None]  # the retry starts from the solver's own seeds
    clock["t"] = 1.0
    wd.finish()  # the episode ends with no IK call since: the recovery is reported then
    assert wd.counters.detections == {"W_IK_FAILED": 1} and wd.counters.recoveries == 1
    with pytest.raises(NoSolutionFound, match="unreachable"):
        GuardedIk(FlakyIk(["unreachable"]), wd).solve(np.eye(4))
    with pytest.raises(NoSolutionFound, match="unreachable"):
        GuardedIk(FlakyIk(["qp failed", "unreachable"]), wd).solve(np.eye(4))
    with pytest.raises(SafeStop, match="failed on 3 tries") as stop:
        GuardedIk(FlakyIk(["injected"] * 3), wd).solve(np.eye(4))
    assert stop.value.code == "W_IK_FAILED"


@pytest.mark.parametrize(
    ("kind", "status"), [("mpc_failure", "injected_failure"), ("mpc_timeout", "timeout")]
)
@pytest.mark.parametrize("probability", [None, 0.0, 0.25])
def test_mpc_faults_fail_each_solve_with_their_probability(kind, status, probability):
    """Each MPC solve while the fault is in force fails with its probability (default: all).

    Outside the fault's window every solve is the solver's own; the fault counts the solves it
    failed (``hits``).
    """
    spec = FaultSpec(kind=kind, start=1.0, duration=1.0, probability=probability)
    injector = FaultInjector((spec,))
    injector.reset(0, seed=7)
    clock = {"t": 0.0}
    mpc = SimpleNamespace(_solve_qp=lambda: (np.zeros(3), {"success": True, "return_status": "ok"}))
    injector.install_controller_faults(
        SimpleNamespace(mpc=mpc), SimpleNamespace(), lambda: clock["t"]
    )
    failed = {"before": 0, "during": 0, "after": 0}
    for k in range(3000):
        clock["t"] = 0.001 * k
        injector.update(clock["t"], lambda st: None, lambda st: None)
        _, stats = mpc._solve_qp()
        if not stats["success"]:
            assert stats["return_status"] == status
            failed["before" if k < 1000 else "during" if k < 2000 else "after"] += 1
    assert failed["before"] == failed["after"] == 0
    p = 1.0 if probability is None else probability
    assert abs(failed["during"] - 1000 * p) <= 4 * math.sqrt(1000 * p * (1 - p)) + 1e-9
    assert injector._states[0].hits == failed["during"]


def test_a_flickering_dropout_is_one_onset_and_one_recovery():
    """A wrist F/T that drops out on every other reading for 0.5 s is one fault, not hundreds.

    One ``fault_detected``; one ``recovered``, reported once the stream has been healthy for
    the debounce (0.1 s), stamped with when it became healthy and counting the onsets folded
    into it; a dropout after a longer healthy spell is a new onset, and one still
    flickering when the episode ends has not recovered.
    """
    world = World(load_scenario(TINY), seed=0)
    base = world.sensors()
    clock = {"t": 0.0}
    events: list[dict] = []
    wd = Watchdog(world.limits.tau_max, on_event=events.append, clock=lambda: clock["t"])

    def read(k: int, dropped: bool) -> None:
        clock["t"] = 0.001 * k
        force = np.full(3, np.nan) if dropped else base.wrist_force
        wd.check_sensors(dataclasses.replace(base, time=clock["t"], wrist_force=force))

    for k in range(500):
        read(k, dropped=k % 2 == 0)
    for k in range(500, 650):
        read(k, dropped=False)
    ft = [e for e in events if e.get("stream") == "ft"]
    assert [e["event"] for e in ft] == ["fault_detected", "recovered"]
    assert ft[0]["code"] == ft[1]["code"] == "W_FT_NONFINITE"
    assert ft[1]["since"] == pytest.approx(0.499) and 0.599 <= ft[1]["t"] <= 0.601
    assert ft[1]["repeats"] == 249
    read(700, dropped=True)  # healthy for 0.1 s since: a new onset
    read(701, dropped=False)
    assert wd.counters.detections["W_FT_NONFINITE"] == 2 and wd.counters.recoveries == 1
    wd.finish()  # healthy for 0 s at the end: still flickering, not recovered
    assert wd.counters.recoveries == 1


def test_fingertips_reading_nothing_while_squeezing_are_distrusted():
    """Fingertips that read nothing while the hand squeezes are distrusted for the episode.

    The width stays at 5 cm while commanded 0 and both fingertips read 0 N: after
    ``squeeze_time`` the stream is invalid, also once the hand opens; fingertips that read
    the squeeze force stay valid.
    """
    world = World(load_scenario(TINY), seed=0)
    base = world.sensors()
    for forces, distrusted in ((np.zeros(2), True), (np.full(2, 9.5), False)):
        clock = {"t": 0.0}
        wd = Watchdog(world.limits.tau_max, clock=lambda c=clock: c["t"])
        wd.gripper = GripperCommand(width=0.0, force=10.0, speed=0.1)
        s = base
        for k in range(400):
            clock["t"] = 0.001 * k
            reading = dataclasses.replace(
                base, time=clock["t"], gripper_width=0.05, finger_forces=forces
            )
            s = wd.check_sensors(reading)
        assert s.fingers_valid is not distrusted
        assert ("W_FINGERS_IMPLAUSIBLE" in wd.counters.detections) is distrusted
        if distrusted:
            wd.gripper = GripperCommand()  # open: not squeezing any more, still distrusted
            s = wd.check_sensors(dataclasses.replace(base, time=1.0, finger_forces=np.zeros(2)))
            assert not s.fingers_valid
    world.close()


def _dropped(frame):
    """The frame as a camera that delivered nothing hands it over: black, no depth."""
    return dataclasses.replace(
        frame, rgb=np.zeros_like(frame.rgb), depth=np.full_like(frame.depth, np.nan)
    )


def test_a_bad_frame_falls_back_to_the_other_camera():
    """A dropped wrist frame is replaced by an overhead frame when no younger one exists.

    With no other camera the frame is handed on as bad.
    """
    world = World(load_scenario(TINY), seed=0)
    q = world.sensors().q
    good = world.render("overhead", 64, 48)
    wrist = world.render("wrist", 64, 48)
    dropped = _dropped(wrist)
    wd = Watchdog(world.limits.tau_max, clock=lambda: world.time)
    frame = wd.guard_frame("wrist", lambda: dropped, q, ("overhead", lambda: good))
    assert frame is good and wd.is_bad(frame) is None
    assert wd.counters.frame_fallbacks == 1
    frame = wd.guard_frame("wrist", lambda: dropped, q)
    assert wd.is_bad(frame) == "W_FRAME_DROPPED"
    robot = GuardedRobot(world, wd)
    assert robot.render("wrist", 64, 48).camera.name == "wrist"  # healthy: its own camera
    world.close()


def test_a_frame_of_another_size_never_stands_in_for_a_dropped_one():
    """The last good frame replaces a dropped one only at the size asked for.

    The obstacle watch's small overhead frames are good frames too; one handed on for a
    dropped full-size look showed no object (a ``camera_drop_single`` episode ended there).
    """
    world = World(load_scenario(TINY), seed=0)
    q = world.sensors().q
    wd = Watchdog(world.limits.tau_max, clock=lambda: world.time)
    small = world.render("overhead", 160, 120)
    assert wd.guard_frame("overhead", lambda: small, q) is small
    full = world.render("overhead", 640, 480)
    dropped = _dropped(full)
    frame = wd.guard_frame("overhead", lambda: dropped, q)
    assert frame is not small and wd.is_bad(frame) == "W_FRAME_DROPPED"
    assert wd.guard_frame("overhead", lambda: full, q) is full
    assert wd.guard_frame("overhead", lambda: dropped, q) is full  # same size: it stands in
    world.close()


def test_a_depth_only_frame_is_good_for_the_watch_and_never_stands_in_for_a_colour_one():
    """The obstacle watch's depth-only frames: not black, never a full look's fallback.

    Under ``camera_black`` a depth-only frame stays as it is (its depth is all the watch
    reads); under ``camera_drop`` it loses its depth and is dropped; under ``camera_freeze``
    each kind of frame repeats its own last one.
    """
    world = World(load_scenario(TINY), seed=0)
    q = world.sensors().q
    wd = Watchdog(world.limits.tau_max, clock=lambda: world.time)
    depth_only = world.render("overhead", 640, 480, rgb=False)
    assert depth_only.rgb is None
    assert wd.frame_problem("overhead", depth_only, q) is None  # no colour is not black
    assert wd.guard_frame("overhead", lambda: depth_only, q) is depth_only
    full = world.render("overhead", 640, 480)
    dropped = _dropped(full)
    frame = wd.guard_frame("overhead", lambda: dropped, q)
    assert frame is not depth_only and wd.is_bad(frame) == "W_FRAME_DROPPED"
    for spec, problem in (
        (FaultSpec(kind="camera_black", duration=10.0), None),
        (FaultSpec(kind="camera_drop", duration=10.0, probability=1.0), "W_FRAME_DROPPED"),
    ):
        faulty = SensorFaults(world, FaultInjector((spec,)))
        seen = faulty.render("overhead", 160, 120, rgb=False)
        assert seen.rgb is None
        assert wd.frame_problem("overhead", seen, q) == problem
    freeze = FaultSpec(kind="camera_freeze", start=0.0, duration=10.0)
    faulty = SensorFaults(world, FaultInjector((freeze,)))
    colour = faulty.render("overhead", 160, 120)
    depth = faulty.render("overhead", 160, 120, rgb=False)
    assert faulty.render("overhead", 160, 120) is colour
    assert faulty.render("overhead", 160, 120, rgb=False) is depth
    world.close()


class _WristSeesNothing(OraclePerception):
    """Overhead frames show the truth, wrist frames nothing (they look past the objects)."""

    def perceive(self, frame, q, gripper_width=0.08):
        scene = super().perceive(frame, q, gripper_width)
        if frame.camera.name == "overhead":
            return scene
        return dataclasses.replace(scene, objects=[])


def test_an_empty_wrist_view_in_place_of_a_dropped_overhead_frame_is_looked_at_again(tmp_path):
    """The first look's overhead frames are all dropped: the wrist camera's view stands in.

    It shows no object, which is not a sorted table: the supervisor looks again
    (``look_again``) until an overhead frame arrives, and sorts the block. With
    ``scene_looks = 0`` the same episode ends at once, the block untouched.
    """
    drop = FaultSpec(kind="camera_drop", camera="overhead", start=0.0, duration=1.0)
    scenario = dataclasses.replace(load_scenario(TINY), faults=(drop,))
    result = run(
        scenario, episodes=1, seed=11, out=tmp_path / "a", perception_factory=_WristSeesNothing
    )
    events = read_events(tmp_path / "a" / "events.jsonl")
    again = [e for e in events if e["event"] == "look_again"]
    assert again and again[0]["look"] == 1 and "wrist" in again[0]["reason"], again
    assert result.episodes_detail[0].delivered == 1
    assert result.safety_violations == 0 and result.damaged_objects == 0

    result = run(
        scenario,
        episodes=1,
        seed=11,
        out=tmp_path / "b",
        perception_factory=_WristSeesNothing,
        supervisor_config=SupervisorConfig(scene_looks=0),
    )
    assert result.episodes_detail[0].delivered == 0
    assert not [
        e for e in read_events(tmp_path / "b" / "events.jsonl") if e["event"] == "look_again"
    ]


def test_a_look_whose_every_frame_dropped_is_taken_again_before_the_scene_is_reported(tmp_path):
    """Every camera drops every frame for the first second: the first look and its retry fail.

    The table is looked at again ``view_settle`` later (``look_again``, an unusable frame)
    until a frame arrives, and the block is sorted; nothing is reported.
    """
    drop = FaultSpec(kind="camera_drop", start=0.0, duration=1.0)
    result = run(
        dataclasses.replace(load_scenario(TINY), faults=(drop,)),
        episodes=1,
        seed=11,
        out=tmp_path,
        perception_factory=OraclePerception,
    )
    again = [e for e in read_events(tmp_path / "events.jsonl") if e["event"] == "look_again"]
    assert again and all("unusable" in e["reason"] for e in again), again
    assert result.episodes_detail[0].delivered == 1 and not result.infeasible


def test_the_careful_look_refuses_a_bad_frame_like_any_look():
    """``GuardedPerception.inspect`` refuses a frame the watchdog rejected, as ``perceive`` does.

    A good frame goes to the perceiver's ``inspect``, or to its ``perceive`` if it has none.
    """
    world = World(load_scenario(TINY), seed=0)
    q = world.sensors().q
    wd = Watchdog(world.limits.tau_max, clock=lambda: world.time)
    good = world.render("overhead", 64, 48)
    dropped = dataclasses.replace(
        good, rgb=np.zeros_like(good.rgb), depth=np.full_like(good.depth, np.nan)
    )
    bad = wd.guard_frame("overhead", lambda: dropped, q)
    assert wd.is_bad(bad) == "W_FRAME_DROPPED"
    calls = []
    careful = SimpleNamespace(
        perceive=lambda *a: calls.append("perceive"), inspect=lambda *a: calls.append("inspect")
    )
    plain = SimpleNamespace(perceive=lambda *a: calls.append("perceive"))
    for inner in (careful, plain):
        guarded = GuardedPerception(inner, wd)
        scene = guarded.inspect(bad, q)
        assert not scene.ok and "W_FRAME_DROPPED" in scene.reason
        guarded.inspect(good, q)
    assert calls == ["inspect", "perceive"]
    world.close()


def test_isolated_depth_holes_are_filled_and_clean_frames_untouched():
    """Scattered depth holes are filled; a clean frame or a wide unseen region is untouched.

    10 % random NaN pixels are filled from their neighbours (within 5 mm of the truth); a
    frame without holes, or with one wide unseen region, is handed on unchanged.
    """
    world = World(load_scenario(TINY), seed=0)
    q = world.sensors().q
    clean = world.render("overhead", 160, 120)
    wd = Watchdog(world.limits.tau_max, clock=lambda: world.time)
    assert wd.guard_frame("overhead", lambda: clean, q) is clean
    rng = np.random.default_rng(0)
    holes = rng.random(clean.depth.shape) < 0.1
    holed = dataclasses.replace(clean, depth=np.where(holes, np.nan, clean.depth))
    filled = wd.guard_frame("overhead", lambda: holed, q).depth
    assert np.mean(np.isnan(filled)) < 0.002
    ok = np.isfinite(filled) & holes
    assert np.median(np.abs(filled[ok] - clean.depth[ok])) < 0.005
    assert "W_DEPTH_HOLES" in wd.counters.detections
    region = clean.depth.copy()
    region[20:60, 30:90] = np.nan  # nothing seen there: no hole to fill
    unseen = dataclasses.replace(clean, depth=region)
    assert wd.guard_frame("overhead", lambda: unseen, q) is unseen
    world.close()


def test_the_suite_resumes_where_it_stopped(tmp_path, capsys):
    """``benchmarks/faults.py --resume`` adds episodes to a fault's run without replaying any."""
    from adaptarm.benchmarks.faults import main

    args = ["--scenario", str(BRIEF), "--faults", "ft_noise", "--perception", "oracle"]
    args += ["--out", str(tmp_path)]
    first = main([*args, "--episodes", "1"])
    assert first["results"]["ft_noise"]["episodes"] == 1
    second = main([*args, "--episodes", "2", "--resume"])
    assert second["results"]["ft_noise"]["episodes"] == 2
    records = read_events(tmp_path / "ft_noise" / "episodes.jsonl")
    assert [r["record"]["episode"] for r in records] == [0, 1]
    assert "ft_noise" in capsys.readouterr().out
    # --report re-reads the run without playing it: the same outcome, the fault checked
    (tmp_path / "empty").mkdir()
    read = main(
        ["--faults", "ft_noise,ft_bias", "--report", str(tmp_path / "empty"), str(tmp_path)]
    )
    row = read["results"]["ft_noise"]
    assert {k: row[k] for k in second["results"]["ft_noise"]} == second["results"]["ft_noise"]
    assert "stored_fault" not in row  # the run's fault is the suite's
    assert row["scenario"] == load_scenario(BRIEF).name
    metrics = json.loads((tmp_path / "ft_noise" / "metrics.json").read_text())
    again = RunResult.from_dict(metrics)  # what --report reads
    assert json.loads(to_json(again.to_dict())) == metrics
    assert math.isnan(again.reaction_latency_ms["p50"])  # written as null, read as NaN
    assert row["seeds"] == [2000, 2001] and read["absent"] == ["ft_bias"]
    assert "ft_bias                no run" in capsys.readouterr().out
    other = tmp_path / "other"
    shutil.copytree(tmp_path / "ft_noise", other / "ft_bias")  # ft_noise's run, as ft_bias's
    wrong = main(["--faults", "ft_bias", "--report", str(tmp_path), str(other)])
    assert not wrong["results"]["ft_bias"]["passed"]
    assert wrong["results"]["ft_bias"]["stored_fault"]["kind"] == "ft_noise"
