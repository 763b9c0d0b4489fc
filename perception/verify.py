"""Placement verification: after a release, does an image show the object where it belongs?

The arm moves out of the way (or looks with the wrist camera) and takes a frame. In the bins'
inner volumes (known from the cell map, the walls left out) the pixels that stand above the
bin floor are grouped into objects, classified and located as on the table (heights measured
from the bin floor). The placed object is the one in the bins that best matches what was
picked (material, shape class, size). The check then says:

* **in the right bin** — the bin it lies in accepts its material;
* **upright** — it rests as it was picked: the same shape class (a standing cylinder has not
  fallen over), the expected top height within ``height_tolerance``, and a flat top tilted by
  less than ``tilt_limit`` (it does not lean on a wall or another object);
* **stable** — upright, and, when a second, later frame is given, it has not moved between
  the two by more than ``still_tolerance``;
* **undamaged** — the same material and the same size within ``size_tolerance`` (a crushed
  object is smaller, a broken one in pieces).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np
import numpy.typing as npt

from adaptarm.perception.cellmap import BinArea
from adaptarm.perception.classifier import classifier_inputs
from adaptarm.perception.pipeline import ObjectEstimate, Perception
from adaptarm.perception.segmentation import Detection, Segmentation
from adaptarm.sim.render import Frame

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class PlacementCheck:
    """The verdict on one placement.

    Attributes:
        ok: In the right bin, upright, stable and undamaged.
        bin: The bin the object was found in, or None.
        expected_bin: The bin that accepts its material.
        in_right_bin: ``bin == expected_bin``.
        upright: It rests as it was picked (class, top height, tilt).
        stable: Upright and not moving between the two frames (when two were given).
        undamaged: Same material and size as picked.
        reasons: Why not ``ok`` (empty when it is).
        estimate: The placed object as perceived, or None if none was found.
        tilt: Tilt of its top face [rad] (NaN for round tops).
    """

    ok: bool
    bin: str | None
    expected_bin: str | None
    in_right_bin: bool
    upright: bool
    stable: bool
    undamaged: bool
    reasons: tuple[str, ...]
    estimate: ObjectEstimate | None
    tilt: float


def _top_height(shape_class: str, size: tuple[float, ...]) -> float:
    if shape_class == "box":
        return size[2]
    if shape_class == "cylinder":
        return size[1]
    return 2.0 * size[0]


def _horizontal(shape_class: str, size: tuple[float, ...]) -> tuple[float, ...]:
    if shape_class == "box":
        return tuple(sorted(size[:2]))
    return (size[0],)


class PlacementVerifier:
    """Checks placements in the bins from camera frames.

    Args:
        perception: The perception pipeline (its classifier, self-filter and cell map).
        height_tolerance: Allowed error of the top height [m].
        size_tolerance: Allowed change of any horizontal size [m].
        tilt_limit: Largest tilt of a flat top [rad].
        still_tolerance: Largest motion between the two frames [m].
    """

    def __init__(
        self,
        perception: Perception,
        *,
        height_tolerance: float = 0.012,
        size_tolerance: float = 0.01,
        tilt_limit: float = math.radians(10.0),
        still_tolerance: float = 0.003,
    ) -> None:
        self.perception = perception
        self.height_tolerance = height_tolerance
        self.size_tolerance = size_tolerance
        self.tilt_limit = tilt_limit
        self.still_tolerance = still_tolerance

    def objects_in_bins(
        self, frame: Frame, q: npt.ArrayLike, gripper_width: float = 0.08
    ) -> list[tuple[BinArea, ObjectEstimate, float]]:
        """Every object seen in a bin: (bin, estimate with world pose, top tilt [rad]).

        Raises:
            CannotPerceive: The frame is unusable (see :meth:`Perception.check_frame`).
        """
        p = self.perception
        p.check_frame(frame)
        rays = p.rays(frame.camera)
        table = p.detector.detect(frame, rays, q, gripper_width)
        heights = table.heights
        cfg = p.config.detection
        out: list[tuple[BinArea, ObjectEstimate, float]] = []
        for b in p.cell.bins:
            with np.errstate(invalid="ignore"):
                cand = heights > b.floor + cfg.min_height
            rows, cols = np.nonzero(cand)
            if not len(rows):
                continue
            pts = rays.points(frame.depth, rows, cols)
            inside = b.contains_xy(pts, inset=0.004) & (pts[:, 2] < b.wall_height + 0.2)
            inside &= ~p.self_filter.contains(pts, q, gripper_width)
            if not inside.any():
                continue
            mask = np.zeros(heights.shape, np.uint8)
            mask[rows[inside], cols[inside]] = 1
            n, lab = cv2.connectedComponents(mask, connectivity=8)
            rel = np.where(mask > 0, heights - b.floor, np.nan).astype(np.float32)
            dets = []
            for k in range(1, n):
                r, c = np.nonzero(lab == k)
                if len(r) < cfg.min_area_px:
                    continue
                y0, x0 = int(r.min()), int(c.min())
                m = np.zeros((int(r.max()) - y0 + 1, int(c.max()) - x0 + 1), bool)
                m[r - y0, c - x0] = True
                dets.append(
                    Detection(
                        bbox=(x0, y0, m.shape[1], m.shape[0]),
                        mask=m,
                        rows=r,
                        cols=c,
                        points=rays.points(frame.depth, r, c),
                        confidence=1.0,
                        occluded=0.0,
                    )
                )
            if not dets:
                continue
            labels = np.asarray(lab, dtype=np.int32)
            seg = Segmentation(dets, rel, table.table_rgb, table.valid_fraction, labels)
            crops, scalars = classifier_inputs(
                frame.colour(), frame.depth, frame.camera.K[0, 0], seg
            )
            for det, probs in zip(dets, p.classifier.predict(crops, scalars), strict=True):
                est = p.estimate_object(frame, _lowered(det, b.floor), probs)
                est = replace(est, position=est.position + np.array([0.0, 0.0, b.floor]))
                out.append((b, est, _tilt(det.points, est.shape_class)))
        return out

    def verify(
        self,
        frame: Frame,
        q: npt.ArrayLike,
        picked: ObjectEstimate,
        *,
        later: Frame | None = None,
        gripper_width: float = 0.08,
    ) -> PlacementCheck:
        """Check the placement of the object that was picked as ``picked``.

        Args:
            frame: A frame taken after the release.
            q: Arm joint positions (7) [rad] for that frame.
            picked: The object's estimate before it was picked.
            later: Optionally a second frame, taken later from the same pose, for stability.
            gripper_width: Finger opening [m].

        Returns:
            The verdict, with its reasons.

        Raises:
            CannotPerceive: The frame is unusable.
        """
        expected = next(
            (b.name for b in self.perception.cell.bins if picked.material in b.accepts), None
        )
        found = self.objects_in_bins(frame, q, gripper_width)
        if not found:
            return PlacementCheck(
                False,
                None,
                expected,
                False,
                False,
                False,
                False,
                ("not_in_any_bin",),
                None,
                math.nan,
            )

        def score(item: tuple[BinArea, ObjectEstimate, float]) -> float:
            _, est, _ = item
            s = 0.0 if est.material == picked.material else 1.0
            s += 0.0 if est.shape_class == picked.shape_class else 0.5
            return s + abs(est.size[0] - picked.size[0]) * 10.0

        bin_area, est, tilt = min(found, key=score)
        reasons: list[str] = []
        in_right = bin_area.name == expected
        if not in_right:
            reasons.append("wrong_bin")
        top_expected = _top_height(picked.shape_class, picked.size)
        top_seen = _top_height(est.shape_class, est.size)
        upright = est.shape_class == picked.shape_class
        if not upright:
            reasons.append(f"rests_as_{est.shape_class}_not_{picked.shape_class}")
        if abs(top_seen - top_expected) > self.height_tolerance:
            upright = False
            reasons.append("top_height_changed")
        if math.isfinite(tilt) and tilt > self.tilt_limit:
            upright = False
            reasons.append("tilted")
        stable = upright
        if later is not None:
            again = self.objects_in_bins(later, q, gripper_width)
            nearest = min(
                (float(np.linalg.norm(e.position - est.position)) for _, e, _ in again),
                default=math.inf,
            )
            if nearest > self.still_tolerance:
                stable = False
                reasons.append("moving")
        undamaged = est.material == picked.material
        if not undamaged:
            reasons.append("material_changed")
        if upright:
            before = _horizontal(picked.shape_class, picked.size)
            after = _horizontal(est.shape_class, est.size)
            if any(abs(a - b) > self.size_tolerance for a, b in zip(before, after, strict=True)):
                undamaged = False
                reasons.append("size_changed")
        ok = in_right and upright and stable and undamaged
        return PlacementCheck(
            ok,
            bin_area.name,
            expected,
            in_right,
            upright,
            stable,
            undamaged,
            tuple(reasons),
            est,
            tilt,
        )


def _lowered(det: Detection, floor: float) -> Detection:
    """The detection with heights measured from a bin floor (the pose model's table)."""
    pts = det.points.copy()
    pts[:, 2] -= floor
    return replace(det, points=pts)


def _tilt(points: FloatArray, shape_class: str) -> float:
    """Tilt [rad] of the plane through the top face (flat tops only; NaN otherwise)."""
    if shape_class not in ("box", "cylinder"):
        return math.nan
    z_ref = float(np.percentile(points[:, 2], 97))
    top = points[points[:, 2] > z_ref - 0.015]
    normal = np.array([0.0, 0.0, 1.0])
    # The band holds the top face and the upper rims of the visible sides: refit the plane on
    # its inliers (2 mm) twice, so that the face, which has most of the points, decides.
    for _ in range(3):
        if len(top) < 10:
            return math.nan
        c = top.mean(axis=0)
        _, _, vt = np.linalg.svd(top - c, full_matrices=False)
        normal = vt[2]
        residual = np.abs((points - c) @ normal)
        top = points[residual < 0.002]
    return float(math.acos(min(1.0, abs(normal[2]))))
