"""Shared fixtures (heavy models are built once per session) and the order of the test files."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import pinocchio as pin
import pytest

from adaptarm.models.robot import build_pinocchio_model, build_robot_model

#: The slowest test files, slowest first (seconds of one `make test` run, 2026-12-21). pytest-xdist
#: hands each worker whole files in collection order (`make test` passes
#: ``--no-loadscope-reorder``; its default orders files by their number of tests), so the long
#: files start first and the short ones fill the gaps at the end: longest-processing-time-first
#: scheduling. Files not named here keep pytest's order, after these.
SLOWEST_FIRST = (
    "test_faults.py",  # 219 s
    "test_supervisor.py",  # 168 s
    "test_run.py",  # 151 s
    "test_envs.py",  # 94 s
    "test_adaptation.py",  # 71 s
    "test_mpc.py",  # 69 s
    "test_residual.py",  # 55 s
    "test_direct.py",  # 51 s
    "test_online.py",  # 42 s
    "test_obstacles.py",  # 40 s
    "test_calibration.py",  # 37 s
    "test_resume.py",  # 33 s
)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Run the test files in `SLOWEST_FIRST`'s order (a stable sort keeps each file's own)."""
    rank = {name: k for k, name in enumerate(SLOWEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


@pytest.fixture(scope="session")
def pin_model() -> pin.Model:
    return build_pinocchio_model()


@pytest.fixture(scope="session")
def mj_model() -> mujoco.MjModel:
    return build_robot_model()
