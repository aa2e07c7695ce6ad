"""The paper's metrics, one implementation used by every method."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

__all__ = ["drp", "epochs_to", "error_percentiles"]


def drp(mean_distance: float, initial_mean_distance: float) -> float:
    """Distance Reduction Percentage as a fraction: ``1 − d(e) / d(0)`` (ratio of means).

    ``d`` are mean task-space distances over one fixed evaluation set; ``d(0)`` is the
    untrained method's. 1.0 means every target is reached exactly.
    """
    if not initial_mean_distance > 0:
        return float("nan")
    return 1.0 - float(mean_distance) / float(initial_mean_distance)


def epochs_to(values: Sequence[float], threshold: float, epochs: Sequence[int] | None = None
              ) -> int | None:
    """First epoch whose value is ≥ ``threshold``, or ``None`` when none is.

    ``values[i]`` belongs to ``epochs[i]`` (default ``i``, so index 0 is the untrained state).
    """
    epochs = list(range(len(values))) if epochs is None else list(epochs)
    for e, v in zip(epochs, values, strict=True):
        if v is not None and not math.isnan(v) and v >= threshold:
            return int(e)
    return None


def error_percentiles(errors: torch.Tensor, qs=(50, 90, 99, 99.9, 100)) -> dict[str, float]:
    """``errors (n,)`` → ``{"p50": …, "p90": …, …}`` in the unit of ``errors``."""
    e = errors.detach().double().flatten().cpu()
    if e.numel() == 0:
        return {f"p{q:g}": float("nan") for q in qs}
    return {f"p{q:g}": float(torch.quantile(e, q / 100.0)) for q in qs}
