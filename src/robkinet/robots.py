"""Named robots: the 2-link planar arm, the UR10e and the AMMR (the UR10e on a planar base).

The registry :data:`ROBOTS` is the single source of names: :func:`robot` builds from it and the
tests run their properties over every entry; a new robot is a factory plus one line there.
"""

from __future__ import annotations

import math

from .errors import lookup
from .kinematics import DEFAULT_BASE_LIMITS, Chain, DHChain, MobileBaseArm, PlanarChain, mount_offset

__all__ = ["robot", "ROBOTS", "ROBOT_NAMES", "UR10E_DH", "UR10E_REACH", "AMMR_MOUNT_HEIGHT",
           "AMMR_BASE_LIMITS"]

PI = math.pi

#: UR10e standard DH (metres, radians).
UR10E_DH = {
    "a": [0.0, -0.6127, -0.57155, 0.0, 0.0, 0.0],
    "d": [0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655],
    "alpha": [PI / 2, 0.0, 0.0, PI / 2, -PI / 2, 0.0],
    "lower": [-2 * PI, -2 * PI, -PI, -2 * PI, -2 * PI, -2 * PI],
    "upper": [2 * PI, 2 * PI, PI, 2 * PI, 2 * PI, 2 * PI],
}

#: The UR10e's largest horizontal distance from its base axis to the tool (m): the stretched arm
#: (|a2| + |a3| + d5 + d6) beside the shoulder offset d4; ≈ 1.431.
UR10E_REACH = math.hypot(-UR10E_DH["a"][1] - UR10E_DH["a"][2] + UR10E_DH["d"][4] + UR10E_DH["d"][5],
                         UR10E_DH["d"][3])

#: Height of the UR10e base above the floor on the AMMR (m).
AMMR_MOUNT_HEIGHT = 0.5
#: Base (ψ, x, y) limits of the AMMR: yaw a full turn, position inside the workcell's box,
#: ±2.5 m about the pack's centre at the world origin (the default planar base's).
AMMR_BASE_LIMITS = DEFAULT_BASE_LIMITS


def _planar2() -> Chain:
    return PlanarChain([0.30, 0.25], [-PI, -5 * PI / 6], [PI, 5 * PI / 6], name="planar2")


def _ur10e() -> DHChain:
    return DHChain(name="ur10e", **UR10E_DH)


def _ammr9() -> Chain:
    return MobileBaseArm(_ur10e(), mount_offset(AMMR_MOUNT_HEIGHT), *AMMR_BASE_LIMITS,
                         name="ammr9")


#: name → factory of every named robot (the single source: :data:`ROBOT_NAMES` and the tests'
#: parametrisation come from it)
ROBOTS = {"planar2": _planar2, "ur10e": _ur10e, "ammr9": _ammr9}
ROBOT_NAMES = tuple(ROBOTS)


def robot(name: str) -> Chain:
    """A named robot: ``"planar2"``, ``"ur10e"`` or ``"ammr9"``. Each call builds a new object."""
    return lookup("robot", ROBOTS, name)()
