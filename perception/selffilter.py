"""Self-filter: which 3-D points belong to the robot's own body, from its joint configuration.

A real robot removes itself from its point clouds with its own kinematic model: the robot knows
its joint angles, so it knows where its links are. Here each link's collision mesh (the URDF's
STL files in ``example-robot-data``) is bounded once by a capsule (a segment along the mesh's
principal axis and the largest distance of a vertex from it); at run time Pinocchio's forward
kinematics places the capsules, and a point closer to a capsule's segment than its radius plus a
margin is the robot's. Capsules bound the links conservatively (a few centimetres too fat at the
elbows), which costs nothing here: the points tested are the few that stand above the table.
"""

from __future__ import annotations

import functools
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from adaptarm.models import constants as C
from adaptarm.models.robot import build_pinocchio_model, panda_description_dir, panda_urdf_path

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: Default distance [m] added to every capsule's radius (calibration and rendering error).
SELF_MARGIN = 0.015


@dataclass(frozen=True)
class Capsule:
    """A capsule in a link's frame.

    Attributes:
        link: Pinocchio frame (link) name.
        a: One end of the segment in the link frame (3,) [m].
        b: The other end (3,) [m].
        radius: Radius [m].
    """

    link: str
    a: FloatArray
    b: FloatArray
    radius: float


def _read_stl(path: Path) -> FloatArray:
    """Vertices (N, 3) [m] of a binary STL file."""
    raw = path.read_bytes()
    n = int(np.frombuffer(raw, dtype="<u4", count=1, offset=80)[0])
    record = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    tris = np.frombuffer(raw, dtype=record, count=n, offset=84)
    return tris["v"].reshape(-1, 3).astype(np.float64)


def _bounding_capsule(link: str, vertices: FloatArray) -> Capsule:
    centre = vertices.mean(axis=0)
    _, _, vt = np.linalg.svd(vertices - centre, full_matrices=False)
    axis = vt[0]
    t = (vertices - centre) @ axis
    radial = np.linalg.norm((vertices - centre) - np.outer(t, axis), axis=1)
    r = float(radial.max())
    # Shorten the segment where the capsule's round ends still cover the extreme vertices.
    lo, hi = float(t.min()), float(t.max())
    lo_in = lo + min(r, 0.5 * (hi - lo))
    hi_in = hi - min(r, 0.5 * (hi - lo))
    ts = np.clip(t, lo_in, hi_in)
    r = float(np.max(np.linalg.norm(vertices - (centre + np.outer(ts, axis)), axis=1)))
    return Capsule(link=link, a=centre + lo_in * axis, b=centre + hi_in * axis, radius=r)


def _box_vertices(size: FloatArray, xyz: FloatArray, rpy: FloatArray) -> FloatArray:
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    R = pin.rpy.rpyToMatrix(*rpy)
    return (0.5 * corners * size) @ R.T + xyz


@functools.cache
def panda_capsules() -> tuple[Capsule, ...]:
    """One bounding capsule per Panda link with collision geometry (read once, then cached)."""
    text = panda_urdf_path().read_text()
    meshes = panda_description_dir() / "meshes" / "collision"
    capsules = []
    for match in re.finditer(r'<link name="(\w+)">(.*?)</link>', text, flags=re.S):
        name, body = match.group(1), match.group(2)
        points = []
        for col in re.finditer(r"<collision>(.*?)</collision>", body, flags=re.S):
            block = col.group(1)
            origin = re.search(r'<origin rpy="([^"]+)" xyz="([^"]+)"', block)
            rpy = np.fromstring(origin.group(1), sep=" ") if origin else np.zeros(3)
            xyz = np.fromstring(origin.group(2), sep=" ") if origin else np.zeros(3)
            mesh = re.search(r'<mesh filename="[^"]*/([\w.]+\.stl)"', block)
            box = re.search(r'<box size="([^"]+)"', block)
            if mesh:
                R = pin.rpy.rpyToMatrix(*rpy)
                points.append(_read_stl(meshes / mesh.group(1)) @ R.T + xyz)
            elif box:
                points.append(_box_vertices(np.fromstring(box.group(1), sep=" "), xyz, rpy))
        if points:
            capsules.append(_bounding_capsule(name, np.concatenate(points)))
    return tuple(capsules)


class RobotSelfFilter:
    """Marks points on the robot's body, given its joint configuration.

    Args:
        margin: Distance [m] added to every capsule radius.
    """

    def __init__(self, margin: float = SELF_MARGIN) -> None:
        self.margin = margin
        self._model = build_pinocchio_model()
        self._data = self._model.createData()
        self._capsules = panda_capsules()
        self._frames = [self._model.getFrameId(c.link) for c in self._capsules]
        self._finger_q = [
            self._model.joints[self._model.getJointId(n)].idx_q for n in C.FINGER_JOINTS
        ]

    def capsules(self, q: npt.ArrayLike, gripper_width: float = 0.08) -> list[Capsule]:
        """The capsules in the world frame at arm configuration ``q`` (7) [rad].

        Args:
            q: Arm joint positions (7) [rad].
            gripper_width: Opening between the fingers [m].

        Returns:
            World-frame capsules (radius including the margin).
        """
        q_full = np.zeros(self._model.nq)
        q_full[:7] = np.asarray(q, dtype=np.float64)[:7]
        for i in self._finger_q:
            q_full[i] = 0.5 * gripper_width
        pin.framesForwardKinematics(self._model, self._data, q_full)
        out = []
        for cap, fid in zip(self._capsules, self._frames, strict=True):
            M = self._data.oMf[fid]
            R, t = M.rotation, M.translation
            out.append(Capsule(cap.link, R @ cap.a + t, R @ cap.b + t, cap.radius + self.margin))
        return out

    def contains(
        self, points: npt.ArrayLike, q: npt.ArrayLike, gripper_width: float = 0.08
    ) -> BoolArray:
        """Which world points (N, 3) [m] lie on the robot at configuration ``q``."""
        p = np.asarray(points, dtype=np.float32)
        out = np.zeros(len(p), dtype=bool)
        if not len(p):
            return out
        # Column arrays and float32: the test runs on tens of thousands of points per frame
        # (most of a wrist frame: the hand's capsule holds that camera, so its image gate is
        # the whole frame). Each capsule's box test runs on the whole contiguous columns,
        # which is several times faster than gathering the points not yet found first.
        x, y, z = (np.ascontiguousarray(p[:, i]) for i in range(3))
        for cap in self.capsules(q, gripper_width):
            lo = np.minimum(cap.a, cap.b) - cap.radius
            hi = np.maximum(cap.a, cap.b) + cap.radius
            near = (x >= lo[0]) & (x <= hi[0])
            near &= y >= lo[1]
            near &= y <= hi[1]
            near &= z >= lo[2]
            near &= z <= hi[2]
            near &= ~out
            idx = np.flatnonzero(near)
            if not len(idx):
                continue
            a = cap.a.astype(np.float32)
            d = (cap.b - cap.a).astype(np.float32)
            rel = p[idx] - a
            t = np.clip(rel @ d / max(float(d @ d), 1e-12), 0.0, 1.0)
            off = rel - t[:, None] * d
            inside = np.einsum("ij,ij->i", off, off) <= cap.radius**2
            out[idx[inside]] = True
        return out
