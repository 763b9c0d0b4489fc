"""
Inject a fault and read the report
==================================

A scenario declares faults in ``[[faults]]`` tables, scheduled in simulated time
(:mod:`adaptarm.sim.faults`). Here one wooden block is sorted twice with the cameras in the
loop: once while the wrist camera's frames freeze for a second (the watchdog sees identical
frames, falls back and the block is still delivered), and once with joint 4 that stops
answering (the watchdog's actuator-gain estimate collapses and the arm stops safely). The run's
``metrics.json`` counts the faults, the watchdog's detections and the safe stops.
"""

import json
import shutil
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt

import adaptarm

TASK = """
name = "one_block"
description = "One wooden block to sort into one bin."

[sim]
episode_time = 30.0

[[bins]]
name = "bin_wood"
position = [0.35, -0.50]
accepts = ["wood"]

[[objects]]
name = "wood_block"
shape = "box"
material = "wood"
size = [0.05, 0.05, 0.05]
position = [0.45, -0.10]
"""

FAULTS = {
    "camera_freeze": '[[faults]]\nkind = "camera_freeze"\ncamera = "wrist"\nstart = 1.5\n'
    "duration = 1.0\n",
    "joint_unresponsive": '[[faults]]\nkind = "joint_unresponsive"\njoint = 3\nstart = 2.0\n',
}

folder = Path(tempfile.mkdtemp())
results = {}
for name, fault in FAULTS.items():
    path = folder / f"{name}.toml"
    path.write_text(TASK + "\n" + fault)
    out = folder / name
    result = adaptarm.run(path, episodes=1, seed=0, out=out)
    metrics = json.loads((out / "metrics.json").read_text())
    results[name] = metrics
    print(f"--- {name}")
    print("  delivered:        ", metrics["success_rate"])
    print("  faults injected:  ", metrics["faults_by_kind"])
    print("  detections:       ", metrics["detections_by_code"])
    print("  safe stops:       ", metrics["safe_stops_by_code"])
    print("  safety violations:", metrics["safety_violations"])

# %%
# The events of the run show each fault (``F_*``) and each detection (``W_*``) with its time.

fig, ax = plt.subplots(figsize=(7, 2.6))
for row, name in enumerate(FAULTS):
    events = [json.loads(line) for line in (folder / name / "events.jsonl").open()]
    for e in events:
        code = str(e.get("code", e.get("event", "")))
        if code.startswith(("F_", "W_")) and "t" in e:
            color = "tab:red" if code.startswith("F_") else "tab:blue"
            ax.plot(e["t"], row, "|", color=color, markersize=18)
            ax.annotate(code, (e["t"], row), xytext=(2, 8), textcoords="offset points", size=7)
ax.set_yticks(range(len(FAULTS)), list(FAULTS))
ax.set_ylim(-0.5, len(FAULTS) - 0.3)
ax.set_xlabel("simulated time [s]")
ax.set_title("injected faults (red) and watchdog detections (blue)")
fig.tight_layout()
plt.show()

# %%
# The run folder was a temporary one.
shutil.rmtree(folder, ignore_errors=True)
