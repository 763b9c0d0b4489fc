r"""
Allocate a grip force: glass against metal
==========================================

Before it closes the hand, the supervisor asks :mod:`adaptarm.controller.grip` how hard to
squeeze: just enough that friction carries the object through the planned transport
acceleration with a safety margin, and never more than the object's crush limit or the Franka
Hand's force limit. Here we build that allocation for a glass and an aluminium cylinder from the
catalog, print the contact forces, let a larger glass cylinder fail as ``too_fragile`` and plot
the squeeze each needs against the transport acceleration.

For the symmetric pinch the answer is the textbook
:math:`f_n = s\, m \lVert a - g \rVert / (2\mu)` per finger; the module docstring derives it.
"""

import matplotlib.pyplot as plt
import numpy as np

from adaptarm.controller.grip import (
    GripConfig,
    GripInfeasible,
    GripTask,
    build_grip_allocation,
    required_squeeze_force,
    solve_grip,
)
from adaptarm.models.catalog import load_catalog, shape_volume
from adaptarm.models.limits import PANDA_LIMITS

# %%
# Two cylinders from the catalog
# ------------------------------
# The glass cylinder of the ``cluttered`` scenario and the aluminium one of ``default``: radius
# and height [m], mass from the material's density. Glass is the slipperiest material against
# the finger pads (μ 0.3) and the most fragile but foam (25 N); aluminium is hard to damage, so
# for it the hand's own limit binds.

catalog = load_catalog()
cylinders = {"glass": (0.022, 0.10), "metal": (0.025, 0.08)}  # (radius, height) [m]
config = GripConfig()  # safety margin 1.5, four-facet friction pyramids
for name, size in cylinders.items():
    m = catalog.material(name)
    mass = m.density * shape_volume("cylinder", size)  # [kg]
    print(
        f"{name:5s} r {size[0] * 1e3:.0f} mm, h {size[1] * 1e3:.0f} mm: {mass:.3f} kg, "
        f"μ {m.friction}, crush limit {m.crush_force:g} N"
    )
print(f"gripper force limit {config.gripper_force_max:g} N, safety margin {config.safety_margin}")

# %%
# Allocate the forces
# -------------------
# The fingers close along the world's y axis and the supervisor plans transport at 2 m/s²
# along x (``SupervisorConfig.transport_accel``).
# :func:`~adaptarm.controller.grip.build_grip_allocation` returns the problem, which can be
# inspected (``A x = b`` is the wrench balance); :func:`~adaptarm.controller.grip.solve_grip`
# solves it — in closed form for this on-axis pinch — and reports the forces on the object in
# the world frame.
#
# Both fingers use their friction cones fully (``friction_usage`` 1): the least squeeze puts
# each contact on its cone's edge, and the safety margin lives in the load ``b`` instead, which
# is 1.5 times the object's real weight and inertia. The metal cylinder's limit is the hand's
# 70 N, not its 400 N crush force.

transport = np.array([2.0, 0.0, 0.0])  # [m/s^2]
tasks = {}
for name, size in cylinders.items():
    m = catalog.material(name)
    tasks[name] = GripTask.from_material(
        m,
        m.density * shape_volume("cylinder", size),
        width=2 * size[0],
        acceleration=transport,
        name=f"{name}_cylinder",
    )

np.set_printoptions(precision=2, suppress=True)
for task in tasks.values():
    problem = build_grip_allocation(task, config)
    solution = solve_grip(problem)
    print(f"{task.name}: {solution.status}, wrench to supply b = {problem.b[:3]} N")
    print(f"  finger forces on the object [N]:\n{solution.forces}")
    print(
        f"  squeeze {solution.squeeze_force:.2f} N per finger, limit {solution.force_limit:g} N "
        f"(margin ×{solution.force_margin:.1f}), friction used {solution.friction_usage}"
    )

# %%
# Too fragile
# -----------
# A glass cylinder of 35 mm radius and 150 mm height weighs 1.44 kg. Held by friction 0.3 it
# needs more than its 25 N crush limit, so the allocation refuses, and the error says why with
# the numbers. The supervisor turns this into a ``too_fragile`` infeasibility report instead of
# attempting the grasp. :class:`~adaptarm.controller.grip.GripInfeasible` is an
# :class:`~adaptarm.errors.InfeasibleTask` and carries ``code``, ``required`` and ``limit``.

glass = catalog.material("glass")
big = GripTask.from_material(
    glass,
    glass.density * shape_volume("cylinder", (0.035, 0.15)),
    width=0.07,
    acceleration=transport,
    name="glass_jar",
)
try:
    solve_grip(build_grip_allocation(big, config))
except GripInfeasible as err:
    print(f"{err.code}: {err}")
    print(f"required {err.required:.1f} N > limit {err.limit:g} N")

# %%
# Squeeze against transport acceleration
# --------------------------------------
# :func:`~adaptarm.controller.grip.required_squeeze_force` is the closed form without the
# limits, so it can be drawn past them. Lifting (acceleration up, adding to gravity) is the
# hardest case; a horizontal acceleration only tilts the load. The x axis runs to the Panda's
# Cartesian acceleration limit, 13 m/s²; the grey line marks the supervisor's 2 m/s².
#
# The two cylinders need almost the same squeeze (mass over friction is 1.27 kg for glass and
# 1.21 kg for metal), but glass has a third of the headroom: lifted at the arm's largest
# acceleration it needs 21.7 N, 87 % of its crush limit, while metal stays far below the hand's.

accels = np.linspace(0.0, PANDA_LIMITS.tcp_accel_max, 60)  # [m/s^2]
fig, ax = plt.subplots(figsize=(6.4, 4.2))
for (name, task), color in zip(tasks.items(), ("tab:blue", "tab:orange"), strict=True):
    for direction, style, label in (((0, 0, 1), "-", "up"), ((1, 0, 0), "--", "horizontal")):
        squeeze = [
            required_squeeze_force(
                GripTask(
                    mass=task.mass,
                    friction=task.friction,
                    crush_force=task.crush_force,
                    width=task.width,
                    acceleration=a * np.array(direction, dtype=float),
                ),
                config,
            )
            for a in accels
        ]
        ax.plot(accels, squeeze, style, color=color, label=f"{name}, {label}")
    ax.axhline(task.crush_force, color=color, lw=1, ls=":")
    ax.text(0.2, task.crush_force * 1.08, f"{name} crush limit", color=color, fontsize=8)
ax.axhline(config.gripper_force_max, color="tab:red", lw=1, ls=":")
ax.text(0.2, config.gripper_force_max * 1.08, "gripper limit", color="tab:red", fontsize=8)
ax.axvline(np.linalg.norm(transport), color="k", lw=0.8, alpha=0.4)
ax.set_yscale("log")
ax.set(
    xlabel="transport acceleration [m/s²]",
    ylabel="required squeeze per finger [N]",
    title=f"Grip force with safety margin {config.safety_margin}",
    ylim=(3.0, 700.0),
)
ax.legend(loc="lower right", fontsize=8)
fig.tight_layout()
plt.show()
