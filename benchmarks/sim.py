"""Simulation speed: physics steps per second and milliseconds per rendered RGB-D frame.

Run: ``.venv/bin/python benchmarks/sim.py [--scenario default] [--steps 20000]``. One core,
after warm-up. Prints JSON, then a table. Goal: ≥ 20 000 physics steps/s (20× real time at 1 kHz).
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from adaptarm.benchmarks._timing import machine, pin_one_core, print_report, time_calls
from adaptarm.models import constants as C
from adaptarm.sim.scenario import load_scenario
from adaptarm.sim.world import World


def _steps_per_second(fn, steps: int) -> float:
    fn(min(steps, 1000))  # warm-up
    t0 = time.perf_counter()
    fn(steps)
    return steps / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="default")
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--frames", type=int, default=30)
    args = parser.parse_args(argv)
    pin_one_core()

    world = World(load_scenario(args.scenario), seed=0)
    tau_hold = world.data.qfrc_bias[:7].copy()

    def raw(n: int) -> None:
        m, d = world.model, world.data
        for _ in range(n):
            mujoco.mj_step(m, d)

    def full(n: int) -> None:
        world.step(tau_hold, n=n)

    world.reset(seed=0)
    raw_sps = _steps_per_second(raw, args.steps)
    world.reset(seed=0)
    full_sps = _steps_per_second(full, args.steps)

    frames = {}
    for width, height in ((320, 240), (640, 480)):
        for camera in C.CAMERAS:
            key = f"{camera}_{width}x{height}"
            frames[key] = time_calls(
                lambda cam=camera, w=width, h=height: world.render(cam, w, h),
                repeats=args.frames,
                warmup=3,
            )
    world.close()

    result = {
        "benchmark": "sim",
        "scenario": args.scenario,
        "timestep_s": world.timestep,
        "physics_steps_per_s": {"mj_step": raw_sps, "world_step": full_sps},
        "real_time_factor": {"mj_step": raw_sps * world.timestep, "world_step": full_sps * world.timestep},
        "goal_steps_per_s": 20000,
        "rgbd_frame_ms": frames,
        "machine": machine(),
    }
    rows: list[list[object]] = [["measure", "median", "p99", "unit"]]
    rows.append(["mj_step (physics only)", f"{raw_sps:,.0f}", "-", "steps/s"])
    rows.append(["World.step (+ hand, contacts, checks)", f"{full_sps:,.0f}", "-", "steps/s"])
    for key, t in frames.items():
        rows.append([f"RGB-D frame {key}", f"{t['median_ms']:.1f}", f"{t['p99_ms']:.1f}", "ms"])
    print_report("Simulation speed (one core)", result, rows)
    return result


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
