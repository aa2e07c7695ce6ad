"""Hyperparameter search with Ray Tune: the paper's 3 MLP structures × 6 learning rates × 8 batch sizes.

Every trial is an ordinary run directory trained by :func:`robkinet.training.fit`; after each
epoch's checkpoint it reports DRP and accuracy to Ray, whose ASHA scheduler stops poor trials
early. Ray starts locally with this machine's CPUs, or joins a running cluster (``address``).

Layout of the output directory ``out``:

- ``search.json``: what is searched (scenario, method, budget, metric, points, base config);
  a later call on the same ``out`` must ask for the same search, and resumes it.
- ``ray/``: Ray Tune's experiment (``Tuner.restore`` continues it after an interruption).
- ``runs/<point>/``: one run directory per trial (resumable like any ``robkinet train`` run).
- ``trials.csv``, ``trials.md``: every trial, with its status and error, if any.
- ``best.json``: ``{"config": <the winner's TrainConfig>, ...}``, which
  ``robkinet train --config best.json`` reads (written once every trial has ended).

Needs the ``tune`` extra (``pip install 'robkinet[tune]'``); nothing here imports Ray at
module level.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import os
import random
from dataclasses import dataclass
from pathlib import Path

from ..checkpoint import atomic_write_bytes, atomic_write_json
from ..config import TrainConfig
from ..errors import InvalidInputError, RobkinetError, RunDirectoryError, UnknownNameError
from .budgets import budget as get_budget

__all__ = ["SearchSpace", "PAPER_SPACE", "SPACES", "SearchOutcome", "run_search", "search_spec",
           "METRICS", "SEARCH", "TRIALS", "BEST"]

SEARCH, TRIALS, BEST, EXPERIMENT, RUNS = "search.json", "trials", "best.json", "ray", "runs"
#: metrics a search can rank trials by (higher is better for both)
METRICS = ("drp", "accuracy")
#: what each trial reports to Ray after every epoch (from the training history row)
REPORTED = ("epoch", "drp", "accuracy", "loss", "mean_error_m", "p99_error_m", "steps", "samples",
            "train_seconds")


@dataclass(frozen=True)
class SearchSpace:
    """A grid of MLP structures × learning rates × batch sizes (every other field is fixed)."""

    structures: tuple[tuple[int, ...], ...]
    lrs: tuple[float, ...]
    batch_sizes: tuple[int, ...]

    @property
    def shape(self) -> tuple[int, int, int]:
        return len(self.structures), len(self.lrs), len(self.batch_sizes)

    @property
    def size(self) -> int:
        a, b, c = self.shape
        return a * b * c

    def points(self) -> list[dict]:
        """Every grid point as ``{"hidden": [...], "lr": ..., "batch_size": ...}``, in grid order."""
        return [{"hidden": list(h), "lr": float(lr), "batch_size": int(bs)}
                for h, lr, bs in itertools.product(self.structures, self.lrs, self.batch_sizes)]

    def sample(self, k: int | None, seed: int = 0) -> list[dict]:
        """``k`` distinct grid points drawn with ``seed`` (kept in grid order); all when ``k`` is None."""
        pts = self.points()
        if k is None:
            return pts
        if not 1 <= k <= len(pts):
            raise InvalidInputError(f"num_samples: expected 1..{len(pts)} (the grid's size), got {k}")
        keep = sorted(random.Random(seed).sample(range(len(pts)), k))
        return [pts[i] for i in keep]


#: The paper tuned RobKiNet and the ANN over "three network structures, six different learning
#: rates, and eight batch sizes" (Sec. 4) without listing them; these are our choices: the
#: shipped 3 × 256 MLP with a narrower and a deeper, wider one; learning rates in half-decade
#: steps around the shipped 3e-3; batch sizes in powers of two from 32 to 4096.
PAPER_SPACE = SearchSpace(
    structures=((128, 128), (256, 256, 256), (512, 512, 512, 512)),
    lrs=(1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2),
    batch_sizes=(32, 64, 128, 256, 512, 1024, 2048, 4096),
)
#: Search space per budget: ``full`` is the paper's grid; ``smoke`` a 1 × 2 × 2 grid for CI.
#: Trial length, training/evaluation sizes and ASHA's grace period come from the budget.
SPACES = {
    "full": PAPER_SPACE,
    "smoke": SearchSpace(structures=((32, 32),), lrs=(1e-3, 3e-3), batch_sizes=(128, 256)),
}


@dataclass(frozen=True)
class SearchOutcome:
    """What :func:`run_search` found: every trial's row, the winner, whether every trial ended."""

    rows: list[dict]
    best: TrainConfig | None
    complete: bool
    out: Path


def search_spec(scenario: str, method: str, budget: str = "smoke", *, num_samples: int | None = None,
                space: SearchSpace | None = None, overrides: dict | None = None,
                metric: str = "drp") -> dict:
    """The search's full description (saved as ``search.json``); checks every name first.

    Each trial trains ``base`` (the comparison's config for this budget with 1 torch thread,
    no gradient PCA, and ``overrides``) with one point's ``hidden``, ``lr`` and ``batch_size``,
    for ``base.epochs`` epochs (the budget's cap for the method) unless ASHA stops it.
    """
    from ..methods import TRAINABLE
    from ..scenarios import scenario as make_scenario
    from .comparison import base_config

    if method not in TRAINABLE:
        raise UnknownNameError("trainable method", str(method), TRAINABLE)
    if metric not in METRICS:
        raise UnknownNameError("metric", str(metric), METRICS)
    make_scenario(scenario)
    b = get_budget(budget)
    space = space if space is not None else SPACES[b.name]
    base = base_config(scenario, method, b).replace(threads=1, grad_pca=0, **(overrides or {}))
    spec = {"scenario": scenario, "method": method, "budget": b.name, "metric": metric,
            "grace_epochs": min(b.tune_epochs, base.epochs), "num_samples": num_samples,
            "space_shape": list(space.shape), "points": space.sample(num_samples),
            "base": base.to_dict()}
    return json.loads(json.dumps(spec))  # as search.json holds it (lists, not tuples)


def point_name(point: dict) -> str:
    """Run-directory name of a grid point, e.g. ``h256x256x256-lr0.003-bs128``."""
    return f"h{'x'.join(str(h) for h in point['hidden'])}-lr{point['lr']:g}-bs{point['batch_size']}"


def trial_config(base: dict, point: dict) -> TrainConfig:
    return TrainConfig.from_dict({**base, **point})


def _trial(config: dict, base: dict, points: dict, runs: str) -> None:
    """Ray trainable: train the grid point ``points[config["point"]]`` through :func:`fit`,
    reporting after every epoch.

    The run directory lives under ``runs`` (shared storage on a cluster), so a trial that Ray
    restarts (after a crash or an interrupted search) resumes from its last complete epoch. The
    last epoch is reported after ``fit`` returns: ASHA stops a trial at ``max_t`` at once, and
    the run directory must get its ``model.ckpt`` and ``metrics.json`` first."""
    from ray import tune

    from ..methods import make_sampler
    from ..scenarios import scenario as make_scenario
    from ..training import CHECKPOINT, METRICS, MODEL, fit

    cfg = trial_config(base, points[config["point"]])
    run = Path(runs) / config["point"]
    first: list[int] = []  # the first epoch this process trains (> 1 after a resume)

    def report(row: dict) -> None:
        if not first:
            first.append(row["epoch"])
        tune.report({**{k: row[k] for k in REPORTED}, "resumed_from": first[0] - 1})

    if (run / MODEL).exists():  # finished before Ray learned of it: report its last epoch
        report(json.loads((run / METRICS).read_text())["history"][-1])
        return

    def report_but_last(row: dict) -> None:
        if row["epoch"] < cfg.epochs:
            report(row)

    history = fit(make_sampler(cfg.method), make_scenario(cfg.scenario), cfg, out_dir=run,
                  resume=(run / CHECKPOINT).exists(), progress=False, on_metrics=report_but_last)
    report(history[-1])


def _ray():
    try:
        import ray
        from ray import tune
    except ImportError:
        raise RobkinetError("the tune verb needs Ray Tune: pip install 'robkinet[tune]'") from None
    return ray, tune


def _connect(ray, address: str | None, num_cpus: int | None) -> bool:
    """Start local Ray (``num_cpus``, default: all) or join ``address``; False if already up."""
    if ray.is_initialized():  # the caller's session (a notebook, a test fixture)
        return False
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if address:
        ray.init(address=address, log_to_driver=False)
    else:
        # "local": a new instance even where `ray start` left a cluster (live or stale) behind
        ray.init(address="local", num_cpus=num_cpus or os.cpu_count() or 1, include_dashboard=False,
                 object_store_memory=100 * 2**20, log_to_driver=False)
    return True


def _check_out(out: Path, spec: dict) -> bool:
    """True when ``out`` already holds this search (resume); raise if it holds something else."""
    path = out / SEARCH
    if path.exists():
        try:
            saved = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise RunDirectoryError(f"{path} is not readable JSON ({exc})") from None
        if saved != spec:
            diff = ", ".join(k for k in spec if saved.get(k) != spec[k])
            raise RunDirectoryError(f"{out} holds a different search (differs in: {diff}); "
                                    "choose another --out (nothing was changed)")
        return True
    if out.exists() and any(out.iterdir()):
        raise RunDirectoryError(f"{out} is not empty and holds no {SEARCH}; choose another --out")
    return False


def run_search(scenario: str, method: str, budget: str = "smoke", out: str | Path = "runs/tune", *,
               address: str | None = None, num_samples: int | None = None,
               num_cpus: int | None = None, space: SearchSpace | None = None,
               overrides: dict | None = None, metric: str = "drp", max_failures: int = 1,
               progress: bool = True) -> SearchOutcome:
    """Search ``space`` (default: the budget's) for ``method`` on ``scenario``; resume if ``out``
    holds the same search.

    Args:
        address: a running Ray cluster (``ray start --head`` prints it); None: local Ray.
        num_samples: search this many distinct grid points drawn with seed 0 (None: all).
        num_cpus: CPUs of the local Ray (None: all of this machine's); ignored with ``address``.
        overrides: TrainConfig fields applied to every trial (e.g. ``{"n_train": 4096}``).
        metric: the trial's last reported ``drp`` or ``accuracy`` decides the winner, among the
            trials that trained every epoch (ASHA let them finish); only when none did, among
            the trials ASHA stopped early (their last DRP comes from fewer epochs).
        max_failures: times Ray retries a crashed trial (it resumes from its run directory);
            a trial still failing is recorded with its error and the others go on. A resumed
            search keeps the value it started with (Ray restores its run config).
    """
    spec = search_spec(scenario, method, budget, num_samples=num_samples, space=space,
                       overrides=overrides, metric=metric)
    out = Path(out).resolve()
    resume = _check_out(out, spec)
    ray, tune = _ray()
    from ray.tune.schedulers import ASHAScheduler

    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / SEARCH, spec)
    base = spec["base"]
    trainable = tune.with_resources(
        tune.with_parameters(_trial, base=base, points={point_name(p): p for p in spec["points"]},
                             runs=str(out / RUNS)), {"cpu": base["threads"]})
    started = _connect(ray, address, num_cpus)
    try:
        exp = out / EXPERIMENT
        if resume and tune.Tuner.can_restore(str(exp)):
            tuner = tune.Tuner.restore(str(exp), trainable, resume_errored=True)
        else:
            tuner = tune.Tuner(
                trainable,
                param_space={"point": tune.grid_search([point_name(p) for p in spec["points"]])},
                tune_config=tune.TuneConfig(
                    metric=metric, mode="max",
                    scheduler=ASHAScheduler(time_attr="epoch", max_t=base["epochs"],
                                            grace_period=spec["grace_epochs"], reduction_factor=3)),
                run_config=tune.RunConfig(
                    name=EXPERIMENT, storage_path=str(out), verbose=1 if progress else 0,
                    failure_config=tune.FailureConfig(max_failures=max_failures)),
            )
        results = tuner.fit()
        # the statuses as saved for a restore: after an interruption, Ray's in-memory trials read
        # TERMINATED although they stopped mid-run
        saved = {t.trial_id: t.status for t in tune.ExperimentAnalysis(str(exp)).trials}
        rows = _rows(results, spec, saved)
    finally:
        if started:
            ray.shutdown()
    complete = all(r["status"] in ("complete", "stopped early", "error") for r in rows)
    best = _best(rows, spec) if complete else None
    _write_outputs(out, spec, rows, best)
    return SearchOutcome(rows, trial_config(base, best["point"]) if best else None, complete, out)


def _error_line(err) -> str:
    cause = getattr(err, "cause", None) or err
    text = str(cause).strip().splitlines()
    return f"{type(cause).__name__}: {text[0] if text else ''}"[:300]


def _rows(results, spec: dict, saved: dict) -> list[dict]:
    # ResultGrid lists its results in the order of its trials; a Result lacks the trial's status,
    # and its config when the trial has reported nothing yet
    trials = getattr(getattr(results, "_experiment_analysis", None), "trials", None) or [None] * len(results)
    order = {point_name(p): i for i, p in enumerate(spec["points"])}
    max_epochs = spec["base"]["epochs"]
    rows = []
    points = {point_name(p): p for p in spec["points"]}
    for res, trial in zip(results, trials, strict=True):
        st = saved.get(getattr(trial, "trial_id", None), getattr(trial, "status", None))
        point = points[(res.config or getattr(trial, "config", {}))["point"]]
        m = res.metrics or {}
        df = res.metrics_dataframe
        drps = ([] if df is None or "drp" not in df else
                [(int(e), float(d)) for e, d in zip(df["epoch"], df["drp"], strict=True)])
        epoch = m.get("epoch")
        if res.error is not None:
            state = "error"
        elif st not in (None, "TERMINATED"):  # PENDING, RUNNING, PAUSED
            state = "unfinished"
        elif epoch == max_epochs:
            state = "complete"
        else:
            state = "stopped early" if epoch is not None else "unfinished"
        rows.append({
            "trial": point_name(point), "hidden": "x".join(str(h) for h in point["hidden"]),
            "lr": point["lr"], "batch_size": point["batch_size"], "status": state,
            "epochs": epoch, "drp": m.get("drp"), "accuracy": m.get("accuracy"),
            "best_drp": max((d for _, d in drps), default=None),
            "epochs_to_98_drp": next((e for e, d in drps if d >= 0.98), None),
            "train_seconds": m.get("train_seconds"), "resumed_from": m.get("resumed_from"),
            "error": _error_line(res.error) if res.error is not None else "",
            "point": point,
        })
    rows.sort(key=lambda r: order.get(r["trial"], len(order)))
    return rows


def _best(rows: list[dict], spec: dict) -> dict | None:
    metric = spec["metric"]
    other = "accuracy" if metric == "drp" else "drp"
    pool = [r for r in rows if r["status"] == "complete" and r[metric] is not None] or \
           [r for r in rows if r["status"] != "error" and r[metric] is not None]
    return max(pool, key=lambda r: (r[metric], r[other] or 0.0), default=None)


COLUMNS = ("trial", "hidden", "lr", "batch_size", "status", "epochs", "drp", "accuracy", "best_drp",
           "epochs_to_98_drp", "train_seconds", "resumed_from", "error")


def _write_outputs(out: Path, spec: dict, rows: list[dict], best: dict | None) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    atomic_write_bytes(out / f"{TRIALS}.csv", buf.getvalue().encode())
    atomic_write_bytes(out / f"{TRIALS}.md", _markdown(spec, rows, best).encode())
    if best is not None:
        cfg = trial_config(spec["base"], best["point"])
        atomic_write_json(out / BEST, {
            "config": cfg.to_dict(), "trial": {k: best[k] for k in COLUMNS},
            "search": {k: spec[k] for k in ("scenario", "method", "budget", "metric", "space_shape",
                                           "num_samples", "grace_epochs")},
            "train": f"robkinet train --config {out / BEST} --out runs/{cfg.method}-{cfg.scenario}-best",
        })


def _fmt(v, pct=False):
    if v is None or v == "":
        return "—"
    if pct:
        return f"{100 * v:.2f} %"
    return f"{v:g}" if isinstance(v, float) else str(v)


def _markdown(spec: dict, rows: list[dict], best: dict | None) -> str:
    a, b, c = spec["space_shape"]
    head = (f"# Tuning {spec['method']} on {spec['scenario']} (budget {spec['budget']})\n\n"
            f"Grid {a} structures × {b} learning rates × {c} batch sizes; {len(spec['points'])} "
            f"trials of up to {spec['base']['epochs']} epochs, ASHA grace {spec['grace_epochs']} "
            f"epochs; winner by last {spec['metric']}: "
            f"{best['trial'] if best else '— (search not finished or every trial failed)'}.\n\n")
    lines = ["| trial | hidden | lr | batch | status | epochs | DRP | accuracy | best DRP | "
             "epochs to 98 % DRP | train s | error |", "|" + "---|" * 12]
    for r in rows:
        mark = " **best**" if best is not None and r["trial"] == best["trial"] else ""
        lines.append(
            f"| {r['trial']}{mark} | {r['hidden']} | {r['lr']:g} | {r['batch_size']} | {r['status']} | "
            f"{_fmt(r['epochs'])} | {_fmt(r['drp'], True)} | {_fmt(r['accuracy'], True)} | "
            f"{_fmt(r['best_drp'], True)} | {_fmt(r['epochs_to_98_drp'])} | "
            f"{_fmt(None if r['train_seconds'] is None else round(r['train_seconds'], 1))} | "
            f"{r['error'].replace('|', '/') or '—'} |")
    return head + "\n".join(lines) + "\n"
