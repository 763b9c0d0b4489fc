"""Rendered training and evaluation data: random scenes with domain randomisation, labelled crops.

Everything here is rendered by the project's own simulator. A scene is a random
:class:`~adaptarm.sim.scenario.Scenario` (the default cell's four bins, sometimes the cluttered
scenario's two obstacles, 3-11 objects of random shape, material, size and yaw following the
catalog's conventions, some placed flush against a neighbour), lit by random lights, seen by the
overhead camera with a small error in the camera position the robot believes, colour noise and
depth noise. The detector runs on the frame as it would on the robot, and each detection is
labelled with the ground-truth object it covers best (the simulator's segmentation image is the
grader, and never reaches the detector or the classifier at run time).

Seeds: training scenes use seeds ``TRAIN_SEED_BASE + i``, held-out evaluation scenes
``EVAL_SEED_BASE + i``; the two ranges never meet.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from adaptarm.errors import ConfigError
from adaptarm.models.catalog import Shape, load_catalog
from adaptarm.models.robot import Q_VIEW
from adaptarm.sim.scenario import (
    BinSpec,
    DisturbanceSpec,
    LightingSpec,
    LightSpec,
    ObjectSpec,
    ObstacleSpec,
    RandomizeSpec,
    Scenario,
    SensorNoiseSpec,
)

FloatArray = npt.NDArray[np.float64]

TRAIN_SEED_BASE = 0
EVAL_SEED_BASE = 1_000_000
#: Shape classes of the classifier: the catalog's shapes, with lying cylinders apart.
SHAPE_CLASSES: tuple[str, ...] = ("box", "cylinder", "cylinder_lying", "sphere")
#: Material classes, in the catalog's (sorted) order.
MATERIAL_CLASSES: tuple[str, ...] = load_catalog().names
#: Where random objects go: the pick area in front of the robot, between the bin columns.
PICK_X = (0.24, 0.76)  # [m]
PICK_Y = (-0.34, 0.34)  # [m]

_BINS = (
    BinSpec(name="bin_metal", position=(0.35, 0.50), accepts=("metal",)),
    BinSpec(name="bin_wood_rubber", position=(0.35, -0.50), accepts=("wood", "rubber")),
    BinSpec(name="bin_plastic", position=(-0.05, 0.50), accepts=("plastic",)),
    BinSpec(name="bin_fragile", position=(-0.05, -0.50), accepts=("glass", "foam")),
)
_OBSTACLES = (
    ObstacleSpec(name="wall", position=(0.40, 0.36, 0.075), size=(0.30, 0.02, 0.15)),
    ObstacleSpec(name="post", position=(0.30, -0.36, 0.06), size=(0.10, 0.04, 0.12)),
)


def _vec3(values: npt.ArrayLike) -> tuple[float, float, float]:
    v = np.asarray(values, dtype=np.float64)
    return (float(v[0]), float(v[1]), float(v[2]))


def shape_class(obj: ObjectSpec) -> str:
    """The classifier's shape class of a scenario object."""
    if obj.shape == Shape.CYLINDER and obj.lying:
        return "cylinder_lying"
    return obj.shape.value


def normal_lighting() -> LightingSpec:
    """The ordinary light of the built-in scenarios (the default :class:`LightingSpec`)."""
    return LightingSpec()


def dim_lighting() -> LightingSpec:
    """The light of the built-in ``dim-light`` scenario."""
    return LightingSpec(
        ambient=0.05,
        headlight=0.0,
        lights=(
            LightSpec(
                name="key",
                position=(0.8, -0.6, 1.6),
                direction=(-0.3, 0.4, -1.0),
                diffuse=0.12,
                specular=0.05,
            ),
            LightSpec(
                name="fill",
                position=(0.0, 0.6, 1.4),
                direction=(0.35, -0.4, -1.0),
                diffuse=0.12,
                specular=0.05,
            ),
        ),
    )


def random_lighting(rng: np.random.Generator) -> LightingSpec:
    """Random light for training.

    Half the draws jitter the ordinary light of the built-in scenarios (intensities ±30 %,
    light positions ±0.2 m), where bright, specular materials (metal, glass) are hardest to
    tell apart; the other half span dim to bright light from 1-3 random directions.
    """
    if rng.random() < 0.5:
        base = normal_lighting()
        lights = tuple(
            dataclasses.replace(
                light,
                position=_vec3(np.array(light.position) + rng.uniform(-0.2, 0.2, 3)),
                diffuse=float(np.clip(light.diffuse * rng.uniform(0.7, 1.3), 0.0, 1.0)),
                specular=float(np.clip(light.specular * rng.uniform(0.7, 1.3), 0.0, 1.0)),
            )
            for light in base.lights
        )
        return LightingSpec(
            ambient=float(np.clip(base.ambient * rng.uniform(0.7, 1.3), 0.0, 1.0)),
            headlight=float(np.clip(base.headlight * rng.uniform(0.5, 1.5), 0.0, 1.0)),
            lights=lights,
        )
    scale = float(np.exp(rng.uniform(np.log(0.12), np.log(1.4))))
    drawn: list[LightSpec] = []
    for i in range(int(rng.integers(1, 4))):
        pos = (float(rng.uniform(-0.2, 1.0)), float(rng.uniform(-0.8, 0.8)), 1.4)
        target = np.array([0.5, 0.0, 0.0]) + rng.normal(0.0, 0.2, 3)
        direction = _vec3(target - np.array(pos))
        drawn.append(
            LightSpec(
                name=f"l{i}",
                position=pos,
                direction=direction,
                diffuse=float(np.clip(scale * rng.uniform(0.3, 0.8), 0.0, 1.0)),
                specular=float(np.clip(scale * rng.uniform(0.05, 0.4), 0.0, 1.0)),
            )
        )
    return LightingSpec(
        ambient=float(np.clip(scale * rng.uniform(0.1, 0.35), 0.0, 1.0)),
        headlight=float(np.clip(scale * rng.uniform(0.0, 0.3), 0.0, 1.0)),
        lights=tuple(drawn),
    )


def _random_object(rng: np.random.Generator, name: str) -> ObjectSpec:
    """A random graspable object at the origin (sizes per the catalog's conventions)."""
    material = str(rng.choice(MATERIAL_CLASSES))
    kind = str(rng.choice(SHAPE_CLASSES))
    yaw = float(rng.uniform(-math.pi, math.pi))
    if kind == "box":
        size: tuple[float, ...] = (
            float(rng.uniform(0.025, 0.06)),
            float(rng.uniform(0.025, 0.09)),
            float(rng.uniform(0.025, 0.08)),
        )
        return ObjectSpec(
            name=name, shape=Shape.BOX, material=material, size=size, position=(0, 0), yaw=yaw
        )
    if kind == "cylinder":
        size = (float(rng.uniform(0.015, 0.035)), float(rng.uniform(0.03, 0.10)))
        return ObjectSpec(
            name=name, shape=Shape.CYLINDER, material=material, size=size, position=(0, 0)
        )
    if kind == "cylinder_lying":
        r = float(rng.uniform(0.015, 0.03))
        size = (r, float(rng.uniform(max(2.5 * r, 0.05), 0.10)))
        return ObjectSpec(
            name=name,
            shape=Shape.CYLINDER,
            material=material,
            size=size,
            position=(0, 0),
            yaw=yaw,
            lying=True,
        )
    size = (float(rng.uniform(0.018, 0.04)),)
    return ObjectSpec(name=name, shape=Shape.SPHERE, material=material, size=size, position=(0, 0))


def _half_extent(obj: ObjectSpec) -> tuple[float, float]:
    """Half extents of the footprint along the object's yaw axes [m]."""
    if obj.shape == Shape.BOX:
        return 0.5 * obj.size[0], 0.5 * obj.size[1]
    if obj.shape == Shape.CYLINDER and obj.lying:
        return 0.5 * obj.size[1], obj.size[0]
    return obj.size[0], obj.size[0]


def random_scenario(
    rng: np.random.Generator,
    *,
    lighting: LightingSpec | None = None,
    n_objects: tuple[int, int] = (3, 11),
    touch_probability: float = 0.35,
    obstacle_probability: float = 0.3,
    noise: bool = True,
    name: str = "random",
) -> Scenario:
    """A random scene on the default cell.

    Args:
        rng: Random generator (the scene depends only on its state).
        lighting: The light; None draws :func:`random_lighting`.
        n_objects: Range ``[lo, hi)`` of the number of objects tried (some may not fit).
        touch_probability: Chance that an object is placed flush against an earlier one.
        obstacle_probability: Chance that the cluttered scenario's two obstacles are present.
        noise: Add sensor noise (colour, depth) and a camera-position error.
        name: Scenario name.

    Returns:
        A validated scenario.
    """
    light = random_lighting(rng) if lighting is None else lighting
    obstacles = _OBSTACLES if rng.random() < obstacle_probability else ()
    sensors = SensorNoiseSpec()
    if noise:
        sensors = SensorNoiseSpec(
            rgb_std=float(rng.uniform(0.0, 3.0)),
            depth_std=float(rng.uniform(0.0, 0.0005)),
            camera_position_bias=_vec3(rng.normal(0.0, 0.0015, 3)),
        )
    base = Scenario(
        name=name,
        bins=_BINS,
        obstacles=obstacles,
        lighting=light,
        disturbances=DisturbanceSpec(sensors=sensors),
        randomize=RandomizeSpec(),
    )
    placed: list[ObjectSpec] = []
    for i in range(int(rng.integers(*n_objects))):
        obj = _random_object(rng, f"o{i}")
        for _ in range(30):
            if placed and rng.random() < touch_probability:
                other = placed[int(rng.integers(len(placed)))]
                ox, oy = _half_extent(other)
                c, s = math.cos(other.yaw), math.sin(other.yaw)
                side = int(rng.integers(4))
                along = (ox, oy, ox, oy)[side]
                u = np.array([(c, s), (-s, c), (-c, -s), (s, -c)][side])
                if obj.shape == Shape.BOX or (obj.shape == Shape.CYLINDER and obj.lying):
                    obj = dataclasses.replace(
                        obj, yaw=other.yaw + float(rng.choice([0, 1])) * 0.5 * math.pi
                    )
                hx, hy = _half_extent(obj)
                cn, sn = math.cos(obj.yaw), math.sin(obj.yaw)
                reach = abs(u[0] * cn + u[1] * sn) * hx + abs(-u[0] * sn + u[1] * cn) * hy
                gap = float(rng.uniform(0.0, 0.004))
                slide = float(rng.uniform(-0.5, 0.5)) * 0.02
                perp = np.array([-u[1], u[0]])
                xy = np.array(other.position) + u * (along + reach + gap) + perp * slide
            else:
                xy = np.array([rng.uniform(*PICK_X), rng.uniform(*PICK_Y)])
            candidate = dataclasses.replace(obj, position=(float(xy[0]), float(xy[1])))
            if not (PICK_X[0] - 0.05 <= xy[0] <= PICK_X[1] + 0.05 and abs(xy[1]) <= 0.4):
                continue
            try:
                dataclasses.replace(base, objects=(*placed, candidate))
            except ConfigError:
                continue
            placed.append(candidate)
            break
    return dataclasses.replace(base, objects=tuple(placed))


@dataclass(frozen=True)
class Match:
    """A detection matched to a ground-truth object.

    Attributes:
        detection: Index of the detection.
        object: Index of the scenario object.
        iou: Intersection over union of the detection mask and the object's visible pixels.
    """

    detection: int
    object: int
    iou: float


def match_detections(
    labels: npt.NDArray[np.int32],
    truth: npt.NDArray[np.int32],
    n_objects: int,
    *,
    min_iou: float = 0.5,
) -> list[Match]:
    """Match detections to ground-truth objects by mask overlap (one to one, greedy by IoU).

    Args:
        labels: Detector label image (detection index + 1, 0 elsewhere).
        truth: The simulator's segmentation (object index, −1 elsewhere). Grading only.
        n_objects: Number of scenario objects.
        min_iou: Smallest intersection over union that counts as a match.

    Returns:
        The matches.
    """
    n_det = int(labels.max())
    if n_det == 0 or n_objects == 0:
        return []
    t = np.where(truth >= 0, truth + 1, 0)
    joint = np.bincount(
        (labels.ravel().astype(np.int64) * (n_objects + 1) + t.ravel()),
        minlength=(n_det + 1) * (n_objects + 1),
    ).reshape(n_det + 1, n_objects + 1)
    det_area = joint.sum(axis=1)
    obj_area = joint.sum(axis=0)
    inter = joint[1:, 1:].astype(np.float64)
    union = det_area[1:, None] + obj_area[None, 1:] - inter
    iou = np.where(union > 0, inter / np.maximum(union, 1), 0.0)
    matches: list[Match] = []
    used_d: set[int] = set()
    used_o: set[int] = set()
    for flat in np.argsort(-iou, axis=None):
        d, o = np.unravel_index(flat, iou.shape)
        if iou[d, o] < min_iou:
            break
        if d in used_d or o in used_o:
            continue
        used_d.add(int(d))
        used_o.add(int(o))
        matches.append(Match(int(d), int(o), float(iou[d, o])))
    return matches


@dataclass(frozen=True)
class Examples:
    """Labelled classifier inputs.

    Attributes:
        crops: (N, 5, CROP, CROP) float32 crops.
        scalars: (N, 2) float32 scalar inputs.
        shape: (N,) shape class index (:data:`SHAPE_CLASSES`).
        material: (N,) material class index (:data:`MATERIAL_CLASSES`).
        scene: (N,) seed of the scene each example came from.
    """

    crops: npt.NDArray[np.float32]
    scalars: npt.NDArray[np.float32]
    shape: npt.NDArray[np.int64]
    material: npt.NDArray[np.int64]
    scene: npt.NDArray[np.int64]

    @staticmethod
    def concat(parts: list[Examples]) -> Examples:
        """All examples of ``parts`` in one set."""
        return Examples(
            *(
                np.concatenate([getattr(p, f.name) for p in parts])
                for f in dataclasses.fields(Examples)
            )
        )

    def __len__(self) -> int:
        return len(self.shape)


def render_examples(seed: int, *, lighting: LightingSpec | None = None, views: int = 1) -> Examples:
    """Render one random scene (seeded) and label the detector's detections in it.

    Args:
        seed: Scene seed (training and evaluation use disjoint ranges).
        lighting: Light of the scene; None draws a random one (domain randomisation).
        views: Frames rendered of the scene; each after the first rescales every light by a
            random factor in [0.15, 1.5] (more light conditions per compiled scene).

    Returns:
        One example per detection matched to a ground-truth object, per view.
    """
    # Imported here: the simulator is needed to make data, not to use the classifier.
    from adaptarm.perception.camera import RayGrid
    from adaptarm.perception.cellmap import CellMap
    from adaptarm.perception.classifier import classifier_inputs
    from adaptarm.perception.segmentation import Detector
    from adaptarm.sim.world import World

    rng = np.random.default_rng(seed)
    scenario = random_scenario(rng, lighting=lighting)
    detector = Detector(CellMap.from_scenario(scenario))
    world = World(scenario, seed=seed)
    parts = []
    try:
        world.reset(seed=seed, q=Q_VIEW)
        model = world.model
        base = (
            model.light_diffuse.copy(),
            model.light_specular.copy(),
            model.vis.headlight.ambient.copy(),
            model.vis.headlight.diffuse.copy(),
        )
        for view in range(views):
            if view:
                k = float(np.exp(rng.uniform(np.log(0.15), np.log(1.5))))
                model.light_diffuse[:] = np.clip(base[0] * k, 0, 1)
                model.light_specular[:] = np.clip(base[1] * k, 0, 1)
                model.vis.headlight.ambient[:] = np.clip(base[2] * k, 0, 1)
                model.vis.headlight.diffuse[:] = np.clip(base[3] * k, 0, 1)
            frame = world.render("overhead", 640, 480)
            truth = world.segmentation("overhead", 640, 480)
            if rng.random() < 0.5:  # colour jitter: a per-channel gain (white balance)
                gain = rng.uniform(0.9, 1.1, 3)
                rgb = np.clip(frame.colour() * gain, 0, 255).astype(np.uint8)
                frame = dataclasses.replace(frame, rgb=rgb)
            seg = detector.detect(frame, RayGrid(frame.camera), Q_VIEW)
            crops, scalars = classifier_inputs(
                frame.colour(), frame.depth, frame.camera.K[0, 0], seg
            )
            matches = match_detections(seg.labels, truth, len(scenario.objects))
            objects = world.active_scenario.objects
            idx = np.array([m.detection for m in matches], dtype=np.int64)
            parts.append(
                Examples(
                    crops=crops[idx],
                    scalars=scalars[idx],
                    shape=np.array(
                        [SHAPE_CLASSES.index(shape_class(objects[m.object])) for m in matches],
                        dtype=np.int64,
                    ),
                    material=np.array(
                        [MATERIAL_CLASSES.index(objects[m.object].material) for m in matches],
                        dtype=np.int64,
                    ),
                    scene=np.full(len(matches), seed, dtype=np.int64),
                )
            )
    finally:
        world.close()
    return Examples.concat(parts)
