"""Tests of the grasp planner's geometry: pinch heights, footprints and hand clearance."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from adaptarm.controller.grasp import (
    HAND_CLEARANCE,
    PAD_HALF_HEIGHT,
    PAD_HALF_X,
    SLIDE_END_MARGIN,
    GraspConfig,
    Neighbour,
    finger_clearance,
    footprint_gap,
    hand_clearance,
    looks_leaning,
    plan_top_grasp,
)
from adaptarm.errors import ConfigError, InfeasibleTask
from adaptarm.models.catalog import Shape


def _outline(n: Neighbour, k: int = 720) -> np.ndarray:
    """Points on a footprint's boundary (k of them)."""
    if n.half_extents is None:
        a = np.linspace(0.0, 2 * math.pi, k, endpoint=False)
        return n.position[:2] + n.radius * np.c_[np.cos(a), np.sin(a)]
    hx, hy = n.half_extents
    t = np.linspace(-1.0, 1.0, k // 4)
    edges = [
        np.c_[hx * t, np.full_like(t, hy)],
        np.c_[hx * t, np.full_like(t, -hy)],
        np.c_[np.full_like(t, hx), hy * t],
        np.c_[np.full_like(t, -hx), hy * t],
    ]
    local = np.vstack(edges)
    c, s = math.cos(n.yaw), math.sin(n.yaw)
    return n.position[:2] + local @ np.array([[c, s], [-s, c]])


def _inside(n: Neighbour, points: np.ndarray) -> np.ndarray:
    d = points - n.position[:2]
    if n.half_extents is None:
        return np.linalg.norm(d, axis=1) < n.radius
    c, s = math.cos(n.yaw), math.sin(n.yaw)
    local = d @ np.array([[c, s], [-s, c]]).T
    return np.all(np.abs(local) < np.asarray(n.half_extents), axis=1)


footprints = st.builds(
    lambda x, y, r, hx, hy, yaw, rect: Neighbour(
        position=np.array([x, y, 0.0]),
        radius=math.hypot(hx, hy) if rect else r,
        top=0.05,
        half_extents=(hx, hy) if rect else None,
        yaw=yaw,
    ),
    st.floats(-0.1, 0.1),
    st.floats(-0.1, 0.1),
    st.floats(0.005, 0.05),
    st.floats(0.003, 0.05),
    st.floats(0.003, 0.05),
    st.floats(-math.pi, math.pi),
    st.booleans(),
)


@settings(max_examples=150, deadline=None)
@given(footprints, footprints)
def test_footprint_gap_matches_the_outlines(a, b):
    """A positive gap is the distance between the outlines; overlap gives a negative gap."""
    gap = footprint_gap(a, b)
    pa, pb = _outline(a), _outline(b)
    nearest = float(np.min(np.linalg.norm(pa[:, None, :] - pb[None, :, :], axis=2)))
    overlapping = bool(_inside(a, pb).any() or _inside(b, pa).any())
    if overlapping:
        assert gap <= 1e-3
    elif gap > 1e-3:
        # the outlines are sampled every ≤ 0.5 mm, so their distance is within 1 mm
        assert abs(gap - nearest) < 1e-3
    assert footprint_gap(b, a) == pytest.approx(gap, abs=1e-12)


def test_pinch_height_spans_low_to_high():
    """0 pinches as low as the hand allows, 1 just below the top; others lie between."""
    size = (0.05, 0.04, 0.07)
    p = (0.4, 0.0, 0.035)
    z = [plan_top_grasp(Shape.BOX, size, p, 0.0, pinch_height=h).T_grasp[2, 3] for h in (0, 0.5, 1)]
    top = 0.07
    assert z[0] == pytest.approx(max(0.035, top - HAND_CLEARANCE + 0.008))
    assert z[2] == pytest.approx(top - 0.3 * PAD_HALF_HEIGHT)
    assert z[0] < z[1] < z[2]
    with pytest.raises(ConfigError, match="pinch_height"):
        plan_top_grasp(Shape.BOX, size, p, 0.0, pinch_height=1.5)


def test_a_high_pinch_clears_a_lower_neighbour():
    """Fingertips above a touching lower box clear it; a low pinch would hit it."""
    tall = (0.05, 0.04, 0.07)  # pinched across its 40 mm y extent
    p = (0.4, 0.0, 0.035)
    low_box = Neighbour(
        position=np.array([0.4, -0.045, 0.025]), radius=0.035, top=0.05, half_extents=(0.025, 0.025)
    )
    low = plan_top_grasp(Shape.BOX, tall, p, 0.0, closing_yaw=None, hand_yaw=math.pi / 2)
    high = plan_top_grasp(Shape.BOX, tall, p, 0.0, hand_yaw=math.pi / 2, pinch_height=1.0)
    assert finger_clearance(low, [low_box]) < 0.0
    assert finger_clearance(high, [low_box]) >= 0.0


@given(
    shape=st.sampled_from(["box", "lying"]),
    yaw=st.floats(-math.pi, math.pi),
    slide=st.floats(-1.0, 1.0),
    option=st.integers(0, 1),
)
@settings(max_examples=60, deadline=None)
def test_a_slid_pinch_moves_along_the_faces_and_keeps_the_pads_on_them(shape, yaw, slide, option):
    """The pads slide across the closing axis only, and stay on the pinched faces."""
    p = np.array([0.45, 0.05, 0.02])
    if shape == "box":
        size: tuple[float, ...] = (0.05, 0.06, 0.04)
        kwargs = {"option": option}
    else:
        size, kwargs = (0.02, 0.08), {"lying": True}
    kind = Shape.BOX if shape == "box" else Shape.CYLINDER
    centred = plan_top_grasp(kind, size, p, yaw, **kwargs)
    slid = plan_top_grasp(kind, size, p, yaw, slide=slide, **kwargs)
    move = slid.T_grasp[:3, 3] - centred.T_grasp[:3, 3]
    assert abs(move @ slid.closing_axis) < 1e-12 and abs(move[2]) < 1e-12
    assert np.allclose(slid.T_grasp[:3, :3], centred.T_grasp[:3, :3])
    # the face's extent across the closing axis: the box's other side, the cylinder's length
    closing_yaw = math.atan2(slid.closing_axis[1], slid.closing_axis[0])
    across_x = abs(math.sin(closing_yaw - yaw))  # 1 when the closing axis is the object's y
    along = (size[0] if across_x > 0.5 else size[1]) if shape == "box" else size[1]
    reach = 0.5 * along - PAD_HALF_X - SLIDE_END_MARGIN
    assert np.linalg.norm(move) == pytest.approx(abs(slide) * reach, abs=1e-12)
    with pytest.raises(ConfigError, match="slide"):
        plan_top_grasp(kind, size, p, yaw, slide=1.5, **kwargs)


def test_a_slid_pinch_clears_a_neighbour_beside_the_middle():
    """A cylinder beside a lying roller's middle blocks the centred pinch, not a slid one.

    (Lower than the hand's body: ``cluttered``'s 9 cm metal cylinder next to the roller
    blocks the hand's body for every slide; that roller waits until the cylinder is gone.)
    """
    roller = (0.02, 0.08)
    p = np.array([0.436, 0.058, 0.02])
    cylinder = Neighbour(position=np.array([0.449, -0.001, 0.025]), radius=0.025, top=0.05)
    centred = plan_top_grasp(Shape.CYLINDER, roller, p, 0.0, lying=True)
    assert finger_clearance(centred, [cylinder]) < 0.0
    slid = plan_top_grasp(Shape.CYLINDER, roller, p, 0.0, lying=True, slide=-1.0)
    if finger_clearance(slid, [cylinder]) < 0.0:  # −1 is toward +x for this closing axis
        slid = plan_top_grasp(Shape.CYLINDER, roller, p, 0.0, lying=True, slide=1.0)
    assert finger_clearance(slid, [cylinder]) >= 0.0


def test_hand_clearance_ignores_what_lies_below_the_hand():
    """A neighbour counts only where its top reaches a part of the hand."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = (0.0, 0.0, 0.2)
    under_pad = Neighbour(position=np.array([0.0, 0.045, 0.0]), radius=0.01, top=0.1)
    assert hand_clearance(T, 0.06, [under_pad]) == math.inf
    reaching = Neighbour(position=np.array([0.0, 0.045, 0.0]), radius=0.01, top=0.25)
    assert hand_clearance(T, 0.06, [reaching]) < 0.0


def test_too_wide_objects_are_reported():
    """No side fits between the fingers: an InfeasibleTask with the numbers."""
    with pytest.raises(InfeasibleTask, match="98 mm wide"):
        plan_top_grasp(Shape.BOX, (0.098, 0.12, 0.05), (0.4, 0.0, 0.025), 0.0)


def test_a_side_measured_a_little_too_wide_is_grasped_with_the_hand_fully_open():
    """Up to ``width_tolerance`` (3 mm) over the 70 mm that fit with 5 mm each side.

    The 70 mm foam ball read 70.x mm under depth noise was reported ``too_wide``; now a
    72.9 mm sphere is grasped with the fingers open to the hand's 80 mm, and 73.2 mm is not.
    """
    grasp = plan_top_grasp(Shape.SPHERE, (0.03645,), (0.4, 0.0, 0.036), 0.0)
    assert grasp.width == pytest.approx(0.0729)
    assert grasp.opening == pytest.approx(0.08)
    with pytest.raises(InfeasibleTask, match=r"less 3 mm for perception's size error \(at most 73"):
        plan_top_grasp(Shape.SPHERE, (0.0366,), (0.4, 0.0, 0.036), 0.0)
    strict = plan_top_grasp(Shape.SPHERE, (0.035,), (0.4, 0.0, 0.035), 0.0)
    assert strict.opening == pytest.approx(0.08)  # 70 mm + 5 mm each side: as before


@given(
    st.floats(0.002, 0.08),
    st.floats(0.002, 0.08),
    st.floats(0.01, 0.2),
    st.floats(0.0, 1.0),
)
def test_a_box_looks_leaning_when_its_narrower_side_is_a_small_part_of_its_height(
    sx: float, sy: float, sz: float, ratio: float
) -> None:
    """The test is the narrower footprint side against ``ratio`` × height, either way round."""
    leaning = looks_leaning(Shape.BOX, (sx, sy, sz), ratio)
    assert leaning == (min(sx, sy) < ratio * sz)
    assert looks_leaning(Shape.BOX, (sy, sx, sz), ratio) == leaning
    assert not looks_leaning(Shape.CYLINDER, (sx, sz), ratio)
    assert not looks_leaning(Shape.SPHERE, (sx,), ratio)


def test_the_sliver_of_a_leaning_box_looks_leaning_and_an_upright_box_does_not() -> None:
    """The plastic box leaning 30° was estimated 40.5 × 6.8 × 90.5 mm (``object_push``)."""
    ratio = GraspConfig().leaning_ratio
    assert looks_leaning(Shape.BOX, (0.0405, 0.0068, 0.0905), ratio)
    for size in ((0.04, 0.08, 0.06), (0.05, 0.05, 0.05), (0.06, 0.16, 0.13), (0.05, 0.04, 0.07)):
        assert not looks_leaning(Shape.BOX, size, ratio), size
    with pytest.raises(ConfigError, match="leaning_ratio"):
        GraspConfig(leaning_ratio=1.5)
    with pytest.raises(ConfigError, match="leaning_ratio"):
        GraspConfig(leaning_ratio=math.nan)
