"""Arm–pack collision: the UR10e as capsules between its DH joint origins, each pack as a box.

Capsules: segment ``O_i → O_{i+1}`` between consecutive DH frame origins (``O_0`` the mount,
``O_6`` the flange) with radius ``r_i``. Standard DH puts the upper arm and forearm in one
plane and the shoulder's lateral offset (``d4`` = 0.174 m) in the wrist, so these capsules are a
simplified envelope of the real links (whose upper arm sits about 0.18 m to the side): good
enough to reject an arm that sweeps through the lid, not a certified collision model.

The last capsule (wrist 3 → flange) points at the bolt. It is *trimmed* by its radius at the
flange end, so its rounded cap ends exactly at the flange point: the tool may touch the bolt,
and with the pack's box ending ``clearance`` below the lid a vertical tool clears it by exactly
``clearance``.
"""

from __future__ import annotations

import math

import torch

from ...kinematics import DHChain

__all__ = ["box_sdf", "capsule_box_distance", "arm_points", "arm_clearance"]

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
_ITERATIONS = 32  # golden-section steps: the bracket shrinks to 0.618**32 ≈ 2e-7 of the segment


def box_sdf(p: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
    """Signed distance ``(...,)`` from points ``p (..., 3)`` to the axis-aligned box centred at the
    origin with half extents ``half (..., 3)``: the Euclidean distance outside, minus the distance
    to the nearest face inside. A convex function of ``p`` (the box is convex)."""
    q = p.abs() - half
    outside = q.clamp(min=0).square().sum(-1).sqrt()
    inside = q.amax(-1).clamp(max=0)
    return outside + inside


def capsule_box_distance(p0: torch.Tensor, p1: torch.Tensor, radius, half: torch.Tensor
                         ) -> torch.Tensor:
    """Signed distance ``(...,)`` between capsules and boxes (all in the box's frame).

    ``p0, p1 (..., 3)``: the capsule's segment; ``radius`` a number or ``(...,)``; ``half (..., 3)``
    the half extents of an axis-aligned box centred at the origin (shapes broadcast). Positive:
    the gap between the capsule's surface and the box; zero: touching; negative: overlapping, by
    how far the segment's deepest point is inside the box plus the radius.

    Exact up to ~2e-7 of the segment's length: ``t ↦ box_sdf(p0 + t (p1 − p0))`` is convex on
    [0, 1] (a convex function along a line), so golden-section search finds its minimum; the two
    endpoints are compared as well, so a minimum at an end is never missed.
    """
    d = p1 - p0
    f = lambda t: box_sdf(p0 + t.unsqueeze(-1) * d, half)  # noqa: E731
    shape = torch.broadcast_shapes(p0.shape[:-1], p1.shape[:-1], half.shape[:-1])
    a = torch.zeros(shape, dtype=p0.dtype, device=p0.device)
    b = torch.ones_like(a)
    c, e = b - _GOLDEN * (b - a), a + _GOLDEN * (b - a)
    fc, fe = f(c), f(e)
    for _ in range(_ITERATIONS):  # one new evaluation per step: the kept point is reused
        left = fc < fe  # the minimum lies in [a, e] when f(c) < f(e), else in [c, b]
        a, b = torch.where(left, a, c), torch.where(left, e, b)
        new = torch.where(left, b - _GOLDEN * (b - a), a + _GOLDEN * (b - a))
        fn = f(new)
        c, e = torch.where(left, new, e), torch.where(left, c, new)
        fc, fe = torch.where(left, fn, fe), torch.where(left, fc, fn)
    best = torch.minimum(torch.minimum(torch.minimum(fc, fe), f(torch.zeros_like(a))),
                         f(torch.ones_like(a)))
    return best - torch.as_tensor(radius, dtype=p0.dtype, device=p0.device)


def arm_points(arm: DHChain, T_world_mount: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """DH frame origins ``(..., dof + 1, 3)`` in the world: the mount ``O_0``, then each joint's
    frame to the flange, for arm joints ``q (..., dof)`` on mounts ``T_world_mount (..., 4, 4)``."""
    A = arm.link_transforms(q)
    T = T_world_mount
    pts = [T[..., :3, 3]]
    for i in range(arm.dof):
        T = T @ A[..., i, :, :]
        pts.append(T[..., :3, 3])
    return torch.stack(pts, -2)


def arm_clearance(points: torch.Tensor, radii, T_box_world: torch.Tensor, half: torch.Tensor,
                  trim_tool: bool = True) -> torch.Tensor:
    """Least signed distance ``(..., k)`` between each of the arm's k capsules and any box.

    ``points (..., k + 1, 3)`` world joint origins (:func:`arm_points`), ``radii`` k capsule radii,
    ``T_box_world (P, 4, 4)`` and ``half (P, 3)`` the boxes. With ``trim_tool`` the last capsule is
    shortened by its radius at the tip (see the module doc).
    """
    r = torch.as_tensor(radii, dtype=points.dtype, device=points.device)
    a, b = points[..., :-1, :], points[..., 1:, :]
    if trim_tool:
        axis = a[..., -1, :] - b[..., -1, :]
        length = torch.linalg.vector_norm(axis, dim=-1, keepdim=True).clamp(min=1e-12)
        tip = b[..., -1, :] + axis / length * torch.minimum(r[-1].expand_as(length), length)
        b = torch.cat([b[..., :-1, :], tip.unsqueeze(-2)], -2)
    Tb = T_box_world.to(points)
    R, t = Tb[:, :3, :3], Tb[:, :3, 3]  # (P, 3, 3), (P, 3)
    to_box = lambda x: torch.einsum("pij,...kj->...pki", R, x) + t[:, None, :]  # noqa: E731
    dist = capsule_box_distance(to_box(a), to_box(b), r, half.to(points)[:, None, :])
    return dist.amin(-2)
