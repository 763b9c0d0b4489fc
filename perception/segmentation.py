"""Detection and segmentation of the objects on the table in one RGB-D frame (OpenCV).

The steps, on the full image:

1. **Height above the table.** Every pixel's depth becomes a world height through the camera's
   rays (:class:`~adaptarm.perception.camera.RayGrid`); the table top is the plane z = 0, so a
   pixel more than ``min_height`` above it is a candidate.
2. **Known things removed.** The candidates' 3-D points that fall in a fixture of the cell map
   (bins, obstacles, with a margin) or on the robot's own body (the self-filter, from the joint
   configuration) are dropped, as are points off the table.
3. **Touching objects separated.** Inside the candidate mask, pixels at a depth step (a
   neighbour lower by more than ``depth_edge``) or a colour edge (a
   gradient of the RGB image above ``colour_edge``) are cut out; the connected components of
   what remains are the object cores (sides of objects seen at a grazing angle are steep, so
   they are cut too). Cores smaller than ``min_core_px`` (a specular highlight, a texture
   square) are dropped, and every cut pixel goes back to the nearest core by a few dilations
   restricted to the mask, so that each detection keeps its sides and rim.
4. **Detections.** Components of at least ``min_area_px`` pixels, each with its mask, bounding
   box, 3-D points and a detection confidence that falls with the part of its outline that
   touches something that may hide it (the robot, a fixture, missing depth, the image border).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt
from scipy import ndimage

from adaptarm.errors import ConfigError
from adaptarm.perception.camera import RayGrid, camera_key
from adaptarm.perception.cellmap import CellMap
from adaptarm.perception.selffilter import RobotSelfFilter
from adaptarm.sim.render import Frame

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: Label of pixels that may hide an object: the robot, a fixture, a depth hole, the border.
_OCCLUDER = 255


@dataclass(frozen=True, kw_only=True)
class DetectionConfig:
    """Parameters of the detector.

    Attributes:
        min_height: Height above the table from which a pixel is a candidate [m].
        fixture_margin: Growth of every fixture box before points are dropped [m].
        depth_edge: Height change within a 3×3 window that cuts touching objects apart [m].
        colour_edge: RGB gradient magnitude (per channel, 0-255, Sobel 3×3 / 4) that cuts
            touching objects of the same height apart [-].
        min_core_px: Smallest object core kept before regrowing [px].
        min_area_px: Smallest detection [px].
        regrow_iterations: Rings of cut pixels given back to their cores (a tall object's side
            near the image border is ≈ 25 px wide).
        merge_chroma: Largest difference of mean chromaticity (r, g, b over their sum, L1)
            between two adjacent segments with no depth step between them that are merged
            back into one (a specular highlight along a lying cylinder cuts it in two) [-].
        table_inset: Points within this distance of the table edge are ignored [m].
    """

    min_height: float = 0.005  # [m]
    fixture_margin: float = 0.008  # [m]
    depth_edge: float = 0.006  # [m]
    colour_edge: float = 28.0  # [-] 0-255 scale
    min_core_px: int = 12  # [px]
    min_area_px: int = 40  # [px]
    regrow_iterations: int = 40
    table_inset: float = 0.0  # [m]
    merge_chroma: float = 0.06  # [-]

    def __post_init__(self) -> None:
        for name in ("min_height", "depth_edge", "colour_edge"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ConfigError(
                    f"{name} must be positive, got {value}", field=name, value=value, allowed="> 0"
                )
        for name in ("min_core_px", "min_area_px", "regrow_iterations"):
            value = getattr(self, name)
            if int(value) != value or value < 1:
                raise ConfigError(
                    f"{name} must be a positive integer, got {value}",
                    field=name,
                    value=value,
                    allowed="an integer ≥ 1",
                )


@dataclass(frozen=True, eq=False)
class Detection:
    """One object found in an image.

    Attributes:
        bbox: Bounding box ``(x, y, w, h)`` [px] in the full image.
        mask: (h, w) bool mask of the object inside ``bbox``.
        rows: Row of every mask pixel in the full image (N,).
        cols: Column of every mask pixel in the full image (N,).
        points: World points of the mask pixels (N, 3) [m].
        confidence: Detection confidence in [0, 1]: 1 minus the part of the outline that
            touches a possible occluder (robot, fixture, missing depth, border).
        occluded: That part of the outline, in [0, 1].
    """

    bbox: tuple[int, int, int, int]
    mask: BoolArray
    rows: npt.NDArray[np.intp]
    cols: npt.NDArray[np.intp]
    points: FloatArray
    confidence: float
    occluded: float

    @property
    def area(self) -> int:
        """Number of mask pixels."""
        return len(self.rows)

    def full_mask(self, shape: tuple[int, int]) -> BoolArray:
        """The mask in a full image of ``shape`` (H, W)."""
        out = np.zeros(shape, dtype=bool)
        out[self.rows, self.cols] = True
        return out


@dataclass(frozen=True, eq=False)
class Segmentation:
    """What the detector found in one frame, and the images it computed on the way.

    Attributes:
        detections: The detections, largest first.
        heights: (H, W) height of every pixel above the table [m] (NaN: no depth).
        table_rgb: Median colour of the visible bare table (3,) [0-255], the frame's white
            reference (NaN if no table is visible).
        valid_fraction: Share of pixels with a depth reading.
        labels: (H, W) int32 label image: detection index + 1, 0 elsewhere.
    """

    detections: list[Detection]
    heights: npt.NDArray[np.float32]
    table_rgb: FloatArray
    valid_fraction: float
    labels: npt.NDArray[np.int32] = field(repr=False)


class Detector:
    """Finds objects on the table in RGB-D frames.

    Args:
        cell: The work cell's known static geometry.
        config: Detector parameters.
        self_filter: The robot's self-filter (one is built if None).
    """

    def __init__(
        self,
        cell: CellMap,
        config: DetectionConfig | None = None,
        self_filter: RobotSelfFilter | None = None,
    ) -> None:
        self.cell = cell
        self.config = config or DetectionConfig()
        self.self_filter = self_filter or RobotSelfFilter()
        self._kernel = np.ones((3, 3), np.uint8)
        self._cache_key: tuple[object, ...] | None = None
        self._cache_depth: npt.NDArray[np.float32] | None = None
        self._cache_drop = np.zeros((0, 0), dtype=bool)
        self._cache_block = np.zeros((0, 0), dtype=bool)
        self._gate_key: tuple[object, ...] | None = None
        self._gate: tuple[BoolArray, BoolArray, BoolArray] | None = None

    def detect(
        self, frame: Frame, rays: RayGrid, q: npt.ArrayLike, gripper_width: float = 0.08
    ) -> Segmentation:
        """Detect the objects in ``frame``.

        Args:
            frame: The RGB-D frame (with the camera model the robot believes).
            rays: The camera's rays (from :class:`~adaptarm.perception.camera.RayCache`).
            q: Arm joint positions (7) [rad] when the frame was taken, for the self-filter.
            gripper_width: Finger opening [m], for the self-filter.

        Returns:
            The detections and the intermediate images.
        """
        cfg = self.config
        depth = frame.depth
        H, W = depth.shape
        valid = np.isfinite(depth)
        valid_fraction = float(valid.mean())
        heights = rays.heights(depth)
        with np.errstate(invalid="ignore"):
            cand = heights > cfg.min_height
        occluder = ~valid
        drop, blocking = self._static_filter(depth, rays, cand, q, gripper_width)
        occluder |= blocking
        cand &= ~drop
        rgb = frame.colour()
        table_rgb = self._table_colour(rgb, heights, cand, occluder)
        labels = self._split(rgb, heights, cand)
        n = int(labels.max())
        detections: list[Detection] = []
        if n:
            occ_img = np.where(occluder, _OCCLUDER, 0).astype(np.uint8)
            occ_img[0, :] = occ_img[-1, :] = occ_img[:, 0] = occ_img[:, -1] = _OCCLUDER
            near_occ = cv2.dilate(occ_img, self._kernel, iterations=2) > 0
            for k, sl in enumerate(ndimage.find_objects(labels), start=1):
                if sl is None:
                    continue
                mask = labels[sl] == k
                r, c = np.nonzero(mask)
                if len(r) < cfg.min_area_px:
                    continue
                y0, x0 = sl[0].start, sl[1].start
                r, c = r + y0, c + x0
                outline = self._outline(mask)
                orow, ocol = np.nonzero(outline)
                occluded = float(near_occ[orow + y0, ocol + x0].mean()) if len(orow) else 1.0
                detections.append(
                    Detection(
                        bbox=(x0, y0, mask.shape[1], mask.shape[0]),
                        mask=mask,
                        rows=r,
                        cols=c,
                        points=rays.points(depth, r, c),
                        confidence=float(np.clip(1.0 - 1.5 * occluded, 0.0, 1.0)),
                        occluded=occluded,
                    )
                )
        detections.sort(key=lambda d: -d.area)
        out_labels = np.zeros((H, W), dtype=np.int32)
        for i, d in enumerate(detections):
            out_labels[d.rows, d.cols] = i + 1
        return Segmentation(
            detections=detections,
            heights=heights,
            table_rgb=table_rgb,
            valid_fraction=valid_fraction,
            labels=out_labels,
        )

    def _static_filter(
        self,
        depth: npt.NDArray[np.float32],
        rays: RayGrid,
        cand: BoolArray,
        q: npt.ArrayLike,
        gripper_width: float,
    ) -> tuple[BoolArray, BoolArray]:
        """Candidate pixels to drop (off the table, fixture, robot) and those that may occlude.

        Whether a pixel's point is a fixture's or the robot's depends only on the camera, the
        joint configuration and the pixel's depth, so the answers of the last frame are kept
        and only pixels whose depth changed (by more than 0.5 mm) are tested again: with the
        arm still, that is just the objects, and the self-filter costs nothing.
        """
        cfg = self.config
        q_key = np.round(np.asarray(q, dtype=np.float64)[:7], 3).tobytes()
        key = (camera_key(rays.camera), q_key, round(float(gripper_width), 3))
        if self._cache_key != key or self._cache_depth is None:
            self._cache_key = key
            self._cache_depth = np.full(depth.shape, np.nan, dtype=np.float32)
            self._cache_drop = np.zeros(depth.shape, dtype=bool)
            self._cache_block = np.zeros(depth.shape, dtype=bool)
        cached_depth, cached_drop, cached_block = (
            self._cache_depth,
            self._cache_drop,
            self._cache_block,
        )
        with np.errstate(invalid="ignore"):
            stale = cand & ~(np.abs(depth - cached_depth) <= 5e-4)
        table_gate, fixture_gate, robot_gate = self._gates(rays, q, gripper_width, key)
        # Outside the table's image nothing is an object; outside the images of the fixtures
        # and the robot (conservative silhouettes) no 3-D test is needed.
        # flat (row-major) pixel indices: np.take and np.put on them are faster than 2-D
        # fancy indexing over the ~10⁵ pixels of a wrist frame
        flat = np.flatnonzero(stale)
        if len(flat):
            on_img = np.take(table_gate, flat)
            fix_img = np.take(fixture_gate, flat) & on_img
            rob_img = np.take(robot_gate, flat) & on_img
            drop = ~on_img
            block = np.zeros(len(flat), dtype=bool)
            test = np.flatnonzero(fix_img | rob_img)
            if len(test):
                pts = rays.points_flat(depth, flat[test])
                off = ~self.cell.on_table(pts, cfg.table_inset)
                fixture = np.zeros(len(test), dtype=bool)
                f_sel = fix_img[test]
                fixture[f_sel] = self.cell.fixture_mask(pts[f_sel], cfg.fixture_margin)
                r_sel = rob_img[test] & ~(off | fixture)
                robot = np.zeros(len(test), dtype=bool)
                robot[r_sel] = self.self_filter.contains(pts[r_sel], q, gripper_width)
                drop[test] |= off | fixture | robot
                block[test] = fixture | robot
            np.put(cached_depth, flat, np.take(depth, flat))
            np.put(cached_drop, flat, drop)
            np.put(cached_block, flat, block)
        # Pixels that stopped being candidates are forgotten (their depth will not match).
        gone = ~cand & np.isfinite(cached_depth)
        if gone.any():
            cached_depth[gone] = np.nan
            cached_drop[gone] = False
            cached_block[gone] = False
        return cached_drop & cand, cached_block & cand

    def _gates(
        self, rays: RayGrid, q: npt.ArrayLike, gripper_width: float, key: tuple[object, ...]
    ) -> tuple[BoolArray, BoolArray, BoolArray]:
        """Image masks: where the table (up to 0.3 m above it), the fixtures and the robot may be.

        A convex body in front of the camera projects inside the convex hull of its projected
        corners, so the fixtures' (grown) boxes and the table's volume give conservative
        polygons; each robot capsule is drawn as discs of its projected radius at points every
        half radius along its axis, grown by 3 px. Computed once per camera pose and joint
        configuration.
        """
        if self._gate_key == key and self._gate is not None:
            return self._gate
        cam = rays.camera
        H, W = cam.height, cam.width
        margin = self.config.fixture_margin + 0.005
        cell = self.cell

        def hull(corners: FloatArray, img: npt.NDArray[np.uint8]) -> None:
            p_cam = (corners - cam.T_world_cam[:3, 3]) @ cam.T_world_cam[:3, :3]
            if np.any(p_cam[:, 2] <= 0.01):  # reaches behind the camera: gate everything
                img[:] = 1
                return
            uv = cam.project(corners)
            cv2.fillConvexPoly(img, cv2.convexHull(np.round(uv).astype(np.int32)), 1)

        def box_corners(center: FloatArray, half: FloatArray, yaw: float) -> FloatArray:
            c, s = np.cos(yaw), np.sin(yaw)
            signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)])
            local = signs * half
            R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            return local @ R.T + center

        table = np.zeros((H, W), np.uint8)
        fixtures = np.zeros((H, W), np.uint8)
        cx, cy = cell.table_center
        hx, hy = cell.table_half
        hull(box_corners(np.array([cx, cy, 0.15]), np.array([hx, hy, 0.15]), 0.0), table)
        near = np.zeros((H, W), np.uint8)
        for f in cell.fixtures:
            hull(box_corners(np.array(f.center), np.array(f.half) + margin, f.yaw), fixtures)
        focal = float(cam.K[0, 0])
        for cap in self.self_filter.capsules(q, gripper_width):
            r = cap.radius + 0.005
            n = max(2, int(np.ceil(np.linalg.norm(cap.b - cap.a) / (0.5 * r))) + 1)
            pts = cap.a + np.linspace(0.0, 1.0, n)[:, None] * (cap.b - cap.a)
            z = (pts - cam.T_world_cam[:3, 3]) @ cam.T_world_cam[:3, 2]
            if np.any(z <= r + 0.01):  # the camera is inside or next to the capsule
                near[:] = 1
                break
            uv = cam.project(pts)
            for (u, v), zi in zip(uv, z, strict=True):
                radius = int(np.ceil(focal * (r + 0.25 * r) / (zi - r))) + 3
                cv2.circle(near, (round(u), round(v)), radius, 1, -1)
        self._gate_key = key
        self._gate = (table > 0, fixtures > 0, near > 0)
        return self._gate

    def _merge(
        self, lab: npt.NDArray[np.int32], h: npt.NDArray[np.float32], img: npt.NDArray[np.float32]
    ) -> npt.NDArray[np.int32]:
        """Merge adjacent segments with no depth step between them and the same chromaticity.

        A colour edge inside one object (a specular highlight along a lying cylinder's ridge)
        cuts it in two halves of the same colour that meet without a height step; two touching
        objects differ in height at their boundary or in colour.
        """
        cfg = self.config
        n = int(lab.max())
        if n < 2:
            return lab
        pairs = []
        for a, b, ha, hb in (
            (lab[:, :-1], lab[:, 1:], h[:, :-1], h[:, 1:]),
            (lab[:-1, :], lab[1:, :], h[:-1, :], h[1:, :]),
        ):
            sel = (a > 0) & (b > 0) & (a != b)
            if sel.any():
                lo, hi = np.minimum(a[sel], b[sel]), np.maximum(a[sel], b[sel])
                pairs.append((lo * (n + 1) + hi, np.abs(ha[sel] - hb[sel]) < cfg.depth_edge))
        if not pairs:
            return lab
        keys = np.concatenate([p[0] for p in pairs])
        smooth = np.concatenate([p[1] for p in pairs])
        flat = lab.ravel()
        counts = np.maximum(np.bincount(flat, minlength=n + 1), 1).astype(np.float64)
        mean = (
            np.stack([np.bincount(flat, img[..., c].ravel(), n + 1) for c in range(3)], axis=1)
            / counts[:, None]
        )
        chroma = mean / np.maximum(mean.sum(axis=1, keepdims=True), 1e-6)
        parent = np.arange(n + 1)

        def root(i: int) -> int:
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = int(parent[i])
            return i

        uniq, inv = np.unique(keys, return_inverse=True)
        n_pairs = np.bincount(inv)
        n_smooth = np.bincount(inv, smooth.astype(np.float64))
        for key, total, ok in zip(uniq, n_pairs, n_smooth, strict=True):
            ia, ib = int(key // (n + 1)), int(key % (n + 1))
            # A cut inside one object runs along it; two touching round objects meet over a
            # few pixels only: the boundary must be as long as the smaller segment is wide.
            if total < max(4.0, 1.5 * np.sqrt(min(counts[ia], counts[ib]))) or ok < 0.8 * total:
                continue
            if np.abs(chroma[ia] - chroma[ib]).sum() > cfg.merge_chroma:
                continue
            parent[root(ib)] = root(ia)
        roots = np.array([root(i) for i in range(n + 1)])
        return roots[lab]

    def _outline(self, mask: BoolArray) -> BoolArray:
        m = np.pad(mask.astype(np.uint8), 1)
        inner = cv2.erode(m, self._kernel)
        return (m - inner)[1:-1, 1:-1].astype(bool)

    @staticmethod
    def _table_colour(
        rgb: npt.NDArray[np.uint8],
        heights: npt.NDArray[np.float32],
        cand: BoolArray,
        occluder: BoolArray,
    ) -> FloatArray:
        """Median colour of bare-table pixels (on a coarse grid: it is a statistic)."""
        h = heights[::8, ::8]
        with np.errstate(invalid="ignore"):
            table = (np.abs(h) < 0.002) & ~cand[::8, ::8] & ~occluder[::8, ::8]
        if table.sum() < 20:
            return np.full(3, np.nan)
        return np.median(rgb[::8, ::8][table].reshape(-1, 3), axis=0).astype(np.float64)

    def _split(
        self, rgb: npt.NDArray[np.uint8], heights: npt.NDArray[np.float32], cand: BoolArray
    ) -> npt.NDArray[np.int32]:
        """Label image of the objects inside the candidate mask (touching ones separated)."""
        cfg = self.config
        H, W = cand.shape
        if not cand.any():
            return np.zeros((H, W), dtype=np.int32)
        ys, xs = np.nonzero(cand)
        pad = 3
        y0, y1 = max(int(ys.min()) - pad, 0), min(int(ys.max()) + pad + 1, H)
        x0, x1 = max(int(xs.min()) - pad, 0), min(int(xs.max()) + pad + 1, W)
        m = cand[y0:y1, x0:x1].astype(np.uint8)
        h = np.where(m > 0, heights[y0:y1, x0:x1], 0.0).astype(np.float32)
        # One-sided depth steps: a pixel is cut when a neighbour lies lower by more than the
        # threshold, i.e. only the upper side of a step (the taller object's rim and its sides
        # seen at a grazing angle). The lower object's pixels along the step stay in its core,
        # so regrowing never has to choose between the two for them.
        edge = (h - cv2.erode(h, self._kernel)) > cfg.depth_edge
        img = rgb[y0:y1, x0:x1].astype(np.float32)
        gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3)
        gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3)
        g2 = gx * gx + gy * gy
        # the largest of the three channels (.max(axis=2), a strided reduction, is 3× slower)
        colour = np.sqrt(np.maximum(np.maximum(g2[..., 0], g2[..., 1]), g2[..., 2])) * 0.25
        edge |= colour > cfg.colour_edge
        core = (m > 0) & ~edge
        n, lab, stats, _ = cv2.connectedComponentsWithStats(core.astype(np.uint8), connectivity=4)
        small = stats[:, cv2.CC_STAT_AREA] < cfg.min_core_px
        small[0] = False
        lut = np.arange(n, dtype=np.int32)
        lut[small] = 0
        lab = lut[lab]
        # Regrow: unlabelled mask pixels join a neighbouring core, a ring per iteration. A pixel
        # higher than a core's top (+ 3 mm) cannot be that object's (a neighbour's side seen
        # from above).
        top = np.zeros(int(lab.max()) + 1, dtype=np.float32)
        np.maximum.at(top, lab[lab > 0], h[lab > 0])
        top += 0.003
        counts = np.bincount(lab.ravel(), minlength=len(top)).astype(np.float32)
        mean_rgb = (
            np.stack(
                [np.bincount(lab.ravel(), img[..., c].ravel(), len(top)) for c in range(3)], axis=1
            ).astype(np.float32)
            / np.maximum(counts, 1)[:, None]
        )
        # Work on the pixels still to label only (a few thousand), in a padded flat array.
        rh, rw = lab.shape
        padded = np.pad(lab, 1).ravel()
        offsets = np.array(
            [dy * (rw + 2) + dx for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx]
        )
        inside = m > 0
        todo_rc = np.flatnonzero((inside & (lab == 0)).ravel())
        todo = (todo_rc // rw + 1) * (rw + 2) + (todo_rc % rw + 1)  # flat index in `padded`
        h_todo = h.ravel()[todo_rc]
        rgb_todo = img.reshape(-1, 3)[todo_rc]
        for _ in range(cfg.regrow_iterations):
            if not len(todo):
                break
            nb = padded[todo[:, None] + offsets]  # (n, 8) neighbour labels
            hi = nb.max(axis=1)
            lo = np.where(nb > 0, nb, np.iinfo(np.int32).max).min(axis=1)
            lo[lo == np.iinfo(np.int32).max] = 0
            hi_ok = (hi > 0) & (h_todo <= top[hi])
            lo_ok = (lo > 0) & (h_todo <= top[lo])
            # Where both may take the pixel, the label of more of its 8 neighbours does (a
            # side face touches its own top along an edge, a neighbour only at a corner), and
            # on a tie the core of the closer colour.
            n_hi = (nb == hi[:, None]).sum(axis=1)
            n_lo = (nb == lo[:, None]).sum(axis=1)
            d_hi = np.abs(rgb_todo - mean_rgb[hi]).sum(axis=1)
            d_lo = np.abs(rgb_todo - mean_rgb[lo]).sum(axis=1)
            lo_better = (n_lo > n_hi) | ((n_lo == n_hi) & (d_lo < d_hi))
            choice = np.where(lo_ok & (~hi_ok | lo_better), lo, np.where(hi_ok, hi, 0))
            got = choice > 0
            if not got.any():
                break
            padded[todo[got]] = choice[got]
            keep = ~got
            todo, todo_rc = todo[keep], todo_rc[keep]
            h_todo, rgb_todo = h_todo[keep], rgb_todo[keep]
        lab = padded.reshape(rh + 2, rw + 2)[1:-1, 1:-1].copy()
        # Mask parts no core reached (a small object that is all edge) become objects of their own.
        rest = (inside & (lab == 0)).astype(np.uint8)
        if rest.any():
            _, rlab = cv2.connectedComponents(rest, connectivity=8)
            offset = int(lab.max())
            lab = np.where(rlab > 0, rlab + offset, lab)
        lab = self._merge(np.asarray(lab, dtype=np.int32), h, img)
        # Compact label numbers.
        used = np.unique(lab)
        used = used[used > 0]
        lut2 = np.zeros(int(lab.max()) + 1, dtype=np.int32)
        lut2[used] = np.arange(1, len(used) + 1, dtype=np.int32)
        out = np.zeros((H, W), dtype=np.int32)
        out[y0:y1, x0:x1] = lut2[lab]
        return out
