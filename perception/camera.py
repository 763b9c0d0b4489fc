"""Per-pixel viewing rays of a pinhole camera, for fast depth → height and depth → 3-D points.

A depth pixel ``d`` [m] (along the optical axis) seen through pixel ``(u, v)`` lies at
``p = t + d · r(u, v)`` in the world, with ``r = R_world_cam K⁻¹ (u, v, 1)ᵀ``. The rays depend on
the camera model only, so :class:`RayGrid` computes them once per camera pose; the height of a
pixel above the table (world ``z``) is then one multiply-add per pixel, which is what keeps the
detector inside its 30 ms budget (a full :meth:`CameraModel.backproject` costs ≈ 15 ms at
640×480).
"""

from __future__ import annotations

import functools

import numpy as np
import numpy.typing as npt

from adaptarm.sim.render import CameraModel

FloatArray = npt.NDArray[np.float64]
Float32Array = npt.NDArray[np.float32]


class RayGrid:
    """Viewing rays of every pixel of one camera model, in the world frame.

    Args:
        camera: The camera model the robot believes (intrinsics and extrinsics).

    Attributes:
        camera: The camera model.
        origin: Camera centre in the world (3,) [m].
        rays: (H, W, 3) float32 world direction of each pixel's ray, scaled so that a depth
            ``d`` [m] along the optical axis lands at ``origin + d · ray``.
    """

    def __init__(self, camera: CameraModel) -> None:
        self.camera = camera
        rays_cam = _camera_rays(camera.width, camera.height, camera.K.tobytes())
        R = camera.T_world_cam[:3, :3]
        self.origin: FloatArray = camera.T_world_cam[:3, 3].copy()
        self.rays: Float32Array = (rays_cam @ R.T).astype(np.float32)
        self._ray_z = np.ascontiguousarray(self.rays[..., 2])
        self._rays_flat = self.rays.reshape(-1, 3)

    def heights(self, depth: npt.ArrayLike) -> Float32Array:
        """World ``z`` [m] of every pixel (H, W); NaN where the depth is missing."""
        d = np.asarray(depth, dtype=np.float32)
        return np.float32(self.origin[2]) + d * self._ray_z

    def points(self, depth: npt.ArrayLike, rows: npt.ArrayLike, cols: npt.ArrayLike) -> FloatArray:
        """World points (N, 3) [m] of the pixels ``(rows[i], cols[i])``."""
        width = self.rays.shape[1]
        flat = np.asarray(rows, dtype=np.intp) * width + np.asarray(cols, dtype=np.intp)
        return self.points_flat(depth, flat)

    def points_flat(self, depth: npt.ArrayLike, flat: npt.ArrayLike) -> FloatArray:
        """World points (N, 3) [m] of the pixels at flat (row-major) indices ``flat``."""
        # Gathered with np.take before the conversion: a third faster than 2-D fancy
        # indexing, and the whole image is never converted.
        idx = np.asarray(flat, dtype=np.intp)
        d = np.take(np.asarray(depth).reshape(-1), idx).astype(np.float64)
        rays = np.take(self._rays_flat, idx, axis=0).astype(np.float64)
        return np.asarray(self.origin + d[:, None] * rays, dtype=np.float64)


@functools.lru_cache(maxsize=8)
def _camera_rays(width: int, height: int, K_bytes: bytes) -> FloatArray:
    """The rays (H, W, 3) in the camera frame, ``K⁻¹ (u, v, 1)ᵀ`` (read-only).

    They depend on the intrinsics only, so a moving camera (the wrist's) computes them once.
    """
    K = np.frombuffer(K_bytes, dtype=np.float64).reshape(3, 3)
    v, u = np.indices((height, width), dtype=np.float64)
    x = (u - K[0, 2]) / K[0, 0]
    y = (v - K[1, 2]) / K[1, 1]
    rays = np.stack([x, y, np.ones_like(x)], axis=-1)
    rays.setflags(write=False)
    return rays


def camera_key(camera: CameraModel) -> tuple[int, int, bytes, bytes]:
    """A hashable key that changes whenever the camera's image size or model changes."""
    return (camera.width, camera.height, camera.K.tobytes(), camera.T_world_cam.tobytes())


class RayCache:
    """The :class:`RayGrid` of the last few camera models (the wrist camera moves every frame).

    Args:
        size: How many camera models to keep.
    """

    def __init__(self, size: int = 4) -> None:
        self._size = size
        self._grids: dict[tuple[int, int, bytes, bytes], RayGrid] = {}

    def get(self, camera: CameraModel) -> RayGrid:
        """The rays of ``camera`` (computed on first use)."""
        key = camera_key(camera)
        grid = self._grids.pop(key, None)
        if grid is None:
            grid = RayGrid(camera)
        self._grids[key] = grid  # most recently used last
        while len(self._grids) > self._size:
            self._grids.pop(next(iter(self._grids)))
        return grid
