"""Collision checking: obstacle scenes (:class:`Scene` of box, sphere, capsule and cylinder
:class:`Obstacle`\\ s, JSON in and out) and the exact checker of a URDF robot against itself and
a scene (:class:`CollisionChecker`, Pinocchio + coal: ``pip install 'robkinet[collision]'``), and
the sphere model of a robot for a differentiable collision cost (:class:`SphereModel`, spheres fitted to the
checker's geometries by :func:`fit_robot_spheres`; torch only once built). The AMMR's UR10e has
no URDF: :class:`AmmrChecker` checks it by collision primitives (capsules on its DH chain, the
mobile base as a box, packs as boxes: :func:`pack_obstacle`, and the pack whose lid the tool is
on: :class:`PackUnderTool`).

Pinocchio and coal are imported only when a checker is built (coal also when spheres are fitted to
a mesh or a capsule), so scenes and sphere models need nothing beyond robkinet.
"""

from .checker import CollisionChecker, CollisionResult, LinkGeometry, default_srdf, obstacle_shape
from .scene import OBSTACLE_FIELDS, Obstacle, Scene
from .spheres import (
    LinkSpheres,
    SphereModel,
    agreement,
    fit_robot_spheres,
    fit_spheres,
    near_obstacles,
    surface_points,
)
from .ur10e import AmmrChecker, PackUnderTool, pack_obstacle

__all__ = [
    "CollisionChecker",
    "CollisionResult",
    "LinkGeometry",
    "default_srdf",
    "obstacle_shape",
    "OBSTACLE_FIELDS",
    "Obstacle",
    "Scene",
    "LinkSpheres",
    "SphereModel",
    "agreement",
    "fit_robot_spheres",
    "fit_spheres",
    "near_obstacles",
    "surface_points",
    "AmmrChecker",
    "PackUnderTool",
    "pack_obstacle",
]
