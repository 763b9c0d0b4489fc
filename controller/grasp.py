"""Grasp planning from an object's perceived geometry: where to put the TCP and how wide to open.

A parallel-jaw top grasp for each shape, in the TCP frame convention of the Panda's hand: the
TCP's z axis is the approach direction (down, for a top grasp) and its y axis the fingers'
closing axis. For a shape:

* **box** — the fingers close across the narrower horizontal side that fits in the hand (the
  other one if it does not); the closing axis follows the box's yaw;
* **upright cylinder, sphere** — any closing axis through the centre; the one nearest to the
  hand's current yaw is chosen (least wrist motion);
* **lying cylinder** — the fingers close across the diameter, perpendicular to the axis.

The grasp height puts the pads as low on the object as the hand allows: the hand's body must
stay above the object's top and the pads above the table. The centre of mass is the shape's
centroid (uniform material), so a centred pinch carries no torque about the closing axis.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from adaptarm.errors import ConfigError, InfeasibleTask
from adaptarm.models.catalog import Shape
from adaptarm.models.limits import PANDA_LIMITS, PandaLimits

FloatArray = npt.NDArray[np.float64]

#: Half-height of the finger pads around the TCP along the approach axis [m] (18.5 mm pads).
PAD_HALF_HEIGHT = 0.00925
#: From the TCP to the lowest point of the hand's body along the approach axis [m] (the hand's
#: collision mesh reaches 66 mm out of the flange; the TCP is 103.4 mm out).
HAND_CLEARANCE = 0.037
#: Half extents [m] of the hand body's lowest part in the TCP frame (x, y): it is 0.2 m long
#: along the closing axis, so it can touch objects beside the grasped one.
HAND_HALF_FOOTPRINT = (0.02, 0.102)
#: Finger geometry (URDF "rubber tip" box) in the TCP frame: half extents along x and z, its
#: thickness along the closing axis.
PAD_HALF_X = 0.00875  # [m]
PAD_THICKNESS = 0.0152  # [m]
#: How far a slid pinch (``plan_top_grasp(slide=±1)``) keeps the pads' edges from the ends
#: of the faces they pinch [m].
SLIDE_END_MARGIN = 0.004


@dataclass(frozen=True, kw_only=True)
class GraspConfig:
    """Margins of the grasp planner.

    Attributes:
        opening_margin: Extra opening on each side of the object before closing [m].
        table_clearance: Gap kept between the pads and the table [m].
        top_clearance: Gap kept between the hand's body and the object's top [m].
        pregrasp_height: Height of the pre-grasp pose above the grasp pose [m].
        lift_height: Height to lift the object after closing [m].
        width_tolerance: How much wider than fits with ``opening_margin`` a side may be
            measured and still be grasped, with the hand opened fully [m]: perception's size
            error. The 70 mm foam ball, which fits exactly, was read 70.x mm under
            ``depth_noise`` and reported ``too_wide``.
        leaning_ratio: A box whose narrower footprint side is under this fraction of its
            height is pinched across its wider side first (when that fits; see
            :func:`looks_leaning`).
    """

    opening_margin: float = 0.005  # [m]
    table_clearance: float = 0.004  # [m]
    top_clearance: float = 0.008  # [m]
    pregrasp_height: float = 0.10  # [m]
    lift_height: float = 0.12  # [m]
    width_tolerance: float = 0.003  # [m]
    leaning_ratio: float = 0.25

    def __post_init__(self) -> None:
        for name in (
            "opening_margin",
            "width_tolerance",
            "table_clearance",
            "top_clearance",
            "pregrasp_height",
            "lift_height",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 0.5):
                raise ConfigError("grasp margin", field=name, value=value, allowed="[0, 0.5] m")
        ratio = self.leaning_ratio
        if not (math.isfinite(ratio) and 0.0 <= ratio <= 1.0):
            raise ConfigError("a fraction", field="leaning_ratio", value=ratio, allowed="[0, 1]")


@dataclass(frozen=True)
class Grasp:
    """A planned grasp.

    Attributes:
        T_grasp: TCP pose at the grasp (4×4) [m].
        T_pregrasp: TCP pose above it, where the straight descent starts (4×4).
        T_lift: TCP pose after lifting (4×4).
        width: Object width between the pads [m].
        opening: Finger opening to approach with [m].
        closing_axis: Unit closing axis in the world (3).
    """

    T_grasp: FloatArray
    T_pregrasp: FloatArray
    T_lift: FloatArray
    width: float
    opening: float
    closing_axis: FloatArray


def top_grasp_rotation(yaw: float) -> FloatArray:
    """TCP orientation of a top grasp whose closing axis points at ``yaw`` [rad] on the table.

    Columns: x = y × z, y = (cos yaw, sin yaw, 0), z = (0, 0, −1).
    """
    y = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    z = np.array([0.0, 0.0, -1.0])
    return np.column_stack([np.cross(y, z), y, z])


def closing_yaw_of(R_world_tcp: npt.ArrayLike) -> float:
    """Yaw [rad] of a TCP orientation's closing axis (its y axis) in the table plane."""
    R = np.asarray(R_world_tcp, dtype=np.float64)
    return math.atan2(R[1, 1], R[0, 1])


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def _nearest_equivalent(yaw: float, reference: float, period: float) -> float:
    """The angle ``yaw + k·period`` closest to ``reference``."""
    k = round((reference - yaw) / period)
    return yaw + k * period


def graspable_widths(
    shape: Shape, size: tuple[float, ...], lying: bool = False
) -> list[tuple[float, float]]:
    """(width [m], closing-axis yaw offset [rad] from the object's yaw) of each pinch option."""
    if shape == Shape.BOX:
        sx, sy, _ = size
        # closing along the object's x axis pinches its x extent, and so on
        return sorted([(sx, 0.0), (sy, math.pi / 2)])
    if shape == Shape.CYLINDER:
        radius = size[0]
        # lying: close across the diameter, perpendicular to the axis (the object's x axis)
        return [(2 * radius, math.pi / 2 if lying else 0.0)]
    return [(2 * size[0], 0.0)]


def looks_leaning(shape: Shape, size: tuple[float, ...], ratio: float) -> bool:
    """Whether a box's estimate is what a box leaning on something looks like from above.

    Its narrower footprint side is under ``ratio`` of its height. The overhead camera sees a
    box leaning on a neighbour or a wall as the sliver of its top edge: the 40 × 80 × 60 mm
    plastic box leaning 30° about its x axis was estimated 40.5 × 6.8 × 90.5 mm, and a pinch
    across the 6.8 mm landed a pad on its slanted face (a 64 N spike against its 60 N crush
    limit before the wrist guard could stop the descent). The faces across its other side
    stand vertical at any such lean, so that pinch goes first.
    """
    if shape != Shape.BOX:
        return False
    return min(size[0], size[1]) < ratio * size[2]


def object_height(shape: Shape, size: tuple[float, ...], lying: bool = False) -> float:
    """Height [m] of the object's top above the table when it rests."""
    if shape == Shape.BOX:
        return float(size[2])
    if shape == Shape.CYLINDER:
        return float(2 * size[0] if lying else size[1])
    return float(2 * size[0])


def plan_top_grasp(
    shape: Shape,
    size: tuple[float, ...],
    position: npt.ArrayLike,
    yaw: float,
    *,
    lying: bool = False,
    hand_yaw: float = 0.0,
    option: int = 0,
    closing_yaw: float | None = None,
    pinch_height: float = 0.0,
    slide: float = 0.0,
    config: GraspConfig | None = None,
    limits: PandaLimits = PANDA_LIMITS,
    name: str = "object",
) -> Grasp:
    """Plan a top grasp of an object resting on the table.

    Args:
        shape: Box, cylinder or sphere.
        size: Box (x, y, z) full extents, cylinder (radius, height), sphere (radius,) [m].
        position: Centre of the object in the world (3) [m].
        yaw: The object's yaw [rad] (a lying cylinder's axis direction).
        lying: A cylinder lies on its side.
        hand_yaw: Current yaw of the hand's closing axis [rad] (the nearest grasp is chosen).
        option: Which pinch to use among those that fit, narrowest first (a box has two).
        closing_yaw: For a sphere or an upright cylinder, the closing axis's yaw [rad]
            (default: ``hand_yaw``).
        pinch_height: Where the pads pinch, from 0 (as low as the hand allows) to 1 (as high
            as the pads still hold two thirds of their height on the object): a high pinch
            keeps the fingertips above a lower neighbour.
        slide: Where along the pinched faces the pads sit, from −1 to 1 of the way to their
            ends (:data:`SLIDE_END_MARGIN` short of them); 0 centres them. Boxes and lying
            cylinders only (the others have no faces to slide along): an off-centre pinch
            keeps a pad clear of a neighbour beside the middle, at the price of a small
            torque of the weight about the closing axis.
        config: Margins.
        limits: The gripper's opening limit comes from here.
        name: Object name, for messages.

    Raises:
        InfeasibleTask: ``too_wide`` when no side fits between the open fingers.
        ConfigError: If ``option`` names a pinch that does not fit, ``pinch_height`` is
            outside [0, 1], or ``slide`` outside [−1, 1].
    """
    cfg = config or GraspConfig()
    p = np.asarray(position, dtype=np.float64)
    max_width = limits.gripper_width_max - 2 * cfg.opening_margin + cfg.width_tolerance
    options = [(w, off) for w, off in graspable_widths(shape, size, lying) if w <= max_width]
    if not options:
        narrowest = min(w for w, _ in graspable_widths(shape, size, lying))
        raise InfeasibleTask(
            "too_wide",
            f"{name} is {narrowest * 1e3:.0f} mm wide at its narrowest graspable side, but the "
            f"hand opens to {limits.gripper_width_max * 1e3:.0f} mm and needs "
            f"{cfg.opening_margin * 1e3:.0f} mm clearance on each side, less "
            f"{cfg.width_tolerance * 1e3:.0f} mm for perception's size error "
            f"(at most {max_width * 1e3:.0f} mm)",
        )
    if not 0.0 <= pinch_height <= 1.0:
        raise ConfigError(
            "pinch height is a fraction", field="pinch_height", value=pinch_height, allowed="[0, 1]"
        )
    if not -1.0 <= slide <= 1.0:
        raise ConfigError("slide is a fraction", field="slide", value=slide, allowed="[-1, 1]")
    if not 0 <= option < len(options):
        raise ConfigError(
            f"{name} has {len(options)} pinch(es) that fit",
            field="option",
            value=option,
            allowed=f"0…{len(options) - 1}",
        )
    width, offset = options[option]
    symmetric = shape != Shape.BOX and not (shape == Shape.CYLINDER and lying)
    # A symmetric shape takes any closing axis; a parallel-jaw pinch of the others is the same
    # grasp after a half turn.
    if symmetric:
        closing = _wrap(hand_yaw if closing_yaw is None else closing_yaw)
    else:
        closing = _nearest_equivalent(yaw + offset, hand_yaw, math.pi)
    height = object_height(shape, size, lying)
    bottom = p[2] - 0.5 * height
    top = p[2] + 0.5 * height
    z_low = bottom + PAD_HALF_HEIGHT + cfg.table_clearance
    z_high = top - HAND_CLEARANCE + cfg.top_clearance
    # As low as the hand allows (pads centred on the centroid if possible): a low pinch keeps
    # the object from pivoting about the closing axis.
    z_top = top - 0.3 * PAD_HALF_HEIGHT
    z = min(max(p[2], z_low, z_high), z_top)
    z += pinch_height * (z_top - z)
    R = top_grasp_rotation(closing)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = (p[0], p[1], z)
    if slide and not symmetric:
        # along the TCP's x axis: the pinched faces' horizontal extent across the closing
        # axis (a box's other side; a lying cylinder's length, size[1])
        along = size[0] if shape == Shape.BOX and offset != 0.0 else size[1]
        reach = max(0.5 * along - PAD_HALF_X - SLIDE_END_MARGIN, 0.0)
        T[:3, 3] += slide * reach * R[:, 0]
    T_pre = T.copy()
    T_pre[2, 3] += cfg.pregrasp_height
    T_lift = T.copy()
    T_lift[2, 3] += cfg.lift_height
    opening = min(width + 2 * cfg.opening_margin, limits.gripper_width_max)
    return Grasp(
        T_grasp=T,
        T_pregrasp=T_pre,
        T_lift=T_lift,
        width=width,
        opening=opening,
        closing_axis=R[:, 1].copy(),
    )


@dataclass(frozen=True)
class Neighbour:
    """Something near a grasp or a placement: a vertical prism over its footprint.

    The footprint is a circle (``half_extents`` None) or a rectangle turned by ``yaw``.

    Attributes:
        position: Centre (3) [m].
        radius: Radius of the footprint's bounding circle [m].
        top: Height of its top above the table [m].
        half_extents: Half extents (x, y) of a rectangular footprint [m], or None.
        yaw: The rectangle's yaw [rad].
        flat: Its top is flat (something may be set on it): not a sphere or a lying cylinder.
    """

    position: FloatArray
    radius: float
    top: float
    half_extents: tuple[float, float] | None = None
    yaw: float = 0.0
    flat: bool = True


def _corners(centre: FloatArray, axes: FloatArray, half: FloatArray) -> FloatArray:
    """The four corners (4×2) of a rectangle with unit axes (rows of ``axes``)."""
    signs = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
    return centre + (signs * half) @ axes


def _rectangle_gap(a: FloatArray, b: FloatArray, axes_a: FloatArray, axes_b: FloatArray) -> float:
    """Signed distance [m] between two rectangles given by their corners (4×2 each).

    Positive: the gap between them; negative: minus the smallest overlap along a separating
    axis candidate (the rectangles' own axes, which suffice for two rectangles). Written by
    hand: 2-D polygon distance is a few lines, and no dependency of ours has it.
    """
    overlap = math.inf
    for axis in np.vstack([axes_a, axes_b]):
        pa, pb = a @ axis, b @ axis
        depth = min(pa.max() - pb.min(), pb.max() - pa.min())
        if depth <= 0.0:
            overlap = -1.0
            break
        overlap = min(overlap, depth)
    if overlap > 0.0:
        return -overlap
    gap = math.inf
    for points, poly in ((a, b), (b, a)):
        for i in range(4):
            p0, p1 = poly[i], poly[(i + 1) % 4]
            e = p1 - p0
            t = np.clip(((points - p0) @ e) / (e @ e), 0.0, 1.0)
            d = np.linalg.norm(points - (p0 + t[:, None] * e), axis=1)
            gap = min(gap, float(d.min()))
    return gap


def footprint_gap(a: Neighbour, b: Neighbour) -> float:
    """Signed horizontal distance [m] between two footprints (negative: they overlap)."""
    if a.half_extents is None and b.half_extents is None:
        return float(np.linalg.norm(a.position[:2] - b.position[:2])) - a.radius - b.radius
    if a.half_extents is None:
        a, b = b, a
    assert a.half_extents is not None  # a rectangle now
    axes_a = _yaw_axes(a.yaw)
    half = np.asarray(a.half_extents)
    if b.half_extents is None:
        # from the circle's centre to the rectangle (in the rectangle's axes)
        local = axes_a @ (np.asarray(b.position[:2]) - np.asarray(a.position[:2]))
        outside = np.maximum(np.abs(local) - half, 0.0)
        if outside.any():
            return float(np.linalg.norm(outside)) - b.radius
        return -float(np.min(half - np.abs(local))) - b.radius
    axes_b = _yaw_axes(b.yaw)
    return _rectangle_gap(
        _corners(np.asarray(a.position[:2]), axes_a, half),
        _corners(np.asarray(b.position[:2]), axes_b, np.asarray(b.half_extents)),
        axes_a,
        axes_b,
    )


def _yaw_axes(yaw: float) -> FloatArray:
    """Rows: the unit x and y axes of a frame turned by ``yaw`` [rad] in the plane."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, s], [-s, c]])


def hand_parts(T_tcp: FloatArray, opening: float) -> list[tuple[Neighbour, float]]:
    """The hand's footprint parts at a TCP pose, each with the height of its lowest point [m].

    The two open fingers' pads at ± (opening / 2) along the closing axis, down to their
    lowest point, and the hand's body (:data:`HAND_HALF_FOOTPRINT`) from
    :data:`HAND_CLEARANCE` above the TCP up.
    """
    yaw = math.atan2(T_tcp[1, 0], T_tcp[0, 0])  # of the TCP's x axis in the plane
    y_axis = _yaw_axes(yaw)[1]
    centre = np.asarray(T_tcp[:3, 3], dtype=np.float64)
    pad_half = (PAD_HALF_X, 0.5 * PAD_THICKNESS)
    parts = []
    for side in (-1.0, 1.0):
        p = centre.copy()
        p[:2] += side * (0.5 * opening + 0.5 * PAD_THICKNESS) * y_axis
        pad = Neighbour(position=p, radius=math.hypot(*pad_half), top=p[2], half_extents=pad_half)
        parts.append((dataclasses.replace(pad, yaw=yaw), float(centre[2] - PAD_HALF_HEIGHT)))
    body = Neighbour(
        position=centre,
        radius=math.hypot(*HAND_HALF_FOOTPRINT),
        top=math.inf,
        half_extents=HAND_HALF_FOOTPRINT,
        yaw=yaw,
    )
    parts.append((body, float(centre[2] + HAND_CLEARANCE)))
    return parts


def hand_clearance(
    T_tcp: FloatArray, opening: float, neighbours: list[Neighbour], margin: float = 0.005
) -> float:
    """Smallest horizontal gap [m] between the hand at ``T_tcp`` and any neighbour.

    A neighbour counts for a part of the hand (:func:`hand_parts`) only if its top is above
    that part's lowest point. Negative means the hand would hit it (``margin`` included).
    """
    gap = math.inf
    for part, bottom in hand_parts(T_tcp, opening):
        for n in neighbours:
            if n.top >= bottom:
                gap = min(gap, footprint_gap(part, n) - margin)
    return gap


def finger_clearance(grasp: Grasp, neighbours: list[Neighbour], margin: float = 0.005) -> float:
    """Smallest horizontal gap [m] between the open hand at the grasp and any neighbour.

    See :func:`hand_clearance`; negative means the hand would hit a neighbour.
    """
    return hand_clearance(grasp.T_grasp, grasp.opening, neighbours, margin)
