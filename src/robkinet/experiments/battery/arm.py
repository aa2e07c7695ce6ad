"""The arm at a bolt: every closed-form IK branch from a base, which of them is feasible, and the
judge that decides whether a bolt was really reached.

A branch is *feasible* when (in this order of the causes reported when none is):

1. ``unreachable`` — its FK lands within 1 mm and 1° of the bolt (the clamped IK of
   :func:`~robkinet.kinematics.ur_ik.ur_ik_clamped`, as :meth:`AmmrDC.best_branch` uses);
2. ``limits`` — its joints are inside the UR10e's limits;
3. ``collision`` — :class:`~robkinet.collision.AmmrChecker` finds no contact of the arm or the
   mobile base with any pack of the workcell (the one worked on and its neighbours), nor of the
   arm with itself or with the base (its link capsules from a published UR10e model, the base and
   the packs as boxes; exact distances with coal). Planned poses keep a margin of every pair
   except the tool end's against the packs: the flange cylinder and the wrist-3 housing end at
   the bolt by design (both ~0.5 mm past the flange), and the pack's box ends ``clearance``
   below the lid.

``keep-out`` (the base inside a pack's keep-out zone *or* farther than the workcell radius from
the pack it works on) and ``tolerance`` (an executed configuration that misses the bolt, e.g.
because it was solved from a mislocalised base) complete the list of causes.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import torch

from ...collision import AmmrChecker
from ...collision.ur10e import PRIMITIVES
from ...kinematics import invert, pose_error
from ...kinematics.ur_ik import ur_ik_clamped
from ...robots import robot
from .workcell import Workcell

__all__ = ["CAUSES", "CONTACT_KINDS", "Branches", "ArmModel"]

#: failure causes (index 0 is success); codes are indices into this tuple
CAUSES = ("ok", "keep-out", "unreachable", "limits", "collision", "tolerance")
OK, KEEP_OUT, UNREACHABLE, LIMITS, COLLISION, TOLERANCE = range(len(CAUSES))
#: what a contact is between: an arm link and a pack, the mobile base and a pack, two arm links,
#: an arm link and the mobile base
CONTACT_KINDS = ("arm-pack", "base-pack", "arm-self", "arm-base")
#: a geometry whose surface reaches this near the flange's centre (m) ends at the bolt
_TOOL_REACH = 1e-3


@dataclass
class Branches:
    """All 8 IK branches for a batch of (base, bolt) pairs, shapes ``(..., 8)`` (``q (..., 8, 6)``)."""

    q: torch.Tensor
    reaches: torch.Tensor
    in_limits: torch.Tensor
    #: least signed distance (m) over every checked pair (:meth:`ArmModel.contacts_of`)
    clearance: torch.Tensor
    #: the same without the tool end against the packs (it always ends at the bolt): what the
    #: margin applies to and what ``choose`` maximises
    body_clearance: torch.Tensor

    def feasible(self, margin: float = 0.0) -> torch.Tensor:
        """``(..., 8)``: reaches, within the limits, no contact, and ``margin`` (m) kept by every
        pair but the tool end's against the packs."""
        return (self.reaches & self.in_limits & (self.clearance >= 0)
                & (self.body_clearance >= margin))

    def stage(self, margin: float = 0.0) -> torch.Tensor:
        """``(...,)`` cause codes: ``OK`` when some branch is :meth:`feasible` with ``margin``,
        else the first rule that no branch passes."""
        r = self.reaches
        rl = r & self.in_limits
        rlc = self.feasible(margin)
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
        feasible = self.feasible(margin)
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
    """The AMMR's UR10e in a :class:`Workcell`: IK branches, contacts by
    :class:`~robkinet.collision.AmmrChecker`, the judge.

    :attr:`contacts` counts, over the model's life, the IK branches whose contacts were checked
    while planning (``"checked"``), those of them found in contact (``"planned:KIND"``) and the
    executed poses judged in contact (``"executed:KIND"``), ``KIND`` one of
    :data:`CONTACT_KINDS` (that of the deepest pair)."""

    def __init__(self, cell: Workcell, clearance: float = 0.01,
                 position_tolerance: float = 1e-3, rotation_tolerance: float = math.radians(1.0)):
        self.robot = robot("ammr9")
        self.arm = self.robot.arm
        self.cell = cell
        #: the packs' collision boxes end this far below their lids (m)
        self.box_clearance = float(clearance)
        #: pack ``k`` is the scene's obstacle ``k``
        self.checker = AmmrChecker(cell.scene(clearance))
        tool = self._tool_geometries()
        pairs = self.checker.pair_index
        #: the pairs of a tool-end geometry with a pack: no margin asked of them
        self._tool = torch.tensor([k is not None and a in tool for a, _, k in pairs])
        #: each pair's kind, an index into CONTACT_KINDS (geometry 0 is the mobile base)
        self._kind = torch.tensor([2 * (k is None) + (a == 0) for a, _, k in pairs])
        self._centres = torch.stack([p.center_xy for p in cell.packs])
        #: a pack farther than this from the base (centre to centre) cannot be touched: half its
        #: diagonal + a bound on any primitive's horizontal distance from the base axis
        self._reach = (torch.tensor([math.hypot(*p.workstation.pack_size) / 2 for p in cell.packs],
                                    dtype=torch.float64) + self.checker.reach)
        self.position_tolerance, self.rotation_tolerance = position_tolerance, rotation_tolerance
        self.contacts: Counter = Counter()

    def _tool_geometries(self) -> set[int]:
        """The checker's geometries at the tool's end: those whose surface reaches within
        :data:`_TOOL_REACH` of the flange's centre (the flange cylinder and the wrist-3 housing
        poke ~0.5 mm past it), measured at the DH zero: the last joint turns about the tool axis,
        through the flange's centre, so for the last two links any configuration shows the same."""
        q = torch.zeros(1, 9, dtype=torch.float64)
        flange = self.checker.flange_pose(q)[0, :3, 3]
        out = set()
        for g, (a, b, radius, _) in enumerate(self.primitives(q[0, :3], q[0, 3:]), start=1):
            axis = b - a
            t = float(((flange - a) @ axis / (axis @ axis)).clamp(0, 1))
            if float(torch.linalg.vector_norm(flange - (a + t * axis))) - radius <= _TOOL_REACH:
                out.add(g)
        return out

    def contacts_of(self, base: torch.Tensor, q: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """For bases ``(m, 3)`` and arm joints ``(m, 6)``: ``(clearance, body_clearance, kind)``,
        each ``(m,)``: the least signed distance (m) over every pair of the checker (packs out of
        reach of every base of the batch skipped), the same without the tool end against the
        packs, and the closest pair's kind (index into :data:`CONTACT_KINDS`)."""
        xy = base[:, 1:3]
        near = (torch.cdist(xy, self._centres.to(xy)) <= self._reach).any(0).nonzero().flatten()
        d = self.checker.check(torch.cat([base, q], -1), all_pairs=True,
                               obstacles=near.tolist()).distances.nan_to_num(nan=math.inf)
        clear, closest = d.min(-1)
        body = d[:, ~self._tool].amin(-1)
        return clear, body, self._kind[closest]

    def _count(self, stage: str, clearance: torch.Tensor, kind: torch.Tensor) -> None:
        for k in kind[clearance < 0].tolist():
            self.contacts[f"{stage}:{CONTACT_KINDS[k]}"] += 1

    def branches(self, base: torch.Tensor, T_world_bolt: torch.Tensor,
                 collide: bool = True) -> Branches:
        """Branches for bases ``(..., 3)`` and bolts ``(..., 4, 4)`` (broadcast). Contacts are
        checked only for branches that reach within the limits (clearances ``-inf`` elsewhere,
        and ``+inf`` everywhere when ``collide`` is off)."""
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
            clear[todo], body[todo], kind = self.contacts_of(b[todo], Q[todo])
            self.contacts["checked"] += int(todo.sum())
            self._count("planned", clear[todo], kind)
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
        ``(3,)`` at bolt ``T_world_bolt (4, 4)``: keep-out, limits, collision (any contact, no
        margin), then tolerance."""
        if int(self.base_code(true_base, pack)) != OK:
            return KEEP_OUT
        lo, hi = self.arm.limits_like(q)
        if not bool(((q >= lo) & (q <= hi)).all()):
            return LIMITS
        clear, _, kind = self.contacts_of(true_base[None], q[None])
        if float(clear[0]) < 0:
            self._count("executed", clear, kind)
            return COLLISION
        T_tool = self.robot.forward(torch.cat([true_base, q]))
        pos, rot = pose_error(T_tool, T_world_bolt)
        if not (float(pos) <= self.position_tolerance and float(rot) <= self.rotation_tolerance):
            return TOLERANCE
        return OK

    def primitives(self, base: torch.Tensor, q: torch.Tensor) -> list[tuple]:
        """The checker's arm primitives at base ``(3,)`` and joints ``(6,)``, for drawing:
        ``[(end0 (3,), end1 (3,), radius, kind), ...]`` in the world (``kind`` ``"capsule"`` or
        ``"cylinder"``, its axis between the two ends)."""
        W = self.checker.geometry_poses(torch.cat([base, q])[None])[0, 1:]
        out = []
        for T, (_, kind, radius, length, _, _) in zip(W, PRIMITIVES, strict=True):
            half = T[:3, 2] * length / 2
            out.append((T[:3, 3] - half, T[:3, 3] + half, radius, kind))
        return out
