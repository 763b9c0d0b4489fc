"""Shared fixtures: heavy models are built once per session."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import pinocchio as pin
import pytest

from adaptarm.models.robot import build_pinocchio_model, build_robot_model


@pytest.fixture(scope="session")
def pin_model() -> pin.Model:
    return build_pinocchio_model()


@pytest.fixture(scope="session")
def mj_model() -> mujoco.MjModel:
    return build_robot_model()
