"""The Franka Panda, from one URDF into two engines: Pinocchio and MuJoCo.

Both models are built from ``example-robot-data``'s ``panda.urdf`` (arm, hand and two fingers), so
kinematics, inertias and joint limits are the same numbers. The parameters that the URDF lacks or
gets wrong for simulation (rotor armature, joint damping and Coulomb friction, finger pads,
actuators, sensors) come from one :class:`RobotConfig` and are written into both engines, so the
two agree to round-off: ``tests/test_robot.py`` checks link poses, the mass matrix and the bias
torques over random configurations.
"""

from __future__ import annotations

import functools
import importlib.metadata
import re
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from adaptarm._schema import as_float
from adaptarm.errors import ConfigError
from adaptarm.models import constants as C
from adaptarm.models.limits import PANDA_LIMITS, PandaLimits, readonly_vector

FloatArray = npt.NDArray[np.float64]

_URDF_IN_WHEEL = "cmeel.prefix/share/example-robot-data/robots/panda_description/urdf/panda.urdf"
_PACKAGE_URL = "package://example-robot-data/robots/panda_description/"

#: Collision bits: robot geoms (2) touch the world (1) but not each other. Self-collision is the
#: planner's and the safety monitor's job, with margins, not the contact solver's.
ROBOT_CONTYPE, ROBOT_CONAFFINITY = 2, 1
WORLD_CONTYPE, WORLD_CONAFFINITY = 1, 3

#: A ready configuration: elbow up, hand pointing down over the table, fingers open.
Q_READY: FloatArray = np.array([0.0, -0.6, 0.0, -2.4, 0.0, 1.8, np.pi / 4])
Q_READY.setflags(write=False)
#: Arm folded back, hand near the base: out of the overhead camera's view of the pick area.
Q_VIEW: FloatArray = np.array([0.0, -1.4, 0.0, -2.9, 0.0, 1.6, np.pi / 4])
Q_VIEW.setflags(write=False)


# eq=False: the fields are arrays; see PandaLimits.
@dataclass(frozen=True, kw_only=True, eq=False)
class RobotConfig:
    """Joint-level parameters that both engines receive.

    Attributes:
        armature: Reflected rotor inertia added to each arm joint [kg m^2]. It also keeps the
            1 kHz semi-implicit integration of the light wrist joints stable.
        damping: Viscous joint damping of each arm joint [N m s/rad].
        frictionloss: Coulomb (dry) friction of each arm joint [N m].
        finger_damping: Viscous damping of each finger joint [N s/m].
        finger_armature: Reflected inertia of each finger drive [kg].
        pad_friction: Sliding friction coefficient of the rubber fingertip pads [-]. Object geoms
            have a higher MuJoCo ``priority``, so an object's own (material) friction decides.
        limits: The published Panda limits (actuator ranges come from here).
    """

    armature: FloatArray = field(
        default_factory=lambda: readonly_vector(0.1, 0.1, 0.1, 0.1, 0.05, 0.05, 0.05)
    )
    damping: FloatArray = field(default_factory=lambda: readonly_vector(*([0.5] * 7)))
    frictionloss: FloatArray = field(default_factory=lambda: readonly_vector(*([0.1] * 7)))
    finger_damping: float = 5.0  # [N s/m]
    finger_armature: float = 0.05  # [kg]
    pad_friction: float = 1.0  # [-]
    limits: PandaLimits = field(default_factory=lambda: PANDA_LIMITS)

    def __post_init__(self) -> None:
        for name in ("armature", "damping", "frictionloss"):
            arr = np.array(getattr(self, name), dtype=np.float64)
            if arr.shape != (7,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
                raise ConfigError(
                    "must be 7 finite numbers ≥ 0", field=name, value=arr, allowed="shape (7,), ≥ 0"
                )
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        for name in ("finger_damping", "finger_armature", "pad_friction"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ConfigError("must be finite and ≥ 0", field=name, value=value, allowed="≥ 0")


@functools.cache
def panda_urdf_path() -> Path:
    """Return the path of ``panda.urdf`` inside the installed ``example-robot-data`` wheel.

    Raises:
        ConfigError: If the package is not installed or does not ship the file.
    """
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as err:
        raise ConfigError(
            "package 'example-robot-data' is not installed; run `make test` or "
            "`pip install -c requirements.lock example-robot-data`"
        ) from err
    for file in dist.files or ():
        if str(file).endswith(_URDF_IN_WHEEL):
            path = Path(str(dist.locate_file(file))).resolve()
            if path.is_file():
                return path
    raise ConfigError(f"example-robot-data {dist.version} does not ship {_URDF_IN_WHEEL}")


def panda_description_dir() -> Path:
    """Return the ``panda_description`` folder (URDF, SRDF and meshes)."""
    return panda_urdf_path().parent.parent


@functools.cache
def _urdf_text() -> str:
    """The URDF with ``package://`` mesh URLs made absolute."""
    text = panda_urdf_path().read_text()
    return text.replace(_PACKAGE_URL, f"{panda_description_dir()}/")


def build_pinocchio_model(config: RobotConfig | None = None) -> pin.Model:
    """Build the Pinocchio model of the arm with its two finger joints (nq = nv = 9).

    Args:
        config: Joint parameters; defaults to :class:`RobotConfig`'s defaults.

    Returns:
        A fresh model whose ``armature``, ``damping`` and ``friction`` hold ``config``'s values
        (Pinocchio's CRBA adds ``armature`` to the mass matrix, as MuJoCo does).
    """
    config = config or RobotConfig()
    model = pin.buildModelFromXML(_urdf_text())
    armature = np.zeros(model.nv)
    damping = np.zeros(model.nv)
    friction = np.zeros(model.nv)
    for i, name in enumerate(C.ARM_JOINTS):
        idx = model.joints[model.getJointId(name)].idx_v
        armature[idx] = config.armature[i]
        damping[idx] = config.damping[i]
        friction[idx] = config.frictionloss[i]
    for name in C.FINGER_JOINTS:
        idx = model.joints[model.getJointId(name)].idx_v
        armature[idx] = config.finger_armature
        damping[idx] = config.finger_damping
    model.armature = armature
    model.damping = damping
    model.friction = friction
    return model


#: Radius of the solid sphere that stands for a held object in :class:`Payload` [m].
PAYLOAD_RADIUS = 0.03


class Payload:
    """A held object in a Pinocchio model: a solid sphere at the TCP added to the hand's link.

    The model's rigid-body algorithms (RNEA and its derivatives, CRBA) then include the object's
    weight and inertia; :meth:`set` with 0 kg gives the nominal model back exactly.

    Args:
        model: A model from :func:`build_pinocchio_model` (changed in place by :meth:`set`).
    """

    def __init__(self, model: pin.Model) -> None:
        self.model = model
        frame = model.frames[model.getFrameId(C.TCP_FRAME)]
        self._joint = int(frame.parentJoint)
        self._placement = frame.placement.copy()
        self._nominal = model.inertias[self._joint].copy()
        self.mass = 0.0

    def set(self, mass: float) -> None:
        """Hold ``mass`` [kg] at the TCP (0 for an empty hand).

        Raises:
            ConfigError: ``mass`` is not finite or is negative.
        """
        mass = as_float(mass, field="payload mass", lo=0.0)
        inertia = self._nominal.copy()
        if mass > 0.0:
            inertia += self._placement.act(pin.Inertia.FromSphere(mass, PAYLOAD_RADIUS))
        self.model.inertias[self._joint] = inertia
        self.mass = mass


def arm_velocity_indices(model: pin.Model) -> npt.NDArray[np.int64]:
    """Indices of the seven arm joints in Pinocchio's velocity vector, base to flange."""
    return np.array([model.joints[model.getJointId(n)].idx_v for n in C.ARM_JOINTS])


def _mujoco_urdf_text() -> str:
    """The URDF as MuJoCo's importer wants it: no DAE visuals, compiler options inside."""
    text = re.sub(r"<visual>.*?</visual>", "", _urdf_text(), flags=re.S)
    # fusestatic=false keeps the hand and the TCP as bodies of their own, so that the wrist F/T
    # sensor measures the hand-to-flange wrench and the TCP frame exists by name.
    compiler = (
        '<mujoco><compiler fusestatic="false" discardvisual="false" '
        'balanceinertia="false" strippath="false" angle="radian"/></mujoco>'
    )
    return re.sub(r"(<robot[^>]*>)", r"\1" + compiler, text, count=1)


def _find_pad(body: mujoco.MjsBody) -> mujoco.MjsGeom:
    """The rubber fingertip box: the finger geom that lies farthest out along the finger."""
    geoms = [g for g in body.geoms if g.type == mujoco.mjtGeom.mjGEOM_BOX]
    if not geoms:
        raise ConfigError(f"URDF finger {body.name!r} has no box collision geoms")
    return max(geoms, key=lambda g: float(g.pos[2]))


def palm_zone_directions() -> npt.NDArray[np.float64]:
    """Unit directions (N, 3) of the palm sensor's zone centres in the hand (and TCP) frame.

    Row-major over a ``PALM_ZONES_PER_SIDE``² grid of equal angles across ``PALM_ZONES_FOV``
    about the approach axis (hand z); row index along hand y (the closing axis), column along
    hand x. Each zone reports the distance along its centre ray, which stands for its
    strongest return.
    """
    n = C.PALM_ZONES_PER_SIDE
    step = C.PALM_ZONES_FOV / n
    angles = -0.5 * C.PALM_ZONES_FOV + step * (np.arange(n) + 0.5)
    ty, tx = np.meshgrid(np.tan(angles), np.tan(angles), indexing="ij")
    d = np.stack([tx.ravel(), ty.ravel(), np.ones(n * n)], axis=1)
    out = d / np.linalg.norm(d, axis=1, keepdims=True)
    out.setflags(write=False)
    return out


def build_robot_spec(config: RobotConfig | None = None) -> mujoco.MjSpec:
    """Build the MuJoCo spec of the Panda: URDF geometry plus actuators, sites and sensors.

    What is added to the URDF:

    * torque motors on the seven arm joints, ``ctrlrange`` = ±τmax;
    * a tendon ``gripper_width`` = q_finger1 + q_finger2 [m] with a force motor on it: a
      control ``u`` [N] pushes each finger with ``u`` (negative closes); the hand's firmware-like
      width/force controller lives in :mod:`adaptarm.sim.gripper`;
    * named fingertip pads with touch-sensor sites, a TCP site, a wrist force/torque site on the
      hand, a proximity rangefinder along the approach axis, and joint position, velocity and
      actuator-torque sensors.

    Args:
        config: Joint parameters; defaults to :class:`RobotConfig`'s defaults.

    Returns:
        An uncompiled spec; :mod:`adaptarm.sim.scene` adds the world to it.
    """
    config = config or RobotConfig()
    limits = config.limits
    spec = mujoco.MjSpec.from_string(_mujoco_urdf_text())
    spec.modelname = "adaptarm_panda"

    grey = np.array([0.92, 0.92, 0.94, 1.0])
    for geom in spec.geoms:
        geom.contype = ROBOT_CONTYPE
        geom.conaffinity = ROBOT_CONAFFINITY
        geom.rgba = grey
        geom.group = 2

    for i, name in enumerate(C.ARM_JOINTS):
        joint = spec.joint(name)
        joint.armature = float(config.armature[i])
        # mujoco 4 joints take polynomial damping [linear, quadratic, cubic]; ours is linear.
        joint.damping = [float(config.damping[i]), 0.0, 0.0]
        joint.frictionloss = float(config.frictionloss[i])
        spec.add_actuator(
            name=C.ARM_ACTUATORS[i],
            target=name,
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE,
            ctrlrange=[-float(limits.tau_max[i]), float(limits.tau_max[i])],
        )
    for name in C.FINGER_JOINTS:
        joint = spec.joint(name)
        joint.armature = config.finger_armature
        joint.damping = [config.finger_damping, 0.0, 0.0]

    tendon = spec.add_tendon(name=C.GRIPPER_TENDON)
    for name in C.FINGER_JOINTS:
        tendon.wrap_joint(name, 1.0)
    # Twice the rated force: the controller saturates at the rated value, the margin is for
    # the safety monitor to see an over-limit command rather than MuJoCo clipping it silently.
    f_cap = 2.0 * limits.gripper_force_max
    spec.add_actuator(
        name=C.GRIPPER_ACTUATOR,
        target=C.GRIPPER_TENDON,
        trntype=mujoco.mjtTrn.mjTRN_TENDON,
        ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE,
        ctrlrange=[-f_cap, f_cap],
    )

    pads = {
        C.LEFT_FINGER: (C.LEFT_PAD_GEOM, C.LEFT_PAD_SITE, C.SENSOR_LEFT_TOUCH),
        C.RIGHT_FINGER: (C.RIGHT_PAD_GEOM, C.RIGHT_PAD_SITE, C.SENSOR_RIGHT_TOUCH),
    }
    for body_name, (geom_name, site_name, sensor_name) in pads.items():
        body = spec.body(body_name)
        pad = _find_pad(body)
        pad.name = geom_name
        pad.friction = [config.pad_friction, 0.005, 0.0001]
        pad.rgba = np.array([0.15, 0.15, 0.15, 1.0])
        # The touch sensor counts contacts inside this site's volume: the pad grown by 1 mm.
        body.add_site(
            name=site_name,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=pad.pos,
            quat=pad.quat,
            size=np.asarray(pad.size[:3]) + 0.001,
            group=4,
            rgba=[0.9, 0.2, 0.2, 0.3],
        )
        spec.add_sensor(
            name=sensor_name,
            type=mujoco.mjtSensor.mjSENS_TOUCH,
            objtype=mujoco.mjtObj.mjOBJ_SITE,
            objname=site_name,
        )

    hand = spec.body(C.HAND_BODY)
    hand.add_site(name=C.FT_SITE, pos=[0, 0, 0], size=[0.01, 0.01, 0.01], group=4)
    spec.add_sensor(
        name=C.SENSOR_FT_FORCE,
        type=mujoco.mjtSensor.mjSENS_FORCE,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname=C.FT_SITE,
    )
    spec.add_sensor(
        name=C.SENSOR_FT_TORQUE,
        type=mujoco.mjtSensor.mjSENS_TORQUE,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname=C.FT_SITE,
    )
    tcp = spec.body(C.TCP_FRAME)
    tcp.add_site(name=C.TCP_SITE, pos=[0, 0, 0], size=[0.005, 0.005, 0.005], group=4)
    # The rangefinder looks along the TCP's z axis (the approach direction), starting at the palm
    # so that the fingertips do not shadow it when the hand is open.
    hand.add_site(
        name=C.RANGE_SITE, pos=[0, 0, C.RANGE_SITE_Z], size=[0.004, 0.004, 0.004], group=4
    )
    spec.add_sensor(
        name=C.SENSOR_RANGE,
        type=mujoco.mjtSensor.mjSENS_RANGEFINDER,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname=C.RANGE_SITE,
        intprm=[1, 0, 0],  # data spec: distance only (what MJCF's default `data="dist"` gives)
    )
    for i, name in enumerate(C.ARM_JOINTS):
        spec.add_sensor(
            name=C.SENSOR_JOINT_POS[i],
            type=mujoco.mjtSensor.mjSENS_JOINTPOS,
            objtype=mujoco.mjtObj.mjOBJ_JOINT,
            objname=name,
        )
        spec.add_sensor(
            name=C.SENSOR_JOINT_VEL[i],
            type=mujoco.mjtSensor.mjSENS_JOINTVEL,
            objtype=mujoco.mjtObj.mjOBJ_JOINT,
            objname=name,
        )
        spec.add_sensor(
            name=C.SENSOR_JOINT_TORQUE[i],
            type=mujoco.mjtSensor.mjSENS_JOINTACTFRC,
            objtype=mujoco.mjtObj.mjOBJ_JOINT,
            objname=name,
        )
    spec.add_sensor(
        name=C.SENSOR_GRIPPER_WIDTH,
        type=mujoco.mjtSensor.mjSENS_TENDONPOS,
        objtype=mujoco.mjtObj.mjOBJ_TENDON,
        objname=C.GRIPPER_TENDON,
    )
    return spec


def build_robot_model(config: RobotConfig | None = None) -> mujoco.MjModel:
    """Compile the robot alone (no world) into a MuJoCo model; used by consistency tests."""
    try:
        return build_robot_spec(config).compile()
    except ValueError as err:  # MuJoCo reports compile errors as ValueError
        raise ConfigError(f"MuJoCo could not compile the Panda: {err}") from err
