"""Extrinsic self-check: where the known bins appear in a depth image tells the camera's error.

A camera whose believed position is off by a vector ``b`` (a calibration error: the robot's
camera extrinsics, not the camera, are wrong) back-projects every pixel to the world shifted by
``b``: the rays keep their directions and start from the wrong place. Every position that
perception reports is then off by ``b`` — by 2 cm, say, which is enough to put a finger on top
of the object it should close around. The work cell itself shows the error: the table top and
the bins are in the robot's map (:class:`~adaptarm.perception.cellmap.CellMap`), so

* the table top, the plane ``z = 0``, gives ``b_z``: the median height of the points seen over
  the table away from the fixtures;
* the bins' wall tops, thin rectangular rims at a known height, give ``(b_x, b_y)``: the points
  seen within ``rim_band`` of a rim's height are matched to the rims by the shift that lays the
  most of them on a rim (a grid search over ± ``search``, coarse then fine). The rims' two
  directions of walls fix both axes; a wall is 8 mm thick, so a wrong shift loses its points.

:func:`check_camera` returns a :class:`CameraCheck`: the offset, how many rim points it rests on
and whether it can be trusted (enough points, most of them on a rim at the best shift, the best
shift not at the search's edge). The controller's perceiver subtracts a trusted offset from the
camera's believed position before it perceives (:class:`~adaptarm.controller.perceiver.
VisionPerceiver`); an offset smaller than ``deadband`` is left alone (the check is then
confirming the calibration, not fine-tuning it).

Why by hand: OpenCV's calibration routines want a calibration target seen in the image (a
chessboard, ArUco markers); the cell has none, only geometry known in 3-D, and a
translation-only fit to two rectangles' rims is a few array operations.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from adaptarm._schema import as_float, as_int
from adaptarm.perception.camera import RayGrid
from adaptarm.perception.cellmap import CellMap
from adaptarm.sim.render import CameraModel, Frame

FloatArray = npt.NDArray[np.float64]

__all__ = ["CalibrationConfig", "CameraCheck", "check_camera", "shifted"]


@dataclass(frozen=True, kw_only=True)
class CalibrationConfig:
    """How the extrinsic self-check searches and when it trusts its answer.

    Attributes:
        search: Largest offset searched along x and y [m].
        coarse_step: Grid step of the first search [m].
        fine_step: Grid step of the refinement around the coarse best [m].
        rim_band: Half-height of the band around a rim's height whose points are matched [m].
        table_band: Half-height of the band around the table top used for the height [m].
        stride: Pixel subsampling of the depth image (every ``stride``-th row and column).
        min_points: Fewest rim-band points for a trusted answer.
        min_fraction: Smallest share of the rim-band points on a rim at the best shift.
        deadband: Offsets shorter than this are not corrected [m].
    """

    search: float = 0.04  # [m]
    coarse_step: float = 0.004  # [m]
    fine_step: float = 0.0005  # [m]
    rim_band: float = 0.006  # [m]
    table_band: float = 0.03  # [m]
    stride: int = 2
    min_points: int = 150
    min_fraction: float = 0.6
    deadband: float = 0.003  # [m]

    def __post_init__(self) -> None:
        for name, hi in (
            ("search", 0.2),
            ("coarse_step", 0.05),
            ("fine_step", 0.01),
            ("rim_band", 0.05),
            ("table_band", 0.1),
        ):
            as_float(getattr(self, name), field=name, positive=True, hi=hi)
        as_float(self.deadband, field="deadband", lo=0.0, hi=0.05)
        as_float(self.min_fraction, field="min_fraction", lo=0.0, hi=1.0)
        as_int(self.stride, field="stride", lo=1, hi=16)
        as_int(self.min_points, field="min_points", lo=1, hi=10**6)


@dataclass(frozen=True, kw_only=True)
class CameraCheck:
    """The result of one extrinsic self-check.

    Attributes:
        camera: The camera's name.
        offset: Believed minus true camera position (x, y, z) [m] (zeros when not trusted).
        points: Points seen in the rims' height band.
        inliers: Of those, the points on a rim at the best shift.
        trusted: Whether the offset can be used.
        reason: Why it cannot (empty when trusted).
        correction: The offset to subtract from the believed position: ``offset`` when trusted
            and at least the deadband long, else zeros.
    """

    camera: str
    offset: FloatArray
    points: int
    inliers: int
    trusted: bool
    reason: str
    correction: FloatArray

    def fields(self) -> dict[str, object]:
        """The check as JSON-ready fields (for the event log)."""
        return {
            "camera": self.camera,
            "offset": [round(float(x), 4) for x in self.offset],
            "points": self.points,
            "inliers": self.inliers,
            "trusted": self.trusted,
            "corrected": bool(np.any(self.correction)),
            "reason": self.reason,
        }


def shifted(camera: CameraModel, correction: npt.ArrayLike) -> CameraModel:
    """``camera`` with ``correction`` [m] subtracted from its believed position."""
    T = camera.T_world_cam.copy()
    T[:3, 3] -= np.asarray(correction, dtype=np.float64)
    return dataclasses.replace(camera, T_world_cam=T)


def _rim_hits(
    xy: FloatArray, cell: CellMap, dx: FloatArray, dy: FloatArray
) -> npt.NDArray[np.int64]:
    """For each candidate shift ``(dx[i], dy[i])``, how many points ``xy`` lie on a bin's rim."""
    hits = np.zeros(dx.shape, dtype=np.int64)
    for b in cell.bins:
        ix, iy = b.inner_half
        ox, oy = _outer_half(cell, b.name)
        ax = np.abs(xy[None, :, 0] - b.center[0] - dx[:, None])
        ay = np.abs(xy[None, :, 1] - b.center[1] - dy[:, None])
        ring = (ax <= ox) & (ay <= oy) & ~((ax < ix) & (ay < iy))
        hits += ring.sum(axis=1)
    return hits


def _outer_half(cell: CellMap, name: str) -> tuple[float, float]:
    """Half the outer x, y extents of bin ``name`` (its fixture box in the map) [m]."""
    for f in cell.fixtures:
        if f.name == name:
            return f.half[0], f.half[1]
    raise KeyError(f"bin {name!r} has no fixture in the cell map")


def _best_shift(
    xy: FloatArray, cell: CellMap, center: tuple[float, float], half: float, step: float
) -> tuple[float, float, int]:
    """The grid shift within ``center ± half`` that lays the most points on a rim."""
    g = np.arange(-half, half + 0.5 * step, step)
    DX, DY = np.meshgrid(center[0] + g, center[1] + g, indexing="ij")
    dx, dy = DX.ravel(), DY.ravel()
    hits = _rim_hits(xy, cell, dx, dy)
    # The optimum is a plateau (the points are discrete): its centroid, not a corner of it.
    top = hits >= hits.max() - max(1, int(0.005 * hits.max()))
    return float(dx[top].mean()), float(dy[top].mean()), int(hits.max())


def check_camera(
    frame: Frame, cell: CellMap, config: CalibrationConfig | None = None
) -> CameraCheck:
    """Estimate the error of ``frame``'s believed camera position from the cell's bins.

    Args:
        frame: An RGB-D frame whose ``camera`` is the model the robot believes.
        cell: The work cell's map (the table top and the bins are used).
        config: Search and trust settings.

    Returns:
        The check; ``trusted`` is False (with the reason) when the bins' rims are not seen well
        enough to tell.
    """
    cfg = config or CalibrationConfig()
    name = frame.camera.name
    zero = np.zeros(3)

    def untrusted(reason: str, points: int = 0, inliers: int = 0) -> CameraCheck:
        return CameraCheck(
            camera=name,
            offset=zero,
            points=points,
            inliers=inliers,
            trusted=False,
            reason=reason,
            correction=zero,
        )

    if not cell.bins:
        return untrusted("the cell map has no bins to check against")
    s = cfg.stride
    depth = np.asarray(frame.depth)[::s, ::s]
    rows, cols = np.nonzero(np.isfinite(depth) & (depth > 0.0))
    if not len(rows):
        return untrusted("no depth in the frame")
    P = RayGrid(frame.camera).points(frame.depth, s * rows, s * cols)
    # Height: the table top away from the fixtures (objects are a small share of it).
    table = (
        cell.on_table(P, inset=0.02)
        & (np.abs(P[:, 2]) < cfg.table_band)
        & ~cell.fixture_mask(P, margin=cfg.search)
    )
    if int(table.sum()) < cfg.min_points:
        return untrusted(f"only {int(table.sum())} table points (< {cfg.min_points})")
    dz = float(np.median(P[table, 2]))
    # Rim points: near a bin's rim height and within the search of its footprint.
    near = np.zeros(len(P), dtype=bool)
    for b in cell.bins:
        ox, oy = _outer_half(cell, b.name)
        reach_x = ox + cfg.search + cfg.coarse_step
        reach_y = oy + cfg.search + cfg.coarse_step
        near |= (
            (np.abs(P[:, 0] - b.center[0]) <= reach_x)
            & (np.abs(P[:, 1] - b.center[1]) <= reach_y)
            & (np.abs(P[:, 2] - dz - b.wall_height) <= cfg.rim_band)
        )
    xy = P[near, :2]
    n = len(xy)
    if n < cfg.min_points:
        return untrusted(f"only {n} points near the bins' rims (< {cfg.min_points})", n)
    dx, dy, _ = _best_shift(xy, cell, (0.0, 0.0), cfg.search, cfg.coarse_step)
    dx, dy, hits = _best_shift(xy, cell, (dx, dy), cfg.coarse_step, cfg.fine_step)
    if hits < cfg.min_fraction * n:
        return untrusted(
            f"the best shift lays {hits} of {n} rim points on a rim (< {cfg.min_fraction:.0%})",
            n,
            hits,
        )
    if max(abs(dx), abs(dy)) > cfg.search - cfg.coarse_step:
        edge = f"the best shift ({dx:+.3f}, {dy:+.3f}) m is at the search's edge"
        return untrusted(edge, n, hits)
    offset = np.array([dx, dy, dz])
    correction = offset if math.hypot(*offset) >= cfg.deadband else zero
    return CameraCheck(
        camera=name,
        offset=offset,
        points=n,
        inliers=hits,
        trusted=True,
        reason="",
        correction=correction,
    )
