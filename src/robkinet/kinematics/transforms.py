"""SE(3) helpers on batched homogeneous transforms ``(..., 4, 4)``.

Naming follows ``T_a_b``: the pose of frame ``b`` expressed in frame ``a``, so
``T_a_c = compose(T_a_b, T_b_c)``. Everything is differentiable and keeps the
input's dtype and device.
"""

from __future__ import annotations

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
