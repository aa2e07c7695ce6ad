"""Collision primitives of the UR10e, and the exact check of the AMMR (a UR10e on a planar mobile
base) against itself and a scene, with coal.

The UR10e has no URDF in example-robot-data, so its links are modelled by primitives:

* **Kinematics**: Universal Robots' published DH parameters of the UR10e (:data:`robkinet.robots.UR10E_DH`:
  d1 = 0.1807, a2 = −0.6127, a3 = −0.57155, d4 = 0.17415, d5 = 0.11985, d6 = 0.11655 m), written as
  the chain of link bodies of :data:`BODIES` (each a fixed offset, then the joint's turn about its
  axis): the shoulder offsets 0.176 m to the side, the elbow back by 0.137 m and the wrist by 0.13515 m
  (0.176 − 0.137 + 0.13515 = d4). On the AMMR its flange pose is ``ammr9``'s forward
  kinematics' to ~1e-14 (tested to 1e-12), with the same joint zeros and signs.
* **Geometry** (:data:`PRIMITIVES`): the collision capsules and the tool-flange cylinder of MuJoCo
  Menagerie's UR10e model (``universal_robots_ur10e/ur10e.xml`` in google-deepmind/mujoco_menagerie,
  BSD-3-Clause): the shoulder's and upper arm's joint housings r = 78 mm, the upper-arm tube
  r = 60 mm, the elbow housing 58 mm, the forearm tube 43 mm, the wrists 50 and 46 mm, each in its
  link's frame as there. That model's link lengths round the DH values (0.181, 0.613, 0.571,
  0.12 m): its primitives keep their placement in their own link's frame, so they sit within
  0.5 mm of where that model puts them. An envelope of the real links by a published model, not
  the manufacturer's certified geometry.
* **The AMMR**: the mobile base as a box (:data:`BASE_SIZE`, an assumed footprint: its
  half-diagonal, 0.34 m, stays inside the workstation's 0.35 m keep-out margin, and it reaches from
  the floor to the arm's mount at :data:`~robkinet.robots.AMMR_MOUNT_HEIGHT`), the arm's base
  frame on it as in :data:`robkinet.robots` (``ammr9``), turned by π about z as the model's base.

Pairs (:attr:`AmmrChecker.pair_names`): every two links that are not one joint apart (the
mobile base and the shoulder count as adjacent: the arm's base housing joins them), then every
link against every obstacle of the :class:`~.scene.Scene`, whose poses are in the **world** frame
(the base moves): e.g. the battery packs as boxes (:func:`pack_obstacle`).

The battery-task simulation (``robkinet reproduce tasks``) judges every planned and executed arm
pose with this checker: the arm and the base against the pack being worked on and its
neighbours, and the arm against itself and the base.

Two ways to the same answer: :meth:`AmmrChecker.check` runs coal's collision (and distance)
test on every pair in turn, hundreds of µs a row; :meth:`AmmrChecker.collision_free` builds once a
Pinocchio model of the same bodies (:attr:`AmmrChecker.model`: the base as prismatic x, y and
revolute z joints, the arm's six joints at :data:`BODIES`' offsets; :attr:`AmmrChecker.geometry_model`:
the same primitives, obstacles and pairs) and tests a whole batch in one call into C++ with
Pinocchio's broad-phase manager (~5 µs a row; tested to agree row for row).

The AMMR scenarios' collision-aware variants (``ammr-dc#collide``) check the pack the tool works
on as a :class:`PackUnderTool`: a box whose top follows the flange, 1 cm below it (each target's
bolt is on its own lid height, and an answer that reaches a bolt has its flange there).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ..errors import InvalidInputError
from ..kinematics import exp_so3, make_transform
from ..robots import AMMR_MOUNT_HEIGHT
from ..validation import check_trailing
from .checker import GJK_TOLERANCE, CollisionResult, _pin, coal_module, obstacle_shape
from .scene import Obstacle, Scene

__all__ = ["AmmrChecker", "BODIES", "PRIMITIVES", "BASE_SIZE", "pack_obstacle", "PackUnderTool"]

#: the UR10e's link bodies, base to wrist 3: (name, offset from the previous body (m), its
#: rotation as a quaternion (w, x, y, z), the joint's axis in the body) — the DH lengths
BODIES = (
    ("shoulder_link", (0.0, 0.0, 0.1807), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
    ("upper_arm_link", (0.0, 0.176, 0.0), (1.0, 0.0, 1.0, 0.0), (0.0, 1.0, 0.0)),
    ("forearm_link", (0.0, -0.137, 0.6127), (1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
    ("wrist_1_link", (0.0, 0.0, 0.57155), (1.0, 0.0, 1.0, 0.0), (0.0, 1.0, 0.0)),
    ("wrist_2_link", (0.0, 0.13515, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
    ("wrist_3_link", (0.0, 0.0, 0.11985), (1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
)
#: the flange (DH frame 6) on wrist 3: d6 along its y, turned so that its z is the tool axis
FLANGE = ((0.0, 0.11655, 0.0), (-1.0, 1.0, 0.0, 0.0))
#: the arm's base frame in the DH base frame: turned by π about z
ARM_BASE = (0.0, 0.0, 0.0, -1.0)
#: collision primitives: (link, "capsule" | "cylinder", radius, length along the local z (m; a
#: capsule's between its caps' centres), position in the link, quaternion (w, x, y, z))
PRIMITIVES = (
    ("shoulder_link", "capsule", 0.078, 0.10, (0.0, 0.0, -0.02), (1.0, 0.0, 0.0, 0.0)),
    ("upper_arm_link", "capsule", 0.078, 0.16, (0.0, -0.05, 0.0), (1.0, 1.0, 0.0, 0.0)),
    ("upper_arm_link", "capsule", 0.06, 0.60, (0.0, 0.0, 0.3), (1.0, 0.0, 0.0, 0.0)),
    ("forearm_link", "capsule", 0.058, 0.13, (0.0, 0.08, 0.0), (1.0, 1.0, 0.0, 0.0)),
    ("forearm_link", "capsule", 0.043, 0.56, (0.0, 0.0, 0.29), (1.0, 0.0, 0.0, 0.0)),
    ("wrist_1_link", "capsule", 0.05, 0.14, (0.0, 0.06, 0.0), (1.0, 1.0, 0.0, 0.0)),
    ("wrist_2_link", "capsule", 0.046, 0.13, (0.0, 0.0, 0.05), (1.0, 0.0, 0.0, 0.0)),
    ("wrist_2_link", "capsule", 0.046, 0.086, (0.0, 0.028, 0.12), (1.0, 1.0, 0.0, 0.0)),
    ("wrist_3_link", "cylinder", 0.046, 0.04, (0.0, 0.097, 0.0), (1.0, 1.0, 0.0, 0.0)),
)
#: the mobile base's box (length along its x, width along y, height), m; its bottom on the floor
BASE_SIZE = (0.50, 0.45, AMMR_MOUNT_HEIGHT)
#: the links in order: the mobile base, then the arm's
LINKS = ("mobile_base", *(b[0] for b in BODIES))


def _rotation(quaternion) -> torch.Tensor:
    """A (not necessarily unit) quaternion (w, x, y, z) → ``(3, 3)`` float64."""
    w, x, y, z = (float(v) for v in quaternion)
    s = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / s, x / s, y / s, z / s
    return torch.tensor([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                         [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                         [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]],
                        dtype=torch.float64)


def _pose(position, quaternion=(1.0, 0.0, 0.0, 0.0)) -> torch.Tensor:
    return make_transform(_rotation(quaternion), torch.tensor(position, dtype=torch.float64))


def pack_obstacle(size, center=(0.0, 0.0), height: float = 0.7, yaw: float = 0.0) -> Obstacle:
    """A battery pack as a box standing on the floor: footprint ``size`` (length along its x,
    width along its y) centred at ``center`` (x, y), turned by ``yaw`` (rad) about the world z,
    top at ``height`` (m), in the world frame."""
    if len(size) != 2 or len(center) != 2:
        raise InvalidInputError(f"pack: expected size (sx, sy) and center (x, y), got {size}, {center}")
    for name, value in (("height", height), ("yaw", yaw)):
        if not (isinstance(value, int | float) and math.isfinite(value)):
            raise InvalidInputError(f"pack {name}: expected a finite number, got {value!r}")
    if height <= 0:
        raise InvalidInputError(f"pack height: expected a finite number > 0 (m), got {height!r}")
    T = _pose((float(center[0]), float(center[1]), height / 2),
              (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)))
    return Obstacle.box([float(size[0]), float(size[1]), float(height)], T.tolist())


#: how far (m) :class:`PackUnderTool`'s box reaches down from its top by default: past anything
#: the arm reaches (its mount 0.5 m above the floor, the UR10e's reach 1.3 m)
UNDER_TOOL_DEPTH = 2.5


def _finite(name: str, value, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InvalidInputError(f"{name}: expected a finite number, got {value!r}")
    if positive and value <= 0:
        raise InvalidInputError(f"{name}: expected a finite number > 0 (m), got {value!r}")
    return float(value)


@dataclass(frozen=True)
class PackUnderTool:
    """The battery pack whose lid the tool is on: a box with the footprint ``size`` (length along
    its x, width along its y) centred at ``center`` (x, y), turned by ``yaw`` (rad) about the
    world z, whose top is ``clearance`` below the **flange's height in each configuration
    checked**, and which reaches ``depth`` down from there (past the floor: the floor itself is
    not modelled, so an arm link under it inside the footprint counts as in the pack).

    The AMMR scenarios' bolts lie on lids at 0.70–0.90 m, one height per target: a pack per
    target, which the configuration gives without the target, since an answer that reaches a
    bolt has its flange at the bolt's height (within the 1 mm tolerance). ``clearance`` is the
    battery simulation's tool-end exemption (:class:`~robkinet.experiments.battery.arm.ArmModel`,
    whose packs' boxes end 1 cm below the lid): the flange cylinder and the wrist-3 housing end
    ~0.5 mm past the flange, at the bolt by design; every other part of the arm and the base is
    checked against the pack as it stands."""

    size: tuple[float, float] = (1.6, 1.0)
    center: tuple[float, float] = (0.0, 0.0)
    yaw: float = 0.0
    clearance: float = 0.01
    depth: float = UNDER_TOOL_DEPTH

    def __post_init__(self):
        for name in ("size", "center"):
            v = getattr(self, name)
            if isinstance(v, str) or not hasattr(v, "__len__") or len(v) != 2:
                raise InvalidInputError(f"pack under the tool {name}: expected 2 numbers, got {v!r}")
            object.__setattr__(self, name, tuple(_finite(f"pack under the tool {name}", x,
                                                         positive=name == "size") for x in v))
        object.__setattr__(self, "yaw", _finite("pack under the tool yaw", self.yaw))
        clearance = _finite("pack under the tool clearance", self.clearance)
        if clearance < 0:
            raise InvalidInputError(f"pack under the tool clearance: expected >= 0 (m), got {clearance!r}")
        object.__setattr__(self, "clearance", clearance)
        object.__setattr__(self, "depth", _finite("pack under the tool depth", self.depth, positive=True))

    def label(self) -> str:
        """Its name in pair names."""
        return "pack under the tool (box)"

    def pose(self, flange_z: np.ndarray) -> np.ndarray:
        """``(n, 4, 4)`` world poses of its box's centre for flange heights ``flange_z (n,)``."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        T = np.zeros((len(flange_z), 4, 4))
        T[:, :3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
        T[:, 0, 3], T[:, 1, 3] = self.center
        T[:, 2, 3] = np.asarray(flange_z) - self.clearance - self.depth / 2
        T[:, 3, 3] = 1.0
        return T

    def obstacle(self, flange_z: float) -> Obstacle:
        """The box as a fixed :class:`~.scene.Obstacle` for one flange height (e.g. to draw it)."""
        T = self.pose(np.array([_finite("flange_z", flange_z)]))[0]
        return Obstacle.box([*self.size, self.depth], T.tolist())


class AmmrChecker:
    """Exact self- and scene-collision checks of the AMMR by its primitives (module docstring):
    ``q (n, 9)`` = (ψ, x, y, q1..q6), robkinet's ``ammr9`` order → :class:`~.checker.CollisionResult`.

    Args:
        scene: obstacles in the world frame (e.g. :func:`pack_obstacle`), or ``None``.
        base_size: the mobile base's box (m), default :data:`BASE_SIZE`.
        mount_height: the arm's base above the floor (m), default ``AMMR_MOUNT_HEIGHT``.
        pack_under_tool: a :class:`PackUnderTool` (the pack whose lid the tool is on, its top
            following the flange), checked after the scene's obstacles; or ``None``.

    :meth:`check` runs coal on every pair, one at a time; :meth:`collision_free` answers the
    same ``collision_free`` (without distances) with Pinocchio's broad phase, the whole batch in
    one call into C++ (:attr:`model`, :attr:`geometry_model`: the same primitives, pairs and
    GJK tolerance).
    """

    dof = 9

    def __init__(self, scene: Scene | None = None, base_size=BASE_SIZE,
                 mount_height: float = AMMR_MOUNT_HEIGHT, pack_under_tool: PackUnderTool | None = None):
        coal = coal_module()
        scene = Scene() if scene is None else scene
        if not isinstance(scene, Scene):
            raise InvalidInputError(f"scene: expected a Scene or None, got {type(scene).__name__}")
        if pack_under_tool is not None and not isinstance(pack_under_tool, PackUnderTool):
            raise InvalidInputError(f"pack_under_tool: expected a PackUnderTool or None, "
                                    f"got {type(pack_under_tool).__name__}")
        size = [float(v) for v in base_size]
        if len(size) != 3 or not all(math.isfinite(v) and v > 0 for v in size):
            raise InvalidInputError(f"base_size: expected 3 finite sizes > 0 (m), got {base_size!r}")
        if not (isinstance(mount_height, int | float) and math.isfinite(mount_height) and mount_height > 0):
            raise InvalidInputError(f"mount_height: expected a finite number > 0 (m), got {mount_height!r}")
        self.scene, self.base_size, self.mount_height = scene, tuple(size), float(mount_height)
        #: the pack under the tool (:class:`PackUnderTool`), obstacle ``len(scene)``, or ``None``
        self.pack_under_tool = pack_under_tool
        self._coal = coal
        # (link index, coal shape, pose in the link): the base box, its bottom on the floor
        self.geometries = [(0, coal.Box(*size), _pose((0.0, 0.0, size[2] / 2)))]
        for link, kind, radius, length, position, quaternion in PRIMITIVES:
            shape = (coal.Capsule if kind == "capsule" else coal.Cylinder)(radius, length)
            self.geometries.append((LINKS.index(link), shape, _pose(position, quaternion)))
        self._obstacles = [(obstacle_shape(o), o.matrix()) for o in scene]
        self._under_shape = (None if pack_under_tool is None
                             else coal.Box(*pack_under_tool.size, pack_under_tool.depth))
        #: a bound (m) on any primitive point's horizontal distance from the base's vertical
        #: axis: the body offsets past the shoulder laid end to end, then the primitive's reach in
        #: its link (centre + half length + radius); the base box's half diagonal
        chain = [0.0, 0.0]  # the mobile base and the shoulder sit on the axis
        for _, offset, _, _ in BODIES[1:]:
            chain.append(chain[-1] + math.hypot(*offset))
        self.reach = max([math.hypot(size[0], size[1]) / 2]
                         + [chain[LINKS.index(link)] + math.hypot(*position) + length / 2 + radius
                            for link, _, radius, length, position, _ in PRIMITIVES])
        pairs, names = [], []
        for a in range(len(self.geometries)):
            for b in range(a + 1, len(self.geometries)):
                la, lb = self.geometries[a][0], self.geometries[b][0]
                if abs(la - lb) > 1:  # not the same link, not one joint apart
                    pairs.append((a, b, None))
                    names.append(f"{LINKS[la]} / {LINKS[lb]}")
        #: self-collision pairs first, then robot–obstacle pairs
        self.n_self_pairs = len(pairs)
        labels = scene.labels() + ([] if pack_under_tool is None else [pack_under_tool.label()])
        for a in range(len(self.geometries)):
            for k in range(len(labels)):
                pairs.append((a, None, k))
                names.append(f"{LINKS[self.geometries[a][0]]} / {labels[k]}")
        #: the number of obstacles: the scene's, then the pack under the tool if there is one
        self.n_obstacles = len(labels)
        #: each pair as ``(geometry a, geometry b, None)`` (self) or ``(geometry a, None,
        #: obstacle k)``, indices into :attr:`geometries` and the obstacles (the scene's, then
        #: the pack under the tool), in :attr:`pair_names`' order
        self.pair_index = tuple(pairs)
        #: the checked pairs' names, ``"A / B"``
        self.pair_names = tuple(names)
        self._T_mount_arm = _pose((0.0, 0.0, 0.0), ARM_BASE)
        self._bodies = [(_pose(p, r), torch.tensor(axis, dtype=torch.float64)) for _, p, r, axis in BODIES]
        self._build_pinocchio()

    # -- kinematics -------------------------------------------------------------------------
    def link_poses(self, q) -> torch.Tensor:
        """``q (n, 9)`` → ``(n, 7, 4, 4)`` float64 world poses of :data:`LINKS` (the mobile base's
        frame: its origin on the floor)."""
        return self._link_poses(self._validated(q))

    def _link_poses(self, q: torch.Tensor) -> torch.Tensor:
        n = len(q)
        zero = torch.zeros(n, dtype=torch.float64)
        base = make_transform(exp_so3(torch.stack([zero, zero, q[:, 0]], -1)),
                              torch.stack([q[:, 1], q[:, 2], zero], -1))
        mount = torch.eye(4, dtype=torch.float64)
        mount[2, 3] = self.mount_height
        T = base @ mount @ self._T_mount_arm
        out = [base]
        for k, (offset, axis) in enumerate(self._bodies):
            turn = make_transform(exp_so3(q[:, 3 + k, None] * axis), torch.zeros(n, 3, dtype=torch.float64))
            T = T @ offset @ turn
            out.append(T)
        return torch.stack(out, 1)

    def flange_pose(self, q) -> torch.Tensor:
        """``q (n, 9)`` → ``(n, 4, 4)``: the flange (DH frame 6) in the world, as ``ammr9``'s
        forward kinematics gives it."""
        return self.link_poses(q)[:, -1] @ _pose(*FLANGE)

    def geometry_poses(self, q) -> torch.Tensor:
        """``q (n, 9)`` → ``(n, G, 4, 4)`` float64 world poses of the ``G`` collision geometries
        (:attr:`geometries`' order: the base box at its centre, then :data:`PRIMITIVES`; a
        capsule's or cylinder's axis is its local z)."""
        return self._geometry_poses(self._link_poses(self._validated(q)))

    def _geometry_poses(self, links: torch.Tensor) -> torch.Tensor:
        index = torch.tensor([g[0] for g in self.geometries])
        local = torch.stack([g[2] for g in self.geometries])
        return links[:, index] @ local

    def flange_height(self, q: np.ndarray) -> np.ndarray:
        """``q (n, 9)`` float64 numpy (validated) → ``(n,)``: the flange's height above the floor
        (:meth:`flange_pose`'s z, to ~1e-15 m), in closed form: the base's planar motion, its turn
        and the shoulder's (about z) leave it be; the shoulder lift, elbow and wrist 1 turn about
        parallel axes (the DH ``d1 + a2 sin q2 + a3 sin(q2 + q3) − d5 cos q234``) and wrist 2
        tilts the tool's ``d6`` (``− d6 sin q5 sin q234``)."""
        d1, a2, a3, d5, d6 = self._flange_terms
        q234 = q[:, 4] + q[:, 5] + q[:, 6]
        return (self.mount_height + d1 + a2 * np.sin(q[:, 4]) + a3 * np.sin(q[:, 4] + q[:, 5])
                - d5 * np.cos(q234) - d6 * np.sin(q[:, 7]) * np.sin(q234))

    #: :meth:`flange_height`'s lengths from :data:`BODIES` and :data:`FLANGE`: d1, a2, a3, d5, d6
    _flange_terms = (BODIES[0][1][2], -BODIES[2][1][2], -BODIES[3][1][2], BODIES[5][1][2], FLANGE[0][1])

    # -- Pinocchio's model of the same primitives --------------------------------------------
    def _build_pinocchio(self) -> None:
        """:attr:`model` (the base as prismatic x, y and revolute z joints, the arm's six joints
        at the bodies' offsets, the flange as frame ``"flange"``, and the pack under the tool on
        a prismatic z joint of its own) and :attr:`geometry_model` (the primitives, the scene's
        obstacles fixed in the world, :attr:`pair_index`'s pairs in its order)."""
        pin = _pin()
        se3 = lambda T: pin.SE3(np.asarray(T[:3, :3]), np.asarray(T[:3, 3]))  # noqa: E731
        model = pin.Model()
        model.name = "ammr"
        j = model.addJoint(0, pin.JointModelPX(), pin.SE3.Identity(), "base_x")
        j = model.addJoint(j, pin.JointModelPY(), pin.SE3.Identity(), "base_y")
        j = model.addJoint(j, pin.JointModelRZ(), pin.SE3.Identity(), "base_yaw")
        link_joint = [j]
        mount = torch.eye(4, dtype=torch.float64)
        mount[2, 3] = self.mount_height
        before = (mount @ self._T_mount_arm).numpy()
        for (name, _, _, axis), (offset, _) in zip(BODIES, self._bodies, strict=True):
            joint = pin.JointModelRZ() if tuple(axis) == (0.0, 0.0, 1.0) else pin.JointModelRY()
            j = model.addJoint(j, joint, se3(before @ offset.numpy()), name.replace("_link", "_joint"))
            link_joint.append(j)
            before = np.eye(4)
        #: the flange's frame in :attr:`model`
        self.flange_frame = model.addFrame(pin.Frame("flange", j, se3(_pose(*FLANGE).numpy()),
                                                     pin.FrameType.OP_FRAME))
        under = self.pack_under_tool
        if under is not None:
            T = under.pose(np.zeros(1))[0]
            T[2, 3] = 0.0  # the joint's value is the box centre's height
            j_under = model.addJoint(0, pin.JointModelPZ(), se3(T), "pack_under_tool")
        geom = pin.GeometryModel()
        for g, (link, shape, local) in enumerate(self.geometries):
            geom.addGeometryObject(pin.GeometryObject(f"{LINKS[link]}_{g}", link_joint[link],
                                                      se3(local.numpy()), shape.clone()))
        labels = self.scene.labels()
        for k, (shape, T) in enumerate(self._obstacles):
            U, _, Vt = np.linalg.svd(T[:3, :3].numpy())  # as CollisionChecker places obstacles
            geom.addGeometryObject(pin.GeometryObject(labels[k], 0, pin.SE3(U @ Vt, T[:3, 3].numpy()),
                                                      shape.clone()))
        if under is not None:
            geom.addGeometryObject(pin.GeometryObject(under.label(), j_under, pin.SE3.Identity(),
                                                      self._under_shape.clone()))
        G = len(self.geometries)
        for a, b, k in self.pair_index:
            geom.addCollisionPair(pin.CollisionPair(a, b if k is None else G + k))
        for go in geom.geometryObjects:  # the broad phase's tree needs every local AABB
            go.geometry.computeLocalAABB()
        #: Pinocchio's kinematic model of the AMMR (see :meth:`_build_pinocchio`)
        self.model = model
        #: its collision geometries and :attr:`pair_index`'s pairs
        self.geometry_model = geom
        self.data = model.createData()
        self.geometry_data = geom.createData()
        for request in [*self.geometry_data.collisionRequests, *self.geometry_data.distanceRequests]:
            request.gjk_tolerance = request.epa_tolerance = GJK_TOLERANCE
        #: each column of ``q`` (and the pack's height last) in Pinocchio's configuration
        self._q_index = np.array([model.joints[model.getJointId(n)].idx_q for n in
                                  ("base_yaw", "base_x", "base_y",
                                   *(b[0].replace("_link", "_joint") for b in BODIES))
                                  + (("pack_under_tool",) if under is not None else ())])
        self._managers = None  # the broad-phase pool, made on first use

    def pinocchio_configuration(self, q: np.ndarray) -> np.ndarray:
        """Validated ``q (n, 9)`` float64 numpy → Pinocchio's configurations ``(n, model.nq)``:
        the same values in the model's order, and the pack under the tool's box centre height
        (``flange height − clearance − depth / 2``)."""
        Q = np.empty((len(q), self.model.nq))
        Q[:, self._q_index[:9]] = q
        under = self.pack_under_tool
        if under is not None:
            Q[:, self._q_index[9]] = self.flange_height(q) - under.clearance - under.depth / 2
        return Q

    # -- the check ------------------------------------------------------------------------------
    def _validated(self, q) -> torch.Tensor:
        q = check_trailing(q, "q", (self.dof,))
        if q.dim() != 2:
            raise InvalidInputError(f"q: expected shape (n, {self.dof}), got {tuple(q.shape)}")
        return q.detach().to(device="cpu", dtype=torch.float64)

    def collision_free(self, q) -> torch.Tensor:
        """``q (n, 9)`` → ``(n,)`` bool: whether each row is free of contact — :meth:`check`'s
        ``collision_free`` (the same pairs, shapes and GJK tolerance), without distances or pair
        names, the whole batch in one call into C++: Pinocchio's broad-phase manager (coal's
        dynamic AABB tree over the bodies, refitted per row) keeps the pairs whose bounding boxes
        overlap, coal's narrow phase tests those. Raises
        :class:`~robkinet.errors.InvalidInputError` on a wrong shape or NaN/inf."""
        return torch.from_numpy(self.collision_free_unchecked(self._validated(q).numpy()))

    def collision_free_unchecked(self, q: np.ndarray) -> np.ndarray:
        """:meth:`collision_free` of validated float64 ``q (n, 9)`` (numpy in and out)."""
        pin = _pin()
        q = np.asarray(q, dtype=np.float64)
        if not len(q) or not len(self.pair_names):
            return np.ones(len(q), dtype=bool)
        Q = self.pinocchio_configuration(q)
        if self._managers is None:
            self._managers = pin.BroadPhaseManagerPool_DynamicAABBTreeCollisionManager(
                self.model, self.geometry_model, 1)
            # its requests (GJK_TOLERANCE), from placements that exist (those of the neutral q)
            pin.updateGeometryPlacements(self.model, self.data, self.geometry_model,
                                         self.geometry_data, pin.neutral(self.model))
            self._managers.update(self.geometry_data)
        collided = pin.computeCollisionsInParallel(1, self._managers, np.asfortranarray(Q.T), True)
        return ~np.asarray(collided, dtype=bool)

    def check(self, q, distances: bool = True, all_pairs: bool = False,
              obstacles=None) -> CollisionResult:
        """Check ``q (n, 9)`` for collisions (coal's collision test on every pair) and, with
        ``distances`` (default), the closest pair's signed distance; ``all_pairs`` also returns
        every pair's. ``obstacles``: indices of the obstacles to check (the scene's, then the
        pack under the tool; default all); the pairs with the others are skipped (``NaN`` in
        ``distances``), e.g. obstacles known to be beyond :attr:`reach`. Joint limits and the
        keep-out zone are not checked."""
        coal = self._coal
        q = self._validated(q)
        links = self._link_poses(q)
        placed_all = self._geometry_poses(links).numpy()
        n, P = len(placed_all), len(self.pair_names)
        if obstacles is None:
            skip = set()
        else:
            keep = {int(k) for k in obstacles}
            if not keep <= set(range(self.n_obstacles)):
                raise InvalidInputError(f"obstacles: expected indices in [0, {self.n_obstacles}), "
                                        f"got {sorted(keep)}")
            skip = set(range(self.n_obstacles)) - keep
        free = np.ones(n, dtype=bool)
        mind = np.full(n, math.inf if distances or all_pairs else math.nan)
        worst = [""] * n
        table = np.full((n, P), math.nan) if all_pairs else None
        creq, dreq = coal.CollisionRequest(), coal.DistanceRequest()
        for request in (creq, dreq):
            request.gjk_tolerance = request.epa_tolerance = GJK_TOLERANCE
        obstacles = [(shape, coal.Transform3s(T[:3, :3].numpy(), T[:3, 3].numpy()))
                     for shape, T in self._obstacles]
        under = self.pack_under_tool
        if under is not None:
            flange_z = (links[:, -1] @ _pose(*FLANGE))[:, 2, 3].numpy()
            under_poses = under.pose(flange_z)
        for r in range(n):
            placed = [(shape, coal.Transform3s(W[:3, :3], W[:3, 3]))
                      for (_, shape, _), W in zip(self.geometries, placed_all[r], strict=True)]
            if under is not None:
                obstacles = obstacles[:len(self._obstacles)] + [
                    (self._under_shape, coal.Transform3s(under_poses[r, :3, :3], under_poses[r, :3, 3]))]
            for p, (a, b, k) in enumerate(self.pair_index):
                if k in skip:
                    continue
                first, second = placed[a], placed[b] if k is None else obstacles[k]
                hit = coal.collide(*first, *second, creq, coal.CollisionResult()) > 0
                if hit and free[r]:
                    free[r] = False
                    worst[r] = self.pair_names[p]
                if distances or all_pairs:
                    d = coal.distance(*first, *second, dreq, coal.DistanceResult())
                    if all_pairs:
                        table[r, p] = d
                    if d < mind[r]:
                        mind[r] = d
                        worst[r] = self.pair_names[p]
        mind_t = torch.from_numpy(mind)
        return CollisionResult(torch.from_numpy(free), mind_t, worst, (-mind_t).clamp(min=0.0),
                               None if table is None else torch.from_numpy(table), self.pair_names)

    def __repr__(self) -> str:
        return (f"AmmrChecker({len(self.geometries)} primitives, {self.n_obstacles} obstacles"
                + (" (one the pack under the tool)" if self.pack_under_tool is not None else "")
                + f", {self.n_self_pairs} self pairs + {len(self.pair_names) - self.n_self_pairs} "
                "obstacle pairs)")
