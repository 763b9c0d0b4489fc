"""The perception facade: RGB-D frame (+ joint configuration) → objects with class, pose and size.

:class:`Perception` runs, per frame: the detector
(:class:`~adaptarm.perception.segmentation.Detector`), the classifier on every detection
(:class:`~adaptarm.perception.classifier.Classifier`), and the pose estimator for the shape the
classifier chose (:func:`~adaptarm.perception.pose.estimate_pose`). Each result carries a
confidence: the probabilities of its shape and material times the detection's confidence
(which falls when part of its outline touches the robot, a fixture, a depth hole or the image
border). Below ``min_confidence`` an object is still reported, in
:attr:`Observation.uncertain` with the reason, but never among the objects to act on.

A frame that cannot be used at all — a dropped-out camera (black image, no depth), or light so
poor that the table itself is nearly black — raises :class:`CannotPerceive` (a
:class:`~adaptarm.errors.PerceptionError`) with a machine-readable ``reason``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from adaptarm.errors import ConfigError, PerceptionError
from adaptarm.models.catalog import Shape
from adaptarm.perception.camera import RayCache, RayGrid
from adaptarm.perception.cellmap import CellMap
from adaptarm.perception.classifier import Classifier, ClassProbabilities, classifier_inputs
from adaptarm.perception.obstacles import PerceivedObstacle, tall_obstacles
from adaptarm.perception.pose import estimate_pose
from adaptarm.perception.segmentation import Detection, DetectionConfig, Detector, Segmentation
from adaptarm.perception.selffilter import RobotSelfFilter
from adaptarm.sim.render import CameraModel, Frame
from adaptarm.sim.scenario import Scenario

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "CannotPerceive",
    "ObjectEstimate",
    "Observation",
    "Perception",
    "PerceptionConfig",
]


class CannotPerceive(PerceptionError):
    """The frame cannot be used: camera dropout, no depth, or too dark.

    Attributes:
        reason: ``"camera_dropout"``, ``"no_depth"`` or ``"too_dark"``.
        value: The measured quantity that failed (brightness [0-255], depth fraction).
    """

    def __init__(self, reason: str, message: str, value: float = math.nan) -> None:
        self.reason = reason
        self.value = value
        super().__init__(message)


@dataclass(frozen=True, kw_only=True)
class PerceptionConfig:
    """Thresholds of the perception pipeline.

    Attributes:
        detection: Detector parameters.
        min_confidence: Objects below this confidence are reported as uncertain [0, 1].
        min_image_brightness: Mean image intensity below which the camera is taken to have
            dropped out [0-255].
        min_depth_fraction: Share of pixels with depth below which the frame has no depth.
        min_table_brightness: Brightness of the bare table below which it is too dark to
            classify at all [0-255]; the default scenarios' table reads ≈ 195 in normal light
            and ≈ 35 in the ``dim-light`` scenario.
        dark_table_brightness: Below this table brightness the confidence is scaled down by
            ``(brightness / dark_table_brightness)`` [0-255].
    """

    detection: DetectionConfig = field(default_factory=DetectionConfig)
    min_confidence: float = 0.8
    min_image_brightness: float = 3.0
    min_depth_fraction: float = 0.5
    min_table_brightness: float = 8.0
    dark_table_brightness: float = 20.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_confidence <= 1.0:
            raise ConfigError(
                f"min_confidence must be in [0, 1], got {self.min_confidence}",
                field="min_confidence",
                value=self.min_confidence,
                allowed="[0, 1]",
            )
        if not 0.0 < self.min_depth_fraction <= 1.0:
            raise ConfigError(
                f"min_depth_fraction must be in (0, 1], got {self.min_depth_fraction}",
                field="min_depth_fraction",
                value=self.min_depth_fraction,
                allowed="(0, 1]",
            )


@dataclass(frozen=True, eq=False)
class ObjectEstimate:
    """One perceived object.

    Attributes:
        detection: The detection it came from (mask, bounding box, points).
        shape: Catalog shape (box, cylinder, sphere).
        lying: A cylinder lies on its side.
        shape_class: The classifier's class (``"box"``, ``"cylinder"``, ``"cylinder_lying"``,
            ``"sphere"``).
        material: Material name.
        shape_probability: Probability of the chosen shape class.
        material_probability: Probability of the chosen material.
        confidence: Overall confidence in [0, 1].
        position: Centre in the world frame (3,) [m].
        yaw: Rotation about z [rad] in [−π/2, π/2); NaN for upright cylinders and spheres.
        size: Catalog convention (box ``(x, y, z)``, cylinder ``(radius, height)``, sphere
            ``(radius,)``) [m].
        reason: Why the confidence is low (``""`` when it is not): ``"shape_uncertain"``,
            ``"material_uncertain"``, ``"occluded"`` or ``"dark"``.
        time: Time of the frame [s].
        shape_probabilities: The classifier's probability of every shape class, as
            ``(class, probability)`` pairs (empty when not classified by this pipeline).
        material_probabilities: The same for every material.
    """

    detection: Detection
    shape: Shape
    lying: bool
    shape_class: str
    material: str
    shape_probability: float
    material_probability: float
    confidence: float
    position: FloatArray
    yaw: float
    size: tuple[float, ...]
    reason: str
    time: float
    shape_probabilities: tuple[tuple[str, float], ...] = ()
    material_probabilities: tuple[tuple[str, float], ...] = ()


@dataclass(frozen=True, eq=False)
class Observation:
    """What perception made of one frame.

    Attributes:
        time: Time of the frame [s].
        camera: Camera name.
        objects: Objects perceived with at least ``min_confidence``: the ones to act on.
        uncertain: Objects found but not perceived well enough, each with its ``reason``.
        segmentation: The detector's output (masks, height image), for display and checks.
        obstacles: Things the cell map does not know that stand taller than any object
            (:func:`~adaptarm.perception.obstacles.tall_obstacles`): never classified.
    """

    time: float
    camera: str
    objects: list[ObjectEstimate]
    uncertain: list[ObjectEstimate]
    segmentation: Segmentation
    obstacles: list[PerceivedObstacle] = field(default_factory=list)

    @property
    def all(self) -> list[ObjectEstimate]:
        """Every object found, confident ones first."""
        return [*self.objects, *self.uncertain]


class Perception:
    """Detect, classify and locate the objects on the table.

    Args:
        cell: The work cell's known static geometry.
        classifier: The trained classifier; the shipped weights if None.
        config: Thresholds.
    """

    def __init__(
        self,
        cell: CellMap,
        classifier: Classifier | None = None,
        config: PerceptionConfig | None = None,
    ) -> None:
        self.cell = cell
        self.config = config or PerceptionConfig()
        self.classifier = classifier or Classifier.load()
        self.self_filter = RobotSelfFilter()
        self.detector = Detector(cell, self.config.detection, self.self_filter)
        self._rays = RayCache()

    @classmethod
    def from_scenario(cls, scenario: Scenario, **kwargs: object) -> Perception:
        """Perception for a scenario's work cell (its static layout; objects are not used)."""
        return cls(CellMap.from_scenario(scenario), **kwargs)  # type: ignore[arg-type]

    def check_frame(self, frame: Frame) -> None:
        """Raise :class:`CannotPerceive` if the frame is unusable (dropout, no depth)."""
        cfg = self.config
        if frame.rgb is None:
            raise CannotPerceive(
                "no_colour",
                f"camera {frame.camera.name!r} frame is depth-only: perception needs its colour",
            )
        brightness = float(frame.rgb[::4, ::4].mean())
        if brightness < cfg.min_image_brightness:
            raise CannotPerceive(
                "camera_dropout",
                f"camera {frame.camera.name!r} image is black (mean intensity {brightness:.1f} < "
                f"{cfg.min_image_brightness:g}): camera dropout; take another frame",
                brightness,
            )
        valid = float(np.isfinite(frame.depth[::4, ::4]).mean())
        if valid < cfg.min_depth_fraction:
            raise CannotPerceive(
                "no_depth",
                f"camera {frame.camera.name!r} gave depth for {valid:.0%} of the pixels "
                f"(< {cfg.min_depth_fraction:.0%}): depth dropout; take another frame",
                valid,
            )

    def perceive(
        self,
        frame: Frame,
        q: npt.ArrayLike,
        gripper_width: float = 0.08,
        *,
        mirrored: bool = False,
    ) -> Observation:
        """Perceive the objects in one frame.

        Args:
            frame: An RGB-D frame with the camera model the robot believes.
            q: Arm joint positions (7) [rad] when the frame was taken (self-filter).
            gripper_width: Finger opening [m] (self-filter).
            mirrored: Also classify each crop mirrored left-right and average the two
                answers' probabilities (test-time augmentation: a class does not change in a
                mirror, the network's errors partly do). Twice the classifier's work.

        Returns:
            The observation.

        Raises:
            CannotPerceive: Camera dropout, no depth, or a table too dark to see anything on.
        """
        cfg = self.config
        self.check_frame(frame)
        rays = self._rays.get(frame.camera)
        seg = self.detector.detect(frame, rays, q, gripper_width)
        table = float(np.mean(seg.table_rgb)) if np.all(np.isfinite(seg.table_rgb)) else math.nan
        if math.isfinite(table) and table < cfg.min_table_brightness:
            raise CannotPerceive(
                "too_dark",
                f"the table reads {table:.1f} of 255 (< {cfg.min_table_brightness:g}): too dark "
                "to perceive; add light or lengthen the exposure",
                table,
            )
        light = 1.0 if not math.isfinite(table) else min(1.0, table / cfg.dark_table_brightness)
        objects: list[ObjectEstimate] = []
        uncertain: list[ObjectEstimate] = []
        obstacles, rest = tall_obstacles(seg.detections)
        if obstacles:
            seg = dataclasses.replace(seg, detections=rest)
        if not seg.detections:
            return Observation(frame.time, frame.camera.name, objects, uncertain, seg, obstacles)
        crops, scalars = classifier_inputs(frame.colour(), frame.depth, frame.camera.K[0, 0], seg)
        if mirrored:
            both = self.classifier.predict(
                np.concatenate([crops, crops[..., ::-1]]), np.concatenate([scalars, scalars])
            )
            n = len(crops)
            probs = [
                ClassProbabilities(0.5 * (a.shape + b.shape), 0.5 * (a.material + b.material))
                for a, b in zip(both[:n], both[n:], strict=True)
            ]
        else:
            probs = self.classifier.predict(crops, scalars)
        for det, p in zip(seg.detections, probs, strict=True):
            estimate = self.estimate_object(frame, det, p, light)
            (objects if estimate.confidence >= cfg.min_confidence else uncertain).append(estimate)
        return Observation(frame.time, frame.camera.name, objects, uncertain, seg, obstacles)

    def rays(self, camera: CameraModel) -> RayGrid:
        """The viewing rays of a camera model (cached for the last few models)."""
        return self._rays.get(camera)

    def estimate_object(
        self, frame: Frame, det: Detection, p: ClassProbabilities, light: float = 1.0
    ) -> ObjectEstimate:
        """Combine a detection and its class probabilities into an estimate (pose, confidence).

        Args:
            frame: The frame of the detection.
            det: The detection (its points' heights measured from the surface it rests on).
            p: The classifier's probabilities for it.
            light: Light factor in [0, 1] that scales the confidence.

        Returns:
            The estimate.
        """
        focal = float(frame.camera.K[0, 0])
        clf = self.classifier
        i_s = int(np.argmax(p.shape))
        i_m = int(np.argmax(p.material))
        p_s = float(p.shape[i_s])
        p_m = float(p.material[i_m])
        shape_class = clf.shape_classes[i_s]
        z = float(np.median(frame.depth[det.rows, det.cols]))
        pose = estimate_pose(det.points, shape_class, pixel_size=z / focal)
        factors = {
            "shape_uncertain": p_s,
            "material_uncertain": p_m,
            "occluded": det.confidence,
            "dark": light,
        }
        confidence = float(np.prod(list(factors.values())))
        weakest = min(factors, key=lambda name: factors[name])
        reason = "" if confidence >= self.config.min_confidence else weakest
        shape = Shape.CYLINDER if shape_class.startswith("cylinder") else Shape(shape_class)
        return ObjectEstimate(
            detection=det,
            shape=shape,
            lying=shape_class == "cylinder_lying",
            shape_class=shape_class,
            material=clf.material_classes[i_m],
            shape_probability=p_s,
            material_probability=p_m,
            confidence=confidence,
            position=pose.position,
            yaw=pose.yaw,
            size=pose.size,
            reason=reason,
            time=frame.time,
            shape_probabilities=tuple(
                zip(clf.shape_classes, (float(x) for x in p.shape), strict=True)
            ),
            material_probabilities=tuple(
                zip(clf.material_classes, (float(x) for x in p.material), strict=True)
            ),
        )


def combine_views(a: dict[str, float], b: dict[str, float]) -> dict[str, float]:
    """Two views' class probabilities combined as independent evidence: the normalised product.

    With a uniform prior over the classes, each view's posterior is proportional to its
    likelihood, so the posterior given both is proportional to the product; a class absent
    from either view has probability 0.

    Args:
        a: One view's probability of each class.
        b: The other view's.

    Returns:
        The combined probability of each class of ``a``; empty if the views share no
        probability.
    """
    product = {k: a[k] * b.get(k, 0.0) for k in a}
    total = sum(product.values())
    return {k: v / total for k, v in product.items()} if total > 0.0 else {}


def settle(far: ObjectEstimate, close: ObjectEstimate) -> ObjectEstimate:
    """``close`` with the evidence of both views: the supervisor's closer look.

    The close view's classes keep their names; their probabilities become the combined ones
    (:func:`combine_views` of the two views' answers), and the confidence is the close view's
    with its class probabilities replaced by those (its occlusion and light factors stay).
    Whether that is confident enough is the caller's to decide (``reason`` is the close
    view's).

    Args:
        far: The view that left the object uncertain (the overhead camera's).
        close: The closer view of the same object.

    Returns:
        The combined estimate; its ``shape_probabilities`` and ``material_probabilities`` are
        the combined ones.
    """
    shapes = combine_views(dict(far.shape_probabilities), dict(close.shape_probabilities))
    materials = combine_views(dict(far.material_probabilities), dict(close.material_probabilities))
    p_s = shapes.get(close.shape_class, 0.0)
    p_m = materials.get(close.material, 0.0)
    own = close.shape_probability * close.material_probability
    confidence = close.confidence * p_s * p_m / own if own > 0.0 else 0.0
    return dataclasses.replace(
        close,
        shape_probability=p_s,
        material_probability=p_m,
        confidence=float(confidence),
        shape_probabilities=tuple(shapes.items()),
        material_probabilities=tuple(materials.items()),
    )


def plausible_materials(*estimates: ObjectEstimate, threshold: float) -> list[str]:
    """The materials any of ``estimates`` gives at least ``threshold`` probability, sorted.

    A decision combined from several views may be confidently wrong where one view was not
    (a glass box read metal 0.60 from above and 0.98 from the wrist camera); what any view
    still found plausible bounds what may be done to the object (its squeeze).
    """
    return sorted({m for est in estimates for m, p in est.material_probabilities if p >= threshold})
