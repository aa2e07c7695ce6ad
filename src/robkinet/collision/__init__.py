"""Collision checking: obstacle scenes (:class:`Scene` of box, sphere, capsule and cylinder
:class:`Obstacle`\\ s, JSON in and out) and the exact checker of a URDF robot against itself and
a scene (:class:`CollisionChecker`, Pinocchio + coal: ``pip install pin``).

Pinocchio is imported only when a checker is built, so scenes need nothing beyond robkinet.
"""

from .checker import CollisionChecker, CollisionResult, LinkGeometry, default_srdf, obstacle_shape
from .scene import OBSTACLE_FIELDS, Obstacle, Scene

__all__ = [
    "CollisionChecker",
    "CollisionResult",
    "LinkGeometry",
    "default_srdf",
    "obstacle_shape",
    "OBSTACLE_FIELDS",
    "Obstacle",
    "Scene",
]
