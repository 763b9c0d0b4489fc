"""
Load the Panda and compute its forward kinematics
=================================================

adaptarm builds the Franka Panda from one URDF, the one that ships inside the
``example-robot-data`` wheel, into two engines: Pinocchio for the controllers' kinematics and
dynamics, MuJoCo for the physics (:mod:`adaptarm.models.robot`). Here we load both, compute the
forward kinematics at a neutral pose, check it against Franka's published Denavit–Hartenberg
parameters, measure how closely the two engines agree, and draw the arm as a stick figure.
"""

from pathlib import Path

import matplotlib.pyplot as plt
import mujoco
import numpy as np
import pinocchio as pin

from adaptarm.models import constants as C
from adaptarm.models.robot import (
    RobotConfig,
    build_pinocchio_model,
    build_robot_model,
    panda_urdf_path,
)

# %%
# Load the model
# --------------
# :func:`~adaptarm.models.robot.panda_urdf_path` finds ``panda.urdf`` through the installed
# package's file list, so no path is guessed. :func:`~adaptarm.models.robot.build_pinocchio_model`
# reads it and writes the joint parameters of :class:`~adaptarm.models.robot.RobotConfig`
# (rotor armature, viscous damping, Coulomb friction) into the model.

urdf_path = panda_urdf_path()
print("URDF:", Path(*urdf_path.parts[-4:]))

model = build_pinocchio_model()
data = model.createData()
print(f"{model.name}: nq = {model.nq} (7 arm joints + 2 fingers), {model.nframes} frames")
print("armature [kg m^2]:", RobotConfig().armature)

# %%
# Forward kinematics
# ------------------
# Seven arm joint angles [rad] and the two finger positions [m] (fully open).

q = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785, 0.04, 0.04])
pin.framesForwardKinematics(model, data, q)

tcp = model.getFrameId(C.TCP_FRAME)
T_world_tcp = data.oMf[tcp]
np.set_printoptions(precision=4, suppress=True)
print("T_world_tcp.translation [m]:", T_world_tcp.translation)
print("T_world_tcp.rotation:\n", T_world_tcp.rotation)

# %%
# The same pose from Denavit–Hartenberg parameters
# ------------------------------------------------
# Franka publishes the arm's kinematics as modified (Craig) DH parameters ``(a, d, alpha)`` per
# joint, with ``theta = q_i``; the flange adds ``d = 0.107`` m. The product of the seven joint
# matrices and the flange's must equal Pinocchio's placement of ``panda_link8`` (the flange), and
# the TCP sits 0.1034 m further along z, turned by -pi/4 about it.

DH_A_D_ALPHA = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -np.pi / 2),
    (0.0, 0.316, np.pi / 2),
    (0.0825, 0.0, np.pi / 2),
    (-0.0825, 0.384, -np.pi / 2),
    (0.0, 0.0, np.pi / 2),
    (0.088, 0.0, np.pi / 2),
]


def dh_matrix(a: float, d: float, alpha: float, theta: float) -> np.ndarray:
    """Modified DH transform: rot_x(alpha) trans_x(a) rot_z(theta) trans_z(d)."""
    ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
    return np.array(
        [
            [ct, -st, 0.0, a],
            [st * ca, ct * ca, -sa, -d * sa],
            [st * sa, ct * sa, ca, d * ca],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


T_0_flange = np.eye(4)
for (a, d, alpha), theta in zip(DH_A_D_ALPHA, q[:7], strict=True):
    T_0_flange = T_0_flange @ dh_matrix(a, d, alpha, theta)
T_0_flange = T_0_flange @ dh_matrix(0.0, 0.107, 0.0, 0.0)
T_flange_tcp = pin.SE3(pin.utils.rotate("z", -np.pi / 4), np.array([0.0, 0.0, 0.1034]))

flange = model.getFrameId("panda_link8")
err_flange = np.abs(T_0_flange - data.oMf[flange].homogeneous).max()
err_tcp = np.abs(T_0_flange @ T_flange_tcp.homogeneous - T_world_tcp.homogeneous).max()
print(f"DH vs Pinocchio: flange {err_flange:.1e}, TCP {err_tcp:.1e} (largest entry difference)")
assert err_flange < 1e-9 and err_tcp < 1e-9

# %%
# The same robot in MuJoCo
# ------------------------
# :func:`~adaptarm.models.robot.build_robot_model` compiles the MuJoCo model from the same URDF
# text, with the same joint parameters. Over 200 random configurations we compare every link's
# pose, the joint-space mass matrix :math:`M(q)` (armature included in both) and the bias
# torques :math:`C(q, \dot q)\,\dot q + g(q)`, at a random velocity and at rest (gravity
# alone). ``tests/test_robot.py`` asserts the same comparisons with tolerances of 1e-6; the
# engines agree to round-off.

mj_model = build_robot_model()
mj_data = mujoco.MjData(mj_model)
rng = np.random.default_rng(0)
M_mj = np.zeros((model.nv, model.nv))
worst = dict.fromkeys(
    ["position [m]", "rotation [rad]", "M(q) (relative)", "bias (relative)", "g(q) (relative)"], 0.0
)
bodies = {name: (model.getFrameId(name), mj_model.body(name).id) for name in C.LINKS}
for q_rand in rng.uniform(model.lowerPositionLimit, model.upperPositionLimit, (200, model.nq)):
    v_rand = rng.normal(0.0, 1.0, model.nv)
    mj_data.qpos[:], mj_data.qvel[:] = q_rand, v_rand
    mujoco.mj_forward(mj_model, mj_data)
    pin.framesForwardKinematics(model, data, q_rand)
    for frame, body in bodies.values():
        T = data.oMf[frame]
        R_mj = mj_data.xmat[body].reshape(3, 3)
        err_p = np.abs(T.translation - mj_data.xpos[body]).max()
        err_r = np.linalg.norm(pin.log3(T.rotation.T @ R_mj))
        worst["position [m]"] = max(worst["position [m]"], err_p)
        worst["rotation [rad]"] = max(worst["rotation [rad]"], err_r)
    mujoco.mj_fullM(mj_model, mj_data, M_mj)
    M_pin = pin.crba(model, data, q_rand)
    M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T  # CRBA fills the upper triangle
    err_m = np.abs(M_mj - M_pin).max() / np.abs(M_pin).max()
    bias = pin.rnea(model, data, q_rand, v_rand, np.zeros(model.nv))
    err_b = np.abs(mj_data.qfrc_bias - bias).max() / np.abs(bias).max()
    mj_data.qvel[:] = 0.0
    mujoco.mj_forward(mj_model, mj_data)  # at rest the bias torques are gravity alone
    g = pin.computeGeneralizedGravity(model, data, q_rand)
    err_g = np.abs(mj_data.qfrc_bias - g).max() / np.abs(g).max()
    worst["M(q) (relative)"] = max(worst["M(q) (relative)"], err_m)
    worst["bias (relative)"] = max(worst["bias (relative)"], err_b)
    worst["g(q) (relative)"] = max(worst["g(q) (relative)"], err_g)

for name, value in worst.items():
    print(f"worst {name:16s} {value:.1e}")
assert max(worst.values()) < 1e-6

# %%
# The arm as a stick figure
# -------------------------
# ``data.oMi[i]`` is the placement of joint ``i`` in the world frame; index 0 is the universe.
# The two finger joints sit on the hand and are left out.

pin.framesForwardKinematics(model, data, q)
arm_joints = [model.getJointId(name) for name in C.ARM_JOINTS]
points = np.array(
    [np.zeros(3)] + [data.oMi[j].translation for j in arm_joints] + [T_world_tcp.translation]
)

fig = plt.figure(figsize=(5, 5))
ax = fig.add_subplot(projection="3d")
ax.plot(*points.T, "-o", color="tab:blue", markersize=4)
ax.scatter(*T_world_tcp.translation, color="tab:red", s=40, label=C.TCP_FRAME)
for i, p in enumerate(points[1:-1], start=1):
    ax.text(*p, f" {i}", fontsize=8)
ax.set(xlabel="x [m]", ylabel="y [m]", zlabel="z [m]", title="Panda joint origins")
ax.set_box_aspect((1.0, 1.0, 1.0))
ax.set(xlim=(-0.2, 0.6), ylim=(-0.4, 0.4), zlim=(0.0, 0.8))
ax.legend(loc="upper left")
plt.show()
