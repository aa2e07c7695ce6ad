"""Where the base goes: the sampler's base for a bolt, the group of bolts served from it, the
fallback candidates, and the order in which packs are visited.

**Groups** (greedy, nearest first). The *seed* is the unvisited bolt nearest to where the robot
believes it is. Its base candidates, tried in this order, are: the sampler's answer(s) for it
(every head of a multi-head network, best first); the same answer pulled toward the bolt
(0.95 … 0.7 of its horizontal distance) or swung about it (±10°, ±20°, ±35°); then a fixed ring
of bases 0.7–1.1 m around the bolt, nearest the sampler's answer first. Each candidate is first
pushed straight out of any keep-out zone it sits within ``keep_out_margin`` of. The first
candidate that serves the seed *robustly* is taken, and the group is every unvisited bolt of the
pack that the same base serves robustly (the seed included); a bolt that already failed from
``tries`` bases skips its first ``tries`` robust candidates, so a retry uses another base.

**Robustly** means: both base rules hold with ``keep_out_margin`` to spare; some IK branch is
feasible with capsule clearance ``collision_margin``; and the bolt stays within reach if the base
lands up to ``robust_radius`` nearer to or farther from it. The UR10e's first joint turns ±2π, so
reach from a base depends only on the bolt's horizontal distance from the base (and its height),
not on the base's yaw: checking the two radial offsets covers every landing position within
``robust_radius`` as long as the reachable distances form one interval.
"""

from __future__ import annotations

import itertools
import math

import torch

from ...robots import UR10E_REACH
from .arm import COLLISION, KEEP_OUT, OK, UNREACHABLE, ArmModel
from .workcell import Workcell

__all__ = ["BasePlanner", "Plan", "order_areas", "path_length"]

_PULLS = (0.95, 0.9, 0.85, 0.8, 0.75, 0.7)
_SWINGS = (10.0, -10.0, 20.0, -20.0, 35.0, -35.0)
_RING_RADII = (0.7, 0.85, 1.0, 1.1)
_RING_BEARINGS = 24
#: the UR10e's largest horizontal reach from the base axis (m): a2 + a3 + d5 + d6, with d4 aside
MAX_REACH = UR10E_REACH
_RING_CHUNK = 12  # ring candidates checked per batch, nearest the sampler's answer first


class Plan:
    """One base decision: ``base (3,)`` world (ψ, x, y) or ``None``; ``group`` the bolt indices it
    serves; ``source`` where the base came from; ``failed`` ``{bolt: cause code}`` for bolts that
    no candidate serves (dropped for good)."""

    def __init__(self, base, group, source, failed):
        self.base, self.group, self.source, self.failed = base, group, source, failed


class BasePlanner:
    """Base decisions for a :class:`Workcell` from a sampler of ``ammr-dc`` (base) or ``ammr-wbc``
    (base + arm, whose arm answer then chooses the IK branch)."""

    def __init__(self, sampler, arm: ArmModel, keep_out_margin: float = 0.08,
                 collision_margin: float = 0.01, robust_radius: float = 0.06):
        self.sampler, self.arm = sampler, arm
        self.cell: Workcell = arm.cell
        self.keep_out_margin = float(keep_out_margin)
        self.collision_margin = float(collision_margin)
        self.robust_radius = float(robust_radius)
        self.heads = int(sampler.heads)

    # the sampler --------------------------------------------------------------------------------
    def network(self, pack: int, T_world_bolt: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The sampler's answers for bolts ``(n, 4, 4)`` of ``pack``: world bases ``(n, K, 3)``
        (K heads, best first) and, for a whole-body sampler, its arm joints ``(n, 6)``
        (best head), else ``None``. The bolts are handed over in the pack frame."""
        p = self.cell.packs[pack]
        local = p.local_pose(T_world_bolt)
        if self.heads > 1:
            configs, _ = self.sampler.sample_many(local, self.heads)
        else:
            configs, _ = self.sampler.sample(local)
            configs = configs[:, None]
        configs = configs.to(torch.float64).cpu()
        arm = configs[:, 0, 3:9] if configs.shape[-1] >= 9 else None
        return p.world_base(configs[..., :3]), arm

    # robust service -------------------------------------------------------------------------------
    def serve_codes(self, base: torch.Tensor, T_world_bolt: torch.Tensor, pack: int) -> torch.Tensor:
        """Cause codes ``(m, n)`` for candidate bases ``(m, 3)`` and bolts ``(n, 4, 4)``:
        ``OK`` where the base serves the bolt robustly (module doc)."""
        m, n = len(base), len(T_world_bolt)
        code = self.arm.base_code(base, pack, self.keep_out_margin)[:, None].expand(m, n).clone()
        good = code == OK
        if bool(good.any()):
            i, j = good.nonzero(as_tuple=True)
            b, T = base[i], T_world_bolt[j]
            c = self.arm.branches(b, T).stage(self.collision_margin)
            # the same base moved robust_radius toward and away from the bolt
            d = T[:, :2, 3] - b[:, 1:3]
            u = d / torch.linalg.vector_norm(d, dim=-1, keepdim=True).clamp(min=1e-9)
            shifted = torch.cat([
                torch.cat([b[:, :1], b[:, 1:3] + s * self.robust_radius * u], -1) for s in (1, -1)])
            br = self.arm.branches(shifted, T.repeat(2, 1, 1), collide=False)
            robust = (br.reaches & br.in_limits).any(-1).view(2, -1).all(0)
            c = torch.where((c == OK) & ~robust, UNREACHABLE, c)
            code[i, j] = c
        return code

    def push_out(self, base: torch.Tensor, pack: int) -> torch.Tensor:
        """Bases ``(m, 3)`` moved straight out of every keep-out zone they are within
        ``keep_out_margin`` of (away from the nearest point of that pack's footprint)."""
        base = base.clone()
        for p in self.cell.packs:
            ws = p.workstation
            local = p.local_xy(base[:, 1:3])
            c = torch.tensor(ws.pack_center, dtype=base.dtype)
            h = torch.tensor(ws.pack_size, dtype=base.dtype) / 2
            near = torch.maximum(torch.minimum(local, c + h), c - h)
            away = local - near
            dist = torch.linalg.vector_norm(away, dim=-1, keepdim=True)
            need = (ws.keep_out_margin + self.keep_out_margin + 1e-6 - dist).clamp(min=0)
            move = (dist > 1e-9) & (need > 0)
            local = torch.where(move, local + away / dist.clamp(min=1e-9) * need, local)
            base[:, 1:3] = p.world_xy(local)
        return base

    def candidates(self, net_bases: torch.Tensor, T_bolt: torch.Tensor
                   ) -> list[tuple[str, torch.Tensor]]:
        """Candidate bases for one bolt ``(4, 4)`` from the sampler's ``(K, 3)``, in stages (module
        doc): ``[(source, bases (m, 3)), ...]``."""
        bxy = T_bolt[:2, 3]
        ref = net_bases[0]
        rel = ref[1:3] - bxy
        rho, bearing = float(torch.linalg.vector_norm(rel)), math.atan2(float(rel[1]), float(rel[0]))
        near = [(rho * f, bearing) for f in _PULLS] + [(rho, bearing + math.radians(a)) for a in _SWINGS]
        ring = [(r, 2 * math.pi * k / _RING_BEARINGS) for r in _RING_RADII for k in range(_RING_BEARINGS)]

        def bases(polar, yaw=None):
            out = []
            for r, a in polar:
                xy = bxy + r * torch.tensor([math.cos(a), math.sin(a)], dtype=bxy.dtype)
                psi = float(ref[0]) if yaw is None else a + math.pi  # ring bases face the bolt
                out.append(torch.cat([torch.tensor([math.atan2(math.sin(psi), math.cos(psi))],
                                                   dtype=bxy.dtype), xy]))
            return torch.stack(out)

        ring_b = bases(ring, yaw="face")
        ring_b = ring_b[torch.linalg.vector_norm(ring_b[:, 1:3] - ref[1:3], dim=-1).argsort()]
        return ([("sampler", net_bases), ("sampler-nearby", bases(near))]
                + [("ring", chunk) for chunk in ring_b.split(_RING_CHUNK)])

    def coverage(self, pack: int, T_world_bolt: torch.Tensor, net_bases: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor]:
        """The sampler's (best-head) base for every bolt, pushed out of the keep-out margin,
        ``(n, 3)``, and which bolts each serves robustly, ``(n, n)`` bool (row: base of bolt i)."""
        bases = self.push_out(net_bases[:, 0], pack)
        return bases, self.serve_codes(bases, T_world_bolt, pack) == OK

    def plan(self, pack: int, T_world_bolt: torch.Tensor, todo: list[int], where_xy: torch.Tensor,
             net_bases: torch.Tensor, tries: dict[int, int], cover=None) -> Plan:
        """The next base decision on ``pack`` for the unvisited bolts ``todo`` (indices into
        ``T_world_bolt (n, 4, 4)``), the robot believing it is at ``where_xy (2,)``.

        With ``cover`` (from :meth:`coverage`) the sampler's base serving the most fresh bolts
        (never tried) is taken first, the nearest on ties; otherwise, and for bolts that no such
        base serves, the nearest-seed rule of the module doc."""
        failed: dict[int, int] = {}
        left = list(todo)
        fresh = [b for b in left if tries.get(b, 0) == 0]
        if cover is not None and fresh:
            bases, serves = cover
            counts = serves[:, fresh].sum(1).double()
            if float(counts.max()) > 0:
                dist = torch.linalg.vector_norm(bases[:, 1:3] - where_xy, dim=-1)
                i = int(torch.where(counts == counts.max(), -dist, -float("inf")).argmax())
                plan = self._group(Plan(bases[i], [], "sampler", failed), T_world_bolt, left, pack)
                # the fresh bolts the coverage counted are served even where re-checking them in
                # another batch shape lands a hair across a tolerance (float rounding differs)
                covered = {b for b in fresh if bool(serves[i, b])}
                plan.group = [b for b in left if b in covered or (b in plan.group and b not in fresh)]
                return plan
        while left:
            d = torch.linalg.vector_norm(T_world_bolt[left, :2, 3] - where_xy, dim=-1)
            seed = left[int(d.argmin())]
            skip, worst, chosen = tries.get(seed, 0), KEEP_OUT, None
            for source, cand in self.candidates(net_bases[seed], T_world_bolt[seed]):
                cand = self.push_out(cand, pack)
                code = self.serve_codes(cand, T_world_bolt[seed:seed + 1], pack)[:, 0]
                worst = max(worst, int(code.max()) if len(code) else worst)
                good = (code == OK).nonzero().flatten().tolist()
                if len(good) > skip:
                    chosen = (source, cand[good[skip]])
                    break
                skip -= len(good)
            if chosen is None:
                failed[seed] = self._diagnose(min(worst, COLLISION), T_world_bolt[seed], pack)
                left.remove(seed)
                continue
            plan = self._group(Plan(chosen[1], [], chosen[0], failed), T_world_bolt, left, pack)
            if seed not in plan.group:  # serve_codes is deterministic: cannot happen
                plan.group.append(seed)
            return plan
        return Plan(None, [], None, failed)

    def _diagnose(self, worst: int, T_bolt: torch.Tensor, pack: int) -> int:
        """The cause for a bolt no candidate serves: ``worst`` (the furthest rule any candidate
        passed), except that when every candidate broke a base rule but the nearest allowed base
        position is beyond the arm's reach anyway, the bolt is ``unreachable``."""
        if worst != KEEP_OUT:
            return worst
        xy = T_bolt[None, :2, 3]
        keep, cell = self.cell.base_clearances(xy, pack)
        if float(-keep[0]) > MAX_REACH or float(-cell[0]) > MAX_REACH:
            return UNREACHABLE
        return worst

    def _group(self, plan: Plan, T_world_bolt, left, pack) -> Plan:
        codes = self.serve_codes(plan.base[None], T_world_bolt[left], pack)[0]
        plan.group = [b for b, c in zip(left, codes.tolist(), strict=True) if c == OK]
        return plan


def path_length(start: torch.Tensor, points: torch.Tensor, order) -> float:
    """Length (m) of the open path ``start (2,)`` → ``points[order[0]]`` → … (``points (n, 2)``)."""
    pts = torch.cat([start[None], points[list(order)]])
    return float(torch.linalg.vector_norm(pts[1:] - pts[:-1], dim=-1).sum())


def order_areas(start: torch.Tensor, points: torch.Tensor, exact_up_to: int = 7) -> list[int]:
    """A short visiting order of ``points (n, 2)`` (pack centres) from ``start (2,)`` (open path,
    no return): exact by enumeration for ``n <= exact_up_to``, else nearest neighbour improved by
    2-opt. Never longer than the given order ``0, 1, …, n − 1``."""
    n = len(points)
    if n <= 1:
        return list(range(n))
    if n <= exact_up_to:
        return list(min(itertools.permutations(range(n)),
                        key=lambda o: path_length(start, points, o)))
    order, left, here = [], set(range(n)), start
    while left:
        k = min(left, key=lambda i: float(torch.linalg.vector_norm(points[i] - here)))
        order.append(k)
        left.remove(k)
        here = points[k]
    best = path_length(start, points, order)
    improved = True
    while improved:
        improved = False
        for i in range(n - 1):
            for j in range(i + 1, n):
                cand = order[:i] + order[i:j + 1][::-1] + order[j + 1:]
                length = path_length(start, points, cand)
                if length < best - 1e-12:
                    order, best, improved = cand, length, True
    given = list(range(n))
    return order if best <= path_length(start, points, given) else given
