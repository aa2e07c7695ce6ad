"""Differentiable kinematics: SE(3) helpers and batched chains."""

from .chains import DEFAULT_BASE_LIMITS, Chain, DHChain, MobileBaseArm, PlanarChain, mount_offset
from .transforms import (
    compose,
    exp_so3,
    invert,
    log_so3,
    make_transform,
    pose_error,
    rot_x,
    rot_z,
    rotation_angle,
    translation,
)
from .urdf import UrdfChain, robot_from_urdf

__all__ = [
    "DEFAULT_BASE_LIMITS",
    "Chain",
    "DHChain",
    "MobileBaseArm",
    "PlanarChain",
    "mount_offset",
    "compose",
    "exp_so3",
    "invert",
    "log_so3",
    "make_transform",
    "pose_error",
    "rot_x",
    "rot_z",
    "rotation_angle",
    "translation",
    "UrdfChain",
    "robot_from_urdf",
]
