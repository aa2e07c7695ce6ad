"""``robkinet demo``: train RobKiNet on planar2, evaluate it, write ``report.md`` with plots."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

from .config import TrainConfig
from .methods import make_sampler
from .scenarios import HELD_OUT_SEED, scenario
from .training import evaluate, fit, summarize

__all__ = ["DEMO_CONFIG", "run_demo"]

#: The demo's run: the shipped planar2 recipe on a shorter schedule (fits ~2 min on 2 cores).
DEMO_CONFIG = TrainConfig(scenario="planar2", method="robkinet", seed=0, epochs=120)


def run_demo(out: Path, epochs: int | None = None, progress: bool = True) -> Path:
    """Train, evaluate on 2,000 held-out targets, plot; returns the report's path."""
    from . import plots

    config = DEMO_CONFIG if epochs is None else DEMO_CONFIG.replace(epochs=epochs)
    run = out / "run"
    if out.exists():  # the demo's own directory: replaced, never merged with an old demo
        shutil.rmtree(out)
    scn = scenario(config.scenario)
    sampler = make_sampler(config.method)
    t0 = time.perf_counter()
    history = fit(sampler, scn, config, out_dir=run, progress=progress)
    wall = time.perf_counter() - t0
    targets = scn.sample_targets(2000, seed=HELD_OUT_SEED)
    ev = evaluate(sampler, targets)
    configs, _ = sampler.sample(targets)
    res = scn.check(configs, targets)

    plots.plot_drp({"RobKiNet": history}, out / "drp.png")
    plots.plot_error_histogram(res.position_error, out / "error_histogram.png")
    pick = [0, 1, 2, 3, 4, 5]
    plots.plot_planar_solutions(scn, targets[pick], configs[pick], out / "solutions.png")

    s = summarize(history)
    pe = ev["position_error_m"]
    lines = [
        "# robkinet demo: RobKiNet on the 2-DOF planar arm",
        "",
        f"Trained `{config.method}` on `{config.scenario}` for {config.epochs} epochs over "
        f"{config.n_train:,} fixed training targets (seed {config.seed}) in "
        f"{s['train_seconds']:.1f} s of training ({wall:.1f} s wall with per-epoch evaluation).",
        "",
        "| figure | value |",
        "|---|---|",
        f"| accuracy at 1 mm, 2,000 held-out targets, attempt 1 | {100 * ev['accuracy']:.2f} % |",
        "| paper (RobKiNet, 2-DOF) | 99.25 % |",
        f"| epochs to 98 % DRP | {s['epochs_to_98_drp']} (paper 4.33) |",
        f"| gradient steps / samples to 98 % DRP | {s['steps_to_98_drp']} / "
        f"{s['samples_to_98_drp']} |",
        f"| final DRP | {100 * s['final_drp']:.3f} % |",
        f"| position error p50 / p90 / p99 / max | {1e3 * pe['p50']:.3f} / {1e3 * pe['p90']:.3f}"
        f" / {1e3 * pe['p99']:.3f} / {1e3 * pe['p100']:.3f} mm |",
        "",
        "The shipped sampler (`rk.pretrained(\"planar2\")`) uses the same recipe with 8 heads",
        "trained for coverage (`--heads 8 --wta-share 0.7`, 300 epochs): `sample()` answers with",
        "the best head, `sample_many(T, 8)` gives both elbows; `python benchmarks/planar2_accuracy.py`",
        "and `python benchmarks/planar2_coverage.py --shipped` measure it.",
        "",
        "![DRP per epoch](drp.png)",
        "",
        "![error histogram](error_histogram.png)",
        "",
        "![solutions](solutions.png)",
        "",
        f"Run directory: `{run}` (config.json, model.ckpt, metrics.json).",
        "",
    ]
    report = out / "report.md"
    report.write_text("\n".join(lines))
    return report
