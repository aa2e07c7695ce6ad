"""Scenario ``panda-shelf``: the Franka Panda reaching into the cells of a shelf, collision-free.

The shelf (:func:`shelf_scene`) stands in front of the robot: 3 columns × 2 rows of cells,
each :data:`CELL` wide and high and :data:`DEPTH` deep, boards :data:`BOARD` thick, its front
:data:`FRONT` metres from the robot's base along +x, all as boxes of a
:class:`~robkinet.collision.Scene`. A target is a hand pose (``panda_hand``) whose origin lies
inside a cell, at least :data:`CLEARANCE` from every board, and whose approach axis (the hand's
z) points into the cell: within :data:`APPROACH_CONE` of +x. Targets are FK of configurations
drawn uniformly within the joint limits and kept when they meet that and pass the exact
collision check (self and shelf), so every target has a collision-free answer. Success:
1 mm, 1°, joint limits and no collision (:class:`~robkinet.scenarios.ReachScenario`'s check).
"""

from __future__ import annotations

import math

import torch

from ..collision import Obstacle, Scene
from ..kinematics.urdf import robot_from_urdf
from .reach import ReachScenario

__all__ = ["PandaShelf", "shelf_scene", "PANDA_URDF"]

#: the Panda of example-robot-data and its end link
PANDA_URDF = ("example-robot-data:panda_description/urdf/panda.urdf", "panda_hand")
#: the shelf's front face, metres from the base along +x (at least 0.3 m, as specified)
FRONT = 0.40
#: inner size of a cell (width along y and height along z) and its depth along x (m)
CELL, DEPTH = 0.30, 0.30
#: board thickness (m)
BOARD = 0.02
#: height of the bottom board's top face above the base (m)
BOTTOM = 0.15
#: columns along y and rows along z
COLUMNS, ROWS = 3, 2
#: a target's hand origin keeps this far from every board (m)
CLEARANCE = 0.04
#: largest angle between the hand's approach axis and +x (radians)
APPROACH_CONE = math.radians(45.0)
#: configurations drawn per batch while collecting targets
_DRAW = 16_384
#: uniform draws find this many targets before random walks from them take over
_SEEDS = 32
#: standard deviation of a random walk's step (radians per joint)
_WALK = 0.2


def _box(size, centre) -> Obstacle:
    T = torch.eye(4, dtype=torch.float64)
    T[:3, 3] = torch.tensor(centre, dtype=torch.float64)
    return Obstacle.box(size, T.tolist())


def shelf_scene() -> Scene:
    """The shelf's boards as boxes in the robot's base frame: ``ROWS + 1`` horizontal boards,
    ``COLUMNS + 1`` vertical ones and a back wall."""
    width = COLUMNS * CELL + (COLUMNS + 1) * BOARD
    height = ROWS * CELL + (ROWS + 1) * BOARD
    x = FRONT + DEPTH / 2
    y0 = -width / 2
    boards = []
    for r in range(ROWS + 1):  # horizontal boards: their top faces at BOTTOM + r (CELL + BOARD)
        z = BOTTOM + r * (CELL + BOARD) - BOARD / 2
        boards.append(_box([DEPTH, width, BOARD], [x, 0.0, z]))
    for c in range(COLUMNS + 1):  # vertical boards between the columns
        y = y0 + BOARD / 2 + c * (CELL + BOARD)
        boards.append(_box([DEPTH, BOARD, height], [x, y, BOTTOM - BOARD + height / 2]))
    boards.append(_box([BOARD, width, height], [FRONT + DEPTH + BOARD / 2, 0.0,
                                               BOTTOM - BOARD + height / 2]))
    return Scene(boards)


def in_a_cell(p: torch.Tensor) -> torch.Tensor:
    """``p (..., 3)`` → ``(...)`` bool: inside a cell, :data:`CLEARANCE` from every board."""
    width = COLUMNS * CELL + (COLUMNS + 1) * BOARD
    inside_x = (p[..., 0] >= FRONT + CLEARANCE) & (p[..., 0] <= FRONT + DEPTH - CLEARANCE)
    u = p[..., 1] + width / 2 - BOARD  # along y from the first cell's left face
    v = p[..., 2] - BOTTOM  # along z from the bottom board's top face
    ok = inside_x
    for coord, count in ((u, COLUMNS), (v, ROWS)):
        cell = torch.floor(coord / (CELL + BOARD))
        within = coord - cell * (CELL + BOARD)  # from the cell's lower face
        ok = ok & (cell >= 0) & (cell < count) & (within >= CLEARANCE) & (within <= CELL - CLEARANCE)
    return ok


class PandaShelf(ReachScenario):
    """The Panda reaching into the shelf's cells with its hand pointing in (module docstring)."""

    def __init__(self):
        super().__init__(robot_from_urdf(*PANDA_URDF), name="panda-shelf", scene=shelf_scene())

    def _sample_labelled(self, n, generator):
        """Configurations whose hand pose is a shelf target and that pass the exact collision
        check: first uniform ones within the joint limits (about 1 in 2,000 qualifies) until
        :data:`_SEEDS` are found, then random walks from those found so far (each a found one
        plus Gaussian noise of :data:`_WALK` rad per joint, clamped into the limits), kept on
        the same test, until ``n`` are — so the targets spread over the cells' reachable,
        collision-free part without drawing tens of millions of configurations."""
        found = torch.empty(0, self.out_dim, dtype=torch.float64)
        while len(found) < n:
            if len(found) < _SEEDS:
                u = torch.rand(_DRAW, self.out_dim, generator=generator, dtype=torch.float64)
                q = self.lower + (self.upper - self.lower) * u
            else:
                pick = torch.randint(len(found), (_DRAW,), generator=generator)
                step = _WALK * torch.randn(_DRAW, self.out_dim, generator=generator,
                                           dtype=torch.float64)
                q = torch.minimum(torch.maximum(found[pick] + step, self.lower), self.upper)
            found = torch.cat([found, self._targets_among(q)])
        q = found[:n]
        with torch.no_grad():
            return self.robot.forward_unchecked(q), q

    def _targets_among(self, q: torch.Tensor) -> torch.Tensor:
        """The rows of ``q (m, 7)`` whose hand pose is a shelf target, collision-free."""
        with torch.no_grad():
            T = self.robot.forward_unchecked(q)
        q = q[in_a_cell(T[:, :3, 3]) & (T[:, 0, 2] >= math.cos(APPROACH_CONE))]
        return q[self.collision.check(q, distances=False).collision_free]
