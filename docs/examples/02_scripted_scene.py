"""
A scripted scene: track a trajectory, then look
===============================================

The whole simulation stack in one short script: load the ``default`` scenario
(:func:`~adaptarm.sim.scenario.load_scenario`), build its MuJoCo
:class:`~adaptarm.sim.world.World`, plan a jerk-limited joint trajectory with Ruckig
(:class:`~adaptarm.controller.trajectory.JointPath`) and track it with the joint impedance loop
(:class:`~adaptarm.controller.impedance.JointImpedance`) at the physics rate, reading the arm's
state only through :meth:`~adaptarm.sim.world.World.sensors`. At the end both cameras take an
RGB-D frame. ``adaptarm demo`` runs a longer tour of the same kind.
"""

import time

import matplotlib.pyplot as plt
import numpy as np

from adaptarm.controller.impedance import JointImpedance
from adaptarm.controller.trajectory import JointPath
from adaptarm.models import constants as C
from adaptarm.models.robot import Q_READY
from adaptarm.sim.scenario import load_scenario
from adaptarm.sim.world import World

# %%
# The scenario and the world
# --------------------------
# Six objects of six materials on the table, four bins. ``reset`` puts the arm at the start of
# the tour and jitters the objects by the scenario's ``randomize`` section, from the seed.

scenario = load_scenario("default")
world = World(scenario, seed=0)
print(f"{scenario.name}: {scenario.description}")
print(f"physics step {world.timestep * 1e3:g} ms, {world.model.nbody} bodies")

# %%
# A jerk-limited tour
# -------------------
# Three waypoints: the ready pose, over the pick area, and turned toward the bins on the left.
# Each segment is a rest-to-rest Ruckig trajectory within 40 % of the Panda's speed,
# acceleration and jerk limits.

tour = np.array(
    [
        Q_READY,
        [0.0, 0.1, 0.0, -2.0, 0.0, 2.1, np.pi / 4],
        [0.5, -0.3, 0.0, -2.4, 0.0, 2.0, np.pi / 4],
    ]
)
path = JointPath(tour, speed=0.4)
print(f"{len(path.segments)} segments, {path.duration:.2f} s")

# %%
# Track it
# --------
# One impedance step per physics step (1 kHz): model torques from Pinocchio's RNEA for the
# reference acceleration, plus a PD term on the error. The loop runs for the tour and 0.5 s
# more, so the arm settles at the last waypoint.

controller = JointImpedance()
world.reset(seed=0, q=tour[0])
dt = world.timestep
steps = round((path.duration + 0.5) / dt)
t = np.arange(steps) * dt
error = np.empty((steps, 7))
wall = time.perf_counter()
for k in range(steps):
    ref = path.sample(t[k])
    s = world.sensors()
    error[k] = ref.q - s.q
    world.step(controller.torque(s.q, s.v, ref.q, ref.v, ref.a, s.gripper_width))
wall = time.perf_counter() - wall
print(f"simulated {world.time:.2f} s in {wall:.2f} s wall ({world.time / wall:.1f}× real time)")
print(f"largest tracking error {np.abs(error).max() * 1e3:.2f} mrad")
print(f"torque saturations: {world.counters.torque_saturations}")

# %%
# The error stays below a milliradian. Its plateaus while a joint moves are the joints' Coulomb
# friction (0.1 N m, which the feed-forward leaves out) over the stiffness: 0.1 / 600 ≈ 0.17 mrad
# for joints 1–4 and 0.1 / 150 ≈ 0.67 mrad for joint 6. After the tour the PD term pulls the
# error back toward zero.

fig, ax = plt.subplots(figsize=(7, 3.5), layout="constrained")
for j in range(7):
    ax.plot(t, error[:, j] * 1e3, label=f"joint {j + 1}", linewidth=1)
ax.axvline(path.duration, color="grey", linestyle=":", linewidth=1)
ax.text(path.duration, ax.get_ylim()[1], " tour ends", va="top", fontsize=8, color="grey")
ax.set(xlabel="time [s]", ylabel="$q_{ref} - q$ [mrad]", title="Joint tracking error")
ax.legend(ncol=4, fontsize=8, loc="lower left")
ax.grid(alpha=0.3)
plt.show()

# %%
# Look
# ----
# :meth:`~adaptarm.sim.world.World.render` returns a :class:`~adaptarm.sim.render.Frame`: an RGB
# image, a metric depth image (NaN where nothing was seen) and the camera model the robot
# believes, with the intrinsics ``K`` and the pose ``T_world_cam`` in OpenCV axes. Projecting the
# objects' true centres with that model marks them on the overhead image (ground truth is
# used here only to draw the marks).

overhead = world.render(C.OVERHEAD_CAMERA, 640, 480)
wrist = world.render(C.WRIST_CAMERA, 640, 480)
print("overhead K [px]:\n", np.round(overhead.camera.K, 1))
centres = overhead.camera.project(np.array([o.position for o in world.truth()]))
world.close()

fig, axes = plt.subplots(1, 3, figsize=(12, 3.4), layout="constrained")
axes[0].imshow(overhead.rgb)
axes[0].plot(*centres.T, "r+", markersize=8)
axes[0].set_title("overhead RGB (+ object centres)")
axes[1].imshow(wrist.rgb)
axes[1].set_title("wrist RGB")
# Depth from 1.0 m (the arm is nearer) to 1.26 m (the table top is 1.25 m below the camera; the
# floor beyond the table's edges is 2 m away), so that the objects' heights show.
image = axes[2].imshow(overhead.depth, cmap="viridis", vmin=1.0, vmax=1.26)
axes[2].set_title("overhead depth (1.0–1.26 m)")
fig.colorbar(image, ax=axes[2], label="depth [m]", shrink=0.9)
for ax in axes:
    ax.set_axis_off()
plt.show()
