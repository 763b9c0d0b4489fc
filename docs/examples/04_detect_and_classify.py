"""
Detect, classify and locate the objects on the table
====================================================

The perception pipeline on one overhead RGB-D frame of the ``cluttered`` scenario (ten objects,
several touching, two obstacles, four bins): the height of every pixel above the table, the
detections after the bins, obstacles and the robot's own body are removed and touching objects
are cut apart, and the classifier's shape and material with the estimated pose of each object.
The simulator's ground truth is used only to print the errors at the end.
"""

import time

import matplotlib.pyplot as plt
import numpy as np
import torch

from adaptarm.models.robot import Q_VIEW
from adaptarm.perception.pipeline import Perception
from adaptarm.sim.scenario import load_scenario
from adaptarm.sim.world import World

torch.set_num_threads(1)

# %%
# One frame
# ---------
# The arm folds out of the camera's view (``Q_VIEW``); the overhead camera takes a 640×480
# RGB-D frame. :class:`~adaptarm.perception.pipeline.Perception` knows the cell's static layout
# (bins, obstacles) from the scenario, but not its objects.

scenario = load_scenario("cluttered")
world = World(scenario, seed=0)
world.reset(seed=0, q=Q_VIEW)
frame = world.render("overhead", 640, 480)
perception = Perception.from_scenario(scenario)
perception.perceive(frame, Q_VIEW)  # warm-up (first call builds the camera's rays)
t0 = time.perf_counter()
obs = perception.perceive(frame, Q_VIEW)
print(
    f"{len(obs.objects)} objects perceived, {len(obs.uncertain)} uncertain, "
    f"in {(time.perf_counter() - t0) * 1e3:.1f} ms"
)

# %%
# The pipeline, stage by stage
# ----------------------------
# Left to right: the colour image; the height above the table (the robot, bins and obstacles
# are tall); the detections (one colour each) after the fixtures and the robot are removed and
# touching objects are separated at depth steps and colour edges; the result, with each
# object's shape, material, confidence and centre.

seg = obs.segmentation
ys, xs = np.nonzero(seg.labels)
y0, y1 = max(ys.min() - 25, 0), ys.max() + 25
x0, x1 = max(xs.min() - 25, 0), xs.max() + 25
palette = np.random.default_rng(1).uniform(0.3, 1.0, (seg.labels.max() + 1, 3))
palette[0] = 0.0
fig, axes = plt.subplots(1, 4, figsize=(14, 3.8), layout="constrained")
axes[0].imshow(frame.rgb)
axes[0].set_title("overhead RGB")
im = axes[1].imshow(np.clip(seg.heights, 0.0, 0.15) * 100, cmap="magma")
axes[1].set_title("height above table [cm]")
fig.colorbar(im, ax=axes[1], shrink=0.8)
axes[2].imshow(palette[seg.labels][y0:y1, x0:x1])
axes[2].set_title("detections (pick area)")
axes[3].imshow(frame.rgb[y0:y1, x0:x1])
axes[3].set_title("shape / material / confidence")
for est in obs.all:
    u, v = frame.camera.project(est.position)
    colour = "lime" if est in obs.objects else "red"
    axes[3].plot(u - x0, v - y0, "+", color=colour, markersize=8)
    axes[3].text(
        u - x0 + 3,
        v - y0 - 3,
        f"{est.shape_class}\n{est.material} {est.confidence:.2f}",
        fontsize=6,
        color=colour,
    )
for ax in axes:
    ax.set_axis_off()
plt.show()

# %%
# Against the ground truth
# ------------------------
# The simulator's object poses grade the estimates (they never reach the pipeline).

truth = world.truth()
objects = world.active_scenario.objects
for est in obs.all:
    k = int(np.argmin([np.linalg.norm(est.position - s.position) for s in truth]))
    err = np.linalg.norm(est.position - truth[k].position) * 1e3
    print(
        f"{objects[k].name:15s} true {objects[k].shape.value:8s} {objects[k].material:8s}"
        f" | seen {est.shape_class:14s} {est.material:8s} conf {est.confidence:.2f}"
        f" | position error {err:4.1f} mm"
    )
world.close()
