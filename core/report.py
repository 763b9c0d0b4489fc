"""The run report: ``report.html`` with matplotlib plots next to it (PNG files).

Plots: per-phase success, per-episode outcome, reaction latencies, grip forces against crush
limits and the joint-limit margins the run kept. Written atomically, also after a failed run.
"""

from __future__ import annotations

import html
import io
import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless: no display needed, and no GUI backend imported
import matplotlib.pyplot as plt
import numpy as np

from adaptarm.runlog import atomic_write_bytes, atomic_write_text


def _save(fig: Any, path: Path) -> str:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buffer.getvalue())
    return path.name


def _phase_plot(result: Any, out: Path) -> str:
    fig, ax = plt.subplots(figsize=(5, 3))
    names = list(result.phases)
    rates = [result.phases[n].rate for n in names]
    bars = ax.bar(names, [0 if math.isnan(r) else r for r in rates], color="#4c72b0")
    for bar, n in zip(bars, names, strict=True):
        c = result.phases[n]
        ax.text(
            bar.get_x() + bar.get_width() / 2,
            bar.get_height() + 0.02,
            f"{c.successes}/{c.attempts}",
            ha="center",
            fontsize=9,
        )
    ax.axhline(0.5, color="grey", lw=0.8, ls="--", label="re-analysis threshold")
    ax.set_ylim(0, 1.15)
    ax.set_ylabel("success rate")
    ax.set_title("Per-phase success")
    ax.legend(loc="lower right", fontsize=8)
    return _save(fig, out / "phases.png")


def _episode_plot(result: Any, out: Path) -> str:
    eps = result.episodes_detail
    fig, ax = plt.subplots(figsize=(max(4, 0.25 * len(eps) + 2), 3))
    x = np.arange(len(eps))
    delivered = np.array([e.delivered for e in eps])
    reported = np.array([e.correct_reports for e in eps])
    rest = np.array([e.objects - e.delivered - e.correct_reports for e in eps])
    ax.bar(x, delivered, color="#55a868", label="delivered")
    ax.bar(x, reported, bottom=delivered, color="#8172b2", label="correctly reported")
    ax.bar(x, rest, bottom=delivered + reported, color="#c44e52", label="failed")
    ax.set_xlabel("episode")
    ax.set_xticks(x)
    ax.set_ylabel("objects")
    ax.set_title("Per-episode outcome")
    ax.legend(fontsize=8)
    return _save(fig, out / "episodes.png")


def _latency_plot(latencies: list[float], out: Path) -> str:
    fig, ax = plt.subplots(figsize=(5, 3))
    if latencies:
        ax.hist(np.asarray(latencies) * 1e3, bins=20, color="#dd8452")
    else:
        ax.text(
            0.5,
            0.5,
            "no change of a target was detected in this run",
            ha="center",
            va="center",
            transform=ax.transAxes,
        )
    ax.axvline(100, color="grey", ls="--", lw=0.8, label="100 ms")
    ax.set_xlabel("change → corrected command [ms]")
    ax.set_ylabel("count")
    ax.set_title("Reaction latencies")
    ax.legend(fontsize=8)
    return _save(fig, out / "latency.png")


def _grip_plot(grips: list[tuple[float, float]], out: Path) -> str:
    fig, ax = plt.subplots(figsize=(4.5, 3.5))
    if grips:
        g = np.asarray(grips, dtype=np.float64)
        crush = np.minimum(g[:, 1], 1000.0)
        ax.scatter(crush, g[:, 0], color="#4c72b0", s=20, label="grasps")
        ax.plot([0.5, 2000], [0.5, 2000], color="#c44e52", lw=1, label="crush limit")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlim(1, 1500)
        ax.set_ylim(0.5, 1500)
        ax.legend(fontsize=8)
    ax.set_xlabel("crush limit [N]")
    ax.set_ylabel("commanded squeeze [N]")
    ax.set_title("Grip forces")
    return _save(fig, out / "grip.png")


def _margin_plot(margins: Any, out: Path) -> str:
    fig, ax = plt.subplots(figsize=(5, 3))
    m = np.asarray([] if margins is None else margins, dtype=np.float64)
    if len(m) and np.isfinite(m).all():
        ax.bar([f"j{i + 1}" for i in range(len(m))], np.degrees(m), color="#64b5cd")
    else:  # a resume that found every episode done plays none: no margin was kept
        ax.text(
            0.5,
            0.5,
            "no episode was played by this process",
            ha="center",
            va="center",
            transform=ax.transAxes,
        )
    ax.set_ylabel("closest approach [deg]")
    ax.set_title("Joint-limit margins kept")
    return _save(fig, out / "margins.png")


def write_report(out: Path, result: Any, session: Any = None) -> Path:
    """Write ``report.html`` and its plots into ``out``; returns the report's path."""
    out = Path(out)
    latencies = getattr(session, "_latencies", [])
    grips = getattr(session, "_grips", [])
    margins = getattr(getattr(session, "supervisor", None), "min_margin", None)
    images = [
        _phase_plot(result, out),
        _episode_plot(result, out),
        _latency_plot(latencies, out),
        _grip_plot(grips, out),
        _margin_plot(margins, out),
    ]
    m = result.to_dict()
    rows = [
        ("episodes", m["episodes"]),
        ("success rate (delivered or correctly reported)", f"{m['success_rate']:.3f}"),
        ("delivered to the right bin", f"{m['delivered_rate']:.3f}"),
        ("damaged objects", m["damaged_objects"]),
        ("dropped objects", m["dropped_objects"]),
        ("safety violations", m["safety_violations"]),
        (
            "reaction latency p50 / p99 [ms]",
            f"{m['reaction_latency_ms']['p50']:.1f} / {m['reaction_latency_ms']['p99']:.1f}",
        ),
        (
            "MPC solve p50 / p99 [ms]",
            f"{m['mpc_solve_ms']['p50']:.2f} / {m['mpc_solve_ms']['p99']:.2f}",
        ),
        ("real-time factor", f"{m['real_time_factor']:.2f}"),
        ("wall time [s]", f"{m['wall_time_s']:.1f}"),
    ]
    table = "\n".join(
        f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(str(v))}</td></tr>" for k, v in rows
    )
    reports = (
        "\n".join(
            f"<tr><td>{r['episode']}</td><td>{html.escape(r['object'])}</td><td>{r['code']}</td>"
            f"<td>{'✓' if r['correct'] else '✗'}</td><td>{html.escape(r['message'])}</td></tr>"
            for r in m["infeasible"]
        )
        or "<tr><td colspan=5>none</td></tr>"
    )
    figures = "\n".join(f'<img src="{name}" alt="{name}">' for name in images)
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>adaptarm run report</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:2em auto}}
table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #ccc;padding:4px 8px;
text-align:left}}img{{max-width:48%;margin:4px}}</style></head><body>
<h1>adaptarm run report</h1>
<table>{table}</table>
<h2>Reports of tasks not attempted</h2>
<table><tr><th>episode</th><th>object</th><th>code</th><th>expected</th><th>message</th></tr>
{reports}</table>
<h2>Plots</h2>{figures}
<p>Files: config.toml, events.jsonl, metrics.json.</p>
</body></html>
"""
    return atomic_write_text(out / "report.html", page)
