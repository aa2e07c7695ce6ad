"""SE(3) helpers on batched homogeneous transforms ``(..., 4, 4)``.

Naming follows ``T_a_b``: the pose of frame ``b`` expressed in frame ``a``, so
``T_a_c = compose(T_a_b, T_b_c)``. Everything is differentiable and keeps the
input's dtype and device.
"""

from __future__ import annotations

import math

import torch

__all__ = [
    "compose",
    "invert",
    "make_transform",
    "rot_x",
    "rot_z",
    "translation",
    "rotation_angle",
    "pose_error",
    "exp_so3",
    "log_so3",
    "hat_so3",
    "vee_so3",
    "left_jacobian_inv_so3",
]


def compose(*Ts: torch.Tensor) -> torch.Tensor:
    """``compose(T_a_b, T_b_c, ...)`` → ``T_a_z``; shapes ``(..., 4, 4)`` broadcast."""
    out = Ts[0]
    for T in Ts[1:]:
        out = out @ T
    return out


def invert(T: torch.Tensor) -> torch.Tensor:
    """``T_a_b (..., 4, 4)`` → ``T_b_a``, using the rigid-body structure (no matrix inverse)."""
    R = T[..., :3, :3]
    p = T[..., :3, 3:]
    Rt = R.transpose(-1, -2)
    return make_transform(Rt, (-Rt @ p)[..., 0])


def make_transform(R: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """``R (..., 3, 3)``, ``p (..., 3)`` → ``(..., 4, 4)`` (broadcasting the batch dims)."""
    batch = torch.broadcast_shapes(R.shape[:-2], p.shape[:-1])
    top = torch.cat([R.expand(*batch, 3, 3), p.expand(*batch, 3).unsqueeze(-1)], dim=-1)
    bottom = torch.zeros(*batch, 1, 4, dtype=R.dtype, device=R.device)
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], dim=-2)


def _rot(c: torch.Tensor, s: torch.Tensor, axis: str) -> torch.Tensor:
    o, z = torch.ones_like(c), torch.zeros_like(c)
    if axis == "x":
        rows = [[o, z, z], [z, c, -s], [z, s, c]]
    else:
        rows = [[c, -s, z], [s, c, z], [z, z, o]]
    return torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)


def rot_x(angle: torch.Tensor) -> torch.Tensor:
    """``angle (...)`` → rotation about x, ``(..., 3, 3)``."""
    return _rot(torch.cos(angle), torch.sin(angle), "x")


def rot_z(angle: torch.Tensor) -> torch.Tensor:
    """``angle (...)`` → rotation about z, ``(..., 3, 3)``."""
    return _rot(torch.cos(angle), torch.sin(angle), "z")


def translation(p: torch.Tensor) -> torch.Tensor:
    """``p (..., 3)`` → pure translation ``(..., 4, 4)``."""
    eye = torch.eye(3, dtype=p.dtype, device=p.device)
    return make_transform(eye, p)


def rotation_angle(R: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """Geodesic angle of rotations ``(..., 3, 3)`` → ``(...)`` in [0, π] (radians).

    Uses ``atan2(|sin|, cos)`` from the skew and trace parts, which is accurate near 0
    and π (``acos`` of the trace is not) and has finite gradients away from exactly 0.
    """
    cos = 0.5 * (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0)
    w = torch.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]],
        dim=-1,
    )
    sin = 0.5 * torch.sqrt((w * w).sum(-1) + eps * eps)
    return torch.atan2(sin, cos)


def pose_error(T_a: torch.Tensor, T_b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Distance between poses ``(..., 4, 4)``: (position error in m, rotation error in rad).

    Position error is ``‖p_a − p_b‖``; rotation error is the geodesic angle of
    ``R_aᵀ R_b``. Both have shape ``(...)`` and are ≥ 0.
    """
    dp = T_a[..., :3, 3] - T_b[..., :3, 3]
    pos = torch.linalg.vector_norm(dp, dim=-1)
    rel = T_a[..., :3, :3].transpose(-1, -2) @ T_b[..., :3, :3]
    return pos, rotation_angle(rel)


def hat_so3(w: torch.Tensor) -> torch.Tensor:
    """Vectors ``w (..., 3)`` → skew-symmetric ``[w]× (..., 3, 3)``, so that ``[w]× v = w × v``."""
    z = torch.zeros_like(w[..., 0])
    return torch.stack([torch.stack([z, -w[..., 2], w[..., 1]], -1),
                        torch.stack([w[..., 2], z, -w[..., 0]], -1),
                        torch.stack([-w[..., 1], w[..., 0], z], -1)], -2)


def vee_so3(W: torch.Tensor) -> torch.Tensor:
    """Skew-symmetric ``W (..., 3, 3)`` → ``w (..., 3)`` with ``W = [w]×`` (inverse of
    :func:`hat_so3`; reads the lower triangle)."""
    return torch.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], dim=-1)


def exp_so3(w: torch.Tensor) -> torch.Tensor:
    """Rotation vectors ``w (..., 3)`` (axis · angle, radians) → rotations ``(..., 3, 3)``."""
    return torch.linalg.matrix_exp(hat_so3(w))


def log_so3(R: torch.Tensor) -> torch.Tensor:
    """Rotation vector (axis · angle) ``(..., 3)`` of rotations ``R (..., 3, 3)``, angle in [0, π].

    Up to π/2 it scales the skew part ``w`` (``= 2 sin θ · axis``) by ``θ / (2 sin θ)``, with the
    series ``1/2 + θ²/12`` near 0; beyond π/2, where ``w`` vanishes towards π, the axis comes from
    the symmetric part, ``axis axisᵀ = (sym(R) − cos θ I) / (1 − cos θ)``, its sign from ``w``.
    """
    w = torch.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                     R[..., 1, 0] - R[..., 0, 1]], dim=-1)
    theta = rotation_angle(R)
    sin, cos = torch.sin(theta), torch.cos(theta)
    small = theta < 1e-4
    wide = theta > math.pi / 2
    safe = torch.where(small | wide, torch.ones_like(sin), sin)
    factor = torch.where(small, 0.5 + theta * theta / 12, theta / (2 * safe))
    near_zero = factor[..., None] * w
    # beyond π/2: 1 − cos θ >= 1, so the outer product is well conditioned
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    denom = torch.where(wide, 1 - cos, torch.ones_like(cos))[..., None, None]
    M = (0.5 * (R + R.transpose(-1, -2)) - cos[..., None, None] * eye) / denom
    diag = torch.diagonal(M, dim1=-2, dim2=-1)
    j = diag.argmax(dim=-1, keepdim=True)
    col = M.gather(-1, j[..., None, :].expand(*M.shape[:-1], 1)).squeeze(-1)
    axis = col / torch.sqrt(diag.gather(-1, j).clamp_min(1e-12))
    sign = torch.where((axis * w).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(axis)
    return torch.where(wide[..., None], sign * axis * theta[..., None], near_zero)


def left_jacobian_inv_so3(phi: torch.Tensor) -> torch.Tensor:
    """Inverse left Jacobian of SO(3) at rotation vectors ``phi (..., 3)`` → ``(..., 3, 3)``:
    ``log(exp([v]×) exp([φ]×)) ≈ φ + J_l⁻¹(φ) v`` for small ``v``.

    ``J_l⁻¹ = I − ½[φ]× + (1/θ² − (1 + cos θ)/(2θ sin θ)) [φ]×²``, with the series
    ``1/12 + θ²/720`` near 0; it stays bounded up to θ = π (where the log itself jumps).
    """
    theta = torch.linalg.vector_norm(phi, dim=-1)
    small = theta < 1e-4
    t = torch.where(small, torch.ones_like(theta), theta)
    coef = torch.where(small, 1 / 12 + theta * theta / 720,
                       1 / (t * t) - (1 + torch.cos(t)) / (2 * t * torch.sin(t)))
    K = hat_so3(phi)
    eye = torch.eye(3, dtype=phi.dtype, device=phi.device)
    return eye - 0.5 * K + coef[..., None, None] * (K @ K)
