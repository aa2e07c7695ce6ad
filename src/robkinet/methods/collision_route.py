"""The fast path of ``sample()`` for a scenario with an exact collision checker.

:mod:`~robkinet.methods.lean`'s kernels answer the pose and the limits; the collision check is
coal's, in C++ (:meth:`~robkinet.collision.CollisionChecker.collision_free_unchecked`: a
broad phase, then the narrow phase of the pairs it keeps, the whole batch in one call). A
target's candidates come in the kernels' order (:func:`~robkinet.kinematics.kernels.answer_batch`:
the heads ranked best first and refined, then the random restarts); the kernels stop at the
first that reaches the pose, the route checks it for collisions and, where it collides,
keeps that refinement (:class:`_Hits`) and resumes the kernels after it. In the order of
:meth:`Sampler.sample <robkinet.methods.Sampler.sample>`:

1. the best head, refined (kept as proposed where it passes and its refinement does not);
2. the other heads, refined, best first;
3. with a sphere model of a 7-joint arm (:func:`robkinet.refine.walks_self_motion`): the
   heads' refinements that reached the pose and collide, best first, each walked along the
   arm's self-motion (:func:`robkinet.collision.selfmotion.walk`, in its numba kernel), refined
   and checked;
4. the random restarts, refined;
5. likewise the walks of the restarts' refinements that reached the pose, in their order;
6. for a target every candidate missed: the refinements of its heads that reached the pose
   (and collide) refined again collision-aware, every such head of every such target in one
   call, the best-ranked head's that passes kept (:func:`robkinet.refine.refine_clear_first`,
   in torch: it needs coal's distances and their gradients).

The collision test of a candidate is the exact one, made cheaper two ways that change no answer:
where the scenario has a sphere model of the outputs' robot, a row whose spheres keep every pair
clear is free without coal (the spheres contain the geometry), and one where a sphere's inner
ball overlaps an obstacle collides without coal (the ball lies inside the link's solid;
:func:`~robkinet.collision.selfmotion.verdicts`); and a stage with few pending (target,
candidate) pairs (:data:`AT_ONCE`: a batch of one) refines and tests them all in one call
instead of one pass a candidate.

Each target keeps its first candidate in that order that passes the whole check. The answers
and ``ok`` are the ordinary path's (``tests/test_collision_route.py``), except for a target
nothing answers: its answer is the best head's refinement, or (where that misses the pose and
the head as proposed reaches it but collides) the head as proposed.

On the 1,000 held-out panda-shelf targets (scratch, 1 thread, before the refinement's step cap
of 2026-12-24, which changes which refinements reach the pose): the best head's refinement
collides for 208 of them, 29 after the other heads, the head walks answer 24 of those, the
restarts the other 5; none reaches step 6 (245, 89, 68 and 21 with the network shipped before
2026-12-24, trained with the collision cost at its answers rather than after a Newton step).
"""

from __future__ import annotations

import weakref

import numpy as np
import torch

from .. import refine as refinement
from ..collision import selfmotion
from ..collision.spheres import SphereModel
from ..scenarios import Scenario
from . import lean

__all__ = ["CollisionRoute", "route"]

_routes: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
#: a stage whose pending (target, candidate) pairs are at most this many refines and tests them
#: all in one call (a batch of one: its other heads at once) instead of one pass a candidate
AT_ONCE = 32


def route(plan: lean.Plan) -> CollisionRoute:
    """The collision route of ``plan`` (made once per plan)."""
    r = _routes.get(plan)
    if r is None:
        r = _routes[plan] = CollisionRoute(plan)
    return r


class CollisionRoute:
    """``sample()`` of a plan's sampler whose scenario has an exact collision checker
    (:attr:`~robkinet.scenarios.Scenario.collision`); the same calls as :class:`lean.Plan`."""

    def __init__(self, plan: lean.Plan):
        self.plan, self.scenario = plan, plan.scenario
        # the outputs are the robot's configuration (else the scenario completes it in torch)
        self.whole = type(self.scenario).full_configuration is Scenario.full_configuration
        self.clear = refinement.collision_aware(self.scenario)
        self.walk = self.whole and refinement.walks_self_motion(self.scenario)
        # a sphere model of the outputs' robot and the checker's scene: rows it decides need no
        # exact test
        model = getattr(self.scenario, "spheres", None)
        scene = getattr(self.scenario.collision, "scene", None)
        self.spheres = model if (self.whole and isinstance(model, SphereModel)
                                 and model.robot is self.scenario.robot
                                 and self.scenario.out_dim == model.robot.dof
                                 and scene is not None
                                 and model.scene.to_dict() == scene.to_dict()) else None
        if self.walk:  # load the walk's kernel now (~0.6 s), not in the first call that walks
            selfmotion.walk_compiled(self.scenario.spheres, np.zeros((1, 7)), np.eye(4)[None])

    def sample(self, targets, refine: bool = False):
        """:meth:`lean.Plan.sample` with the collision check: one CPU target ``(1, 4, 4)``, or
        ``None`` (take the ordinary path). Its first pass is one kernel call
        (:meth:`lean.Plan.one`)."""
        one = self.plan.one(targets, refine)
        if one is None:
            return None
        a, Q, reach, which, C, orders = one
        npdt = a.dtype.type
        Q, ok = self._resume(C, a[None].astype(np.float64), npdt, refine, Q.astype(np.float64),
                             reach, which, orders)
        return torch.from_numpy(Q.astype(npdt)), torch.from_numpy(ok)

    def sample_batch(self, targets: torch.Tensor, refine: bool = False):
        """:meth:`lean.Plan.sample_batch` with the collision check: the proposal
        (:meth:`lean.Plan.propose_batch`), then :meth:`answer`."""
        npdt = lean.answers_dtype(targets)
        C = np.ascontiguousarray(self.plan.propose_batch(targets).numpy(), dtype=np.float64)
        T = np.ascontiguousarray(targets.detach().numpy(), dtype=np.float64)
        Q, ok = self.answer(C, T, npdt, refine)
        return torch.from_numpy(Q.astype(npdt)), torch.from_numpy(ok)

    def free(self, Q: np.ndarray, T: np.ndarray) -> np.ndarray:
        """``(n,)`` bool: the exact collision test of answers ``Q (n, out_dim)`` to ``T``. With a
        sphere model, the rows it decides (:func:`~robkinet.collision.selfmotion.verdicts`: its
        spheres contain the geometry, their inner balls lie inside it) need no coal; coal tests
        the others."""
        if not len(Q):
            return np.zeros(0, dtype=bool)
        if not self.whole:
            Q = self.scenario.full_configuration(torch.from_numpy(Q), torch.from_numpy(T)).numpy()
        if self.spheres is None:
            return self.scenario.collision.collision_free_unchecked(Q)
        verdict = selfmotion.verdicts(self.spheres, Q)
        free = verdict > 0
        rest = np.nonzero(verdict == 0)[0]
        if len(rest):
            free[rest] = self.scenario.collision.collision_free_unchecked(Q[rest])
        return free

    def _span(self, n: int, begin, end: int) -> np.ndarray:
        """``(n, 2)`` int64 candidate spans ``[begin, end)`` (``begin``: one for all, or per
        row)."""
        span = np.empty((n, 2), dtype=np.int64)
        span[:, 0], span[:, 1] = begin, end
        return span

    def answer(self, C: np.ndarray, T: np.ndarray, npdt, refine: bool
               ) -> tuple[np.ndarray, np.ndarray]:
        """``(Q (n, out_dim) float64, ok (n,))`` for every head's answers ``C (n, heads,
        out_dim)`` and targets ``T (n, 4, 4)`` (as :meth:`lean.Plan.answer` takes them), every
        answer called ok also collision-free."""
        orders = np.full(C.shape[:2], -1, dtype=np.int64)  # the heads' ranking, made once
        Q, reach, which = self.plan.answer(C, T, npdt, refine, None, orders)
        return self._resume(C, T, npdt, refine, Q, reach, which, orders)

    def _resume(self, C, T, npdt, refine: bool, Q, reach, which, orders
                ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`answer` from the kernels' first pass over every candidate (``Q``, ``reach``,
        ``which``: each target's first candidate that reaches the pose; ``orders``: the heads'
        ranking): the collision test, then the later stages for targets whose candidate
        collides."""
        plan = self.plan
        ok = reach.copy()
        ok[reach] = self.free(Q[reach], T[reach])
        if not refine or ok.all():
            return Q, ok
        # every candidate's refinement that reached the pose and collides, as the stages meet
        # them (candidate k of target i at hits[i, k]): the later stages start from these
        hits = _Hits(len(C), plan.candidates, C.shape[2])
        hit = np.nonzero(reach & ~ok)[0]
        # each target's next candidate: after the one that collides (a target none reached has
        # none left)
        begin = np.full(len(C), plan.candidates, dtype=np.int64)
        begin[hit] = which[hit] + 1
        later = hit[which[hit] > 0]
        hits.add(later, which[later], Q[later])
        # where the best head's refinement reached the pose but collides, the head as proposed
        # is kept if it passes (as refine_answers keeps an original that passes)
        best = hit[which[hit] == 0]
        if len(best):
            # the best head as proposed (the first pass's ranking), and whether it passes the
            # check without collisions: that head alone, not all of them ranked again
            head = C[best, orders[best, 0]][:, None]
            B, raw_ok, _ = plan.answer(head, T[best], npdt, False, self._span(len(best), 0, 1))
            refined = ~(Q[best] == B).all(1)  # (not the head as proposed, kept by the kernel)
            best, B, raw_ok = best[refined], B[refined], raw_ok[refined]
            hits.add(best, np.zeros(len(best), dtype=np.int64), Q[best])
            keep = np.nonzero(raw_ok)[0]
            keep = keep[self.free(B[keep], T[best[keep]])]
            Q[best[keep]], ok[best[keep]] = B[keep], True
        self._first_free(C, T, npdt, Q, ok, begin, plan.heads, hits, orders)
        if self.walk:
            self._walk_first(hits, 0, plan.heads, T, npdt, Q, ok)
        self._first_free(C, T, npdt, Q, ok, np.maximum(begin, plan.heads), plan.candidates, hits,
                         orders)
        if self.walk:
            self._walk_first(hits, plan.heads, plan.candidates, T, npdt, Q, ok)
        if self.clear:
            self._clear(hits, T, npdt, Q, ok)
        # a target nothing answers keeps the best head's refinement (the first pass's answer
        # where the best head was its first candidate to reach the pose)
        later = later[~ok[later]]
        if len(later):
            Q[later] = plan.answer(C[later], T[later], npdt, True, self._span(len(later), 0, 1),
                                   orders[later])[0]
        return Q, ok

    def _walk_first(self, hits: _Hits, begin: int, end: int, T, npdt, Q, ok) -> None:
        """In place: for each target not ``ok``, its candidates ``[begin, end)`` that reached the
        pose and collide (``hits``), in order, each walked along the arm's self-motion
        (:func:`robkinet.collision.selfmotion.walk`, in its kernel), refined (pose alone) and
        checked, until one passes (``Sampler._walk_first``'s rule)."""
        pending = hits.reach[:, begin:end] & ~ok[:, None]
        if not pending.any():
            return
        lo, hi = self.plan.inward[npdt]  # the limits as inside_limits clamps into them
        for j in begin + np.nonzero(pending.any(0))[0]:
            rows = np.nonzero(~ok & hits.reach[:, j])[0]
            if not len(rows):
                continue
            Tj = T[rows]
            w = selfmotion.walk_compiled(self.scenario.spheres, hits.q[rows, j], Tj)
            cand = np.minimum(np.maximum(w.astype(npdt), lo), hi).astype(np.float64)
            got, passed, _ = self.plan.answer(cand[:, None], Tj, npdt, True,
                                              self._span(len(rows), 0, 1))
            passed[passed] = self.free(got[passed], Tj[passed])
            Q[rows[passed]], ok[rows[passed]] = got[passed], True

    def _clear(self, hits: _Hits, T, npdt, Q, ok) -> None:
        """In place: for each target not ``ok``, the refinements of its heads that reach the pose
        (and collide) refined again collision-aware, all in one call, the best-ranked head's
        that passes kept (:func:`robkinet.refine.refine_clear_first`, as
        ``Sampler._refine_clear``)."""
        rows = np.nonzero(~ok)[0]
        if not len(rows):
            return
        h = self.plan.heads
        dt = torch.float32 if npdt is np.float32 else torch.float64
        got, second = refinement.refine_clear_first(
            self.scenario, torch.from_numpy(hits.q[rows, :h]).to(dt), torch.from_numpy(T[rows]),
            torch.from_numpy(hits.reach[rows, :h]))
        done = rows[got.numpy()]
        Q[done], ok[done] = second.double().numpy(), True

    def _first_free(self, C, T, npdt, Q, ok, begin: np.ndarray, end: int, hits: _Hits,
                    orders: np.ndarray) -> None:
        """In place: each target ``i`` not ``ok`` gets its first candidate of ``[begin[i], end)``
        that passes the check and is collision-free, where there is one; those that reach the
        pose and collide go into ``hits``. ``orders``: the heads' ranking of every target (the
        first pass's)."""
        rows = np.nonzero(~ok & (begin < end))[0]
        if 0 < int((end - begin[rows]).sum()) <= AT_ONCE:
            self._all_at_once(C, T, npdt, Q, ok, rows, begin[rows], end, hits, orders)
            return
        span = self._span(len(rows), begin[rows], end)
        while len(rows):
            q, reach, which = self.plan.answer(C[rows], T[rows], npdt, True, span, orders[rows])
            free = np.zeros(len(rows), dtype=bool)
            free[reach] = self.free(q[reach], T[rows[reach]])
            Q[rows[free]], ok[rows[free]] = q[free], True
            again = reach & ~free  # resume after the colliding candidate, if one is left
            hits.add(rows[again], which[again], q[again])
            again &= which + 1 < end
            rows, span = rows[again], span[again]
            span[:, 0] = which[again] + 1

    def _all_at_once(self, C, T, npdt, Q, ok, rows, begin: np.ndarray, end: int, hits: _Hits,
                     orders: np.ndarray) -> None:
        """:meth:`_first_free` for targets ``rows`` (their first candidates ``begin``) with
        every candidate refined in one call and tested in one: the same answers and ``hits``
        (the candidates after a target's first free one are dropped), in one pass instead of one
        a candidate."""
        k = np.arange(int(begin.min()), end)
        width = len(k)
        r, kk = np.repeat(rows, width), np.tile(k, len(rows))
        todo = kk >= np.repeat(begin, width)  # (a target's candidates before begin: tried)
        reach, free = np.zeros(len(r), dtype=bool), np.zeros(len(r), dtype=bool)
        q = np.empty((len(r), Q.shape[1]))
        at = np.nonzero(todo)[0]
        q[at], reach[at], _ = self.plan.answer(C[r[at]], T[r[at]], npdt, True,
                                               np.stack([kk[at], kk[at] + 1], 1), orders[r[at]])
        free[reach] = self.free(q[reach], T[r[reach]])
        good = (reach & free).reshape(len(rows), width)
        won = good.any(1)
        first = np.where(won, good.argmax(1), width)
        tried = (np.arange(width)[None, :] < first[:, None]).reshape(-1)
        hit = reach & ~free & tried
        hits.add(r[hit], kk[hit], q[hit])
        at = np.nonzero(won)[0] * width + first[won]
        Q[rows[won]], ok[rows[won]] = q[at], True


class _Hits:
    """The candidates' refinements that reached the pose and collide: ``q (n, candidates,
    out_dim)``, valid where ``reach (n, candidates)``."""

    def __init__(self, n: int, candidates: int, d: int):
        self.q = np.empty((n, candidates, d))
        self.reach = np.zeros((n, candidates), dtype=bool)

    def add(self, rows: np.ndarray, which: np.ndarray, q: np.ndarray) -> None:
        self.q[rows, which], self.reach[rows, which] = q, True
