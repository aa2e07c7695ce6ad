"""Checks at the public boundary: shapes, dtypes, finiteness. One place, one wording."""

from __future__ import annotations

import numpy as np
import torch

from .errors import InvalidInputError

__all__ = ["as_tensor", "check_trailing", "check_poses"]


def as_tensor(x, name: str, like: torch.Tensor | None = None) -> torch.Tensor:
    """Convert ``x`` (tensor, array, list, number) to a floating tensor, or raise.

    Integer and boolean input is promoted to ``like``'s dtype (or the default dtype);
    floating input keeps its dtype. ``like`` also gives the device for non-tensors.
    """
    if isinstance(x, torch.Tensor):
        t = x
    else:
        try:
            t = torch.as_tensor(np.asarray(x))
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(f"{name}: cannot be read as a numeric array ({exc})") from None
        if like is not None:
            t = t.to(like.device)
    if t.dtype.is_complex:
        raise InvalidInputError(f"{name}: complex dtype {t.dtype} is not supported")
    if not t.dtype.is_floating_point:
        t = t.to(like.dtype if like is not None else torch.get_default_dtype())
    return t


def check_trailing(
    x, name: str, trailing: tuple[int, ...], *, finite: bool = True
) -> torch.Tensor:
    """Return ``x`` as a floating tensor whose last dims equal ``trailing``, or raise.

    Leading (batch) dims are free, including none and zero-sized ones.
    """
    t = as_tensor(x, name)
    k = len(trailing)
    if t.dim() < k or tuple(t.shape[t.dim() - k :]) != tuple(trailing):
        want = "(..., " + ", ".join(str(d) for d in trailing) + ")"
        raise InvalidInputError(f"{name}: expected shape {want}, got {tuple(t.shape)}")
    if finite and t.numel() and not bool(torch.isfinite(t).all()):
        bad = int((~torch.isfinite(t)).flatten(t.dim() - k).any(-1).sum()) if k else 1
        raise InvalidInputError(f"{name}: contains NaN or inf ({bad} entries affected)")
    return t


def check_poses(x, name: str = "targets") -> torch.Tensor:
    """A batch of homogeneous transforms ``(..., 4, 4)``: finite, last row ``[0, 0, 0, 1]``,
    rotation block orthonormal to 1e-4 (float32-friendly)."""
    t = check_trailing(x, name, (4, 4))
    if t.numel() == 0:
        return t
    bottom = t[..., 3, :]
    ref = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=t.dtype, device=t.device)
    if not bool(torch.allclose(bottom, ref.expand_as(bottom), atol=1e-6)):
        raise InvalidInputError(f"{name}: last row of each pose must be [0, 0, 0, 1]")
    R = t[..., :3, :3]
    eye = torch.eye(3, dtype=t.dtype, device=t.device)
    dev = (R.transpose(-1, -2) @ R - eye).abs().amax()
    if float(dev) > 1e-4:
        raise InvalidInputError(
            f"{name}: rotation blocks are not orthonormal (max |R^T R - I| = {float(dev):.2e})"
        )
    return t
