"""Build the MuJoCo world of a scenario: table, bins, obstacles, lights, cameras and objects.

The robot comes from :func:`adaptarm.models.robot.build_robot_spec`; this module adds the world
around it and returns one compiled :class:`mujoco.MjModel`. The world frame is the robot's base
frame: x forward, z up, the table top is the plane z = 0 and the robot stands on it.

What the robot's nominal model believes (catalog masses and frictions, nominal joint friction) and
what the world is (after the scenario's disturbances) may differ; this module builds the *world*.
:class:`SceneIndex` records where every scenario thing ended up in the compiled model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

from adaptarm.errors import ConfigError
from adaptarm.models import constants as C
from adaptarm.models.catalog import Catalog, Material, Shape, load_catalog
from adaptarm.models.robot import (
    WORLD_CONAFFINITY,
    WORLD_CONTYPE,
    RobotConfig,
    build_robot_spec,
)
from adaptarm.sim.scenario import ObjectSpec, Scenario

FloatArray = npt.NDArray[np.float64]

#: Thickness of the table top [m].
TABLE_THICKNESS = 0.04
#: Height of the floor under the table [m], where dropped objects land.
FLOOR_HEIGHT = -0.75
#: Overhead RGB-D camera position [m]: above the table, looking straight down, image up = +x.
OVERHEAD_POS = (0.35, 0.0, 1.25)
#: Vertical field of view of the overhead camera [deg].
OVERHEAD_FOVY = 55.0
#: Wrist camera position in the hand frame [m], looking along the approach axis, image up = +x.
WRIST_POS = (0.065, 0.0, 0.02)
#: Vertical field of view of the wrist camera [deg].
WRIST_FOVY = 70.0
#: Pitch of the wrist camera toward the TCP axis [rad]: it is mounted 6.5 cm off the axis, and
#: looking straight down it saw an object at the pre-grasp pose (18 cm ahead) at the bottom
#: edge of the image, cut by the border and the fingertips (an "occluded" detection, not acted
#: on). Tilted by atan(0.065 / 0.18) ≈ 20°, its optical axis meets the TCP axis there.
WRIST_TILT = math.radians(20.0)
#: Torsional friction [m] of objects against the pads, so a pinched object cannot spin.
TORSIONAL_FRICTION = 0.005
#: Rolling resistance [m] (MuJoCo condim 6): without it a sphere released in a bin rolls on for
#: seconds; real balls stop within a few centimetres.
ROLLING_FRICTION = 0.002


@dataclass(frozen=True)
class SceneIndex:
    """Ids of the scenario's things in the compiled model.

    Attributes:
        object_names: Scenario object names, in scenario order.
        object_bodies: Body id of each object.
        object_geoms: Geom id of each object (one geom per object).
        object_qpos: Address of each object's free joint in ``qpos`` (7 entries: xyz + wxyz).
        object_qvel: Address of each object's free joint in ``qvel`` (6 entries).
        bin_names: Scenario bin names, in scenario order.
        bin_geoms: Geom ids of each bin (floor and walls).
        obstacle_geoms: Geom ids of the obstacles.
        table_geom: The table top.
        floor_geom: The floor.
    """

    object_names: tuple[str, ...]
    object_bodies: tuple[int, ...]
    object_geoms: tuple[int, ...]
    object_qpos: tuple[int, ...]
    object_qvel: tuple[int, ...]
    bin_names: tuple[str, ...]
    bin_geoms: tuple[tuple[int, ...], ...]
    obstacle_geoms: tuple[int, ...]
    table_geom: int
    floor_geom: int


def _rot_z(yaw: float) -> FloatArray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _quat(rotation: FloatArray) -> FloatArray:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rotation, dtype=np.float64).ravel())
    return quat


def object_quat(obj: ObjectSpec) -> FloatArray:
    """World orientation (w, x, y, z) of an object at rest: yaw, and lying cylinders on their side.

    A lying cylinder's axis (its local z) points along the yaw direction in the table plane.
    """
    rotation = _rot_z(obj.yaw)
    if obj.shape == Shape.CYLINDER and obj.lying:
        # local z → world x before the yaw: a +90° turn about y.
        rotation = rotation @ np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    return _quat(rotation)


def _geom_type_and_size(obj: ObjectSpec) -> tuple[mujoco.mjtGeom, list[float]]:
    if obj.shape == Shape.BOX:
        return mujoco.mjtGeom.mjGEOM_BOX, [0.5 * s for s in obj.size]
    if obj.shape == Shape.CYLINDER:
        radius, height = obj.size
        return mujoco.mjtGeom.mjGEOM_CYLINDER, [radius, 0.5 * height, 0.0]
    return mujoco.mjtGeom.mjGEOM_SPHERE, [obj.size[0], 0.0, 0.0]


def _add_material(spec: mujoco.MjSpec, material: Material) -> str:
    """Add the MuJoCo material (and texture) of a catalog material once; return its name."""
    name = f"mat_{material.name}"
    if any(m.name == name for m in spec.materials):
        return name
    mat = spec.add_material(
        name=name,
        rgba=list(material.rgba),
        specular=material.specular,
        shininess=material.shininess,
        reflectance=material.reflectance,
    )
    if material.texture != "none":
        builtin = {
            "checker": mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
            "gradient": mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        }[material.texture]
        tex_name = f"tex_{material.name}"
        spec.add_texture(
            name=tex_name,
            type=mujoco.mjtTexture.mjTEXTURE_2D,
            builtin=builtin,
            rgb1=list(material.rgba[:3]),
            rgb2=list(material.texture_rgb2),
            width=64,
            height=64,
        )
        textures = [""] * int(mujoco.mjtTextureRole.mjNTEXROLE)
        textures[int(mujoco.mjtTextureRole.mjTEXROLE_RGB)] = tex_name
        mat.textures = textures
        mat.texrepeat = [4.0, 4.0]
        # The texture carries the colour; rgba then only tints, so keep it white but the alpha.
        mat.rgba = [1.0, 1.0, 1.0, material.rgba[3]]
    return name


def _add_static_box(
    body: mujoco.MjsBody,
    name: str,
    pos: tuple[float, float, float],
    half: tuple[float, float, float],
    rgba: tuple[float, float, float, float],
    quat: FloatArray | None = None,
    *,
    collide: bool = True,
) -> mujoco.MjsGeom:
    geom = body.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=list(pos),
        size=list(half),
        rgba=list(rgba),
        contype=WORLD_CONTYPE if collide else 0,
        conaffinity=WORLD_CONAFFINITY if collide else 0,
    )
    if quat is not None:
        geom.quat = quat
    return geom


def build_scene_spec(
    scenario: Scenario,
    *,
    catalog: Catalog | None = None,
    robot_config: RobotConfig | None = None,
) -> mujoco.MjSpec:
    """Return the spec of the robot plus the scenario's world (not yet compiled).

    Args:
        scenario: The validated scenario.
        catalog: Materials; defaults to the packaged catalog.
        robot_config: Robot joint parameters; defaults to the nominal ones. Disturbances of the
            arm (wear) are applied by :class:`adaptarm.sim.world.World` on the compiled model,
            so that they can start part-way through a run.
    """
    catalog = catalog or load_catalog()
    spec = build_robot_spec(robot_config)
    spec.modelname = f"adaptarm_{scenario.name}"

    spec.option.timestep = scenario.sim.timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    # Elliptic cones and a high impratio make pinch grasps hold without creep (as in
    # mujoco_menagerie's Franka hand scenes).
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0

    lighting = scenario.lighting
    spec.visual.headlight.ambient = [lighting.ambient] * 3
    spec.visual.headlight.diffuse = [lighting.headlight] * 3
    spec.visual.headlight.specular = [0.0] * 3
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 960
    spec.visual.map.znear = 0.01
    spec.visual.quality.shadowsize = 0

    world = spec.worldbody
    world.add_geom(
        name=C.FLOOR_GEOM,
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        pos=[0.0, 0.0, FLOOR_HEIGHT],
        size=[3.0, 3.0, 0.05],
        rgba=[0.45, 0.45, 0.48, 1.0],
        contype=WORLD_CONTYPE,
        conaffinity=WORLD_CONAFFINITY,
    )
    table = scenario.table
    cx, cy = table.center
    sx, sy = table.size
    _add_static_box(
        world,
        C.TABLE_GEOM,
        (cx, cy, -0.5 * TABLE_THICKNESS),
        (0.5 * sx, 0.5 * sy, 0.5 * TABLE_THICKNESS),
        (0.52, 0.5, 0.47, 1.0),
    )
    leg_half = 0.5 * (-FLOOR_HEIGHT - TABLE_THICKNESS)
    for i, (lx, ly) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
        _add_static_box(
            world,
            f"table_leg{i}",
            (cx + lx * (0.5 * sx - 0.04), cy + ly * (0.5 * sy - 0.04), -TABLE_THICKNESS - leg_half),
            (0.03, 0.03, leg_half),
            (0.5, 0.45, 0.4, 1.0),
            collide=False,
        )

    for bin_spec in scenario.bins:
        bx, by = bin_spec.position
        ox, oy, oz = bin_spec.size
        t = bin_spec.wall
        body = world.add_body(name=f"{C.BIN_PREFIX}{bin_spec.name}", pos=[bx, by, 0.0])
        rgba = (0.33, 0.5, 0.36, 1.0)
        _add_static_box(
            body,
            f"{C.BIN_PREFIX}{bin_spec.name}_floor",
            (0, 0, 0.5 * t),
            (0.5 * ox, 0.5 * oy, 0.5 * t),
            rgba,
        )
        for k, (px, py, hx, hy) in enumerate(
            (
                (0.5 * (ox - t), 0.0, 0.5 * t, 0.5 * oy),
                (-0.5 * (ox - t), 0.0, 0.5 * t, 0.5 * oy),
                (0.0, 0.5 * (oy - t), 0.5 * ox, 0.5 * t),
                (0.0, -0.5 * (oy - t), 0.5 * ox, 0.5 * t),
            )
        ):
            _add_static_box(
                body,
                f"{C.BIN_PREFIX}{bin_spec.name}_wall{k}",
                (px, py, 0.5 * oz),
                (hx, hy, 0.5 * oz),
                rgba,
            )

    for obstacle in scenario.obstacles:
        half = (0.5 * obstacle.size[0], 0.5 * obstacle.size[1], 0.5 * obstacle.size[2])
        name = f"{C.OBSTACLE_PREFIX}{obstacle.name}"
        if obstacle.appears:
            # A mocap body: the world moves it in when it appears (and out at each reset).
            body = world.add_body(
                name=name, mocap=True, pos=list(obstacle.position), quat=_quat(_rot_z(obstacle.yaw))
            )
            _add_static_box(body, name, (0.0, 0.0, 0.0), half, (0.62, 0.36, 0.3, 1.0))
        else:
            _add_static_box(
                world,
                name,
                obstacle.position,
                half,
                (0.62, 0.36, 0.3, 1.0),
                quat=_quat(_rot_z(obstacle.yaw)),
            )

    for light in lighting.lights:
        world.add_light(
            name=f"light_{light.name}",
            pos=list(light.position),
            dir=list(light.direction),
            diffuse=[light.diffuse] * 3,
            specular=[light.specular] * 3,
            ambient=[0.0, 0.0, 0.0],
            type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
            castshadow=False,
        )

    # Overhead camera: camera frame x = world −y, y = world +x, z = world +z (looks down −z).
    overhead_rot = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    world.add_camera(
        name=C.OVERHEAD_CAMERA,
        pos=list(OVERHEAD_POS),
        quat=_quat(overhead_rot),
        fovy=OVERHEAD_FOVY,
    )
    # Wrist camera: camera x = hand +y, y = hand +x, z = hand −z (looks along the approach axis),
    # then pitched by WRIST_TILT toward the TCP axis about its own x.
    c, s_ = math.cos(WRIST_TILT), math.sin(WRIST_TILT)
    tilt = np.array([[1.0, 0.0, 0.0], [0.0, c, s_], [0.0, -s_, c]])
    wrist_rot = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]) @ tilt
    spec.body(C.HAND_BODY).add_camera(
        name=C.WRIST_CAMERA, pos=list(WRIST_POS), quat=_quat(wrist_rot), fovy=WRIST_FOVY
    )

    for obj in scenario.objects:
        material = catalog.material(obj.material)
        mat_name = _add_material(spec, material)
        gtype, size = _geom_type_and_size(obj)
        body = world.add_body(
            name=f"{C.OBJECT_PREFIX}{obj.name}",
            pos=[obj.position[0], obj.position[1], obj.half_height()],
            quat=object_quat(obj),
        )
        body.add_freejoint(name=f"{C.OBJECT_PREFIX}{obj.name}_joint")
        true_mass = obj.mass_kg(catalog) * scenario.disturbances.payload_mass_scale
        mu = material.friction * scenario.disturbances.friction_scale
        body.add_geom(
            name=f"{C.OBJECT_PREFIX}{obj.name}",
            type=gtype,
            size=size,
            mass=true_mass,
            material=mat_name,
            friction=[mu, TORSIONAL_FRICTION, ROLLING_FRICTION],
            condim=6,
            # Higher priority than the pads: the contact takes the object's (material) friction
            # and these stiffer-than-default contact parameters (≈ 1 mm of penetration under a
            # 25 N squeeze instead of ≈ 2 mm; the time constant stays ≥ 2 physics steps).
            priority=1,
            solref=[max(0.004, 2.0 * scenario.sim.timestep), 1.0],
            solimp=[0.95, 0.99, 0.001, 0.5, 2.0],
            contype=WORLD_CONTYPE,
            conaffinity=WORLD_CONAFFINITY,
        )
    return spec


def compile_scene(spec: mujoco.MjSpec, scenario: Scenario) -> tuple[mujoco.MjModel, SceneIndex]:
    """Compile a scene spec and index the scenario's things in the model.

    Raises:
        ConfigError: If MuJoCo rejects the model (the message says which element).
    """
    try:
        model = spec.compile()
    except ValueError as err:
        raise ConfigError(
            f"MuJoCo could not compile scenario {scenario.name!r}: {err}", source=scenario.source
        ) from err
    names = tuple(o.name for o in scenario.objects)
    bodies = tuple(model.body(f"{C.OBJECT_PREFIX}{n}").id for n in names)
    joints = [model.joint(f"{C.OBJECT_PREFIX}{n}_joint") for n in names]
    bin_geoms = []
    for b in scenario.bins:
        prefix = f"{C.BIN_PREFIX}{b.name}_"
        bin_geoms.append(
            tuple(i for i in range(model.ngeom) if model.geom(i).name.startswith(prefix))
        )
    index = SceneIndex(
        object_names=names,
        object_bodies=bodies,
        object_geoms=tuple(model.geom(f"{C.OBJECT_PREFIX}{n}").id for n in names),
        object_qpos=tuple(int(j.qposadr[0]) for j in joints),
        object_qvel=tuple(int(j.dofadr[0]) for j in joints),
        bin_names=tuple(b.name for b in scenario.bins),
        bin_geoms=tuple(bin_geoms),
        obstacle_geoms=tuple(
            model.geom(f"{C.OBSTACLE_PREFIX}{o.name}").id for o in scenario.obstacles
        ),
        table_geom=model.geom(C.TABLE_GEOM).id,
        floor_geom=model.geom(C.FLOOR_GEOM).id,
    )
    return model, index
