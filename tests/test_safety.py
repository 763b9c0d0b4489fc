"""Safety monitor: every kind of violation is caught, strict mode raises, clean runs count zero."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from adaptarm.controller import trajectory
from adaptarm.controller.demo import TOUR
from adaptarm.controller.impedance import JointImpedance
from adaptarm.controller.planner import _hand_down_configuration
from adaptarm.controller.safety import (
    KINDS,
    SafetyConfig,
    SafetyLimitExceeded,
    SafetyMonitor,
    Workspace,
)
from adaptarm.controller.trajectory import JointPath, torque_rate_limits
from adaptarm.errors import ConfigError, SafetyViolation
from adaptarm.models import constants as C
from adaptarm.models.limits import PANDA_LIMITS
from adaptarm.models.robot import Q_READY, Q_VIEW, build_pinocchio_model
from adaptarm.sim.scenario import load_scenario
from adaptarm.sim.world import World

DT = 0.001  # [s] the control period of the synthetic streams
#: A tour with large joint-1, joint-3 and wrist motions (TCP fast, far from the table).
WIDE_TOUR = np.array(
    [
        Q_READY,
        [1.5, -0.3, 0.5, -1.8, 0.5, 1.8, 0.0],
        [-1.5, 0.2, -0.5, -2.2, -0.8, 2.4, 1.5],
        Q_VIEW,
    ]
)
#: Speed fraction that keeps a closed-loop run within every limit (see the module docstring of
#: adaptarm.controller.safety and test_full_speed_breaks_the_torque_rate_limit): at 1.0 the
#: measured velocity and acceleration overshoot references that sit exactly on their limits.
SAFE_SPEED = 0.9


@pytest.fixture(scope="module")
def monitor_limits():
    return torque_rate_limits()


def _q(**joints: float) -> np.ndarray:
    q = np.array(Q_READY)
    for name, value in joints.items():
        q[int(name[1:]) - 1] = value
    return q


def _tcp_speed_fd(q: np.ndarray, v: np.ndarray, h: float = 1e-7) -> float:
    """TCP speed by finite differences of the TCP position (independent of the Jacobian)."""
    model = build_pinocchio_model()
    data = model.createData()
    fid = model.getFrameId(C.TCP_FRAME)

    def tcp(q_arm):
        q_full = np.concatenate([q_arm, [0.0, 0.0]])
        pin.framesForwardKinematics(model, data, q_full)
        return data.oMf[fid].translation.copy()

    return float(np.linalg.norm((tcp(q + h * v) - tcp(q - h * v)) / (2 * h)))


# ---------------------------------------------------------------------- synthetic inputs
def test_clean_stream_counts_zero():
    """Small smooth motions near Q_READY, within every limit, count no violation."""
    monitor = SafetyMonitor()
    for k in range(500):
        t = k * DT
        q = Q_READY + 0.1 * np.sin(2 * t)
        v = 0.2 * np.cos(2 * t) * np.ones(7)
        a = -0.4 * np.sin(2 * t) * np.ones(7)
        tau = np.array([0.0, -20, 0, 20, 0, 2, 0]) + np.sin(t)
        monitor.check_command(t, q=q, v=v, a=a, tau=tau)
        monitor.check_state(t, q, v, tau)
        monitor.check_grip(t, 15.0, crush_force=20.0)
    report = monitor.report
    assert report.ok and report.total == 0 and report.first is None
    assert set(report.counts) == set(KINDS)
    assert report.checks == 1500
    assert report.summary() == "no safety violations in 1500 checks"


def _stream(monitor: SafetyMonitor, samples: list[dict]) -> None:
    for k, sample in enumerate(samples):
        monitor.check_command(k * DT, **sample)


ZERO = np.zeros(7)
CASES = {
    "position": [{"q": _q(q4=PANDA_LIMITS.q_max[3] - 0.001)}],
    "velocity": [{"v": np.array([0, 0, 0, 2.31, 0, 0, 0])}],
    "acceleration": [{"v": ZERO}, {"v": np.array([0.02, 0, 0, 0, 0, 0, 0])}],  # 20 rad/s²
    "jerk": [{"a": ZERO}, {"a": np.array([10.0, 0, 0, 0, 0, 0, 0])}],  # 10⁴ rad/s³
    "torque": [{"tau": np.array([0, 0, 0, 0, 0, 13.0, 0])}],
    "torque_rate": [{"tau": ZERO}, {"tau": np.array([2.0, 0, 0, 0, 0, 0, 0])}],  # 2000 N·m/s
    "nonfinite": [{"v": np.array([0, np.nan, 0, 0, 0, 0, 0])}],
}


@pytest.mark.parametrize("kind", sorted(CASES))
def test_each_joint_kind_is_detected(kind):
    """A synthetic command that breaks one limit is counted under that kind, and only there."""
    monitor = SafetyMonitor()
    _stream(monitor, CASES[kind])
    report = monitor.report
    assert report.counts[kind] == 1
    assert report.total == 1
    assert report.first is not None and report.first.kind == kind
    assert report.first_by_kind[kind] is report.first


def test_velocity_message_in_strict_mode():
    """Strict mode raises SafetyViolation with joint, value, limit and time in the message."""
    monitor = SafetyMonitor(strict=True)
    v = np.array([0, 0, 0, 2.31, 0, 0, 0])
    expected = r"joint 4 velocity 2\.31 rad/s exceeds 2\.175 rad/s at t = 1\.234 s"
    with pytest.raises(SafetyLimitExceeded, match=expected) as info:
        monitor.check_state(1.234, Q_READY, v)
    assert isinstance(info.value, SafetyViolation)
    violation = info.value.violation
    assert (violation.joint, violation.value, violation.limit) == (4, 2.31, 2.175)
    assert violation.source == "measured"


@pytest.mark.parametrize(
    ("kind", "match"),
    [
        ("position", r"command joint 4 position -0\.0708 rad is outside \[-3\.0668, -0\.0748\]"),
        ("torque", r"command joint 6 torque 13 N·m exceeds 12 N·m at t = 0\.000 s"),
        ("torque_rate", r"joint 1 torque rate 2000 N·m/s exceeds 1000 N·m/s at t = 0\.001 s"),
        ("acceleration", r"joint 1 acceleration 20 rad/s² exceeds 15 rad/s² at t = 0\.001 s"),
        ("jerk", r"joint 1 jerk 1e\+04 rad/s³ exceeds 7500 rad/s³ at t = 0\.001 s"),
        ("nonfinite", r"command v is not finite"),
    ],
)
def test_strict_messages(kind, match):
    """Each joint kind's strict-mode message names the joint, the value and the limit."""
    with pytest.raises(SafetyLimitExceeded, match=match):
        _stream(SafetyMonitor(strict=True), CASES[kind])


def test_tcp_speed_is_detected_with_the_right_value():
    """A fast motion at Q_READY breaks 1.7 m/s, at the speed finite differences of the TCP give."""
    v = np.array([2.1, 2.1, 0.0, -2.1, 0.0, 0.0, 0.0])
    expected = _tcp_speed_fd(Q_READY, v)
    assert expected > PANDA_LIMITS.tcp_speed_max
    monitor = SafetyMonitor()
    monitor.check_state(0.5, Q_READY, v)
    assert monitor.report.counts["tcp_speed"] == 1
    assert monitor.report.first_by_kind["tcp_speed"].value == pytest.approx(expected, rel=1e-6)
    with pytest.raises(SafetyLimitExceeded, match=r"TCP speed \d\.\d+ m/s exceeds 1\.7 m/s"):
        SafetyMonitor(strict=True).check_state(0.5, Q_READY, v)


def test_workspace_floor_and_radius():
    """The TCP below the table top, or beyond the radius, leaves the workspace."""
    model = build_pinocchio_model()
    seed = np.array(Q_READY)
    q_low = _hand_down_configuration(
        model, model.createData(), np.array([0.5, 0.0, -0.02]), 0.0, seed, PANDA_LIMITS
    )
    assert q_low is not None
    monitor = SafetyMonitor(strict=True)
    with pytest.raises(SafetyLimitExceeded, match=r"leaves the workspace \(z ≥ -0\.005 m\)"):
        monitor.check_state(0.0, q_low, ZERO)
    narrow = SafetyMonitor(strict=True, config=SafetyConfig(workspace=Workspace(radius=0.3)))
    with pytest.raises(SafetyLimitExceeded, match=r"radius ≤ 0\.300 m \(it is 0\.370 m\)"):
        narrow.check_state(0.0, Q_READY, ZERO)
    SafetyMonitor(strict=True).check_state(0.0, Q_READY, ZERO)  # inside: no raise


def test_grip_force_against_crush_limit_and_rating():
    """A squeeze above the held object's crush limit, or above the hand's rating, is counted."""
    monitor = SafetyMonitor()
    assert monitor.check_grip(0.0, 15.0, crush_force=20.0) == 0
    assert monitor.check_grip(0.1, 30.0, crush_force=20.0) == 1
    assert monitor.check_grip(0.2, 80.0) == 1
    assert monitor.check_grip(0.3, 60.0, crush_force=100.0) == 0  # the rating (70 N) binds
    assert monitor.report.counts["grip_force"] == 2
    with pytest.raises(SafetyLimitExceeded, match=r"grip force 30 N exceeds the held object's"):
        SafetyMonitor(strict=True).check_grip(0.1, 30.0, crush_force=20.0)


def test_differences_restart_after_reset_and_time_jumps():
    """No acceleration is derived across reset() or from samples whose time does not advance."""
    monitor = SafetyMonitor()
    monitor.check_command(0.0, v=ZERO)
    monitor.reset()
    monitor.check_command(0.001, v=np.full(7, 1.0))  # 1000 rad/s² if differenced
    monitor.check_command(0.001, v=ZERO)  # same time stamp: restart, not a division by zero
    assert monitor.report.ok
    assert monitor.report.checks == 2


def test_config_validation():
    """Out-of-range settings raise ConfigError naming the field."""
    with pytest.raises(ConfigError, match="position_margin"):
        SafetyConfig(position_margin=-0.1)
    with pytest.raises(ConfigError, match="rtol"):
        SafetyConfig(rtol=1.0)
    with pytest.raises(ConfigError, match=r"workspace\.lo"):
        Workspace(lo=(0, 0, 1), hi=(1, 1, 0.5))
    with pytest.raises(ConfigError, match="fraction"):
        torque_rate_limits(fraction=0.0)
    with pytest.raises(ConfigError, match="must have 7 entries"):
        SafetyMonitor().check_command(0.0, v=np.zeros(6))


def test_torque_rate_limits_scale_only_the_jerk(monitor_limits):
    """The torque-rate-consistent limits lower every jerk bound by one factor, nothing else."""
    scale = monitor_limits.j_max / PANDA_LIMITS.j_max
    assert np.allclose(scale, scale[0]) and 0.0 < scale[0] < 0.1
    np.testing.assert_array_equal(monitor_limits.v_max, PANDA_LIMITS.v_max)
    np.testing.assert_array_equal(monitor_limits.a_max, PANDA_LIMITS.a_max)


# ---------------------------------------------------------------------- trajectories
def test_check_trajectory_before_it_runs(monitor_limits):
    """Ruckig at full speed on the wide tour breaks the TCP speed; at SAFE_SPEED it is clean."""
    monitor = SafetyMonitor()
    fast = monitor.check_trajectory(JointPath(WIDE_TOUR, monitor_limits, speed=1.0))
    assert fast.counts["tcp_speed"] > 0
    assert fast.counts["velocity"] == fast.counts["acceleration"] == fast.counts["jerk"] == 0
    safe = monitor.check_trajectory(JointPath(WIDE_TOUR, monitor_limits, speed=SAFE_SPEED))
    assert safe.ok, safe.summary()
    assert monitor.report.checks == 0  # the monitor's own counters are untouched
    with pytest.raises(SafetyLimitExceeded, match="TCP speed"):
        SafetyMonitor(strict=True).check_trajectory(JointPath(WIDE_TOUR, monitor_limits, 1.0))


def _run_closed_loop(tour, limits, speed: float, monitor: SafetyMonitor) -> None:
    """Track a JointPath tour with JointImpedance, the monitor watching every physics step."""
    path = JointPath(tour, limits, speed=speed)
    controller = JointImpedance()
    with World(load_scenario("default"), seed=0) as world:
        world.reset(seed=0, q=tour[0])
        dt = world.timestep
        for k in range(math.ceil((path.duration + 0.3) / dt)):
            t = k * dt
            ref = path.sample(t)
            s = world.sensors()
            tau = controller.torque(s.q, s.v, ref.q, ref.v, ref.a, s.gripper_width)
            monitor.check_command(t, q=ref.q, v=ref.v, a=ref.a, tau=tau)
            # Before the first step nothing has been applied: the torque sensor reads 0, and
            # the jump to the holding torque is the simulation's start, not the robot's.
            monitor.check_state(t, s.q, s.v, s.tau if k > 0 else None)
            world.step(tau)
        assert world.counters.torque_saturations == 0


def test_closed_loop_tours_stay_within_every_limit(monitor_limits):
    """Three closed-loop tours at SAFE_SPEED, torque-rate-consistent jerk: zero violations.

    The monitor checks the commands and the measured state at every physics step.
    """
    monitor = SafetyMonitor()
    for tour in (TOUR, TOUR[::-1], WIDE_TOUR):
        _run_closed_loop(tour, monitor_limits, SAFE_SPEED, monitor)
        assert monitor.report.ok, monitor.report.summary()
    assert monitor.report.checks > 20_000


def test_full_jerk_breaks_the_torque_rate_limit(monkeypatch):
    """At Ruckig's full jerk and speed the torque rate is more than twice 1000 N·m/s.

    This is why every JointPath keeps torque_rate_limits' jerk; measured velocities also
    overshoot their limits then.
    """
    monkeypatch.setattr(trajectory, "trackable_jerk", lambda: PANDA_LIMITS.j_max)
    monitor = SafetyMonitor()
    _run_closed_loop(TOUR, PANDA_LIMITS, 1.0, monitor)
    report = monitor.report
    assert report.counts["torque_rate"] > 0
    assert report.first_by_kind["torque_rate"].value > 2 * PANDA_LIMITS.dtau_max[0]
    assert report.first_by_kind["velocity"].source == "measured"


def test_paths_keep_the_jerk_the_torque_rate_allows():
    """With the jerk JointPath keeps, the same tour at 0.9 of the limits breaks nothing."""
    np.testing.assert_array_equal(trajectory.trackable_jerk(), torque_rate_limits().j_max)
    monitor = SafetyMonitor()
    _run_closed_loop(TOUR, PANDA_LIMITS, SAFE_SPEED, monitor)
    assert monitor.report.ok, monitor.report.summary()


# ---------------------------------------------------------------------- the fused fast path
@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 40),
    wild=st.floats(0.0, 0.5),
    kind=st.sampled_from(["command", "command_no_a", "measured", "measured_tau"]),
)
def test_fused_check_counts_what_the_separate_checks_count(seed, n, wild, kind):
    """The fused comparison (one (5, 7) array) gives the per-signal checks' verdicts, exactly.

    Two monitors see the same stream, one with the fast path switched off. The stream drifts
    smoothly inside the limits (the fast path's case) and, at a rate ``wild``, jumps to
    values on, just beyond (1 + rtol) or far beyond a limit, NaN or infinity, or repeats or
    skips a time stamp.
    """
    rng = np.random.default_rng(seed)
    fast, slow = SafetyMonitor(), SafetyMonitor()
    slow._quick = lambda *args, **kwargs: False  # type: ignore[method-assign]
    passed = 0
    original = fast._quick

    def counting(*args, **kwargs):
        nonlocal passed
        ok = original(*args, **kwargs)
        passed += ok
        return ok

    fast._quick = counting  # type: ignore[method-assign]
    lim = PANDA_LIMITS
    mid, half = 0.5 * (lim.q_max + lim.q_min), 0.5 * (lim.q_max - lim.q_min)
    x = rng.uniform(-0.5, 0.5, (4, 7))  # q, v, a, tau as fractions of their ranges
    special = np.array([np.nan, np.inf, -np.inf, 1.0, -1.0, 1.0 + 1e-6, 1.0 + 2e-6, 1.3])
    t = 0.0
    for _ in range(n):
        t += rng.choice([0.0, DT, 2 * DT]) if rng.random() < wild else DT
        x = np.clip(x + rng.normal(0.0, 1e-4, x.shape), -0.9, 0.9)
        sample = x.copy()
        if rng.random() < wild:
            sample[rng.integers(4), rng.integers(7)] = rng.choice(special)
        q = mid + half * sample[0]
        v, a, tau = lim.v_max * sample[1], lim.a_max * sample[2], lim.tau_max * sample[3]
        for m in (fast, slow):
            if kind == "command":
                m.check_command(t, q=q, v=v, a=a, tau=tau)
            elif kind == "command_no_a":
                m.check_command(t, q=q, v=v, tau=tau)
            elif kind == "measured":
                m.check_state(t, q, v)
            else:
                m.check_state(t, q, v, tau)
        assert fast.report.counts == slow.report.counts
    assert [x.message for x in fast.report.violations] == [
        x.message for x in slow.report.violations
    ]
    if wild == 0.0:
        assert passed == n  # a smooth stream inside the limits never needs the full checks


# ---------------------------------------------------------------------- the TCP checks' bound
_MODEL = build_pinocchio_model()
_DATA = _MODEL.createData()
_TCP = _MODEL.getFrameId(C.TCP_FRAME)


def _tcp_state(q, v):
    """The TCP's position (3) [m] and speed [m/s] at arm configuration ``q``, velocities ``v``."""
    full_q, full_v = pin.neutral(_MODEL), np.zeros(_MODEL.nv)
    full_q[:7], full_v[:7] = q, v
    pin.forwardKinematics(_MODEL, _DATA, full_q, full_v)
    pin.updateFramePlacement(_MODEL, _DATA, _TCP)
    speed = pin.getFrameVelocity(_MODEL, _DATA, _TCP, pin.LOCAL_WORLD_ALIGNED).linear
    return _DATA.oMf[_TCP].translation.copy(), float(np.linalg.norm(speed))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_the_lever_arms_bound_the_tcp_speed_and_its_travel(seed):
    """``lever · |v|`` is at least the TCP speed, ``lever · |Δq|`` at least the TCP's travel."""
    rng = np.random.default_rng(seed)
    lever = SafetyMonitor()._lever
    lim = PANDA_LIMITS
    q0 = rng.uniform(lim.q_min, lim.q_max)
    q1 = np.clip(q0 + rng.normal(0.0, rng.choice([0.01, 0.3]), 7), lim.q_min, lim.q_max)
    v = rng.uniform(-lim.v_max, lim.v_max)
    p0, speed = _tcp_state(q0, v)
    p1, _ = _tcp_state(q1, v)
    assert speed <= lever @ np.abs(v) + 1e-12
    assert np.linalg.norm(p1 - p0) <= lever @ np.abs(q1 - q0) + 1e-12


def _sweep_fast_and_exact(seed, radius_at, speed_at):
    """Two monitors, one never skipping the TCP kinematics, fed the same sweeping stream.

    The stream sweeps the arm through random configurations, every 50 steps toward a new
    random velocity of up to q̇max or a twentieth of it. The workspace's radius and the TCP
    speed limit are set to quantiles (``radius_at``, ``speed_at``) of the TCP's own radius
    and speed along the stream, so that it crosses both limits, in both directions. Asserts
    the same counts after every sample and the same messages; returns the skipping monitor's
    counts, the stream's length and how many checks skipped the kinematics.
    """
    rng = np.random.default_rng(seed)
    lim = PANDA_LIMITS
    q = np.array(Q_READY) + rng.normal(0.0, 0.2, 7)
    v = v_goal = np.zeros(7)
    stream = []
    for k in range(600):
        if k % 50 == 0:
            v_goal = (1.0 if k % 100 == 0 else 0.05) * lim.v_max * rng.uniform(-1.0, 1.0, 7)
        v = v + np.clip(v_goal - v, -lim.a_max * DT, lim.a_max * DT)
        q = np.clip(q + v * DT, 0.95 * lim.q_min, 0.95 * lim.q_max)
        stream.append((q.copy(), v.copy()))
    tcp = [_tcp_state(q, v) for q, v in stream]
    radius = float(np.quantile([math.hypot(p[0], p[1]) for p, _ in tcp], radius_at))
    limits = dataclasses.replace(
        lim, tcp_speed_max=float(np.quantile([s for _, s in tcp], speed_at))
    )
    config = SafetyConfig(workspace=Workspace(radius=radius))
    fast, exact = SafetyMonitor(limits, config=config), SafetyMonitor(limits, config=config)
    exact._lever = np.full(7, np.inf)  # the bound never holds: every check computed
    skipped = 0
    computed = fast._tcp_checks

    def counting(t, source, q, v, stream):
        nonlocal skipped
        skipped += stream.anchor is not None and fast._lever @ np.abs(v) < fast._speed_ok
        return computed(t, source, q, v, stream)

    fast._tcp_checks = counting  # type: ignore[method-assign]
    for k, (q, v) in enumerate(stream):
        for m in (fast, exact):
            m.check_state(k * DT, q, v)
            m.check_command(k * DT, q=q, v=v)
        assert fast.report.counts == exact.report.counts
    assert [x.message for x in fast.report.violations] == [
        x.message for x in exact.report.violations
    ]
    return fast.report.counts, len(stream), skipped


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    radius_at=st.floats(0.1, 0.5),
    speed_at=st.floats(0.9, 0.99),
)
def test_skipping_the_tcp_kinematics_changes_no_verdict(seed, radius_at, speed_at):
    """Skipping the forward kinematics where the bound allows changes no count and no message.

    See :func:`_sweep_fast_and_exact`: the stream crosses the workspace's boundary and the
    speed limit, in both directions.
    """
    counts, n, _ = _sweep_fast_and_exact(seed, radius_at, speed_at)
    assert 0 < counts["workspace"] < 2 * n  # it crossed the boundary
    assert 0 < counts["tcp_speed"] < 2 * n


def test_a_stream_inside_its_limits_mostly_skips_the_tcp_kinematics():
    """The skip is exercised: with the TCP inside for half the stream, checks skip the kinematics.

    (Per random example this is not guaranteed: with the radius at a low quantile and the
    speed limit near the top, a stream may never be inside both by the bound's margin.)
    """
    counts, n, skipped = _sweep_fast_and_exact(0, 0.5, 0.99)
    assert 0 < counts["workspace"] < 2 * n
    assert skipped > 0
