r"""Pose and size of a detected object from its 3-D points and its shape class.

The detection's points are the visible surface: the top and, seen at an angle, parts of the
sides. Their mean is not the object's centre (it lies on the surface, above and towards the
camera), so each shape's geometry corrects that bias:

* **Footprint.** A box's top face, seen from above, covers its whole footprint, and a lying
  cylinder's upper quarter is a strip along its whole axis; the minimum-area rectangle of those
  points (``cv2.minAreaRect``) gives the centre ``(x, y)``, the yaw and the horizontal sizes.
  Only top points are used: a side face or a neighbour's pixel that joined the detection lies
  lower and would stretch the rectangle. Pixels
  sample the surface at their centres, so the outermost points lie up to half a pixel inside
  the edge on each side; one pixel's footprint ``d / f`` is added to each horizontal size.
* **Height.** Objects rest on the table (z = 0), so the centre is at half the top height
  :math:`z = h_{top} / 2`; the top height is the median of the top face for flat-topped shapes
  and the 97th percentile of the heights for round ones (for a sphere of 2 cm radius
  that is 0.3 mm below its apex).
* **Round shapes.** A sphere's centre comes from a linear least-squares sphere fit,
  :math:`\|p\|^2 = 2 c \cdot p + k` with :math:`r^2 = k + \|c\|^2`; an upright cylinder's from the
  smallest circle enclosing its top disc (``cv2.minEnclosingCircle``): a disc with a part
  hidden — by the open fingers, close over it in the wrist camera — keeps its enclosing circle
  as long as less than half is hidden, while its centroid moves away from the hidden side
  (seen: 1.4 cm over a glass cylinder's descent, read as a push every time).

Yaw conventions follow the catalog: a box's ``size[0]`` lies along its yaw; a lying cylinder's
axis lies along its yaw. Both are reported in [−π/2, π/2) (the shapes are symmetric under a
half turn). Upright cylinders and spheres have no yaw (NaN).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from adaptarm.errors import PerceptionError

FloatArray = npt.NDArray[np.float64]

#: Points within this distance of the (robust) highest one form a flat top [m].
TOP_BAND = 0.003


@dataclass(frozen=True)
class PoseEstimate:
    """Where an object is and how big, in the world frame.

    Attributes:
        position: Centre of the object (3,) [m].
        yaw: Rotation about z [rad] in [−π/2, π/2); NaN for upright cylinders and spheres.
        size: Catalog convention: box ``(x, y, z)``, cylinder ``(radius, height)``, sphere
            ``(radius,)`` [m].
        top_height: Highest point above the table [m].
    """

    position: FloatArray
    yaw: float
    size: tuple[float, ...]
    top_height: float


def _wrap_half_turn(angle: float) -> float:
    """The angle in [−π/2, π/2) [rad]."""
    return (angle + 0.5 * math.pi) % math.pi - 0.5 * math.pi


def _footprint(xy: FloatArray) -> tuple[float, float, float, float, float]:
    """Minimum-area rectangle of points (N, 2) [m]: centre x, y, long and short side, yaw."""
    (cx, cy), (w, h), angle = cv2.minAreaRect((xy * 1e3).astype(np.float32))
    yaw = math.radians(angle)
    if h > w:  # make the first side the long one
        w, h = h, w
        yaw += 0.5 * math.pi
    return cx * 1e-3, cy * 1e-3, w * 1e-3, h * 1e-3, _wrap_half_turn(yaw)


def _disc_centre(xy: FloatArray) -> tuple[float, float]:
    """Centre of a disc from its points (N, 2) [m], robust to a hidden part of it.

    The smallest enclosing circle's centre; where that circle is much larger than the points'
    own spread says (a stray point of the same height far off), the centroid instead.
    """
    (cx, cy), r = cv2.minEnclosingCircle((xy * 1e3).astype(np.float32))
    mean = xy.mean(axis=0)
    spread = float(np.percentile(np.linalg.norm(xy - mean, axis=1), 99)) * 1e3
    if r > 1.5 * spread + 1.0:  # [mm]
        return float(mean[0]), float(mean[1])
    return cx * 1e-3, cy * 1e-3


def _sphere_fit(points: FloatArray) -> tuple[FloatArray, float]:
    A = np.column_stack([2.0 * points, np.ones(len(points))])
    b = np.einsum("ij,ij->i", points, points)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    c = sol[:3]
    r2 = sol[3] + float(c @ c)
    return c, math.sqrt(max(r2, 0.0))


def estimate_pose(points: npt.ArrayLike, shape: str, pixel_size: float = 0.0) -> PoseEstimate:
    """Estimate an object's pose and size from its visible points.

    Args:
        points: World points of the detection (N, 3) [m], N ≥ 5.
        shape: Shape class: ``"box"``, ``"cylinder"``, ``"cylinder_lying"`` or ``"sphere"``.
        pixel_size: Footprint of one pixel at the object's distance [m] (depth / focal
            length), added to the horizontal sizes measured from the footprint.

    Returns:
        The pose estimate.

    Raises:
        PerceptionError: Too few points, or an unknown shape class.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 5:
        raise PerceptionError(f"need at least 5 points (N, 3) to estimate a pose, got {p.shape}")
    # A robust top: a few pixels of a taller neighbour may have joined the detection; they lie
    # above the top and are dropped before any fit.
    z_ref = float(np.percentile(p[:, 2], 97))
    p = p[p[:, 2] <= z_ref + TOP_BAND]
    z = p[:, 2]
    top = p[z > z_ref - TOP_BAND]
    if shape == "box":
        h_top = float(np.median(top[:, 2]))
        cx, cy, long_side, short_side, yaw = _footprint(top[:, :2])
        size: tuple[float, ...] = (long_side + pixel_size, short_side + pixel_size, h_top)
        return PoseEstimate(np.array([cx, cy, 0.5 * h_top]), yaw, size, h_top)
    if shape == "cylinder":
        h_top = float(np.median(top[:, 2]))
        cx, cy = _disc_centre(top[:, :2])
        radial = np.hypot(p[:, 0] - cx, p[:, 1] - cy)
        radius = float(np.percentile(radial, 99)) + 0.5 * pixel_size
        return PoseEstimate(np.array([cx, cy, 0.5 * h_top]), math.nan, (radius, h_top), h_top)
    if shape == "cylinder_lying":
        h_top = z_ref
        upper = p[z > 0.75 * h_top]  # the upper quarter: a strip along the whole axis
        cx, cy, long_side, _, yaw = _footprint(upper[:, :2])
        size = (0.5 * h_top, long_side + pixel_size)
        return PoseEstimate(np.array([cx, cy, 0.5 * h_top]), yaw, size, h_top)
    if shape == "sphere":
        h_top = z_ref
        c, r = _sphere_fit(p)
        # The sphere rests on the table: its centre height is its radius; average the fit's
        # radius with the top height's, which is the better conditioned of the two.
        r = 0.5 * (r + 0.5 * h_top) if math.isfinite(r) and 0.3 * h_top < r < h_top else 0.5 * h_top
        return PoseEstimate(np.array([c[0], c[1], r]), math.nan, (r,), h_top)
    raise PerceptionError(
        f"unknown shape class {shape!r}; known: box, cylinder, cylinder_lying, sphere"
    )
