"""One robot, two engines: Pinocchio and MuJoCo agree on kinematics and dynamics."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from adaptarm.errors import ConfigError
from adaptarm.models import constants as C
from adaptarm.models.limits import PANDA_LIMITS, PandaLimits
from adaptarm.models.robot import (
    RobotConfig,
    arm_velocity_indices,
    build_pinocchio_model,
    panda_urdf_path,
)

N_CONFIGS = 200


def _random_configs(pin_model: pin.Model, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(
        pin_model.lowerPositionLimit, pin_model.upperPositionLimit, (n, pin_model.nq)
    )


def _mj_qpos_order(mj_model: mujoco.MjModel, pin_model: pin.Model) -> np.ndarray:
    """MuJoCo qpos index of each Pinocchio joint (same names)."""
    return np.array(
        [mj_model.joint(pin_model.names[j]).qposadr[0] for j in range(1, pin_model.njoints)]
    )


def test_same_joint_order_and_limits(pin_model, mj_model):
    """Both engines have the same 9 joints in the same order, with the URDF's ranges."""
    assert pin_model.nq == mj_model.nq == 9
    assert list(pin_model.names)[1:] == [*C.ARM_JOINTS, *C.FINGER_JOINTS]
    assert list(_mj_qpos_order(mj_model, pin_model)) == list(range(9))
    np.testing.assert_allclose(mj_model.jnt_range[:, 0], pin_model.lowerPositionLimit)
    np.testing.assert_allclose(mj_model.jnt_range[:, 1], pin_model.upperPositionLimit)


def test_urdf_limits_match_libfranka():
    """The URDF's joint position, velocity and effort limits are libfranka's published ones."""
    root = ET.parse(panda_urdf_path()).getroot()
    joints = {j.get("name"): j.find("limit") for j in root.iter("joint")}
    for i, name in enumerate(C.ARM_JOINTS):
        limit = joints[name]
        assert float(limit.get("lower")) == pytest.approx(PANDA_LIMITS.q_min[i])
        assert float(limit.get("upper")) == pytest.approx(PANDA_LIMITS.q_max[i])
        assert float(limit.get("velocity")) == pytest.approx(PANDA_LIMITS.v_max[i])
        assert float(limit.get("effort")) == pytest.approx(PANDA_LIMITS.tau_max[i])


def test_link_poses_agree(pin_model, mj_model):
    """Every link and the TCP have the same pose in both engines (≤ 1e-6 m, ≤ 1e-6 rad)."""
    data = mujoco.MjData(mj_model)
    pdata = pin_model.createData()
    frames = {name: pin_model.getFrameId(name) for name in C.LINKS}
    bodies = {name: mj_model.body(name).id for name in C.LINKS}
    tcp_site = mj_model.site(C.TCP_SITE).id
    worst_p = worst_r = 0.0
    for q in _random_configs(pin_model, N_CONFIGS, seed=1):
        data.qpos[:] = q
        mujoco.mj_kinematics(mj_model, data)
        pin.framesForwardKinematics(pin_model, pdata, q)
        for name in C.LINKS:
            T = pdata.oMf[frames[name]]
            R_mj = data.xmat[bodies[name]].reshape(3, 3)
            worst_p = max(worst_p, np.abs(T.translation - data.xpos[bodies[name]]).max())
            worst_r = max(worst_r, np.linalg.norm(pin.log3(T.rotation.T @ R_mj)))
        T_tcp = pdata.oMf[frames[C.TCP_FRAME]]
        worst_p = max(worst_p, np.abs(T_tcp.translation - data.site_xpos[tcp_site]).max())
    assert worst_p <= 1e-6
    assert worst_r <= 1e-6


def test_mass_matrix_and_bias_agree(pin_model, mj_model):
    """M(q), C(q, v) v + g(q) and g(q) agree to a relative 1e-6, armature included in both."""
    data = mujoco.MjData(mj_model)
    pdata = pin_model.createData()
    rng = np.random.default_rng(2)
    M_mj = np.zeros((9, 9))
    for q in _random_configs(pin_model, N_CONFIGS, seed=3):
        v = rng.normal(0.0, 1.0, 9)
        data.qpos[:] = q
        data.qvel[:] = v
        mujoco.mj_forward(mj_model, data)
        mujoco.mj_fullM(mj_model, data, M_mj)
        M_pin = pin.crba(pin_model, pdata, q)
        M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T
        np.testing.assert_allclose(M_mj, M_pin, rtol=1e-6, atol=1e-6 * np.abs(M_pin).max())
        bias = pin.rnea(pin_model, pdata, q, v, np.zeros(9))
        np.testing.assert_allclose(data.qfrc_bias, bias, rtol=1e-6, atol=1e-6 * np.abs(bias).max())
        data.qvel[:] = 0.0
        mujoco.mj_forward(mj_model, data)
        g = pin.computeGeneralizedGravity(pin_model, pdata, q)
        np.testing.assert_allclose(data.qfrc_bias, g, rtol=1e-6, atol=1e-9)


def test_joint_parameters_reach_both_engines(pin_model, mj_model):
    """Armature, damping and friction from RobotConfig are the same numbers in both models."""
    config = RobotConfig()
    arm = arm_velocity_indices(pin_model)
    np.testing.assert_allclose(pin_model.armature[arm], config.armature)
    np.testing.assert_allclose(mj_model.dof_armature[arm], config.armature)
    np.testing.assert_allclose(pin_model.damping[arm], config.damping)
    np.testing.assert_allclose(mj_model.dof_damping[arm], config.damping)
    np.testing.assert_allclose(pin_model.friction[arm], config.frictionloss)
    np.testing.assert_allclose(mj_model.dof_frictionloss[arm], config.frictionloss)
    ranges = mj_model.actuator_ctrlrange[[mj_model.actuator(a).id for a in C.ARM_ACTUATORS]]
    np.testing.assert_allclose(ranges[:, 1], PANDA_LIMITS.tau_max)


def test_frame_jacobian_matches_finite_differences(pin_model):
    """The TCP's 6-D Jacobian equals central finite differences of its pose."""
    pdata = pin_model.createData()
    fid = pin_model.getFrameId(C.TCP_FRAME)
    eps = 1e-6
    for q in _random_configs(pin_model, 20, seed=4):
        J = pin.computeFrameJacobian(pin_model, pdata, q, fid, pin.LOCAL_WORLD_ALIGNED)
        J_fd = np.zeros((6, pin_model.nv))
        for i in range(pin_model.nv):
            dq = np.zeros(pin_model.nv)
            dq[i] = eps
            pin.framesForwardKinematics(pin_model, pdata, q + dq)
            Tp = pdata.oMf[fid].copy()
            pin.framesForwardKinematics(pin_model, pdata, q - dq)
            Tm = pdata.oMf[fid].copy()
            J_fd[:3, i] = (Tp.translation - Tm.translation) / (2 * eps)
            J_fd[3:, i] = pin.log3(Tp.rotation @ Tm.rotation.T) / (2 * eps)
        np.testing.assert_allclose(J, J_fd, atol=1e-6)


def test_tcp_lies_between_the_fingertips(pin_model):
    """The TCP frame sits midway between the two fingertip pads."""
    pdata = pin_model.createData()
    q = pin.neutral(pin_model)
    q[-2:] = 0.03
    pin.framesForwardKinematics(pin_model, pdata, q)
    tcp = pdata.oMf[pin_model.getFrameId(C.TCP_FRAME)].translation
    left = pdata.oMf[pin_model.getFrameId(C.LEFT_FINGER)].translation
    right = pdata.oMf[pin_model.getFrameId(C.RIGHT_FINGER)].translation
    mid = 0.5 * (left + right)
    # The finger frames sit 58.4 mm out of the hand and the TCP 103.4 mm, on the hand's z axis;
    # the pads' centres are 45.25 mm beyond the finger frames, 0.25 mm from the TCP.
    approach = pdata.oMf[pin_model.getFrameId(C.HAND_BODY)].rotation[:, 2]
    np.testing.assert_allclose(tcp - mid, (0.1034 - 0.0584) * approach, atol=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"armature": np.ones(6)}, "armature"),
        ({"damping": -np.ones(7)}, "damping"),
        ({"frictionloss": np.full(7, np.nan)}, "frictionloss"),
        ({"pad_friction": float("inf")}, "pad_friction"),
    ],
)
def test_robot_config_rejects_bad_values(kwargs, match):
    """Bad joint parameters raise ConfigError naming the field."""
    with pytest.raises(ConfigError, match=match):
        RobotConfig(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"v_max": np.zeros(7)}, "v_max"),
        ({"q_min": np.full(7, 5.0)}, "q_min"),
        ({"payload_max": -1.0}, "payload_max"),
        ({"tau_max": np.ones(3)}, "tau_max"),
    ],
)
def test_limits_reject_bad_values(kwargs, match):
    """Limits that are not positive, not ordered or of the wrong shape raise ConfigError."""
    with pytest.raises(ConfigError, match=match):
        PandaLimits(**kwargs)


def test_scaled_limits():
    """Scaling keeps positions and torques, and scales v/a/j by the fraction."""
    half = PANDA_LIMITS.scaled(0.5)
    np.testing.assert_allclose(half.v_max, 0.5 * PANDA_LIMITS.v_max)
    np.testing.assert_allclose(half.j_max, 0.5 * PANDA_LIMITS.j_max)
    np.testing.assert_allclose(half.q_max, PANDA_LIMITS.q_max)
    with pytest.raises(ConfigError, match="fraction"):
        PANDA_LIMITS.scaled(1.5)


def test_limits_are_read_only():
    """Nobody can change the shared limits in place."""
    with pytest.raises(ValueError, match="read-only"):
        PANDA_LIMITS.v_max[0] = 10.0


def test_pinocchio_model_is_fresh():
    """Each call builds an independent model (no shared mutable state)."""
    a = build_pinocchio_model()
    b = build_pinocchio_model()
    a.armature[:] = 0.0
    assert b.armature.max() > 0.0
