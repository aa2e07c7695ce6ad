"""Figures (matplotlib only here; nothing in the core imports this module)."""

from __future__ import annotations

from pathlib import Path

import torch

from .errors import RobkinetError

__all__ = ["plot_drp", "plot_error_histogram", "plot_planar_solutions", "plot_cfs",
           "plot_training_tracks", "plot_grad_pca", "plot_q_maps"]

COLORS = {"ANN": "tab:orange", "DDPG": "tab:green", "RobKiNet": "tab:blue"}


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
        j = _arm_points(scenario, configs[k].detach())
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


def _arm_points(scenario, q: torch.Tensor):
    lengths = scenario.robot.lengths.to(q)
    phi = torch.cumsum(q, 0)
    pts = torch.cumsum(torch.stack([lengths * torch.cos(phi), lengths * torch.sin(phi)], -1), 0)
    return torch.cat([torch.zeros(1, 2, dtype=q.dtype), pts]).cpu().numpy()


def plot_cfs(scenario, targets: torch.Tensor, path: str | Path) -> Path:
    """(a) The 2-DOF CFS: both IK solutions of each target inside the joint-limit box in
    (θ1, θ2), and the arm drawn in its plane at both."""
    plt = _plt()
    import numpy as np

    sols = scenario.solutions(targets)
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.6))
    lo, hi = scenario.lower.numpy(), scenario.upper.numpy()
    ax[0].add_patch(plt.Rectangle((np.degrees(lo[0]), np.degrees(lo[1])),
                                  np.degrees(hi[0] - lo[0]), np.degrees(hi[1] - lo[1]),
                                  fill=False, ls="--", color="grey", label="joint limits"))
    reach = float(scenario.robot.lengths.sum())
    ax[1].add_patch(plt.Circle((0, 0), reach, fill=False, ls=":", color="grey"))
    for k in range(len(targets)):
        c = f"C{k}"
        for j, (style, name) in enumerate((("-", "elbow +"), ("--", "elbow −"))):
            q = sols[k, j]
            ok = bool(scenario.check(q[None], targets[k : k + 1]).ok[0])
            ax[0].plot(*np.degrees(q.numpy()), "o" if j == 0 else "s", color=c, ms=8,
                       mfc=c if ok else "none", label=f"target {k + 1} {name}" if k == 0 else None)
            pts = _arm_points(scenario, q)
            ax[1].plot(pts[:, 0], pts[:, 1], style, marker="o", color=c, lw=2, ms=4)
        t = targets[k, :2, 3].numpy()
        ax[1].plot(t[0], t[1], "x", color="k", ms=10, mew=2)
    ax[0].set(xlabel="θ1 (deg)", ylabel="θ2 (deg)", xlim=(-200, 200), ylim=(-200, 200),
              title="Configuration space: two solutions per target\n(open marker: outside limits)")
    ax[0].legend(fontsize=8, loc="lower right")
    ax[1].set(xlabel="x (m)", ylabel="y (m)", title="Task space: the arm at both solutions")
    for a in ax:
        a.set_aspect("equal")
        a.grid(alpha=0.3)
    return _save(fig, path)


def plot_training_tracks(scenario, targets: torch.Tensor, tracks: dict[str, torch.Tensor],
                         path: str | Path) -> Path:
    """(b) Each method's end-effector answers for fixed targets, epoch by epoch (light → dark)."""
    plt = _plt()
    import numpy as np

    names = list(tracks)
    fig, ax = plt.subplots(1, len(names), figsize=(4.2 * len(names), 4.2), squeeze=False)
    reach = float(scenario.robot.lengths.sum())
    for a, name in zip(ax[0], names, strict=True):
        tr = tracks[name].numpy()  # (epochs + 1, n_targets, 2)
        a.add_patch(plt.Circle((0, 0), reach, fill=False, ls=":", color="grey"))
        for k in range(tr.shape[1]):
            c = f"C{k}"
            a.plot(tr[:, k, 0], tr[:, k, 1], "-", color=c, lw=0.8, alpha=0.6)
            a.scatter(tr[:, k, 0], tr[:, k, 1], c=np.linspace(0.2, 1, len(tr)), cmap="Greys",
                      s=12, edgecolors=c, linewidths=0.5, zorder=3)
            t = targets[k, :2, 3].numpy()
            a.plot(t[0], t[1], "*", color=c, ms=14, mec="k", zorder=4)
        a.set(title=f"{name}: answers over {len(tr) - 1} epochs",
              xlabel="x (m)", ylabel="y (m)", xlim=(-0.6, 0.6), ylim=(-0.6, 0.6))
        a.set_aspect("equal")
        a.grid(alpha=0.3)
    fig.suptitle("End-effector of each method's answer per epoch (light = early); ★ = target")
    return _save(fig, path)


def plot_grad_pca(histories: dict[str, list[dict]], path: str | Path) -> Path:
    """(d) Explained-variance ratio of the first principal components of the per-step
    gradients, averaged over epochs, one group of bars per method."""
    plt = _plt()
    import numpy as np

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    names = [n for n, h in histories.items() if any("grad_pca" in r for r in h)]
    k = max(len(r["grad_pca"]) for n in names for r in histories[n] if "grad_pca" in r)
    width = 0.8 / max(1, len(names))
    for i, name in enumerate(names):
        rows = [r for r in histories[name] if "grad_pca" in r]
        ratios = np.array([r["grad_pca"] for r in rows])
        ax[0].bar(np.arange(k) + i * width, np.nanmean(ratios, 0), width, label=name,
                  color=COLORS.get(name))
        ax[1].plot([r["epoch"] for r in rows], ratios[:, 0], label=name, color=COLORS.get(name))
    ax[0].set(xticks=np.arange(k) + width * (len(names) - 1) / 2,
              xticklabels=[f"PC{j + 1}" for j in range(k)], ylabel="explained variance ratio",
              title="Gradient PCA, mean over epochs")
    ax[1].set(xlabel="epoch", ylabel="PC1 explained variance ratio", title="PC1 per epoch",
              ylim=(0, 1))
    for a in ax:
        a.legend()
        a.grid(alpha=0.3)
    return _save(fig, path)


def plot_q_maps(scenario, targets, grid, qmaps: dict[int, torch.Tensor], true_reward,
                path: str | Path) -> Path:
    """(e) DDPG's critic Q(s, θ) over the θ-grid at chosen epochs, beside the true reward,
    for each fixed target (rows), with the true solutions marked."""
    plt = _plt()
    import numpy as np

    epochs = sorted(qmaps)
    n = int(round(len(grid) ** 0.5))
    ext = np.degrees([float(scenario.lower[0]), float(scenario.upper[0]),
                      float(scenario.lower[1]), float(scenario.upper[1])])
    sols = scenario.solutions(targets)
    rows, cols = len(targets), len(epochs) + 1
    fig, ax = plt.subplots(rows, cols, figsize=(3.3 * cols, 3.1 * rows), squeeze=False)
    for r in range(rows):
        panels = [(f"critic Q, epoch {e}", qmaps[e][r]) for e in epochs]
        panels.append(("true reward −‖e‖", true_reward[r]))
        for c, (title, val) in enumerate(panels):
            a = ax[r, c]
            im = a.imshow(val.reshape(n, n).T.numpy(), origin="lower", extent=ext, aspect="auto",
                          cmap="viridis")
            a.plot(*np.degrees(sols[r].numpy()).T, "r*", ms=9)
            a.set(title=f"target {r + 1}: {title}", xlabel="θ1 (deg)", ylabel="θ2 (deg)")
            fig.colorbar(im, ax=a, fraction=0.046)
    return _save(fig, path)


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _plt().close(fig)
    return path
