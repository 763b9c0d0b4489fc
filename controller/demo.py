"""A scripted scene: the arm tracks Ruckig joint trajectories while the objects settle.

This is the foundation's end-to-end check (before the task supervisor exists): the world is
built from a scenario, the impedance loop runs at the physics rate on Pinocchio's dynamics,
and the overhead camera takes a picture at the end. It reports tracking error and the limits it
kept, so ``make demo`` shows real numbers, not a placeholder.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from adaptarm.controller.impedance import JointImpedance
from adaptarm.controller.trajectory import JointPath
from adaptarm.models import constants as C
from adaptarm.models.robot import Q_READY, Q_VIEW
from adaptarm.sim.gripper import GripperCommand
from adaptarm.sim.scenario import Scenario
from adaptarm.sim.world import World

#: Joint targets of the scripted tour [rad]: ready, over the pick area, toward each side, then
#: the camera viewpoint so that the final overhead picture shows the table unobstructed.
TOUR = np.array(
    [
        Q_READY,
        [0.0, 0.1, 0.0, -2.0, 0.0, 2.1, np.pi / 4],
        [0.9, -0.2, 0.0, -2.2, 0.0, 2.0, np.pi / 4],
        [-0.9, -0.2, 0.0, -2.2, 0.0, 2.0, np.pi / 4],
        Q_VIEW,
    ]
)


@dataclass(frozen=True)
class DemoResult:
    """What the scripted scene measured.

    Attributes:
        sim_time: Simulated time [s].
        wall_time: Wall-clock time [s].
        real_time_factor: Simulated seconds per wall-clock second.
        max_tracking_error: Largest joint tracking error [rad].
        max_speed_ratio: Largest |q̇| / q̇max over the run (≤ 1 keeps the limit).
        max_torque_ratio: Largest |τ| / τmax commanded.
        torque_saturations: Steps on which a command had to be clipped.
        objects_moved: Objects whose final position differs from the start by > 1 cm.
        images: Paths of the pictures written.
    """

    sim_time: float
    wall_time: float
    real_time_factor: float
    max_tracking_error: float
    max_speed_ratio: float
    max_torque_ratio: float
    torque_saturations: int
    objects_moved: int
    images: list[str]


def run_demo(scenario: Scenario, out: Path, *, seed: int = 0, speed: float = 0.4) -> DemoResult:
    """Run the scripted tour on ``scenario`` and write pictures and a summary into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    path = JointPath(TOUR, speed=speed)
    controller = JointImpedance()
    with World(scenario, seed=seed) as world:
        world.reset(seed=seed, q=TOUR[0])
        start = [s.position.copy() for s in world.truth()]
        limits = world.limits
        dt = world.timestep
        err = speed_ratio = torque_ratio = 0.0
        wall0 = time.perf_counter()
        steps = int(np.ceil((path.duration + 1.0) / dt))
        gripper = GripperCommand(width=0.02, force=20.0, speed=0.05)
        for k in range(steps):
            ref = path.sample(k * dt)
            s = world.sensors()
            tau = controller.torque(s.q, s.v, ref.q, ref.v, ref.a, s.gripper_width)
            err = max(err, float(np.abs(ref.q - s.q).max()))
            speed_ratio = max(speed_ratio, float(np.max(np.abs(s.v) / limits.v_max)))
            torque_ratio = max(torque_ratio, float(np.max(np.abs(tau) / limits.tau_max)))
            world.step(tau, gripper if k * dt > 0.5 * path.duration else None)
        wall = time.perf_counter() - wall0
        moved = sum(
            float(np.linalg.norm(s.position - p0)) > 0.01
            for s, p0 in zip(world.truth(), start, strict=True)
        )
        images = []
        for camera in C.CAMERAS:
            frame = world.render(camera, 640, 480)
            file = out / f"{camera}.png"
            cv2.imwrite(str(file), cv2.cvtColor(frame.colour(), cv2.COLOR_RGB2BGR))
            images.append(str(file))
            depth = np.nan_to_num(frame.depth, nan=float(np.nanmax(frame.depth)))
            depth_u8 = cv2.normalize(depth, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
            file = out / f"{camera}_depth.png"
            cv2.imwrite(str(file), cv2.applyColorMap(depth_u8, cv2.COLORMAP_VIRIDIS))
            images.append(str(file))
        result = DemoResult(
            sim_time=world.time,
            wall_time=wall,
            real_time_factor=world.time / wall,
            max_tracking_error=err,
            max_speed_ratio=speed_ratio,
            max_torque_ratio=torque_ratio,
            torque_saturations=world.counters.torque_saturations,
            objects_moved=moved,
            images=images,
        )
    (out / "demo.json").write_text(json.dumps(asdict(result), indent=2))
    return result
