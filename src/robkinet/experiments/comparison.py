"""Tables 1 and 2: every method on the same targets, with equal tuning budgets.

Each trainable method is tuned first, on the built-in equal grid (:func:`tune`: learning rate
× batch size, the same points and trial count for every method; DDPG's each also carry one
of its knob combinations) or from ``robkinet tune`` outputs (``from_tune``). Table 1 trains
each method's winner by ``epochs98`` (the fewest epochs to 98 % DRP, what it measures),
Table 2 its winner by ``accuracy`` (:data:`SELECT`).

Layout under ``out``: ``tuning/<scenario>-<method>.json`` (every trial and the winner by each
metric), ``runs/<method>-<scenario>-<point>-s<seed>/`` (ordinary run directories: resumable,
shared by both tables where their configurations agree), ``table1.json|md`` and
``table2.json|md``.
"""

from __future__ import annotations

import itertools
import json
import time
from pathlib import Path

from ..checkpoint import atomic_write_json
from ..config import TrainConfig, load_config
from ..errors import InvalidInputError, RunDirectoryError
from ..methods import METHOD_NAMES, TRAINABLE, make_sampler
from ..metrics import optimisation_factor
from ..scenarios import HELD_OUT_SEED
from ..scenarios import scenario as make_scenario
from ..training import CHECKPOINT, CONFIG, METRICS, MODEL, evaluate, fit, load_run, summarize
from ..validation import check_count
from .budgets import METHOD_KNOBS, Budget, base_config, with_knobs
from .tuning import METRICS as SELECTIONS
from .tuning import best_trial, epochs_to_98, point_name, point_of, tuned_point

__all__ = ["PAPER", "SELECT", "grid_points", "tune", "method_config", "run_dir", "trained_run",
           "table1", "table2"]

#: which tuning winner each table trains: Table 1 measures epochs to 98 % DRP, Table 2 accuracy
SELECT = {"table1": "epochs98", "table2": "accuracy"}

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


def grid_points(method: str, b: Budget) -> list[dict]:
    """The built-in equal grid of ``method``: ``b.lrs × b.batch_sizes`` points ``{"lr", "batch_size"}``
    in grid order, as many for every method; DDPG's each carry one of its knob combinations
    (``budgets.with_knobs``, seed 0), drawn from lr × batch × noise × tau."""
    return with_knobs([{"lr": float(lr), "batch_size": int(bs)}
                       for lr, bs in itertools.product(b.lrs, b.batch_sizes)], method)


def _searched(method: str, b: Budget) -> dict:
    """What the built-in grid of ``method`` searches (a cache must hold the same)."""
    points = grid_points(method, b)
    return json.loads(json.dumps({
        "lr": list(b.lrs), "batch_size": list(b.batch_sizes), "knobs": METHOD_KNOBS.get(method, {}),
        "points": points, "trials": len(points), "epochs_per_trial": b.tune_epochs, "seed": 0}))


def _grid_search(scn_name: str, method: str, b: Budget, out: Path, progress: bool) -> dict:
    """Every trial of the built-in grid and the winner by each metric; read from
    ``out/tuning/<scenario>-<method>.json`` if there, else trained (``b.tune_epochs`` epochs per
    trial, seed 0) and written there."""
    path = out / "tuning" / f"{scn_name}-{method}.json"
    searched = _searched(method, b)
    if path.exists():
        saved = json.loads(path.read_text())
        if saved.get("searched") != searched or set(saved.get("best", {})) != set(SELECTIONS):
            knobs = "".join(f" × {k}" for k in searched["knobs"])
            raise RunDirectoryError(
                f"{path} holds another tuning search than today's equal grid ({searched['trials']} "
                f"points of lr × batch_size{knobs}, a winner by each of {', '.join(SELECTIONS)}); "
                "delete it to tune again, or choose another --out")
        return saved
    base = base_config(scn_name, method, b)
    trials = []
    for point in searched["points"]:
        cfg = base.replace(**point, epochs=b.tune_epochs, grad_pca=0)
        t0 = time.perf_counter()
        h = fit(make_sampler(method), make_scenario(scn_name), cfg, progress=progress)
        trials.append({**point, "status": "complete", "epochs": h[-1]["epoch"],
                       "drp": h[-1]["drp"], "accuracy": h[-1]["accuracy"],
                       "epochs_to_98_drp": epochs_to_98([(r["epoch"], r["drp"]) for r in h]),
                       "seconds": time.perf_counter() - t0})
    keys = list(searched["points"][0])
    best = {m: {k: best_trial(trials, m)[k] for k in keys} for m in SELECTIONS}
    doc = {"scenario": scn_name, "method": method, "budget": b.name, "searched": searched,
           "trials": trials, "best": best}
    atomic_write_json(path, doc)
    return json.loads(json.dumps(doc))


def tune(scn_name: str, method: str, b: Budget, out: Path, progress: bool = False,
         select: str = "drp") -> TrainConfig:
    """``method``'s winner by ``select`` (``tuning.METRICS``) on the built-in equal grid
    (:func:`grid_points`, ``b.tune_epochs`` epochs per trial, seed 0). Cached in ``out/tuning``."""
    return base_config(scn_name, method, b).replace(
        **_grid_search(scn_name, method, b, out, progress)["best"][select])


def method_config(scn_name: str, method: str, b: Budget, out: Path, select: str,
                  from_tune: Path | None = None, progress: bool = False) -> tuple[TrainConfig, dict]:
    """The config a table trains for ``method`` (seed 0), and where it came from.

    A trainable method's tuned fields (``tuning.tuned_fields``) are its winner by ``select``:
    from ``from_tune/<method>/`` (``tuning.tuned_point``) when given, else from the built-in
    grid (:func:`tune`); caps, sizes and every other field stay the budget's. The record is
    ``{"selected_by", "source", "point"}`` (RS: untuned, ``point`` empty)."""
    base = base_config(scn_name, method, b)
    if method not in TRAINABLE:
        return base, {"selected_by": None, "source": "untuned", "point": {}}
    if from_tune is not None:
        point, path = tuned_point(from_tune, scn_name, method, b.name, select)
        source = str(path)
    else:
        cfg = tune(scn_name, method, b, out, progress, select)
        point, source = point_of(cfg, method), str(out / "tuning" / f"{scn_name}-{method}.json")
    return base.replace(**point), {"selected_by": select, "source": source, "point": point}


def run_dir(out: Path, cfg: TrainConfig) -> Path:
    """``out/runs/<method>-<scenario>[-<point>]-s<seed>``: named by the tuned point, so two
    tables share a run only when they train the same configuration."""
    tag = f"-{point_name(point_of(cfg, cfg.method))}" if cfg.method in TRAINABLE else ""
    return out / "runs" / f"{cfg.method}-{cfg.scenario}{tag}-s{cfg.seed}"


def trained_run(cfg: TrainConfig, out: Path, progress: bool = True,
                stop_at_drp: float | None = None, past: int = 0):
    """``cfg`` trained in :func:`run_dir`: loaded if finished, resumed if interrupted.

    With ``stop_at_drp`` the run may end ``past`` epochs after the first epoch reaching that
    DRP (it stays resumable; at the cap at the latest); otherwise it trains to the budget's
    cap. A run directory holding another config is refused."""
    run = run_dir(out, cfg)
    saved = load_config(run / CONFIG) if (run / CONFIG).exists() else cfg
    if saved != cfg:
        diff = ", ".join(k for k, v in cfg.to_dict().items() if saved.to_dict()[k] != v)
        raise RunDirectoryError(f"{run} was trained with another config (differs in: {diff}); "
                                "delete it or choose another --out")
    history = json.loads((run / METRICS).read_text())["history"] if (run / METRICS).exists() else []
    stop = _stop_epoch(history, stop_at_drp, past, cfg.epochs)
    if (run / MODEL).exists() or (stop is not None and history[-1]["epoch"] >= stop):
        return (load_run(run) if (run / MODEL).exists() else None), history
    sampler, scn = make_sampler(cfg.method), make_scenario(cfg.scenario)
    if stop is None:
        history = fit(sampler, scn, cfg, out_dir=run, resume=(run / CHECKPOINT).exists(),
                      progress=progress, stop_at_drp=stop_at_drp)
        stop = _stop_epoch(history, stop_at_drp, past, cfg.epochs)
    if stop is not None and history[-1]["epoch"] < stop:  # the epochs past the threshold
        sampler = make_sampler(cfg.method)
        history = fit(sampler, scn, cfg, out_dir=run, resume=True, progress=progress,
                      stop_after=stop)
    return sampler, history


def _stop_epoch(history: list[dict], threshold: float | None, past: int, cap: int) -> int | None:
    """The epoch a run stopping ``past`` epochs after reaching ``threshold`` DRP ends at (at
    most ``cap``); None without ``threshold`` or while ``history`` has not reached it."""
    if threshold is None:
        return None
    first = next((r["epoch"] for r in history if r["drp"] >= threshold), None)
    return None if first is None else min(first + past, cap)


def _configs(scn_name: str, methods, b: Budget, out: Path, select: str,
             from_tune: Path | None) -> dict[str, tuple[TrainConfig, dict]]:
    """:func:`method_config` of every method, all resolved before any table run trains (a
    missing ``from_tune`` file fails first)."""
    return {m: method_config(scn_name, m, b, out, select, from_tune) for m in methods}


def table1(scn_name: str, seeds: int, b: Budget, out: Path, progress: bool = True,
           skip_after_miss: bool = False, from_tune: Path | None = None,
           methods: tuple[str, ...] = TRAINABLE) -> list[dict]:
    """Epochs (and steps, samples, seconds) to 98 % DRP per trainable method, mean over seeds,
    each method trained with its winner by ``epochs98`` (built-in grid, or ``from_tune``).

    Seed 0 trains to the cap, or, when the budget sets ``past_98_epochs``, until that many
    epochs past its first epoch at 98 % DRP (its final DRP is read there); the other seeds
    stop at their first epoch at 98 % DRP. With ``skip_after_miss`` a method whose seed 0 did
    not reach 98 % DRP within its cap does not train its other seeds (its mean is undefined
    whatever they do); those seeds are listed as skipped. Seeds already trained are always
    used. ``methods`` (default: every trainable one, in order) must include DDPG, which the
    factor is measured against."""
    seeds = check_count(seeds, "seeds", minimum=1)
    if "ddpg" not in methods or not set(methods) <= set(TRAINABLE):
        raise InvalidInputError(f"methods: expected trainable ones including ddpg, got {methods}")
    configs = _configs(scn_name, methods, b, out, SELECT["table1"], from_tune)
    rows = []
    for method in methods:
        cfg, tuning = configs[method]
        per, skipped = [], []
        for s in range(seeds):
            if (s > 0 and skip_after_miss and per[0]["epochs_to_98_drp"] is None
                    and not (run_dir(out, cfg.replace(seed=s)) / METRICS).exists()):
                skipped.append(s)
                continue
            per.append(summarize(trained_run(cfg.replace(seed=s), out, progress,
                                             **_seed_stop(s, b))[1]))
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
            "seed0_past_98_epochs": b.past_98_epochs,
            "seeds_skipped": skipped, "tuning": tuning,
            "paper_epochs": PAPER["table1"].get(scn_name, {}).get(method),
        })
    ddpg = next(r for r in rows if r["method"] == "ddpg")["epochs_to_98_drp"]["mean"]
    for r in rows:
        r["factor_vs_ddpg"] = optimisation_factor(ddpg, r["epochs_to_98_drp"]["mean"])
    return rows


def _seed_stop(seed: int, b: Budget) -> dict:
    """:func:`trained_run`'s stopping rule of a Table 1 seed: the others stop at 98 % DRP; seed
    0 to the cap, or ``b.past_98_epochs`` past its first epoch at 98 % DRP."""
    if seed > 0:
        return {"stop_at_drp": 0.98}
    if b.past_98_epochs is None:
        return {"stop_at_drp": None}
    return {"stop_at_drp": 0.98, "past": b.past_98_epochs}


def table2(scn_name: str, b: Budget, out: Path, progress: bool = True,
           from_tune: Path | None = None) -> list[dict]:
    """Sampling accuracy on ``b.n_test`` held-out targets at attempt 1 and within 300, each
    trainable method trained (seed 0, to its cap) with its winner by ``accuracy``."""
    configs = _configs(scn_name, METHOD_NAMES, b, out, SELECT["table2"], from_tune)
    targets = make_scenario(scn_name).sample_targets(b.n_test, seed=HELD_OUT_SEED)
    rows = []
    for method in METHOD_NAMES:
        cfg, tuning = configs[method]
        sampler, _ = trained_run(cfg, out, progress)
        one = evaluate(sampler, targets, attempts=1)
        many = evaluate(sampler, targets, attempts=b.attempts)
        rows.append({"scenario": scn_name, "method": method, "budget": b.name,
                     "accuracy_at_1": one["accuracy"], "accuracy_at_300": many["accuracy"],
                     "n_targets": b.n_test, "attempts": b.attempts,
                     "p99_error_mm_at_1": 1e3 * one["position_error_m"]["p99"], "tuning": tuning,
                     "paper_accuracy_percent": PAPER["table2"].get(scn_name, {}).get(method)})
    return rows
