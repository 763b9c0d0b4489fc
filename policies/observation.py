"""What the residual policy observes: one builder, shared by the environment and the policy.

The observation holds only what the robot knows at a decision point — its joint encoders, the
hand's width and finger forces, the wrist force/torque sensor, the supervisor's phase, the
perceived target (class, pose, size, confidence) and the residual it is applying now — never the
simulator's ground truth. Every entry is scaled to roughly [-1, 1]; a dropped-out sensor reads 0
with its validity flag 0.

Layout (:data:`OBSERVATION_SIZE` entries, float32):

=====================  ====  ===================================================
entries                size  meaning
=====================  ====  ===================================================
q                      7     joint positions, mapped from [q_min, q_max] to [-1, 1]
v                      7     joint velocities / v_max
width                  1     gripper opening / 0.08 m
finger forces          2     pad normal forces / FORCE_SCALE
wrist force, torque    6     F/T reading / FORCE_SCALE, / TORQUE_SCALE
validity               2     F/T valid, fingertips valid (0 or 1)
phase                  4     one-hot of recognise, grasp, transport, delivery
time                   1     episode time / TIME_SCALE
target flag            1     1 when the supervisor handles a perceived object
target position        3     perceived centre / POSITION_SCALE
target yaw             2     cos 2ψ, sin 2ψ (a top grasp is symmetric by a half turn)
target size            3     perceived size / SIZE_SCALE (padded with 0)
target shape           4     one-hot of box, cylinder, sphere; lying flag
target material        M     one-hot over the catalog's materials (sorted)
target confidence      1     in [0, 1]
grip memory            2     the online grip memory's mass and friction scales of the
                             target's material, minus 1 (0, 0 without evidence or with
                             ``adapt_grip`` off)
last residual          6     the action in force now, in [-1, 1]
=====================  ====  ===================================================
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from adaptarm.controller.supervisor import DecisionPoint, Phase
from adaptarm.models.catalog import Shape, load_catalog
from adaptarm.models.limits import PANDA_LIMITS, PandaLimits

FloatArray = npt.NDArray[np.float64]
Float32Array = npt.NDArray[np.float32]

#: Entries of the action (tcp offset x, y, z; yaw; grip force; speed scale).
ACTION_SIZE = 6
FORCE_SCALE = 50.0  # [N]
TORQUE_SCALE = 5.0  # [N m]
TIME_SCALE = 30.0  # [s]
POSITION_SCALE = 1.0  # [m]
SIZE_SCALE = 0.1  # [m]
GRIPPER_WIDTH = 0.08  # [m]
#: Observations are clipped to ±this (the Box bounds of the environment).
OBSERVATION_BOUND = 10.0
_PHASES = tuple(Phase)
_SHAPES = tuple(Shape)


class ObservationBuilder:
    """Builds the policy's observation vector from a decision point.

    Args:
        materials: Material names of the one-hot (default: the catalog's, sorted).
        limits: The arm's limits (joint position scaling).
    """

    def __init__(
        self, materials: tuple[str, ...] | None = None, limits: PandaLimits = PANDA_LIMITS
    ) -> None:
        self.materials = materials if materials is not None else load_catalog().names
        self._q_mid = 0.5 * (np.asarray(limits.q_max) + np.asarray(limits.q_min))
        self._q_half = 0.5 * (np.asarray(limits.q_max) - np.asarray(limits.q_min))
        self._v_max = np.asarray(limits.v_max, dtype=np.float64)
        self.size = 7 + 7 + 1 + 2 + 6 + 2 + len(_PHASES) + 1 + 1 + 3 + 2 + 3 + 4
        self.size += len(self.materials) + 1 + 2 + ACTION_SIZE

    def build(self, point: DecisionPoint, last_action: npt.ArrayLike | None = None) -> Float32Array:
        """The observation at ``point``.

        Args:
            point: The supervisor's decision point.
            last_action: The action in force now (6), in [-1, 1]; None: zeros.

        Returns:
            The observation (``size``,), float32, clipped to ±OBSERVATION_BOUND.
        """
        s = point.sensors
        parts: list[FloatArray] = [
            (np.asarray(s.q) - self._q_mid) / self._q_half,
            np.asarray(s.v) / self._v_max,
            np.array([s.gripper_width / GRIPPER_WIDTH]),
            _valid(s.finger_forces, s.fingers_valid) / FORCE_SCALE,
            _valid(s.wrist_force, s.ft_valid) / FORCE_SCALE,
            _valid(s.wrist_torque, s.ft_valid) / TORQUE_SCALE,
            np.array([float(s.ft_valid), float(s.fingers_valid)]),
            _one_hot(_PHASES.index(point.phase), len(_PHASES)),
            np.array([point.time / TIME_SCALE]),
            self._target(point.target),
            np.asarray(point.grip_scale, dtype=np.float64) - 1.0,
            _action(last_action),
        ]
        obs = np.concatenate(parts)
        obs = np.nan_to_num(obs, nan=0.0, posinf=OBSERVATION_BOUND, neginf=-OBSERVATION_BOUND)
        return np.clip(obs, -OBSERVATION_BOUND, OBSERVATION_BOUND).astype(np.float32)

    def _target(self, est: Any) -> FloatArray:
        n = 1 + 3 + 2 + 3 + 4 + len(self.materials) + 1
        out = np.zeros(n)
        if est is None:
            return out
        out[0] = 1.0
        out[1:4] = np.asarray(est.position, dtype=np.float64)[:3] / POSITION_SCALE
        yaw = float(est.yaw) if math.isfinite(float(est.yaw)) else 0.0
        out[4:6] = (math.cos(2.0 * yaw), math.sin(2.0 * yaw))
        size = [float(x) for x in tuple(est.size)[:3]]
        out[6 : 6 + len(size)] = np.asarray(size) / SIZE_SCALE
        shape = Shape(est.shape)
        out[9 + _SHAPES.index(shape)] = 1.0
        out[12] = float(bool(est.lying))
        if est.material in self.materials:
            out[13 + self.materials.index(est.material)] = 1.0
        out[-1] = float(est.confidence)
        return out


def _valid(values: Any, ok: bool) -> FloatArray:
    arr = np.asarray(values, dtype=np.float64)
    return arr if ok else np.zeros_like(arr)


def _one_hot(index: int, n: int) -> FloatArray:
    out = np.zeros(n)
    out[index] = 1.0
    return out


def _action(action: npt.ArrayLike | None) -> FloatArray:
    if action is None:
        return np.zeros(ACTION_SIZE)
    return np.clip(np.asarray(action, dtype=np.float64).reshape(ACTION_SIZE), -1.0, 1.0)
