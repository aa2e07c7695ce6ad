"""Figures (matplotlib only here; nothing in the core imports this module)."""

from __future__ import annotations

from pathlib import Path

import torch

from .errors import RobkinetError

__all__ = ["plot_drp", "plot_error_histogram", "plot_planar_solutions"]


def _plt():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise RobkinetError("plots need matplotlib: pip install 'robkinet[plot]'") from None
    return plt


def plot_drp(histories: dict[str, list[dict]], path: str | Path, threshold: float = 0.98) -> Path:
    """DRP per epoch, one curve per method name; a dashed line at ``threshold``."""
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for name, h in histories.items():
        ep = [r["epoch"] for r in h]
        ax[0].plot(ep, [100 * r["drp"] for r in h], label=name)
        ax[1].semilogy(ep, [1e3 * r["mean_error_m"] for r in h], label=name)
    ax[0].axhline(100 * threshold, ls="--", c="grey", lw=1, label=f"{100 * threshold:g} % DRP")
    ax[0].set(xlabel="epoch", ylabel="DRP (%)", title="Distance reduction percentage",
              ylim=(min(90, ax[0].get_ylim()[0]), 100.5))
    ax[1].axhline(1.0, ls="--", c="grey", lw=1, label="1 mm")
    ax[1].set(xlabel="epoch", ylabel="mean position error (mm)", title="Evaluation error")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend()
    return _save(fig, path)


def plot_error_histogram(errors_m: torch.Tensor, path: str | Path, tolerance_m: float = 1e-3,
                         title: str = "Position error on held-out targets") -> Path:
    """Histogram of position errors (log-spaced bins, mm) with the tolerance marked."""
    plt = _plt()
    import numpy as np

    e = errors_m.detach().double().cpu().numpy() * 1e3
    e = np.clip(e, 1e-6, None)
    fig, ax = plt.subplots(figsize=(6, 3.8))
    bins = np.logspace(np.log10(max(e.min(), 1e-6)), np.log10(max(e.max(), 2.0)), 50)
    ax.hist(e, bins=bins, color="tab:blue", alpha=0.8)
    ax.axvline(tolerance_m * 1e3, c="tab:red", ls="--", label=f"{tolerance_m * 1e3:g} mm")
    ok = float((e <= tolerance_m * 1e3).mean())
    ax.set(xscale="log", xlabel="position error (mm)", ylabel="targets",
           title=f"{title}\n{100 * ok:.2f} % within tolerance, n = {len(e)}")
    ax.legend()
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_planar_solutions(scenario, targets: torch.Tensor, configs: torch.Tensor,
                          path: str | Path) -> Path:
    """A planar arm drawn at each configuration beside its target (one panel each)."""
    plt = _plt()
    n = len(targets)
    cols = min(n, 3)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.6 * rows), squeeze=False)
    lengths = scenario.robot.lengths.to(configs)
    res = scenario.check(configs, targets)
    for k, ax in enumerate(axes.flat):
        if k >= n:
            ax.axis("off")
            continue
        phi = torch.cumsum(configs[k], 0)
        joints = torch.cat([torch.zeros(1, 2, dtype=configs.dtype),
                            torch.cumsum(torch.stack([lengths * torch.cos(phi),
                                                      lengths * torch.sin(phi)], -1), 0)])
        j = joints.detach().cpu().numpy()
        reach = float(lengths.sum())
        ax.add_patch(plt.Circle((0, 0), reach, fill=False, ls=":", color="grey"))
        ax.plot(j[:, 0], j[:, 1], "-o", lw=3, color="tab:blue", ms=5)
        t = targets[k, :2, 3].cpu().numpy()
        ax.plot(t[0], t[1], "x", color="tab:red", ms=10, mew=2)
        deg = torch.rad2deg(configs[k]).tolist()
        ax.set_title(f"θ = ({deg[0]:.1f}°, {deg[1]:.1f}°)\n"
                     f"error {1e3 * float(res.position_error[k]):.3f} mm "
                     f"{'ok' if bool(res.ok[k]) else 'FAIL'}", fontsize=9)
        ax.set_aspect("equal")
        ax.set(xlim=(-reach * 1.1, reach * 1.1), ylim=(-reach * 1.1, reach * 1.1))
        ax.grid(alpha=0.3)
    fig.suptitle("RobKiNet solutions (blue) for targets (red x)")
    return _save(fig, path)


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _plt().close(fig)
    return path
