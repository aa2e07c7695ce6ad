"""Walks along a redundant arm's self-motion, scored by the sphere model: a targeted way out of a
collision that keeps the pose.

A 7-joint arm reaching a 6-D pose has a one-dimensional set of configurations that reach it (its
self-motion: on the Panda, mostly the elbow's swivel). Where a configuration reaches the pose but
collides (on ``panda-shelf``: mostly the forearm, links 5 and 6, through a board), another point
of that curve is often free. :func:`walk` follows the curve from ``q0 (m, 7)`` both ways:

* a step: the unit null vector ``n`` of the geometric Jacobian ``J (6, 7)`` (``n_i = (-1)^i
  det J_{-i}``, the minors without column ``i``; its sign kept along the walk, ``n · n_prev >=
  0``, and the first step's ``+n`` one way and ``-n`` the other), ``q += STEP n`` clamped into
  the joint limits, then :data:`CORRECTIONS` minimum-norm Newton steps back onto the pose
  (``dq = -Jᵀ (J Jᵀ + DAMPING I)⁻¹ e``, ``e`` the position error and ``vee(½ (R R*ᵀ - R* Rᵀ))``,
  each clamped into the limits);
* the points in the order ``+1, -1, +2, -2, …`` (:data:`STEPS` each way), each scored by the
  sphere model's smallest signed distance (:meth:`~.spheres.SphereModel.min_distance`, self and
  scene: the spheres contain the geometry, so a score >= 0 means free by the exact check too);
* the answer is the first point that scores >= 0, else the best-scoring one (the first of equal
  scores).

It lands near the pose, not on it: the caller refines it (pose alone) and checks it exactly
(``sample(refine=True)``, :meth:`~robkinet.methods.Sampler.sample`). Of the 1,000 held-out
panda-shelf targets, 89 have every head's refinement colliding (with the network shipped before
2026-12-24; 29 with the one shipped now): the walks from those
refinements (4.7 a target) answer 68, with one exact check per head walked (2.5 a target on
average; scratch measurement). The step, the steps and the corrections were chosen on those
89: 0.2 rad × 8 steps × 2 corrections answered 66 in about twice the time; 0.5 × 3 answered
65; the corrections barely matter (the refinement after the walk lands on the pose).

A random restart's refinement (what a numerical IK does) costs about a millisecond a target
here; a walk ~80 µs a start (the kernel, 1 thread).

:func:`walk` is the torch reference; :func:`walk_compiled` runs the same arithmetic in a numba
kernel (:mod:`.selfmotion_kernels`, to rounding: ``tests/test_collision_route.py``).
"""

from __future__ import annotations

import torch

from ..kinematics.chains import newton_step
from .spheres import SphereModel

__all__ = ["walk", "walk_compiled", "applies", "kernel_arrays", "verdicts", "STEP", "STEPS",
           "CORRECTIONS", "DAMPING", "CERTAIN", "DEEP"]

#: joint-space length (rad) of a step along the self-motion
STEP = 0.4
#: steps each way
STEPS = 5
#: Newton steps back onto the pose after each step
CORRECTIONS = 1
#: damping of those steps' ``J Jᵀ`` (keeps them finite near a singularity)
DAMPING = 1e-6
#: the sphere model's clearance (m) that :func:`verdicts` takes for free by the exact check
#: (far above coal's GJK tolerance and the kinematics' rounding)
CERTAIN = 1e-6
#: how deep (m) a sphere's inner ball must overlap an obstacle for :func:`verdicts` to call the
#: row colliding by the exact check: far above coal's GJK tolerance and the kinematics'
#: rounding (coal and the sphere model take the same obstacle poses, ``Obstacle.matrix``)
DEEP = 1e-3


def applies(model) -> bool:
    """Whether :func:`walk` serves a robot with this sphere model: a 7-joint chain (a
    one-dimensional self-motion for a 6-D pose)."""
    return isinstance(model, SphereModel) and model.robot.dof == 7


def _null(J: torch.Tensor) -> torch.Tensor:
    """``J (m, 6, 7)`` → ``(m, 7)`` unit null vectors: signed 6 x 6 minors."""
    cols = torch.arange(7, device=J.device)
    minors = torch.stack([J[:, :, cols != i] for i in range(7)], 1)  # (m, 7, 6, 6)
    sign = torch.tensor([1.0, -1.0] * 3 + [1.0], dtype=J.dtype, device=J.device)
    n = torch.linalg.det(minors) * sign
    return n / n.norm(dim=1, keepdim=True).clamp(min=1e-300)


def _correct(chain, q, T, lo, hi):
    for _ in range(CORRECTIONS):
        q = torch.minimum(torch.maximum(newton_step(chain, q, T, DAMPING), lo), hi)
    return q


def walk(model: SphereModel, q0: torch.Tensor, T: torch.Tensor) -> torch.Tensor:
    """``q0 (m, 7)`` configurations that reach ``T (m, 4, 4)`` (float64) → ``(m, 7)`` float64:
    each one's point of its self-motion by the rule of the module's docstring."""
    chain = model.robot
    q0, T = q0.double(), T.double()
    lo, hi = (v.to(q0) for v in chain.joint_limits)
    m = len(q0)
    best = q0.clone()
    score = torch.full((m,), -torch.inf, dtype=q0.dtype, device=q0.device)
    done = torch.zeros(m, dtype=torch.bool, device=q0.device)
    q = [q0.clone(), q0.clone()]
    prev: list[torch.Tensor | None] = [None, None]
    for _ in range(STEPS):
        for way in (0, 1):
            _, J = chain.jacobian_unchecked(q[way])
            n = _null(J)
            if prev[way] is None:
                n = n if way == 0 else -n
            else:
                n = torch.where(((n * prev[way]).sum(1) < 0)[:, None], -n, n)
            prev[way] = n
            q[way] = _correct(chain, torch.minimum(torch.maximum(q[way] + STEP * n, lo), hi), T,
                              lo, hi)
            d = model.min_distance(q[way])
            take = ~done & (d > score)
            best[take], score[take] = q[way][take], d[take]
            done |= d >= 0
    return best


def kernel_arrays(model: SphereModel) -> tuple:
    """The arrays :func:`.selfmotion_kernels.walk_batch` takes for ``model``, float64 (int64
    indices), C-contiguous: the chain's offsets, axes, revolute flags, tail and limits, then the
    sphere model's (:meth:`~.spheres.SphereModel.kernel_arrays`)."""
    chain = model.robot
    c = chain.constants_like(torch.empty(0, dtype=torch.float64))
    lo, hi = chain.joint_limits
    arrays = (c["offsets"], c["axes"], c["revolute"], c["tail"], lo.double(), hi.double())
    return (*(t.contiguous().numpy() for t in arrays), *model.kernel_arrays())


_cache: dict = {}


def _constants(model: SphereModel) -> tuple:
    """``(kernel_arrays(model), the verdict kernel's arrays)``, made once per model: the
    latter are :func:`kernel_arrays` less the tail and the limits, then the inner radii (S,)."""
    key = id(model)
    got = _cache.get(key)
    if got is None or got[0] is not model:
        a = kernel_arrays(model)
        inner = model.inner.double().contiguous().numpy()
        got = _cache[key] = (model, (a, (*a[:3], *a[6:], inner)))
    return got[1]


def verdicts(model: SphereModel, q):
    """``q (n, dof)`` float64 numpy → ``(n,)`` int8 numpy, in the numba kernel: 1 where the
    sphere model keeps every pair (self and scene) at least :data:`CERTAIN` apart: free by the
    exact check too (the spheres contain the geometry); -1 where a sphere's inner ball
    (:attr:`~.spheres.SphereModel.inner`: inside its link's solid) overlaps an obstacle by more
    than :data:`DEEP`: colliding by the exact check too (the solids share that overlap); 0 where
    neither is certain (ask the exact check). ~3 µs a row on panda-shelf, against ~13–20 µs
    for coal's test (scratch timings, 1 thread)."""
    import numpy as np

    from . import selfmotion_kernels as k

    out = np.empty(len(q), dtype=np.int8)
    if len(q):
        k.verdict(np.ascontiguousarray(q, dtype=np.float64), *_constants(model)[1], CERTAIN, DEEP,
                  out)
    return out


def walk_compiled(model: SphereModel, q0, T):
    """:func:`walk` in the numba kernel: ``q0 (m, 7)``, ``T (m, 4, 4)`` float64 numpy arrays →
    ``(m, 7)`` float64 numpy (needs numba)."""
    import numpy as np

    from . import selfmotion_kernels as k

    out = np.empty((len(q0), 7))
    if len(q0):
        k.walk_batch(np.ascontiguousarray(q0, dtype=np.float64),
                     np.ascontiguousarray(T, dtype=np.float64), *_constants(model)[0],
                     STEP, STEPS, CORRECTIONS, DAMPING, out)
    return out
