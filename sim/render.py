"""Offscreen RGB-D rendering with camera models in OpenCV's convention.

A :class:`Frame` is what a real RGB-D camera gives a robot: a colour image, a metric depth image,
the intrinsic matrix ``K`` and the camera pose ``T_world_cam`` (OpenCV axes: x right, y down,
z forward). MuJoCo cameras look along their −z with y up; :func:`camera_model` converts.
Segmentation images are available for grading and tests only.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

from adaptarm.errors import RenderError

FloatArray = npt.NDArray[np.float64]
#: MuJoCo camera axes (x right, y up, z back) to OpenCV axes (x right, y down, z forward).
_MJ_TO_CV = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera.

    Attributes:
        name: Camera name in the model.
        width: Image width [px].
        height: Image height [px].
        K: 3×3 intrinsic matrix [px]; pixel centres at integer coordinates.
        T_world_cam: 4×4 pose of the camera in the world (OpenCV axes) [m].
    """

    name: str
    width: int
    height: int
    K: FloatArray
    T_world_cam: FloatArray

    def project(self, p_world: npt.ArrayLike) -> FloatArray:
        """Project world points (…, 3) [m] to pixels (…, 2) [px]; points behind give NaN."""
        p = np.asarray(p_world, dtype=np.float64)
        R, t = self.T_world_cam[:3, :3], self.T_world_cam[:3, 3]
        p_cam = (p - t) @ R  # R^T (p − t), row-wise
        z = p_cam[..., 2:3]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (p_cam[..., :2] / z) * np.array([self.K[0, 0], self.K[1, 1]]) + self.K[:2, 2]
        return np.where(z > 0, uv, np.nan)

    def backproject(self, depth: npt.ArrayLike) -> FloatArray:
        """Back-project a depth image (H, W) [m] to world points (H, W, 3) [m]."""
        d = np.asarray(depth, dtype=np.float64)
        v, u = np.indices(d.shape, dtype=np.float64)
        x = (u - self.K[0, 2]) / self.K[0, 0] * d
        y = (v - self.K[1, 2]) / self.K[1, 1] * d
        p_cam = np.stack([x, y, d], axis=-1)
        return p_cam @ self.T_world_cam[:3, :3].T + self.T_world_cam[:3, 3]


@dataclass(frozen=True)
class Frame:
    """One RGB-D image pair with the camera that took it.

    Attributes:
        time: Simulation time of the exposure [s].
        rgb: (H, W, 3) uint8 colour image; None for a depth-only frame (``render(...,
            rgb=False)``: the obstacle watch reads depth only, and the colour pass is two thirds
            of a frame's rendering).
        depth: (H, W) float32 depth along the optical axis [m]; NaN where nothing was seen.
        camera: The camera model the robot believes (intrinsics and extrinsics).
    """

    time: float
    rgb: npt.NDArray[np.uint8] | None
    depth: npt.NDArray[np.float32]
    camera: CameraModel

    def colour(self) -> npt.NDArray[np.uint8]:
        """The colour image (H, W, 3).

        Raises:
            RenderError: The frame is depth-only.
        """
        if self.rgb is None:
            raise RenderError(
                f"this {self.camera.name!r} frame is depth-only (rendered with rgb=False): it "
                "has no colour image"
            )
        return self.rgb


def camera_model(
    model: mujoco.MjModel, data: mujoco.MjData, name: str, width: int, height: int
) -> CameraModel:
    """The true pinhole model of camera ``name`` at the current state (after kinematics)."""
    cam = model.camera(name)
    fovy = math.radians(float(cam.fovy[0]))
    f = 0.5 * height / math.tan(0.5 * fovy)
    K = np.array([[f, 0.0, 0.5 * (width - 1)], [0.0, f, 0.5 * (height - 1)], [0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = data.cam_xmat[cam.id].reshape(3, 3) @ _MJ_TO_CV
    T[:3, 3] = data.cam_xpos[cam.id]
    return CameraModel(name=name, width=width, height=height, K=K, T_world_cam=T)


class Renderer:
    """Offscreen renderer for one image size; owns its OpenGL context.

    Use as a context manager or call :meth:`close`.

    Args:
        model: The compiled model (its offscreen buffer bounds the image size).
        width: Image width [px].
        height: Image height [px].

    Raises:
        RenderError: If the size exceeds the offscreen buffer, or no OpenGL context can be made
            (the message says which packages to install).
    """

    def __init__(self, model: mujoco.MjModel, width: int, height: int) -> None:
        if not (
            16 <= width <= model.vis.global_.offwidth
            and 16 <= height <= model.vis.global_.offheight
        ):
            raise RenderError(
                f"image size {width}×{height} px is outside [16, "
                f"{model.vis.global_.offwidth}]×[16, {model.vis.global_.offheight}]"
            )
        wanted = os.environ.get("MUJOCO_GL", "")
        chosen = getattr(mujoco.GLContext, "__module__", "")
        if wanted and wanted not in chosen:
            raise RenderError(
                f"MUJOCO_GL is {wanted!r} but mujoco was imported before it was set and chose "
                f"{chosen!r}; set MUJOCO_GL in the environment, or import adaptarm before mujoco"
            )
        # mujoco.Renderer's context allocates the model's whole offscreen buffer (1280×960,
        # multisampled) and clears and resolves all of it every frame: with the buffer made
        # the image's size while the context is created, the pixels are the same and a
        # 160×120 or 320×240 frame costs a third less (benchmarks/sim.py: 19.0 → 12.7 ms).
        glob = model.vis.global_
        full = (glob.offwidth, glob.offheight)
        glob.offwidth, glob.offheight = width, height
        try:
            self._renderer = mujoco.Renderer(model, height=height, width=width)
        except Exception as err:  # OpenGL/EGL failures come as several exception types
            raise RenderError(
                f"offscreen rendering is unavailable ({err}). Install Mesa EGL with "
                "`apt-get install -y libegl1 libgl1-mesa-dri libegl-mesa0` (run `make sysdeps`), "
                "or set MUJOCO_GL=osmesa with libosmesa6 installed."
            ) from err
        finally:
            glob.offwidth, glob.offheight = full
        self.width = width
        self.height = height
        # What a camera sees: no rangefinder rays, no sites, no debug decorations.
        self._option = mujoco.MjvOption()
        self._option.flags[mujoco.mjtVisFlag.mjVIS_RANGEFINDER] = False

    def rgb(self, data: mujoco.MjData, camera: str) -> npt.NDArray[np.uint8]:
        """Render the colour image (H, W, 3) of ``camera``."""
        self._renderer.update_scene(data, camera=camera, scene_option=self._option)
        return self._renderer.render().copy()

    def depth(self, data: mujoco.MjData, camera: str) -> npt.NDArray[np.float32]:
        """Render the depth image (H, W) [m] of ``camera``; NaN at the far plane."""
        self._renderer.update_scene(data, camera=camera, scene_option=self._option)
        self._renderer.enable_depth_rendering()
        try:
            depth = self._renderer.render().astype(np.float32)
        finally:
            self._renderer.disable_depth_rendering()
        far = self._renderer.model.stat.extent * self._renderer.model.vis.map.zfar
        depth[depth >= 0.999 * far] = np.nan
        return depth

    def segmentation(self, data: mujoco.MjData, camera: str) -> npt.NDArray[np.int32]:
        """Render the geom id of each pixel (H, W), −1 for background. For grading only."""
        self._renderer.update_scene(data, camera=camera, scene_option=self._option)
        self._renderer.enable_segmentation_rendering()
        try:
            seg = self._renderer.render()
        finally:
            self._renderer.disable_segmentation_rendering()
        ids = seg[..., 0].astype(np.int32)
        ids[seg[..., 1] != int(mujoco.mjtObj.mjOBJ_GEOM)] = -1
        return ids

    def close(self) -> None:
        """Release the OpenGL context."""
        self._renderer.close()

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
