"""Checks at the public boundary: shapes, dtypes, finiteness. One place, one wording."""

from __future__ import annotations

import operator

import numpy as np
import torch

from .errors import InvalidInputError

__all__ = ["as_tensor", "check_trailing", "check_poses", "check_count", "check_float_dtype",
           "check_device", "FLOAT_DTYPES"]

#: the floating dtypes kinematics accepts: float16/bfloat16 keep ~3 significant digits, too
#: coarse for a 1 mm tolerance on a metre-sized robot
FLOAT_DTYPES = (torch.float32, torch.float64)


def as_tensor(x, name: str, like: torch.Tensor | None = None) -> torch.Tensor:
    """Convert ``x`` (tensor, array, list, number) to a floating tensor, or raise.

    Integer input is promoted to ``like``'s dtype (or the default dtype); float32 and float64
    keep their dtype; boolean, complex and low-precision float (float16, bfloat16, float8) input
    is refused. ``like`` also gives the device for non-tensors.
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
    if t.dtype == torch.bool:
        raise InvalidInputError(f"{name}: boolean dtype is not a number array; expected float32 "
                                "or float64 (integers are converted)")
    if t.dtype.is_floating_point and t.dtype not in FLOAT_DTYPES:
        raise InvalidInputError(f"{name}: dtype {t.dtype} is too coarse for kinematics; expected "
                                "float32 or float64")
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
    bottom = t[..., 3, :].detach()
    ref = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=t.dtype, device=t.device)
    if not bool(torch.allclose(bottom, ref.expand_as(bottom), atol=1e-6)):
        raise InvalidInputError(f"{name}: last row of each pose must be [0, 0, 0, 1]")
    R = t[..., :3, :3].detach()
    eye = torch.eye(3, dtype=t.dtype, device=t.device)
    dev = (R.transpose(-1, -2) @ R - eye).abs().amax()
    if float(dev) > 1e-4:
        raise InvalidInputError(
            f"{name}: rotation blocks are not orthonormal (max |R^T R - I| = {float(dev):.2e})"
        )
    return t


def check_count(x, name: str, minimum: int | None = 0) -> int:
    """``x`` as a Python ``int`` (an integer, not a bool or a float), at least ``minimum``."""
    if isinstance(x, bool | np.bool_) or (isinstance(x, torch.Tensor) and x.dtype == torch.bool):
        raise InvalidInputError(f"{name}: expected an integer, got {x!r}")
    try:
        v = operator.index(x)
    except TypeError:
        raise InvalidInputError(f"{name}: expected an integer, got {x!r}") from None
    if minimum is not None and v < minimum:
        raise InvalidInputError(f"{name}: expected an integer >= {minimum}, got {v}")
    return v


def check_float_dtype(dtype, name: str = "dtype") -> torch.dtype | None:
    """``None`` or one of :data:`FLOAT_DTYPES`, else raise."""
    if dtype is not None and dtype not in FLOAT_DTYPES:
        raise InvalidInputError(f"{name}: expected torch.float32 or torch.float64, got {dtype!r}")
    return dtype


def check_device(device, name: str = "device") -> torch.device | None:
    """``None`` or a usable torch device (CUDA only where it is available), else raise."""
    if device is None:
        return None
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError):
        raise InvalidInputError(f"{name}: {device!r} is not a torch device (e.g. cpu, cuda:0)"
                                ) from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise InvalidInputError(f"{name} {str(device)!r} requested but CUDA is not available")
    return dev
