"""Robots and the battery workstation as plain solids (boxes and cylinders), for any renderer.

One description of what the AMMR and a battery pack look like, drawn by ``robkinet view``
(viser) and by the battery-task animation (matplotlib), so the two show the same robot:

* :func:`dh_arm_shapes`: a :class:`~robkinet.kinematics.DHChain` (the UR10e) at ``q``, each joint
  a short cylinder about its axis and each DH offset (``d`` along z, ``a`` along x) a rod, on a
  planar base drawn as a box when the robot is a :class:`~robkinet.kinematics.MobileBaseArm`
  (the AMMR: ψ, x, y, then the arm's joints);
* :func:`pack_shapes`: a battery pack as a box from the floor to its lid, each bolt a stud and a
  head.

Every position is in the world frame (metres), numpy float64; colours are 0–255 RGB.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .kinematics import DHChain, MobileBaseArm

__all__ = ["Box", "Cylinder", "ArmShapes", "PackShapes", "dh_arm_shapes", "pack_shapes",
           "arm_frames", "COLORS", "ARM_SIZES"]

RGB = tuple[int, int, int]

#: sizes of the drawn arm (m): rods along the DH offsets, joint cylinders, flange, base box
ARM_SIZES = {"rod_radius": 0.045, "joint_radius": 0.065, "joint_length": 0.15,
             "flange_radius": 0.04, "flange_length": 0.03, "base_xy": (0.9, 0.6)}
#: sizes of a drawn bolt (m): the stud and the head on top of it
BOLT_SIZES = {"stud_radius": 0.012, "head_radius": 0.022, "head_length": 0.012}
#: colours of the drawn parts
COLORS: dict[str, RGB] = {"arm": (150, 175, 200), "joint": (55, 60, 70), "flange": (200, 120, 40),
                          "base": (70, 75, 85), "pack": (60, 110, 80), "stud": (170, 170, 175),
                          "head": (210, 180, 60), "keep_out": (200, 60, 60),
                          "cell": (120, 120, 200)}


@dataclass(frozen=True)
class Box:
    """A box: ``center (3,)``, orientation ``R (3, 3)`` (its axes as columns), ``size (3,)``."""

    center: np.ndarray
    R: np.ndarray
    size: np.ndarray


@dataclass(frozen=True)
class Cylinder:
    """A solid cylinder: ``center (3,)``, unit ``axis (3,)``, ``radius`` and ``length``."""

    center: np.ndarray
    axis: np.ndarray
    radius: float
    length: float

    @classmethod
    def between(cls, a: np.ndarray, b: np.ndarray, radius: float) -> Cylinder | None:
        """The rod from ``a (3,)`` to ``b (3,)``; ``None`` where the two coincide."""
        d = np.asarray(b, dtype=np.float64) - np.asarray(a, dtype=np.float64)
        length = float(np.linalg.norm(d))
        if length < 1e-6:
            return None
        return cls((np.asarray(a, dtype=np.float64) + b) / 2, d / length, radius, length)

    @property
    def ends(self) -> tuple[np.ndarray, np.ndarray]:
        """The centres of its two caps, ``(3,)`` each."""
        h = 0.5 * self.length * self.axis
        return self.center - h, self.center + h


@dataclass(frozen=True)
class ArmShapes:
    """A DH arm at one configuration (see :func:`dh_arm_shapes`)."""

    #: the mobile base's box (``None`` for a fixed arm)
    base: Box | None
    #: ``2 · dof`` rod segments ``(a (3,), b (3,))``: per joint its ``d`` offset, then its ``a``
    #: offset (a segment of zero length stays in the list: renderers hide it)
    rods: list[tuple[np.ndarray, np.ndarray]]
    #: one cylinder per joint, about its axis
    joints: list[Cylinder]
    #: the flange disc, its outer face at the tool frame
    flange: Cylinder
    #: the arm's mount frame, then each joint's frame: ``(dof + 1, 4, 4)``; the last is the tool
    frames: np.ndarray


@dataclass(frozen=True)
class PackShapes:
    """A battery pack (see :func:`pack_shapes`)."""

    box: Box
    studs: list[Cylinder]
    heads: list[Cylinder]


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def arm_frames(robot, q) -> np.ndarray:
    """The arm's mount frame, then each joint's frame, in the world: ``(dof + 1, 4, 4)`` for the
    whole configuration ``q (robot.dof,)`` of a DH arm or of a DH arm on a planar base."""
    qt = torch.as_tensor(np.asarray(q, dtype=np.float64))
    if isinstance(robot, MobileBaseArm):
        F, q_arm, arm = robot.mount_pose(qt[:3]), qt[3:], robot.arm
    else:
        F, q_arm, arm = torch.eye(4, dtype=torch.float64), qt, robot
    A = arm.link_transforms(q_arm)
    out = [F]
    for i in range(arm.dof):
        out.append(out[-1] @ A[i])
    return torch.stack(out).numpy()


def dh_arm_shapes(robot, q) -> ArmShapes:
    """``robot`` (a :class:`DHChain`, or a :class:`MobileBaseArm` carrying one) at its whole
    configuration ``q (robot.dof,)`` as solids, sizes from :data:`ARM_SIZES`."""
    q = np.asarray(q, dtype=np.float64).reshape(-1)
    mobile = isinstance(robot, MobileBaseArm)
    arm: DHChain = robot.arm if mobile else robot
    s = ARM_SIZES
    base = None
    if mobile:
        h = max(float(robot.T_base_mount[2, 3]) - 0.02, 0.05)
        base = Box(np.array([q[1], q[2], h / 2]), _rot_z(float(q[0])),
                   np.array([*s["base_xy"], h]))
    F = arm_frames(robot, q)
    a, d = arm.a.numpy(), arm.d.numpy()
    rods, joints = [], []
    for i in range(arm.dof):
        prev, cur = F[i], F[i + 1]
        if arm.modified:  # Rx Tx(a) then Rz Tz(d): a along the previous x, d along z
            mid = prev[:3, 3] + a[i] * prev[:3, 0]
            axis_frame = cur
        else:  # Rz Tz(d) Tx(a) Rx: d along the previous z, a along the new x
            mid = prev[:3, 3] + d[i] * prev[:3, 2]
            axis_frame = prev
        rods += [(prev[:3, 3], mid), (mid, cur[:3, 3])]
        joints.append(Cylinder(axis_frame[:3, 3], axis_frame[:3, 2], s["joint_radius"],
                               s["joint_length"]))
    tool = F[-1]
    flange = Cylinder(tool[:3, 3] - 0.5 * s["flange_length"] * tool[:3, 2], tool[:3, 2],
                      s["flange_radius"], s["flange_length"])
    return ArmShapes(base, rods, joints, flange, F)


def pack_shapes(T_world_pack, size, center, top: float, bolts) -> PackShapes:
    """A pack of footprint ``size (2,)`` centred at ``center (2,)`` in its frame ``T_world_pack
    (4, 4)``, a box from the floor to the lid at height ``top``; each bolt of ``bolts (n, 4, 4)``
    (world poses, the head at the pose's origin) a stud from the lid and a head."""
    T = np.asarray(T_world_pack, dtype=np.float64)
    c = T[:3, :3] @ np.array([center[0], center[1], top / 2]) + T[:3, 3]
    box = Box(c, T[:3, :3], np.array([size[0], size[1], top]))
    b = BOLT_SIZES
    up = np.array([0.0, 0.0, 1.0])
    studs, heads = [], []
    for P in np.asarray(bolts, dtype=np.float64):
        x, y, z = P[:3, 3]
        h = max(z - top, 0.0) + 0.01
        studs.append(Cylinder(np.array([x, y, top + h / 2]), up, b["stud_radius"], h))
        heads.append(Cylinder(np.array([x, y, z - b["head_length"] / 2]), up, b["head_radius"],
                              b["head_length"]))
    return PackShapes(box, studs, heads)
