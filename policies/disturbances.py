"""The disturbance suite: named ways in which the world differs from the controller's model.

Each :class:`Disturbance` turns a scenario into a variant of itself through the scenario's own
:class:`~adaptarm.sim.scenario.DisturbanceSpec` and its objects' pushes, so the world applies it
(:mod:`adaptarm.sim.world`) and the controller never sees it: its model, catalog and camera
calibration stay nominal.

* **wear** — joint friction and damping up, actuator gain down (an arm that has aged);
* **heavy / light** — the objects' true mass off by ±50 % from the catalog's density × volume;
* **slippery / grippy** — contact friction off by ±50 % from the catalog's;
* **camera-bias** — the robot's belief of its cameras' position is off by a fixed vector (a
  calibration error: every perceived position shifts by it);
* **moving** — every object is pushed across the table once, early in the episode;
* **heavy-slippery** — both at once (mass ×1.5, friction ×0.5): the squeeze the catalog asks
  for is a third of what holds the object;
* **worn-heavy** — a worn arm carrying objects 50 % heavier than the catalog says.

Training randomises over a subset (:func:`suite`) episode by episode (domain randomisation).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from adaptarm.errors import ConfigError
from adaptarm.sim.scenario import Push, Scenario

#: The suite's names, in the order they are reported.
DISTURBANCE_NAMES = (
    "nominal",
    "wear",
    "heavy",
    "light",
    "slippery",
    "grippy",
    "camera-bias",
    "moving",
    "heavy-slippery",
    "worn-heavy",
)


@dataclass(frozen=True, kw_only=True)
class Disturbance:
    """One way the world differs from the controller's model (1 / zero: no difference).

    Attributes:
        name: Name in the suite.
        joint_friction_scale: True / nominal joint friction [-].
        joint_damping_scale: True / nominal joint damping [-].
        actuator_gain_scale: True / nominal torque per command [-].
        payload_mass_scale: True / catalog object mass [-].
        friction_scale: True / catalog contact friction [-].
        camera_position_bias: Error of the believed camera position (x, y, z) [m].
        push_velocity: Planar velocity (vx, vy) every object is pushed at [m/s].
        push_time: Start of the push [s].
        push_duration: Duration of the push [s].
    """

    name: str
    joint_friction_scale: float = 1.0  # [-]
    joint_damping_scale: float = 1.0  # [-]
    actuator_gain_scale: float = 1.0  # [-]
    payload_mass_scale: float = 1.0  # [-]
    friction_scale: float = 1.0  # [-]
    camera_position_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)  # [m]
    push_velocity: tuple[float, float] = (0.0, 0.0)  # [m/s]
    push_time: float = 3.0  # [s]
    push_duration: float = 1.0  # [s]

    def __post_init__(self) -> None:
        for name in (
            "joint_friction_scale",
            "joint_damping_scale",
            "actuator_gain_scale",
            "payload_mass_scale",
            "friction_scale",
            "push_time",
            "push_duration",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ConfigError(
                    "must be a finite number ≥ 0", field=name, value=value, allowed="≥ 0"
                )
        for name, n in (("camera_position_bias", 3), ("push_velocity", 2)):
            value = getattr(self, name)
            if len(value) != n or not all(math.isfinite(float(x)) for x in value):
                raise ConfigError(
                    f"must be {n} finite numbers", field=name, value=value, allowed=f"{n} numbers"
                )

    def apply(self, scenario: Scenario) -> Scenario:
        """The scenario with this disturbance in its world (validated by the scenario).

        Args:
            scenario: The nominal scenario.

        Returns:
            A copy named ``<scenario>-<disturbance>`` (``scenario`` itself for ``nominal``).

        Raises:
            ConfigError: If the scenario rejects a value (e.g. a scale out of its range).
        """
        if self == Disturbance(name=self.name):
            return scenario
        base = scenario.disturbances
        bias = np.asarray(base.sensors.camera_position_bias) + np.asarray(self.camera_position_bias)
        sensors = dataclasses.replace(
            base.sensors, camera_position_bias=(float(bias[0]), float(bias[1]), float(bias[2]))
        )
        disturbances = dataclasses.replace(
            base,
            joint_friction_scale=base.joint_friction_scale * self.joint_friction_scale,
            joint_damping_scale=base.joint_damping_scale * self.joint_damping_scale,
            actuator_gain_scale=base.actuator_gain_scale * self.actuator_gain_scale,
            payload_mass_scale=base.payload_mass_scale * self.payload_mass_scale,
            friction_scale=base.friction_scale * self.friction_scale,
            wear_onset_episode=0,
            sensors=sensors,
        )
        objects = scenario.objects
        if any(self.push_velocity):
            push = Push(
                time=self.push_time, velocity=self.push_velocity, duration=self.push_duration
            )
            # An object that already moves keeps its own motion (pushes may not overlap).
            objects = tuple(
                o if (o.pushes or any(o.velocity)) else dataclasses.replace(o, pushes=(push,))
                for o in objects
            )
        return dataclasses.replace(
            scenario,
            name=f"{scenario.name}-{self.name}",
            disturbances=disturbances,
            objects=objects,
        )


_SUITE = {
    "nominal": Disturbance(name="nominal"),
    "wear": Disturbance(
        name="wear", joint_friction_scale=3.0, joint_damping_scale=3.0, actuator_gain_scale=0.8
    ),
    "heavy": Disturbance(name="heavy", payload_mass_scale=1.5),
    "light": Disturbance(name="light", payload_mass_scale=0.5),
    "slippery": Disturbance(name="slippery", friction_scale=0.5),
    "grippy": Disturbance(name="grippy", friction_scale=1.5),
    "camera-bias": Disturbance(name="camera-bias", camera_position_bias=(0.015, -0.015, 0.0)),
    "moving": Disturbance(
        name="moving", push_velocity=(0.0, 0.03), push_time=2.5, push_duration=1.0
    ),
    "heavy-slippery": Disturbance(
        name="heavy-slippery", payload_mass_scale=1.5, friction_scale=0.5
    ),
    "worn-heavy": Disturbance(
        name="worn-heavy",
        joint_friction_scale=3.0,
        joint_damping_scale=3.0,
        actuator_gain_scale=0.8,
        payload_mass_scale=1.5,
    ),
}


def disturbance(name: str) -> Disturbance:
    """The suite's disturbance called ``name``.

    Args:
        name: One of :data:`DISTURBANCE_NAMES`.

    Returns:
        The disturbance.

    Raises:
        ConfigError: For an unknown name.
    """
    try:
        return _SUITE[name]
    except KeyError:
        raise ConfigError(
            f"unknown disturbance {name!r}",
            field="disturbance",
            value=name,
            allowed=", ".join(DISTURBANCE_NAMES),
        ) from None


def suite(names: tuple[str, ...] = DISTURBANCE_NAMES) -> tuple[Disturbance, ...]:
    """The named disturbances, in order.

    Args:
        names: Names from :data:`DISTURBANCE_NAMES`.

    Returns:
        One :class:`Disturbance` per name.

    Raises:
        ConfigError: For an unknown name.
    """
    return tuple(disturbance(n) for n in names)
