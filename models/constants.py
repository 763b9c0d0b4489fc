"""Names of the robot's and the scene's MJCF/URDF things, in one place.

Code elsewhere refers to these constants, never to string literals (mujoco_playground's
``<robot>_constants.py`` habit), so that a rename is one edit.
"""

from __future__ import annotations

from typing import Final

#: The seven revolute arm joints, base to flange.
ARM_JOINTS: Final = tuple(f"panda_joint{i}" for i in range(1, 8))
#: The two prismatic finger joints (the second mimics the first).
FINGER_JOINTS: Final = ("panda_finger_joint1", "panda_finger_joint2")
#: Link bodies whose poses must agree between Pinocchio and MuJoCo.
LINKS: Final = (
    *(f"panda_link{i}" for i in range(8)),
    "panda_link8",
    "panda_hand",
    "panda_hand_tcp",
    "panda_leftfinger",
    "panda_rightfinger",
)
BASE_LINK: Final = "panda_link0"
HAND_BODY: Final = "panda_hand"
#: Tool centre point: between the fingertip pads, z along the approach direction.
TCP_FRAME: Final = "panda_hand_tcp"
LEFT_FINGER: Final = "panda_leftfinger"
RIGHT_FINGER: Final = "panda_rightfinger"

# Names the MuJoCo model adds to the URDF.
TCP_SITE: Final = "tcp"
FT_SITE: Final = "ft_sensor"
LEFT_PAD_GEOM: Final = "left_pad"
RIGHT_PAD_GEOM: Final = "right_pad"
LEFT_PAD_SITE: Final = "left_pad_site"
RIGHT_PAD_SITE: Final = "right_pad_site"
RANGE_SITE: Final = "proximity"
#: Height of the rangefinder's origin (the palm) in the hand frame, along the approach axis [m].
RANGE_SITE_Z: Final = 0.066
#: Height of the TCP in the hand frame (the URDF's ``panda_hand_tcp_joint``) [m].
HAND_TCP_Z: Final = 0.1034
#: The palm's multizone time-of-flight sensor (beside the rangefinder, at the same origin; a
#: VL53L7CX-like part in its 4 × 4 mode): zones per side, square field of view [rad] and
#: update period [s].
PALM_ZONES_PER_SIDE: Final = 4
PALM_ZONES_FOV: Final = 1.0471975511965976  # 60°
PALM_ZONES_PERIOD: Final = 1.0 / 60.0
GRIPPER_TENDON: Final = "gripper_width"
GRIPPER_ACTUATOR: Final = "gripper"
ARM_ACTUATORS: Final = tuple(f"{j}_motor" for j in ARM_JOINTS)

# Sensors.
SENSOR_FT_FORCE: Final = "wrist_force"
SENSOR_FT_TORQUE: Final = "wrist_torque"
SENSOR_LEFT_TOUCH: Final = "left_touch"
SENSOR_RIGHT_TOUCH: Final = "right_touch"
SENSOR_RANGE: Final = "proximity_range"
SENSOR_JOINT_POS: Final = tuple(f"{j}_pos" for j in ARM_JOINTS)
SENSOR_JOINT_VEL: Final = tuple(f"{j}_vel" for j in ARM_JOINTS)
SENSOR_JOINT_TORQUE: Final = tuple(f"{j}_torque" for j in ARM_JOINTS)
SENSOR_GRIPPER_WIDTH: Final = "gripper_width_pos"

# Scene.
OVERHEAD_CAMERA: Final = "overhead"
WRIST_CAMERA: Final = "wrist"
CAMERAS: Final = (OVERHEAD_CAMERA, WRIST_CAMERA)
TABLE_GEOM: Final = "table"
FLOOR_GEOM: Final = "floor"
OBJECT_PREFIX: Final = "obj_"
BIN_PREFIX: Final = "bin_"
OBSTACLE_PREFIX: Final = "obstacle_"
