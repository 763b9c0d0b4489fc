"""
Run one episode of a custom scenario and read its metrics
=========================================================

The whole autonomous loop in a few lines: build a small scenario of your own from the
``default`` one (:func:`~adaptarm.sim.scenario.scenario_from_dict`), let
:func:`adaptarm.run` sort it with the camera perception and the model-predictive controller,
then read what it measured — the :class:`~adaptarm.api.RunResult` it returns and the event log
it wrote (:func:`~adaptarm.runlog.read_events`). ``adaptarm run --scenario FILE`` does the same
from the command line. The supervisor's phases and feedback loops are described in
the page :doc:`../autonomy`.
"""

import math
import tempfile
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import adaptarm
from adaptarm.models.catalog import load_catalog
from adaptarm.runlog import read_events
from adaptarm.sim.scenario import load_scenario, scenario_from_dict

# %%
# A two-object scenario
# ---------------------
# ``Scenario.to_dict()`` gives a plain mapping that ``scenario_from_dict`` turns back into a
# checked scenario. Keep the default cell (table, four bins, lights) and two of its six
# objects: a wooden block (crush limit 250 N) and a glass sphere (25 N). With ``randomize``
# off, the objects lie exactly at their nominal poses, so every build of this page runs the
# same episode.

data = load_scenario("default").to_dict()
data["name"] = "two-objects"
data["description"] = "A wooden block and a glass sphere from the default scenario."
data["objects"] = [o for o in data["objects"] if o["name"] in ("wood_block", "glass_sphere")]
data["randomize"] = {"position": 0.0, "yaw": 0.0}
data["sim"]["episode_time"] = 40.0  # [s] of simulated time; two objects take about 20 s
scenario = scenario_from_dict(data)
for obj in scenario.objects:
    print(f"{obj.name:14s} {obj.material:6s} {obj.shape.value:8s} at {obj.position}")

# %%
# One episode
# -----------
# :func:`adaptarm.run` builds the MuJoCo world, the camera perception and the supervisor, plays
# the episode, grades it against the simulator's ground truth and writes ``config.toml``,
# ``events.jsonl``, ``metrics.json`` and ``report.html`` (with its plots) into ``out``.

out = Path(tempfile.mkdtemp(prefix="adaptarm_example_"))
wall = time.perf_counter()
result = adaptarm.run(scenario, episodes=1, seed=0, out=out)
print(f"ran in {time.perf_counter() - wall:.0f} s wall")
print("files:", ", ".join(sorted(p.name for p in out.iterdir())))

# %%
# The metrics
# -----------
# The same numbers are in ``out/metrics.json`` (``result.to_dict()`` is its content).

m = result.to_dict()
print(f"success rate        {m['success_rate']:.2f}")
print(f"delivered rate      {m['delivered_rate']:.2f}")
for name, phase in m["phases"].items():
    print(f"{name + ' success':19s} {phase['successes']}/{phase['attempts']}")
print(f"damaged / dropped   {m['damaged_objects']} / {m['dropped_objects']}")
print(f"safety violations   {m['safety_violations']}")
print(f"real-time factor    {m['real_time_factor']:.2f}")
print(f"simulated time      {m['episodes_detail'][0]['sim_time']:.1f} s")
for report in m["infeasible"]:
    print(f"report: {report['code']}: {report['message']}")

# %%
# Grip forces from the event log
# ------------------------------
# Every phase transition, weighing and grasp is one line of ``events.jsonl``. A ``grasped``
# event carries the squeeze force the supervisor commanded; the ``grasp`` phase event before
# it names the object, whose material gives the crush limit from the catalog.

catalog = load_catalog()
grips = []  # (object, commanded squeeze [N], crush limit [N])
current = None
for event in read_events(out / "events.jsonl"):
    if event["event"] == "phase" and event["phase"] == "grasp":
        current = event["object"]
    elif event["event"] == "grasped" and current is not None:
        material = current.split()[0]  # labels read "glass sphere at (0.60, -0.13) m"
        grips.append((current, event["force"], catalog.material(material).crush_force))
for name, force, crush in grips:
    print(f"{name:34s} squeeze {force:5.1f} N, crush limit {crush:5.0f} N")

# %%
# Per-phase success and grip forces against crush limits
# ------------------------------------------------------
# Left: attempts and successes of each phase (the dashed line is the seed's 50 % threshold,
# at or below which a phase switches to re-analysis). Right: the commanded squeeze force of
# each grasp next to the crush limit of its material — the grip-force QP asks for the least
# force that holds the object through the planned transport acceleration.

fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.6))
names = list(m["phases"])
rates = [0.0 if math.isnan(r) else r for r in (m["phases"][n]["rate"] for n in names)]
bars = ax1.bar(names, rates, color="#4c72b0")
for bar, n in zip(bars, names, strict=True):
    p = m["phases"][n]
    ax1.text(
        bar.get_x() + bar.get_width() / 2,
        bar.get_height() + 0.02,
        f"{p['successes']}/{p['attempts']}",
        ha="center",
    )
ax1.axhline(0.5, color="grey", ls="--", lw=0.8, label="re-analysis threshold")
ax1.set_ylim(0, 1.15)
ax1.set_ylabel("success rate")
ax1.set_title("Per-phase success")
ax1.legend(loc="lower right", fontsize=8)

x = np.arange(len(grips))
ax2.bar(x - 0.2, [g[1] for g in grips], width=0.4, color="#4c72b0", label="commanded squeeze")
ax2.bar(x + 0.2, [g[2] for g in grips], width=0.4, color="#c44e52", label="crush limit")
ax2.set_xticks(x, [g[0].split(" at ")[0] for g in grips])
ax2.set_yscale("log")
ax2.set_ylim(1, 1000)
ax2.set_ylabel("force per finger [N]")
ax2.set_title("Grip forces against crush limits")
ax2.legend(fontsize=8)
fig.tight_layout()
plt.show()

# %%
# ``out/report.html`` shows the same plots for any run, together with the reaction latencies,
# the per-episode outcome and the joint-limit margins.
print(f"report: {out / 'report.html'}")
