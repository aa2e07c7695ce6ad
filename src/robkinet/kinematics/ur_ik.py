"""Closed-form inverse kinematics of UR-type arms (standard DH with a1 = a4 = a5 = a6 = 0,
α = [π/2, 0, 0, π/2, −π/2, 0]): all 8 branches, batched, differentiable where defined.

Derivation (the frames are the DH frames of :class:`~robkinet.kinematics.DHChain`):
``u = (sin θ1, −cos θ1, 0)`` is the common axis of joints 2–4. The wrist centre
``p5 = p − d6·z6`` sits ``d4`` off the plane through the base z axis, which gives θ1
(shoulder left/right); ``p·u = d4 + d6 cos θ5`` gives θ5 (wrist up/down); ``u`` seen from the
flange is ``(s5 c6, −s5 s6, c5)``, which gives θ6; and ``T_14 = A1⁻¹ T A6⁻¹ A5⁻¹`` reduces
joints 2–3 to a planar two-link problem (elbow up/down) with θ4 closing the angle sum.

Branch order (index b = 4·i1 + 2·i5 + i3): θ1 = ψ ± φ, then θ5 = ±acos, then θ3 = ±acos.
"""

from __future__ import annotations

import math

import torch

from ..errors import InvalidInputError
from ..validation import check_poses, check_trailing
from .chains import DHChain
from .safe import safe_acos, safe_atan2
from .transforms import invert

__all__ = ["UR_BRANCHES", "ur_ik", "ur_ik_clamped"]

UR_BRANCHES = 8


def _wrap(a: torch.Tensor) -> torch.Tensor:
    return torch.atan2(torch.sin(a), torch.cos(a))


def _solve(chain: DHChain, T: torch.Tensor, clamp: bool):
    c = chain.constants_like(T)
    a2, a3, d4, d6 = c["a"][1], c["a"][2], c["d"][3], c["d"][5]
    eps = 1e-12

    def acos(x):
        ok = x.abs() <= 1.0
        return safe_acos(x.clamp(-1.0, 1.0) if clamp else x), ok

    p, R = T[..., :3, 3], T[..., :3, :3]
    z6 = R[..., :, 2]
    p5 = p - d6 * z6
    r = torch.sqrt(p5[..., 0] ** 2 + p5[..., 1] ** 2 + eps)
    psi = safe_atan2(p5[..., 1], p5[..., 0])
    phi, ok1 = acos(d4 / r)
    sols, valid = [], []
    for s1 in (1.0, -1.0):
        t1 = psi + s1 * phi + math.pi / 2
        u = torch.stack([torch.sin(t1), -torch.cos(t1), torch.zeros_like(t1)], -1)
        c5 = ((p * u).sum(-1) - d4) / d6
        t5_abs, ok5 = acos(c5)
        u6 = (R.transpose(-1, -2) @ u.unsqueeze(-1))[..., 0]  # u in the flange frame
        for s5 in (1.0, -1.0):
            t5 = s5 * t5_abs
            s5v = torch.sin(t5)
            # sign of sin θ5 (θ5 = 0 exactly counts as its branch's sign); near sin θ5 = 0
            # (wrist singular) θ6 is free and atan2 of ~0 picks some finite value
            sgn = torch.where(s5v == 0, torch.full_like(s5v, s5), torch.sign(s5v))
            t6 = safe_atan2(-u6[..., 1] * sgn, u6[..., 0] * sgn)
            q_partial = torch.stack([t1, t5, t6], -1)
            A = chain.link_transforms(_pad(q_partial, T))
            T14 = invert(A[..., 0, :, :]) @ T @ invert(A[..., 5, :, :]) @ invert(A[..., 4, :, :])
            x, y = T14[..., 0, 3], T14[..., 1, 3]
            c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2 * a2 * a3)
            t3_abs, ok3 = acos(c3)
            for s3 in (1.0, -1.0):
                t3 = s3 * t3_abs
                t2 = safe_atan2(y, x) - safe_atan2(a3 * torch.sin(t3), a2 + a3 * torch.cos(t3))
                theta = safe_atan2(T14[..., 1, 0], T14[..., 0, 0])
                t4 = theta - t2 - t3
                q = torch.stack([_wrap(t1), _wrap(t2), t3, _wrap(t4), t5, _wrap(t6)], -1)
                sols.append(q)
                valid.append(ok1 & ok5 & ok3)
    return torch.stack(sols, -2), torch.stack(valid, -1)


def _check_chain(chain) -> None:
    """Raise unless ``chain`` has the UR geometry the closed form assumes."""
    ok = isinstance(chain, DHChain) and chain.dof == 6 and not chain.modified
    if ok:
        ur_alpha = torch.tensor([math.pi / 2, 0, 0, math.pi / 2, -math.pi / 2, 0], dtype=torch.float64)
        ok = (bool((chain.a[[0, 3, 4, 5]] == 0).all()) and bool((chain.offset == 0).all())
              and bool(torch.allclose(chain.alpha, ur_alpha, atol=1e-9)))
    if not ok:
        raise InvalidInputError(f"ur_ik: {chain!r} is not a UR-type arm; expected a standard-DH "
                                "6-joint DHChain with a1 = a4 = a5 = a6 = 0, zero offsets and "
                                "alpha = [pi/2, 0, 0, pi/2, -pi/2, 0] (e.g. rk.robot('ur10e'))")


def _pad(q_partial: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """(θ1, θ5, θ6) → a full configuration with zeros for θ2–θ4 (only A1, A5, A6 are used)."""
    z = torch.zeros_like(q_partial[..., 0])
    return torch.stack([q_partial[..., 0], z, z, z, q_partial[..., 1], q_partial[..., 2]], -1)


def ur_ik(chain: DHChain, T_base_ee: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """All 8 IK branches of ``T_base_ee (..., 4, 4)`` → ``(q (..., 8, 6), valid (..., 8))``.

    ``valid`` is False where a branch does not exist (target out of reach); those entries are
    NaN. Angles are wrapped to (−π, π] (add 2π multiples for the ±2π limits).
    Raises :class:`~robkinet.errors.InvalidInputError` for a non-UR chain or poses that are not
    finite rigid transforms; an unreachable pose is not an error (``valid`` is False).
    """
    _check_chain(chain)
    T_base_ee = check_poses(T_base_ee, "T_base_ee")
    q, ok = _solve(chain, T_base_ee, clamp=False)
    return q, ok


def ur_ik_clamped(chain: DHChain, T_base_ee: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Like :func:`ur_ik` with every ``acos`` argument clamped to [−1, 1]: every branch returns a
    configuration; ``FK(q)`` then lies as near the target as the clamped geometry gets, so its
    pose error measures how far out of reach a target is (zero when it is reachable).
    Checks the chain and the shape only (it sits inside training losses)."""
    _check_chain(chain)
    return _solve(chain, check_trailing(T_base_ee, "T_base_ee", (4, 4), finite=False), clamp=True)
