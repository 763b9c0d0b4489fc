"""
Load the Panda and compute its forward kinematics
=================================================

The Franka Panda's URDF ships inside the ``example-robot-data`` wheel. Here Pinocchio builds the
kinematic model from it, computes the forward kinematics at a neutral pose and reports where the
tool centre point (TCP, the frame ``panda_hand_tcp`` between the fingertips) is. A 3-D stick plot
shows the joint origins.

adaptarm's own loader (:mod:`adaptarm.models`) will take the place of the path look-up below.
"""

import importlib.metadata
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pinocchio as pin

# %%
# Find the URDF
# -------------
# The wheel installs its data under ``<site-packages>/cmeel.prefix/share/example-robot-data``;
# the package metadata lists every installed file, so no path is guessed.

URDF_SUFFIX = "robots/panda_description/urdf/panda.urdf"
dist = importlib.metadata.distribution("example-robot-data")
urdf_path = next(
    Path(dist.locate_file(f)) for f in dist.files or [] if str(f).endswith(URDF_SUFFIX)
)
print("URDF:", urdf_path.relative_to(Path(dist.locate_file(""))))

model = pin.buildModelFromUrdf(str(urdf_path))
data = model.createData()
print(f"{model.name}: nq = {model.nq} (7 arm joints + 2 fingers), {model.nframes} frames")

# %%
# Forward kinematics
# ------------------
# Seven arm joint angles [rad] and the two finger positions [m] (fully open).

q = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785, 0.04, 0.04])
pin.framesForwardKinematics(model, data, q)

tcp = model.getFrameId("panda_hand_tcp")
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

# %%
# The arm as a stick figure
# -------------------------
# ``data.oMi[i]`` is the placement of joint ``i`` in the world frame; index 0 is the universe.
# The two finger joints sit on the hand and are left out.

arm_joints = [model.getJointId(f"panda_joint{i}") for i in range(1, 8)]
points = np.array(
    [np.zeros(3)] + [data.oMi[j].translation for j in arm_joints] + [T_world_tcp.translation]
)

fig = plt.figure(figsize=(5, 5))
ax = fig.add_subplot(projection="3d")
ax.plot(*points.T, "-o", color="tab:blue", markersize=4)
ax.scatter(*T_world_tcp.translation, color="tab:red", s=40, label="panda_hand_tcp")
for i, p in enumerate(points[1:-1], start=1):
    ax.text(*p, f" {i}", fontsize=8)
ax.set(xlabel="x [m]", ylabel="y [m]", zlabel="z [m]", title="Panda joint origins")
ax.set_box_aspect((1.0, 1.0, 1.0))
ax.set(xlim=(-0.2, 0.6), ylim=(-0.4, 0.4), zlim=(0.0, 0.8))
ax.legend(loc="upper left")
plt.show()
