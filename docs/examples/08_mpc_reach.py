"""
Drive the TCP to a pose with the MPC
====================================

The arm's closed loop in MuJoCo without the supervisor: an
:class:`~adaptarm.controller.arm.ArmController` runs the model-predictive controller
(:class:`~adaptarm.controller.mpc.TcpMpc`, one HPIPM QP every 10 ms on Pinocchio's dynamics)
and, at every 1 ms physics step, the joint impedance that tracks its plan, then the torque-rate
limiter. We send the TCP to a pose 20 cm away and turned by 30°, and plot the TCP position
error and the joint velocities against their limits. ``tests/test_mpc.py`` runs the same loop
to 50 seeded poses and ``benchmarks/controller.py`` times it.
"""

import time

import matplotlib.pyplot as plt
import numpy as np
import pinocchio as pin

from adaptarm.controller.arm import ArmController
from adaptarm.controller.mpc import NQ, PoseTarget
from adaptarm.models.robot import Q_READY
from adaptarm.sim.scenario import load_scenario
from adaptarm.sim.world import World

# %%
# The world and the controller
# ----------------------------
# The ``default`` scenario's cell, the arm at the ready pose. The controller reads the arm only
# through :meth:`~adaptarm.sim.world.World.sensors`, as it would on the real robot; its MPC
# tick must be a whole multiple of the physics step.

world = World(load_scenario("default"), seed=0)
world.reset(seed=0, q=Q_READY)
arm = ArmController(world.timestep)
s = world.sensors()
arm.reset(world.time, s.q, s.v)
print(
    f"physics step {world.timestep * 1e3:g} ms, MPC tick {arm.mpc.config.tick * 1e3:g} ms, "
    f"horizon {arm.mpc.config.horizon} × {arm.mpc.config.dt * 1e3:g} ms"
)

# %%
# The target pose
# ---------------
# :meth:`~adaptarm.controller.mpc.TcpMpc.tcp_pose` is Pinocchio's forward kinematics of the
# TCP. The target is the ready pose's TCP moved 15 cm forward and 12 cm down, and turned by
# 30° about the vertical: a top-down grasp pose over the pick area.

T_start = arm.mpc.tcp_pose(s.q)
position = T_start.translation + np.array([0.15, 0.0, -0.12])  # [m]
rotation = pin.utils.rotate("z", np.radians(30.0)) @ T_start.rotation
target = PoseTarget(position=position, rotation=rotation)
np.set_printoptions(precision=3, suppress=True)
print("TCP start  [m]:", T_start.translation)
print("TCP target [m]:", target.position)
arm.set_target(target)

# %%
# The closed loop
# ---------------
# Two seconds at 1 kHz. Each step reads the sensors, asks the controller for torques and steps
# the physics; on every tenth step the controller solves the MPC first. A tick whose QP
# reaches HPIPM's 10-iteration cap (``MpcConfig.max_iter``) uses the feasible last iterate and
# counts as ``inexact``; ``shifted`` (a rejected solve, the old plan kept) and ``hold`` stay 0.

steps = 2000
t = np.empty(steps)
error = np.empty((steps, 2))  # position [m], orientation [rad]
v = np.empty((steps, NQ))
wall = time.perf_counter()
for k in range(steps):
    s = world.sensors()
    t[k], v[k] = world.time, s.v
    e = arm.mpc.pose_error(s.q, target)
    error[k] = np.linalg.norm(e[:3]), np.linalg.norm(e[3:])
    world.step(arm.step(world.time, s.q, s.v, s.gripper_width))
wall = time.perf_counter() - wall
e = arm.mpc.pose_error(world.sensors().q, target)
solve_ms = 1e3 * np.asarray(arm.counters.solve_times)
print(f"simulated {world.time:.2f} s in {wall:.2f} s wall")
err_mm, err_deg = 1e3 * np.linalg.norm(e[:3]), np.degrees(np.linalg.norm(e[3:]))
print(f"final error {err_mm:.2f} mm, {err_deg:.3f}°")
print(f"MPC ticks {arm.counters.ticks}: {arm.counters.statuses}")
print(f"MPC solve median {np.median(solve_ms):.2f} ms, max {solve_ms.max():.2f} ms (this machine)")
print(
    f"torque-rate limited on {arm.counters.rate_limited} steps, "
    f"simulator torque saturations {world.counters.torque_saturations}"
)
world.close()

# %%
# Error and joint speeds
# ----------------------
# The MPC plans within 80 % of the Panda's velocity limits (``MpcConfig.limit_fraction``),
# leaving the rest to the impedance loop that tracks the plan between ticks; the dotted lines
# are the MPC's bounds, the solid grey ones libfranka's limits. The error falls below the
# 2 mm and 1° that ``tests/test_mpc.py`` asserts within about a second, and the measured joint
# speeds stay inside the MPC's bounds.

v_max = arm.limits.v_max  # [rad/s]
v_plan = arm.mpc.config.limit_fraction * v_max
fig, (ax_e, ax_v) = plt.subplots(2, 1, figsize=(6.4, 6.4), sharex=True)
ax_e.semilogy(t, 1e3 * error[:, 0], label="position [mm]")
ax_e.semilogy(t, np.degrees(error[:, 1]), label="orientation [°]")
ax_e.axhline(2.0, color="k", lw=0.8, ls=":", label="2 mm / 1° (test tolerance)")
ax_e.axhline(1.0, color="k", lw=0.8, ls=":")
ax_e.set(ylabel="TCP error", title="Reach with the MPC in MuJoCo")
ax_e.legend(fontsize=8)
# Each joint's speed over its own limit, so that all seven share one axis.
for j in range(NQ):
    ax_v.plot(t, v[:, j] / v_max[j], lw=1, label=f"joint {j + 1}")
for sign in (1, -1):
    ax_v.axhline(sign, color="0.5", lw=1)
    ax_v.axhline(sign * arm.mpc.config.limit_fraction, color="0.5", lw=1, ls=":")
ax_v.set(xlabel="time [s]", ylabel="q̇ / q̇max", ylim=(-1.1, 1.1))
ax_v.legend(fontsize=7, ncol=4, loc="lower right")
fig.tight_layout()
print("peak |q̇| / q̇max per joint:", np.abs(v).max(axis=0) / v_max)
plt.show()
