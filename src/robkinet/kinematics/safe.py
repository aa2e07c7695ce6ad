"""``acos`` and ``atan2`` whose gradients stay finite at their singular points.

Forward values are the exact ``torch`` ones; only the backward pass is regularised:
``d acos(x)/dx = −1/sqrt(max(1 − x², ε))`` (zero where the input was clamped away), and
``atan2``'s gradient divides by ``x² + y² + ε``. Without this, a clamped ``acos`` argument at
exactly ±1 gives ``0 · ∞ = NaN`` and one NaN ruins a network's weights.
"""

from __future__ import annotations

import torch

__all__ = ["safe_acos", "safe_atan2"]

_EPS = {torch.float64: 1e-18, torch.float32: 1e-10}


class _Acos(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x):
        ctx.save_for_backward(x)
        return torch.acos(x)

    @staticmethod
    def backward(ctx, g):
        (x,) = ctx.saved_tensors
        eps = _EPS.get(x.dtype, 1e-10)
        d = -torch.rsqrt(torch.clamp(1 - x * x, min=eps))
        return torch.where(x.abs() <= 1, g * d, torch.zeros_like(g))


class _Atan2(torch.autograd.Function):
    @staticmethod
    def forward(ctx, y, x):
        ctx.save_for_backward(y, x)
        return torch.atan2(y, x)

    @staticmethod
    def backward(ctx, g):
        y, x = ctx.saved_tensors
        r2 = x * x + y * y + _EPS.get(x.dtype, 1e-10)
        return g * x / r2, -g * y / r2


def safe_acos(x: torch.Tensor) -> torch.Tensor:
    """``acos(x)`` (NaN outside [−1, 1], as torch) with a finite gradient everywhere."""
    return _Acos.apply(x)


def safe_atan2(y: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``atan2(y, x)`` with a finite gradient at the origin."""
    return _Atan2.apply(y, x)
