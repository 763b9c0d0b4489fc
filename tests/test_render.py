"""Headless RGB-D rendering: both cameras see the objects where they stand, depth is metric."""

from __future__ import annotations

import numpy as np
import pytest

from adaptarm.errors import RenderError
from adaptarm.models import constants as C
from adaptarm.models.robot import Q_VIEW
from adaptarm.sim.render import Renderer
from adaptarm.sim.scenario import load_scenario
from adaptarm.sim.world import World

WIDTH, HEIGHT = 320, 240


@pytest.fixture(scope="module")
def world():
    w = World(load_scenario("default"), seed=0)
    w.reset(seed=0, q=Q_VIEW)
    yield w
    w.close()


def test_frames_have_the_right_shape_and_content(world):
    """Both cameras return an RGB image and a finite, positive depth image of the asked size."""
    for camera in C.CAMERAS:
        frame = world.render(camera, WIDTH, HEIGHT)
        assert frame.rgb.shape == (HEIGHT, WIDTH, 3) and frame.rgb.dtype == np.uint8
        assert frame.depth.shape == (HEIGHT, WIDTH)
        assert frame.rgb.std() > 5.0  # not a blank image
        finite = np.isfinite(frame.depth)
        assert finite.mean() > 0.5
        assert (frame.depth[finite] > 0).all()
        np.testing.assert_allclose(frame.camera.K[0, 0], frame.camera.K[1, 1])


def test_frame_sized_buffer_renders_the_same_pixels(world):
    """Our renderer's buffer is its image's size; the images are mujoco's full-buffer ones."""
    import mujoco

    glob = world.model.vis.global_
    full = (glob.offwidth, glob.offheight)
    ours = Renderer(world.model, 160, 120)
    assert (glob.offwidth, glob.offheight) == full  # the model is left as it was
    ref = mujoco.Renderer(world.model, height=120, width=160)
    try:
        for camera in C.CAMERAS:
            ref.update_scene(world.data, camera=camera, scene_option=ours._option)
            np.testing.assert_array_equal(ours.rgb(world.data, camera), ref.render())
            ref.enable_depth_rendering()
            depth = ref.render().astype(np.float32)
            ref.disable_depth_rendering()
            depth[depth >= 0.999 * world.model.stat.extent * world.model.vis.map.zfar] = np.nan
            np.testing.assert_array_equal(ours.depth(world.data, camera), depth)
    finally:
        ref.close()
        ours.close()


def test_a_depth_only_frame_has_the_full_frames_depth_and_no_colour(world):
    """``render(..., rgb=False)``: the same depth, bit for bit; perception refuses it."""
    from adaptarm.errors import PerceptionError
    from adaptarm.perception.pipeline import Perception

    for camera in C.CAMERAS:
        full = world.render(camera, 160, 120)
        depth_only = world.render(camera, 160, 120, rgb=False)
        assert depth_only.rgb is None
        np.testing.assert_array_equal(depth_only.depth, full.depth)
        assert full.colour() is full.rgb
        with pytest.raises(RenderError, match="depth-only"):
            depth_only.colour()
    perception = Perception.from_scenario(world.scenario)
    with pytest.raises(PerceptionError, match="depth-only"):
        perception.perceive(depth_only, Q_VIEW)


def test_overhead_camera_sees_every_object_where_it_stands(world):
    """Each object's top projects onto its own pixels, and the depth there is metric.

    The grader's segmentation labels the projected pixel as the object, and the depth equals the
    distance from the camera to the object's top along the optical axis.
    """
    frame = world.render(C.OVERHEAD_CAMERA, WIDTH, HEIGHT)
    seg = world.segmentation(C.OVERHEAD_CAMERA, WIDTH, HEIGHT)
    cam = world.true_camera(C.OVERHEAD_CAMERA, WIDTH, HEIGHT)
    for k, state in enumerate(world.truth()):
        assert (seg == k).sum() >= 20, f"{state.name} is (almost) invisible"
        top = state.position + np.array([0.0, 0.0, world.scenario.objects[k].half_height()])
        u, v = np.round(cam.project(top)).astype(int)
        assert seg[v, u] == k, state.name
        expected = (top - cam.T_world_cam[:3, 3]) @ cam.T_world_cam[:3, 2]
        assert frame.depth[v, u] == pytest.approx(expected, abs=0.01), state.name


def test_wrist_camera_sees_objects_from_the_ready_pose():
    """From the ready pose the wrist camera looks down at the pick area and sees objects."""
    with World(load_scenario("default"), seed=0) as w:
        seg = w.segmentation(C.WRIST_CAMERA, WIDTH, HEIGHT)
        visible = {int(i) for i in np.unique(seg) if i >= 0}
        assert len(visible) >= 3


def test_depth_backprojects_to_the_table_plane(world):
    """Table pixels back-projected with K and T_world_cam land on z = 0 (within 2 mm)."""
    frame = world.render(C.OVERHEAD_CAMERA, WIDTH, HEIGHT)
    seg = world.segmentation(C.OVERHEAD_CAMERA, WIDTH, HEIGHT)
    geoms = world._renderer(WIDTH, HEIGHT).segmentation(world.data, C.OVERHEAD_CAMERA)
    table = (geoms == world.index.table_geom) & (seg < 0)
    points = world.true_camera(C.OVERHEAD_CAMERA, WIDTH, HEIGHT).backproject(frame.depth)
    z = points[table, 2]
    assert table.sum() > 1000
    assert np.median(np.abs(z)) < 0.002


def test_projection_inverts_backprojection(world):
    """project(backproject(depth)) returns the pixel grid."""
    cam = world.true_camera(C.OVERHEAD_CAMERA, WIDTH, HEIGHT)
    depth = np.full((HEIGHT, WIDTH), 1.1)
    uv = cam.project(cam.backproject(depth))
    v, u = np.indices((HEIGHT, WIDTH))
    np.testing.assert_allclose(uv[..., 0], u, atol=1e-9)
    np.testing.assert_allclose(uv[..., 1], v, atol=1e-9)


def test_dim_light_darkens_the_image():
    """The dim-light scenario renders a much darker image of the same scene."""
    means = []
    for name in ("default", "dim-light"):
        with World(load_scenario(name), seed=0) as w:
            w.reset(seed=0, q=Q_VIEW)
            means.append(w.render(C.OVERHEAD_CAMERA, WIDTH, HEIGHT).rgb.mean())
    assert means[1] < 0.5 * means[0]


def test_renderer_rejects_sizes_beyond_the_offscreen_buffer(world):
    """Asking for an image larger than the model's offscreen buffer raises RenderError."""
    with pytest.raises(RenderError, match="outside"):
        Renderer(world.model, 4000, 3000)
