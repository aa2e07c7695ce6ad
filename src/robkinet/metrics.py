"""The paper's metrics, one implementation used by every method."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

__all__ = ["drp", "epochs_to", "error_percentiles", "explained_variance", "GradientRecorder",
           "optimisation_factor"]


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


def optimisation_factor(baseline_epochs: float | None, method_epochs: float | None) -> float | None:
    """Epoch optimisation factor: the baseline's (DDPG's) epochs ÷ the method's (None if either
    did not reach the threshold)."""
    if baseline_epochs is None or method_epochs is None or method_epochs <= 0:
        return None
    return float(baseline_epochs) / float(method_epochs)


def explained_variance(G: torch.Tensor, k: int = 3) -> list[float]:
    """Explained-variance ratios of the first ``k`` principal components of the rows of
    ``G (steps, parameters)`` (each row one step's flattened gradient), largest first."""
    if G.shape[0] < 2:
        return [float("nan")] * k
    Gc = (G - G.mean(0, keepdim=True)).double()
    ev = torch.linalg.eigvalsh(Gc @ Gc.T).flip(0).clamp_min(0)  # = squared singular values
    total = float(ev.sum())
    if total == 0:
        return [0.0] * k
    ratios = (ev / total).tolist()
    return (ratios + [0.0] * k)[:k]


class GradientRecorder:
    """An ``on_step`` hook for the training loop: stacks each step's flattened gradient and
    gives the epoch's explained-variance ratios (the paper's gradient PCA)."""

    def __init__(self, k: int = 3):
        self.k = k
        self.rows: list[torch.Tensor] = []

    def __call__(self, module: torch.nn.Module) -> None:
        grads = [p.grad.detach().flatten() for p in module.parameters() if p.grad is not None]
        if grads:
            self.rows.append(torch.cat(grads).float())

    def epoch_ratios(self) -> list[float]:
        """Ratios for the steps since the last call; then starts a new epoch."""
        out = explained_variance(torch.stack(self.rows), self.k) if self.rows else [float("nan")] * self.k
        self.rows = []
        return out
