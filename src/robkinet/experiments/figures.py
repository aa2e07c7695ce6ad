"""The paper's 2-DOF figures: the CFS, outputs over training, DRP, gradient PCA, critic Q maps.

The runs behind (b)–(e) are short trainings of the tuned methods (tuning cached under
``out/tuning``, shared with the tables), recorded epoch by epoch.
"""

from __future__ import annotations

from pathlib import Path

import torch

from ..errors import InvalidInputError
from ..methods import TRAINABLE, make_sampler, method_class
from ..scenarios import scenario as make_scenario
from ..training import fit
from .budgets import Budget, base_config
from .budgets import budget as get_budget
from .comparison import run_dir, tune

__all__ = ["make_figures", "FIGURE_EPOCHS", "table1_drp_curves"]

#: epochs of the recorded runs per budget
FIGURE_EPOCHS = {"smoke": 2, "full": 40}
PROBE_SEED = 77  # the fixed targets whose answers are followed over training


def make_figures(scn_name: str, b: Budget, out: Path, progress: bool = True) -> list[Path]:
    from .. import plots

    if scn_name != "planar2":
        raise InvalidInputError("figures are drawn for the 2-DOF scenario only: --scenario planar2")
    scn = make_scenario(scn_name)
    figdir = out / "figures"
    probes = scn.sample_targets(5, seed=PROBE_SEED, dtype=torch.float64)
    q_targets = probes[:2]
    epochs = FIGURE_EPOCHS.get(b.name, 40)
    q_epochs = sorted({1, max(1, epochs // 8), max(1, epochs // 2), epochs})
    grid = _theta_grid(scn, 90)

    histories, tracks, qmaps = {}, {}, {}
    for method in TRAINABLE:
        cfg = tune(scn_name, method, b, out).replace(epochs=epochs, seed=0)
        track: list[torch.Tensor] = []
        maps: dict[int, torch.Tensor] = {}

        def on_epoch(epoch, sampler, track=track, maps=maps, method=method):
            configs, _ = sampler.sample(probes.float())
            track.append(scn.robot.forward(configs.double())[:, :2, 3])
            if method == "ddpg" and epoch in q_epochs:
                maps[epoch] = torch.stack([_q_map(sampler, T, grid) for T in q_targets])

        s = make_sampler(method)
        first = s.setup(scn, cfg).sample(probes.float())[0]
        track.append(scn.robot.forward(first.double())[:, :2, 3])
        histories[method] = fit(s, scn, cfg, progress=progress, on_epoch=on_epoch)
        tracks[method] = torch.stack(track)
        qmaps = maps or qmaps

    true = torch.stack([-scn.loss(grid, T.expand(len(grid), 4, 4)) for T in q_targets])
    return [
        plots.plot_cfs(scn, probes[:3], figdir / "a_cfs.png"),
        plots.plot_training_tracks(scn, probes, {method_class(m).label: t for m, t in tracks.items()},
                                   figdir / "b_outputs_over_training.png"),
        plots.plot_drp({method_class(m).label: h for m, h in histories.items()}, figdir / "c_drp.png"),
        plots.plot_grad_pca({method_class(m).label: h for m, h in histories.items()},
                            figdir / "d_grad_pca.png"),
        plots.plot_q_maps(scn, q_targets, grid, qmaps, true, figdir / "e_critic_q_maps.png"),
    ]


def _theta_grid(scn, n: int) -> torch.Tensor:
    lo, hi = scn.lower, scn.upper
    t1 = torch.linspace(float(lo[0]), float(hi[0]), n, dtype=torch.float64)
    t2 = torch.linspace(float(lo[1]), float(hi[1]), n, dtype=torch.float64)
    a, b = torch.meshgrid(t1, t2, indexing="ij")
    return torch.stack([a.flatten(), b.flatten()], -1)


def _q_map(sampler, T: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    return sampler.q_values(T.expand(len(grid), 4, 4).float(), grid.float()).double()


def table1_drp_curves(rows: list[dict], out: Path, path: Path) -> Path:
    """DRP and mean error per epoch of every Table 1 run behind ``rows`` (rows of
    ``table1.json``; one curve per method and seed that was trained, read from its run
    directory under ``out``), as trained: seeds stop at 98 % DRP, seed 0 at the budget's rule."""
    import json

    from .. import plots
    from ..training import METRICS

    histories = {}
    for r in rows:
        cfg = base_config(r["scenario"], r["method"], get_budget(r["budget"])).replace(
            **r["tuning"]["point"])
        for seed in range(len(r["epochs_to_98_drp"]["per_seed"])):
            metrics = run_dir(out, cfg.replace(seed=seed)) / METRICS
            if metrics.exists():
                label = f"{method_class(r['method']).label} s{seed}"
                histories[label] = json.loads(metrics.read_text())["history"]
    return plots.plot_drp(histories, path)
