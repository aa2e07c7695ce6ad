"""The arm at a bolt: every closed-form IK branch from a base, which of them is feasible, and the
judge that decides whether a bolt was really reached.

A branch is *feasible* when (in this order of the causes reported when none is):

1. ``unreachable`` — its FK lands within 1 mm and 1° of the bolt (the clamped IK of
   :func:`~robkinet.kinematics.ur_ik.ur_ik_clamped`, as :meth:`AmmrDC.best_branch` uses);
2. ``limits`` — its joints are inside the UR10e's limits;
3. ``collision`` — no capsule of the arm touches a pack (:mod:`.collision`).

``keep-out`` (the base inside a pack's keep-out zone *or* farther than the workcell radius from
the pack it works on) and ``tolerance`` (an executed configuration that misses the bolt, e.g.
because it was solved from a mislocalised base) complete the list of causes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ...kinematics import invert, pose_error
from ...kinematics.ur_ik import ur_ik_clamped
from ...robots import UR10E_DH, robot
from .collision import arm_clearance, arm_points
from .workcell import Workcell

__all__ = ["CAUSES", "Branches", "ArmModel"]

#: failure causes (index 0 is success); codes are indices into this tuple
CAUSES = ("ok", "keep-out", "unreachable", "limits", "collision", "tolerance")
OK, KEEP_OUT, UNREACHABLE, LIMITS, COLLISION, TOLERANCE = range(len(CAUSES))
#: a bound on any arm point's horizontal distance from the base axis (m): the links past the
#: shoulder laid end to end
_LINKS_BOUND = abs(UR10E_DH["a"][1]) + abs(UR10E_DH["a"][2]) + sum(UR10E_DH["d"][3:])


@dataclass
class Branches:
    """All 8 IK branches for a batch of (base, bolt) pairs, shapes ``(..., 8)`` (``q (..., 8, 6)``)."""

    q: torch.Tensor
    reaches: torch.Tensor
    in_limits: torch.Tensor
    #: least capsule–pack distance (m) over every capsule
    clearance: torch.Tensor
    #: the same without the tool capsule (which always ends at the bolt): what ``choose`` maximises
    body_clearance: torch.Tensor

    def stage(self, margin: float = 0.0) -> torch.Tensor:
        """``(...,)`` cause codes: ``OK`` when some branch is feasible with capsule clearance
        ``>= margin``, else the first rule that no branch passes."""
        r = self.reaches
        rl = r & self.in_limits
        rlc = rl & (self.clearance >= margin)
        code = torch.full(r.shape[:-1], OK, dtype=torch.long, device=r.device)
        code[~rlc.any(-1)] = COLLISION
        code[~rl.any(-1)] = LIMITS
        code[~r.any(-1)] = UNREACHABLE
        return code

    def choose(self, margin: float = 0.0, prefer: torch.Tensor | None = None
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(q (..., 6), code (...,))``: the feasible branch with the most clearance, or (with
        ``prefer (..., 6)``, e.g. a WBC answer) the feasible branch nearest to it in wrapped joint
        distance; where none is feasible, the most-clearance branch and the failure code."""
        feasible = self.reaches & self.in_limits & (self.clearance >= margin)
        if prefer is None:
            score = self.body_clearance
        else:
            dq = self.q - prefer.unsqueeze(-2)
            score = -torch.atan2(torch.sin(dq), torch.cos(dq)).abs().sum(-1)
        score = torch.where(feasible, score, self.clearance - 1e6)
        k = score.argmax(-1, keepdim=True)
        q = self.q.gather(-2, k.unsqueeze(-1).expand(*k.shape, 6)).squeeze(-2)
        return q, self.stage(margin)


class ArmModel:
    """The AMMR's UR10e in a :class:`Workcell`: IK branches, capsule clearance, the judge."""

    def __init__(self, cell: Workcell, radii=(0.06,) * 6, clearance: float = 0.01,
                 position_tolerance: float = 1e-3, rotation_tolerance: float = math.radians(1.0)):
        self.robot = robot("ammr9")
        self.arm = self.robot.arm
        self.cell = cell
        self.radii = tuple(float(r) for r in radii)
        #: the packs' collision boxes end this far below their lids (m)
        self.box_clearance = float(clearance)
        self.T_box_world, self.half = cell.boxes(clearance)
        self._centres = torch.stack([p.center_xy for p in cell.packs])
        #: a pack farther than this from the base (centre to centre) cannot be touched: half its
        #: diagonal + a bound on any arm point's horizontal distance from the base axis (the sum
        #: of the link lengths past the shoulder, |a2| + |a3| + d4 + d5 + d6 ≈ 1.59 m) + a radius
        self._reach = (torch.tensor([math.hypot(*p.workstation.pack_size) / 2 for p in cell.packs],
                                    dtype=torch.float64) + _LINKS_BOUND + max(self.radii))
        self.position_tolerance, self.rotation_tolerance = position_tolerance, rotation_tolerance

    def clearance_of(self, base: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        """``(..., 6)`` each capsule's least distance to a pack, for bases ``(..., 3)`` and arm
        joints ``(..., 6)`` (the last capsule is the tool's)."""
        pts = arm_points(self.arm, self.robot.mount_pose(base), q)
        # only packs the arm could touch from some base of the batch (the rest are far away)
        xy = base[..., 1:3].reshape(-1, 2)
        near = (torch.cdist(xy, self._centres.to(xy)) <= self._reach).any(0)
        if not bool(near.any()):
            return torch.full(pts.shape[:-2] + (len(self.radii),), float("inf"), dtype=pts.dtype)
        return arm_clearance(pts, self.radii, self.T_box_world[near], self.half[near])

    def branches(self, base: torch.Tensor, T_world_bolt: torch.Tensor,
                 collide: bool = True) -> Branches:
        """Branches for bases ``(..., 3)`` and bolts ``(..., 4, 4)`` (broadcast). The clearance is
        computed only for branches that reach within the limits (``-inf`` elsewhere, and
        ``+inf`` everywhere when ``collide`` is off)."""
        batch = torch.broadcast_shapes(base.shape[:-1], T_world_bolt.shape[:-2])
        base, T = base.expand(*batch, 3), T_world_bolt.expand(*batch, 4, 4)
        T_local = invert(self.robot.mount_pose(base)) @ T
        Q, _ = ur_ik_clamped(self.arm, T_local)
        pos, rot = pose_error(self.arm.forward_unchecked(Q), T_local.unsqueeze(-3))
        lo, hi = self.arm.limits_like(Q)
        reaches = (pos <= self.position_tolerance) & (rot <= self.rotation_tolerance)
        in_limits = ((Q >= lo) & (Q <= hi)).all(-1)
        todo = reaches & in_limits
        clear = torch.full_like(pos, float("inf") if not collide else float("-inf"))
        body = clear.clone()
        if collide and bool(todo.any()):
            b = base.unsqueeze(-2).expand(*Q.shape[:-1], 3)
            d = self.clearance_of(b[todo], Q[todo])
            clear[todo], body[todo] = d.amin(-1), d[..., :-1].amin(-1)
        return Branches(Q, reaches, in_limits, clear, body)

    def base_code(self, base: torch.Tensor, pack: int, margin: float = 0.0) -> torch.Tensor:
        """``(...,)`` ``OK`` or ``KEEP_OUT`` for bases ``(..., 3)`` working on ``pack``: both base
        rules hold with ``margin`` metres to spare."""
        keep, cell = self.cell.base_clearances(base[..., 1:3], pack)
        ok = (keep >= margin) & (cell >= margin)
        return torch.where(ok, OK, KEEP_OUT)

    def judge(self, true_base: torch.Tensor, q: torch.Tensor, T_world_bolt: torch.Tensor,
              pack: int) -> int:
        """The cause code of executing arm joints ``q (6,)`` from the robot's *true* base
        ``(3,)`` at bolt ``T_world_bolt (4, 4)``: keep-out, limits, collision, then tolerance."""
        if int(self.base_code(true_base, pack)) != OK:
            return KEEP_OUT
        lo, hi = self.arm.limits_like(q)
        if not bool(((q >= lo) & (q <= hi)).all()):
            return LIMITS
        if float(self.clearance_of(true_base, q).amin()) < 0:
            return COLLISION
        T_tool = self.robot.forward(torch.cat([true_base, q]))
        pos, rot = pose_error(T_tool, T_world_bolt)
        if not (float(pos) <= self.position_tolerance and float(rot) <= self.rotation_tolerance):
            return TOLERANCE
        return OK
