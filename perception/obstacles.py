"""Obstacles the robot did not know: tall things in the depth image that the cell map lacks.

The cell map knows the table, the bins and the obstacles that were there from the start. A box
that *appears* (a board put across the way, a person's arm) is seen only in the depth image.
The rule is geometric and cheap, so that it can run on every decision tick of a carry:

* a pixel is a candidate if it stands more than ``min_height`` above the table — taller than
  any object the cell sorts, so that objects on the table (and a pushed one) are never taken
  for obstacles;
* candidates on a fixture of the cell map (bins, known obstacles, with a margin), on the robot
  itself (the self-filter from the joint angles) or on the held object (a sphere about the TCP)
  are dropped, as are points off the table;
* each connected group of the rest becomes a box: the smallest rectangle about its points in
  the plane (OpenCV's ``minAreaRect``), from the table to its highest point, grown by
  ``margin``. The camera sees the top and the sides facing it, so the box is at least what is
  there where it was seen.

:class:`ObstacleWatch` runs it on a frame; :func:`tall_obstacles` splits a detector's output
into obstacles and the rest (the perception pipeline uses it so that no obstacle is ever
classified as an object to sort).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from adaptarm._schema import as_float, as_int
from adaptarm.perception.camera import RayCache
from adaptarm.perception.cellmap import CellMap
from adaptarm.perception.segmentation import Detection
from adaptarm.perception.selffilter import RobotSelfFilter
from adaptarm.sim.render import Frame
from adaptarm.sim.scenario import Scenario

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, kw_only=True)
class ObstacleConfig:
    """Parameters of the obstacle rule.

    Attributes:
        min_height: Height above the table from which a thing is an obstacle, not an object
            [m] (the tallest object the cell sorts is 0.13 m).
        min_area_px: Smallest group of pixels that makes an obstacle [px].
        margin: Growth of every box on each side [m].
        fixture_margin: Growth of the cell map's fixtures before their points are dropped [m].
        held_margin: Added to the held object's radius about the TCP [m].
    """

    min_height: float = 0.18  # [m]
    min_area_px: int = 20  # [px]
    margin: float = 0.02  # [m]
    fixture_margin: float = 0.015  # [m]
    held_margin: float = 0.03  # [m]

    def __post_init__(self) -> None:
        as_float(self.min_height, field="min_height", positive=True, hi=2.0)
        as_int(self.min_area_px, field="min_area_px", lo=1)
        for name in ("margin", "fixture_margin", "held_margin"):
            as_float(getattr(self, name), field=name, lo=0.0, hi=0.2)


@dataclass(frozen=True, eq=False)
class PerceivedObstacle:
    """A box the robot saw and must avoid.

    Attributes:
        center: Centre in the world (3) [m].
        half_extents: Half sizes along the box's own x, y and z (3) [m].
        yaw: Rotation about z [rad].
    """

    center: FloatArray
    half_extents: FloatArray
    yaw: float = 0.0

    @staticmethod
    def from_points(points: FloatArray, margin: float = 0.0) -> PerceivedObstacle:
        """The box about world points (N ≥ 1, 3) [m]: their rectangle, table to top, + margin."""
        xy = np.ascontiguousarray(points[:, :2], dtype=np.float32)
        (cx, cy), (w, h), angle = cv2.minAreaRect(xy)
        top = float(np.max(points[:, 2]))
        return PerceivedObstacle(
            center=np.array([cx, cy, 0.5 * top]),
            half_extents=np.array([0.5 * w + margin, 0.5 * h + margin, 0.5 * top + margin]),
            yaw=math.radians(float(angle)),
        )

    def covers(self, other: PerceivedObstacle, slack: float = 0.03) -> bool:
        """Whether this box's centre region holds ``other``'s centre (the same obstacle again).

        ``slack`` [m] is added to every half extent (seen from another place, a box shifts).
        """
        d = np.asarray(other.center) - np.asarray(self.center)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]])
        return bool(np.all(np.abs(local) <= np.asarray(self.half_extents) + slack))

    def to_dict(self) -> dict[str, object]:
        """A JSON-ready description (for the event log)."""
        return {
            "center": [round(float(x), 4) for x in self.center],
            "size": [round(2.0 * float(x), 4) for x in self.half_extents],
            "yaw": round(self.yaw, 3),
        }


def _boxes(
    points: FloatArray,
    rows: npt.NDArray[np.intp],
    cols: npt.NDArray[np.intp],
    shape: tuple[int, int],
    config: ObstacleConfig,
) -> list[PerceivedObstacle]:
    """Group kept candidate pixels into connected components; one box per large-enough one."""
    if not len(rows):
        return []
    img = np.zeros(shape, dtype=np.uint8)
    img[rows, cols] = 1
    n, labels = cv2.connectedComponents(img, connectivity=8)
    ids = labels[rows, cols]
    out = []
    for k in range(1, n):
        sel = ids == k
        if int(sel.sum()) >= config.min_area_px:
            out.append(PerceivedObstacle.from_points(points[sel], config.margin))
    return out


def tall_obstacles(
    detections: list[Detection], config: ObstacleConfig | None = None
) -> tuple[list[PerceivedObstacle], list[Detection]]:
    """Split detections into obstacles (taller than the rule) and the rest."""
    cfg = config or ObstacleConfig()
    obstacles: list[PerceivedObstacle] = []
    rest: list[Detection] = []
    for det in detections:
        pts = det.points
        if len(pts) and float(np.max(pts[:, 2])) > cfg.min_height:
            obstacles.append(PerceivedObstacle.from_points(pts, cfg.margin))
        else:
            rest.append(det)
    return obstacles, rest


class ObstacleWatch:
    """Finds unknown obstacles in depth frames (see the module docstring).

    Args:
        scenario: The cell; only what the robot knows of it is used (:meth:`Scenario.known`).
        config: The rule's parameters.
    """

    def __init__(self, scenario: Scenario, config: ObstacleConfig | None = None) -> None:
        self.config = config or ObstacleConfig()
        self.cell = CellMap.from_scenario(scenario)
        self.self_filter = RobotSelfFilter()
        self._rays = RayCache()

    def look(
        self,
        frame: Frame,
        q: npt.ArrayLike,
        gripper_width: float = 0.08,
        *,
        held_at: npt.ArrayLike | None = None,
        held_radius: float = 0.0,
    ) -> list[PerceivedObstacle]:
        """The unknown obstacles in one frame.

        Args:
            frame: A depth frame (the robot's camera model).
            q: Arm joint positions when it was taken (7) [rad] (self-filter).
            gripper_width: Finger opening [m] (self-filter).
            held_at: The TCP position while an object is held (3) [m], or None.
            held_radius: The held object's bounding radius [m].

        Returns:
            One box per obstacle seen (empty when none, or when the frame has no depth).
        """
        cfg = self.config
        depth = frame.depth
        rays = self._rays.get(frame.camera)
        heights = rays.heights(depth)
        with np.errstate(invalid="ignore"):
            rows, cols = np.nonzero(heights > cfg.min_height)
        if not len(rows):
            return []
        pts = rays.points(depth, rows, cols)
        keep = self.cell.on_table(pts) & ~self.cell.fixture_mask(pts, cfg.fixture_margin)
        if held_at is not None:
            d = np.linalg.norm(pts - np.asarray(held_at, dtype=np.float64), axis=1)
            keep &= d > held_radius + cfg.held_margin
        if keep.any():
            idx = np.nonzero(keep)[0]
            robot = self.self_filter.contains(pts[idx], q, gripper_width)
            keep[idx[robot]] = False
        return _boxes(pts[keep], rows[keep], cols[keep], depth.shape, cfg)
