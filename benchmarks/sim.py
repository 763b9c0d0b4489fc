"""Simulation speed: physics steps per second and milliseconds per rendered RGB-D frame.

Run: ``.venv/bin/python benchmarks/sim.py [--scenario default] [--steps 20000]``. One core,
after warm-up. Prints JSON, then a table. Goal: ≥ 20 000 physics steps/s (20× real time at 1 kHz).
"""

from __future__ import annotations

import argparse
import functools
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from adaptarm.benchmarks._timing import machine, pin_one_core, print_report, time_calls
from adaptarm.errors import ConfigError
from adaptarm.models import constants as C
from adaptarm.sim.scenario import load_scenario
from adaptarm.sim.world import World


def _step_rate(fn: Callable[[int], None], steps: int, chunk: int = 500) -> dict[str, float]:
    """Physics steps per second of ``fn(n)``, timed in chunks: median and p99 per-step time."""
    fn(chunk)  # warm-up
    per_step = []
    for _ in range(max(1, steps // chunk)):
        t0 = time.perf_counter()
        fn(chunk)
        per_step.append((time.perf_counter() - t0) / chunk)
    us = np.array(per_step) * 1e6
    return {
        "steps_per_s_median": float(1e6 / np.median(us)),
        "step_us_median": float(np.median(us)),
        "step_us_p99": float(np.percentile(us, 99)),
        "steps": len(per_step) * chunk,
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="default")
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--frames", type=int, default=30)
    args = parser.parse_args(argv)
    pin_one_core()

    try:
        scenario = load_scenario(args.scenario)
    except ConfigError as err:
        parser.error(str(err))  # one line and exit 2, as the CLI does
    world = World(scenario, seed=0)
    tau_hold = world.data.qfrc_bias[:7].copy()

    # Imported here, after adaptarm has chosen the headless OpenGL backend for mujoco.
    from mujoco import mj_step

    def raw(n: int) -> None:
        m, d = world.model, world.data
        for _ in range(n):
            mj_step(m, d)

    def full(n: int) -> None:
        world.step(tau_hold, n=n)

    # Both loops hold the arm with constant gravity torques at the ready pose.
    world.reset(seed=0)
    world.data.ctrl[:7] = tau_hold
    raw_rate = _step_rate(raw, args.steps)
    world.reset(seed=0)
    full_rate = _step_rate(full, args.steps)
    raw_sps = raw_rate["steps_per_s_median"]
    full_sps = full_rate["steps_per_s_median"]

    frames = {}
    for width, height in ((160, 120), (320, 240), (640, 480)):
        for camera in C.CAMERAS:
            key = f"{camera}_{width}x{height}"
            render = functools.partial(world.render, camera, width, height)
            frames[key] = time_calls(render, repeats=args.frames, warmup=3)
    # The obstacle watch's frame: depth only (render(..., rgb=False)).
    depth_only = functools.partial(world.render, C.OVERHEAD_CAMERA, 160, 120, rgb=False)
    frames[f"{C.OVERHEAD_CAMERA}_160x120_depth_only"] = time_calls(
        depth_only, repeats=args.frames, warmup=3
    )
    world.close()

    result = {
        "benchmark": "sim",
        "scenario": args.scenario,
        "timestep_s": world.timestep,
        "physics": {"mj_step": raw_rate, "world_step": full_rate},
        "real_time_factor": {
            "mj_step": raw_sps * world.timestep,
            "world_step": full_sps * world.timestep,
        },
        "goal_steps_per_s": 20000,
        "rgbd_frame_ms": frames,
        "machine": machine(),
    }
    rows: list[list[object]] = [["measure", "median", "p99", "unit"]]
    for label, rate in (
        ("mj_step (physics only)", raw_rate),
        ("World.step (+ hand, contacts, checks)", full_rate),
    ):
        rows.append([label, f"{rate['steps_per_s_median']:,.0f}", "-", "steps/s"])
        rows.append(
            ["  time per step", f"{rate['step_us_median']:.1f}", f"{rate['step_us_p99']:.1f}", "µs"]
        )
    for key, t in frames.items():
        kind = "depth frame" if key.endswith("_depth_only") else "RGB-D frame"
        label = f"{kind} {key.removesuffix('_depth_only')}"
        rows.append([label, f"{t['median_ms']:.1f}", f"{t['p99_ms']:.1f}", "ms"])
    print_report("Simulation speed (one core)", result, rows)
    return result


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
