"""Tables 1 and 2: every method on the same targets, with equal tuning budgets.

Layout under ``out``: ``tuning/<scenario>-<method>.json`` (every trial and the winner),
``runs/<method>-<scenario>-s<seed>/`` (ordinary run directories: resumable, reused by both
tables), ``table1.json|md`` and ``table2.json|md``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from ..checkpoint import atomic_write_json
from ..config import TrainConfig
from ..methods import METHOD_NAMES, TRAINABLE, make_sampler
from ..metrics import optimisation_factor
from ..scenarios import HELD_OUT_SEED
from ..scenarios import scenario as make_scenario
from ..training import CHECKPOINT, METRICS, MODEL, evaluate, fit, load_run, summarize
from ..validation import check_count
from .budgets import Budget

__all__ = ["PAPER", "tune", "trained_run", "table1", "table2"]

#: The paper's figures (its Tables 1 and 2), printed beside ours. None = "unreachable".
PAPER = {
    "table1": {
        "planar2": {"ann": 83.67, "ddpg": 321.67, "robkinet": 4.33},
        "ammr-dc": {"ann": None, "ddpg": 6005, "robkinet": 123.2},
        "ammr-wbc": {"ann": None, "ddpg": 29122, "robkinet": 976.33},
    },
    "table2": {
        "planar2": {"rs": 4.65, "ann": 62.20, "ddpg": 90.33, "robkinet": 99.25},
        "ammr-dc": {"rs": 3.22, "ann": 51.30, "ddpg": 77.62, "robkinet": 96.67},
        "ammr-wbc": {"rs": "< 0.33", "ann": "< 5", "ddpg": 72.55, "robkinet": 98.40},
    },
}


def base_config(scn_name: str, method: str, b: Budget) -> TrainConfig:
    return TrainConfig(scenario=scn_name, method=method, epochs=b.cap(scn_name, method),
                       n_train=b.n_train, n_eval=b.n_eval, hidden=b.hidden)


def tune(scn_name: str, method: str, b: Budget, out: Path, progress: bool = False) -> TrainConfig:
    """Grid over learning rate × batch size, ``b.tune_epochs`` epochs per trial, seed 0; the
    winner has the highest DRP at the trial's end. Cached in ``out/tuning``."""
    path = out / "tuning" / f"{scn_name}-{method}.json"
    base = base_config(scn_name, method, b)
    if path.exists():
        return base.replace(**json.loads(path.read_text())["best"])
    trials = []
    for lr in b.lrs:
        for bs in b.batch_sizes:
            cfg = base.replace(lr=lr, batch_size=bs, epochs=b.tune_epochs, grad_pca=0)
            t0 = time.perf_counter()
            h = fit(make_sampler(method), make_scenario(scn_name), cfg, progress=progress)
            trials.append({"lr": lr, "batch_size": bs, "drp": h[-1]["drp"],
                           "accuracy": h[-1]["accuracy"], "seconds": time.perf_counter() - t0})
    best = max(trials, key=lambda t: t["drp"])
    atomic_write_json(path, {"scenario": scn_name, "method": method, "budget": b.name,
                             "searched": {"lr": list(b.lrs), "batch_size": list(b.batch_sizes),
                                          "epochs_per_trial": b.tune_epochs},
                             "trials": trials,
                             "best": {"lr": best["lr"], "batch_size": best["batch_size"]}})
    return base.replace(lr=best["lr"], batch_size=best["batch_size"])


def trained_run(scn_name: str, method: str, seed: int, b: Budget, out: Path,
                progress: bool = True, stop_at_drp: float | None = None):
    """The tuned method trained with ``seed``: loaded if finished, resumed if interrupted.

    With ``stop_at_drp`` the run may end at the first epoch reaching that DRP (it stays
    resumable); otherwise it trains to the budget's cap."""
    cfg = (tune(scn_name, method, b, out) if method in TRAINABLE
           else base_config(scn_name, method, b)).replace(seed=seed)
    run = out / "runs" / f"{method}-{scn_name}-s{seed}"
    if (run / MODEL).exists() or (stop_at_drp is not None and _reached(run, stop_at_drp)):
        history = json.loads((run / METRICS).read_text())["history"]
        return (load_run(run) if (run / MODEL).exists() else None), history
    sampler = make_sampler(method)
    history = fit(sampler, make_scenario(scn_name), cfg, out_dir=run,
                  resume=(run / CHECKPOINT).exists(), progress=progress, stop_at_drp=stop_at_drp)
    return sampler, history


def _reached(run: Path, threshold: float) -> bool:
    if not (run / METRICS).exists():
        return False
    return any(r["drp"] >= threshold for r in json.loads((run / METRICS).read_text())["history"])


def table1(scn_name: str, seeds: int, b: Budget, out: Path, progress: bool = True,
           skip_after_miss: bool = False) -> list[dict]:
    """Epochs (and steps, samples, seconds) to 98 % DRP per trainable method, mean over seeds.

    With ``skip_after_miss`` a method whose seed 0 did not reach 98 % DRP within its cap does
    not train its other seeds (its mean is undefined whatever they do); those seeds are listed
    as skipped. Seeds already trained are always used."""
    seeds = check_count(seeds, "seeds", minimum=1)
    rows = []
    for method in TRAINABLE:
        # seed 0 trains to the cap (table 2 uses it); the others stop once they reach 98 % DRP
        per, skipped = [], []
        for s in range(seeds):
            run = out / "runs" / f"{method}-{scn_name}-s{s}"
            if (s > 0 and skip_after_miss and per[0]["epochs_to_98_drp"] is None
                    and not (run / METRICS).exists()):
                skipped.append(s)
                continue
            per.append(summarize(trained_run(scn_name, method, s, b, out, progress,
                                             stop_at_drp=None if s == 0 else 0.98)[1]))
        trained = iter(per)
        # per seed, in seed order (None: not reached, or not run when listed in seeds_skipped)
        e = [None if s in skipped else next(trained)["epochs_to_98_drp"] for s in range(seeds)]
        reached = all(x is not None for x in e)

        def mean(key, per=per, reached=reached):
            return sum(p[key] for p in per) / len(per) if reached else None

        rows.append({
            "scenario": scn_name, "method": method, "budget": b.name,
            "epochs_cap": b.cap(scn_name, method),
            "epochs_to_98_drp": {"mean": mean("epochs_to_98_drp"), "per_seed": e},
            "steps_to_98_drp": mean("steps_to_98_drp"),
            "samples_to_98_drp": mean("samples_to_98_drp"),
            "seconds_to_98_drp": mean("seconds_to_98_drp"),
            "final_drp_seed0": per[0]["final_drp"],
            "epochs_trained": [p["final_epoch"] for p in per],
            "seeds_skipped": skipped,
            "paper_epochs": PAPER["table1"].get(scn_name, {}).get(method),
        })
    ddpg = next(r for r in rows if r["method"] == "ddpg")["epochs_to_98_drp"]["mean"]
    for r in rows:
        r["factor_vs_ddpg"] = optimisation_factor(ddpg, r["epochs_to_98_drp"]["mean"])
    return rows


def table2(scn_name: str, b: Budget, out: Path, progress: bool = True) -> list[dict]:
    """Sampling accuracy on ``b.n_test`` held-out targets at attempt 1 and within 300."""
    targets = make_scenario(scn_name).sample_targets(b.n_test, seed=HELD_OUT_SEED)
    rows = []
    for method in METHOD_NAMES:
        sampler, _ = trained_run(scn_name, method, 0, b, out, progress)
        one = evaluate(sampler, targets, attempts=1)
        many = evaluate(sampler, targets, attempts=b.attempts)
        rows.append({"scenario": scn_name, "method": method, "budget": b.name,
                     "accuracy_at_1": one["accuracy"], "accuracy_at_300": many["accuracy"],
                     "n_targets": b.n_test, "attempts": b.attempts,
                     "p99_error_mm_at_1": 1e3 * one["position_error_m"]["p99"],
                     "paper_accuracy_percent": PAPER["table2"].get(scn_name, {}).get(method)})
    return rows
