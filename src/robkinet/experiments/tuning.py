"""Hyperparameter search with Ray Tune: the paper's 3 MLP structures × 6 learning rates × 8 batch sizes.

Every trial is an ordinary run directory trained by :func:`robkinet.training.fit`; after each
epoch's checkpoint it reports DRP and accuracy to Ray, whose ASHA scheduler stops poor trials
early. Ray starts locally with this machine's CPUs, or joins a running cluster (``address``).

The budget is equal for every trainable method: the same number of trials (by default the
shared grid's size, 144 at ``full``), the same shared points and the same trial length
(:meth:`~robkinet.experiments.budgets.Budget.search_epochs`: at ``full`` on planar2 the first
100 epochs of the 1,000-epoch cap's learning-rate schedule, so a trial trains exactly the
first epochs of the Table 1 run of its configuration). A method with knobs of its own
(DDPG: exploration noise, soft-update rate; ``budgets.METHOD_KNOBS``) draws each trial's
combination of them with the point, from its larger grid.

Layout of the output directory ``out``:

- ``search.json``: what is searched (scenario, method, budget, metric, trials, points, base
  config); a later call on the same ``out`` must ask for the same search, and resumes it.
- ``ray/``: Ray Tune's experiment (``Tuner.restore`` continues it after an interruption).
- ``runs/<point>/``: one run directory per trial (resumable like any ``robkinet train`` run).
- ``trials.csv``, ``trials.md``: every trial, with its status and error, if any.
- ``best_<metric>.json`` for every metric of :data:`METRICS` (``best_epochs98.json`` feeds
  Table 1, ``best_accuracy.json`` Table 2: ``robkinet reproduce ... --from-tune``), and
  ``best.json``, the winner by the search's own ``metric``: ``{"config": <the winner's
  TrainConfig>, ...}``, which ``robkinet train --config`` reads (written once every trial has
  ended).

Needs the ``tune`` extra (``pip install 'robkinet[tune]'``); nothing here imports Ray at
module level.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
import os
import random
from dataclasses import dataclass, field
from pathlib import Path

from ..checkpoint import atomic_write_bytes, atomic_write_json
from ..config import TrainConfig
from ..errors import InvalidInputError, RobkinetError, RunDirectoryError, UnknownNameError
from ..metrics import epochs_to
from .budgets import METHOD_KNOBS, base_config, knob_combinations, with_knobs
from .budgets import budget as get_budget

__all__ = ["SearchSpace", "PAPER_SPACE", "SPACES", "SearchOutcome", "run_search", "search_spec",
           "METRICS", "SEARCH", "TRIALS", "BEST", "best_file", "best_trial", "epochs_to_98",
           "point_name", "point_of", "trial_config", "trial_row", "tuned_fields", "tuned_point"]

SEARCH, TRIALS, BEST, EXPERIMENT, RUNS = "search.json", "trials", "best.json", "ray", "runs"
#: what a search can rank trials by: the last ``drp``, the last ``accuracy`` (higher is better),
#: ``epochs98``: the fewest epochs to 98 % DRP (what Table 1 measures)
METRICS = ("drp", "accuracy", "epochs98")
#: the DRP (fraction of the untrained mean error removed) that ``epochs98`` counts epochs to
DRP_98 = 0.98
#: what each trial reports to Ray after every epoch (from the training history row)
REPORTED = ("epoch", "drp", "accuracy", "loss", "mean_error_m", "p99_error_m", "steps", "samples",
            "train_seconds")
SHARED = ("hidden", "lr", "batch_size")  # the fields every method's search varies


def best_file(metric: str) -> str:
    """File name of the winner by ``metric``, e.g. ``best_epochs98.json``."""
    return f"best_{metric}.json"


def tuned_fields(method: str) -> tuple[str, ...]:
    """The TrainConfig fields a search of ``method`` varies: the shared ones, then its knobs."""
    return (*SHARED, *METHOD_KNOBS.get(method, {}))


def point_of(config: TrainConfig | dict, method: str) -> dict:
    """The grid point of ``config`` (a TrainConfig or its dict): its :func:`tuned_fields`."""
    data = config.to_dict() if isinstance(config, TrainConfig) else config
    point = {k: data[k] for k in tuned_fields(method)}
    return {**point, "hidden": list(point["hidden"])}


def epochs_to_98(history: list[tuple[int, float]]) -> int | None:
    """First epoch whose DRP reaches 98 %, from ``(epoch, drp)`` pairs (a trial's reported rows,
    in any order; an epoch reported twice keeps its last value); None when no row does, e.g. a
    trial ASHA stopped before it got there."""
    rows = dict(sorted(history, key=lambda r: r[0])) if history else {}
    return epochs_to(list(rows.values()), DRP_98, list(rows))


@dataclass(frozen=True)
class SearchSpace:
    """A grid of MLP structures × learning rates × batch sizes, shared by every method; a
    method's own knobs (``budgets.METHOD_KNOBS``) ride on its points (every other field is
    fixed)."""

    structures: tuple[tuple[int, ...], ...]
    lrs: tuple[float, ...]
    batch_sizes: tuple[int, ...]

    @property
    def shape(self) -> tuple[int, int, int]:
        return len(self.structures), len(self.lrs), len(self.batch_sizes)

    @property
    def size(self) -> int:
        """Points of the shared grid: the trials of a whole search, for every method."""
        a, b, c = self.shape
        return a * b * c

    def grid_size(self, method: str | None = None) -> int:
        """Points of ``method``'s grid, the shared one × its knob combinations (DDPG: × 15)."""
        return self.size * len(knob_combinations(method or ""))

    def points(self) -> list[dict]:
        """Every shared grid point as ``{"hidden": [...], "lr": ..., "batch_size": ...}``, in grid order."""
        return [{"hidden": list(h), "lr": float(lr), "batch_size": int(bs)}
                for h, lr, bs in itertools.product(self.structures, self.lrs, self.batch_sizes)]

    def sample(self, k: int | None, seed: int = 0, method: str | None = None) -> list[dict]:
        """``k`` distinct shared points drawn with ``seed`` (kept in grid order; all when ``k``
        is None), each with one combination of ``method``'s knobs (``budgets.with_knobs``,
        ``seed``): the same count and the same shared points for every method."""
        pts = self.points()
        if k is not None and not 1 <= k <= len(pts):
            raise InvalidInputError(f"num_samples: expected 1..{len(pts)} (the shared grid's size, "
                                    f"the same for every method), got {k}")
        keep = range(len(pts)) if k is None else sorted(random.Random(seed).sample(range(len(pts)), k))
        return with_knobs([pts[i] for i in keep], method or "", seed)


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
    """What :func:`run_search` found: every trial's row, the winner by the search's metric and
    by each of :data:`METRICS`, whether every trial ended."""

    rows: list[dict]
    best: TrainConfig | None
    complete: bool
    out: Path
    best_by: dict[str, TrainConfig] = field(default_factory=dict)


def search_spec(scenario: str, method: str, budget: str = "smoke", *, num_samples: int | None = None,
                space: SearchSpace | None = None, overrides: dict | None = None,
                metric: str = "drp") -> dict:
    """The search's full description (saved as ``search.json``); checks every name first.

    Each trial trains ``base`` (the comparison's config for this budget with 1 torch thread,
    no gradient PCA, ``budget.search_schedule(scenario)`` epochs, the same for every method,
    and ``overrides``) with one point's ``hidden``, ``lr``, ``batch_size`` and the method's
    knobs for its first ``epochs_per_trial`` epochs (``budget.trial_epochs``, at most
    ``base.epochs``; all of them when it is None), unless ASHA stops it sooner. ``trials``
    (``num_samples``, default the shared grid's size) is the same for every method; ASHA ranks
    trials at its rungs by ``asha_metric``: the last DRP, or the accuracy when ``metric`` is
    ``accuracy``.
    """
    from ..methods import TRAINABLE
    from ..scenarios import scenario as make_scenario

    if method not in TRAINABLE:
        raise UnknownNameError("trainable method", str(method), TRAINABLE)
    if metric not in METRICS:
        raise UnknownNameError("metric", str(metric), METRICS)
    make_scenario(scenario)
    b = get_budget(budget)
    space = space if space is not None else SPACES[b.name]
    base = base_config(scenario, method, b).replace(
        **{"epochs": b.search_schedule(scenario), "threads": 1, "grad_pca": 0, **(overrides or {})})
    per_trial = b.trial_length(base.epochs)
    points = space.sample(num_samples, method=method)
    spec = {"scenario": scenario, "method": method, "budget": b.name, "metric": metric,
            "asha_metric": "accuracy" if metric == "accuracy" else "drp",
            "grace_epochs": min(b.tune_epochs, per_trial), "num_samples": num_samples,
            "trials": len(points), "epochs_per_trial": per_trial, "schedule_epochs": base.epochs,
            "space_shape": list(space.shape), "knobs": METHOD_KNOBS.get(method, {}),
            "grid_size": space.grid_size(method), "points": points, "base": base.to_dict()}
    return json.loads(json.dumps(spec))  # as search.json holds it (lists, not tuples)


def point_name(point: dict) -> str:
    """Run-directory name of a grid point, e.g. ``h256x256x256-lr0.003-bs128``; a method's knobs
    follow, e.g. ``...-bs128-ddpg_noise0.1-ddpg_tau0.005``."""
    knobs = "".join(f"-{k}{v:g}" for k, v in point.items() if k not in SHARED)
    return (f"h{'x'.join(str(h) for h in point['hidden'])}-lr{point['lr']:g}-bs{point['batch_size']}"
            + knobs)


def trial_config(base: dict, point: dict) -> TrainConfig:
    return TrainConfig.from_dict({**base, **point})


def _trial(config: dict, base: dict, points: dict, runs: str, stop: int) -> None:
    """Ray trainable: train the grid point ``points[config["point"]]`` through :func:`fit` for
    the first ``stop`` epochs of its schedule, reporting after every epoch.

    The run directory lives under ``runs`` (shared storage on a cluster), so a trial that Ray
    restarts (after a crash or an interrupted search) resumes from its last complete epoch. The
    last epoch is reported after ``fit`` returns: ASHA stops a trial at ``max_t`` at once, and
    the run directory must get its ``metrics.json`` (and ``model.ckpt`` when ``stop`` ends the
    schedule) first."""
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
        if row["epoch"] < stop:
            report(row)

    history = fit(make_sampler(cfg.method), make_scenario(cfg.scenario), cfg, out_dir=run,
                  resume=(run / CHECKPOINT).exists(), progress=False, on_metrics=report_but_last,
                  stop_after=stop)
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
        num_samples: search this many distinct shared points drawn with seed 0 (None: all); the
            same count and points for every method, DDPG's each with one of its knob
            combinations.
        num_cpus: CPUs of the local Ray (None: all of this machine's); ignored with ``address``.
        overrides: TrainConfig fields applied to every trial (e.g. ``{"n_train": 4096}``).
        metric: which winner ``best.json`` holds (:func:`best_trial`); ``best_<m>.json`` holds
            the winner by each of :data:`METRICS` whatever ``metric`` is.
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
                             runs=str(out / RUNS), stop=spec["epochs_per_trial"]),
        {"cpu": base["threads"]})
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
                    metric=spec["asha_metric"], mode="max",
                    scheduler=ASHAScheduler(time_attr="epoch", max_t=spec["epochs_per_trial"],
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
    winners = {m: best_trial(rows, m) for m in METRICS} if complete else {}
    winners = {m: r for m, r in winners.items() if r is not None}
    _write_outputs(out, spec, rows, winners)
    best_by = {m: trial_config(base, r["point"]) for m, r in winners.items()}
    return SearchOutcome(rows, best_by.get(metric), complete, out, best_by)


def _error_line(err) -> str:
    cause = getattr(err, "cause", None) or err
    text = str(cause).strip().splitlines()
    return f"{type(cause).__name__}: {text[0] if text else ''}"[:300]


def _status(error, ray_status: str | None, epoch: int | None, max_epochs: int) -> str:
    """``complete`` (trained all ``max_epochs`` of a trial), ``stopped early`` (by ASHA),
    ``error``, ``unfinished``."""
    if error is not None:
        return "error"
    if ray_status not in (None, "TERMINATED"):  # PENDING, RUNNING, PAUSED
        return "unfinished"
    if epoch == max_epochs:
        return "complete"
    return "stopped early" if epoch is not None else "unfinished"


def trial_row(point: dict, status: str, last: dict, history: list[tuple[int, float]],
              error: str = "") -> dict:
    """One trial's row from what it reported: ``last`` (its last result: epoch, drp, accuracy,
    train_seconds, resumed_from) and ``history`` (``(epoch, drp)`` of every reported epoch).

    ``epochs_to_98_drp`` comes from ``history`` (:func:`epochs_to_98`), so a trial that ASHA
    stopped after reaching 98 % DRP keeps its epoch, and one stopped before counts as not
    reached (None)."""
    return {
        "trial": point_name(point), "hidden": "x".join(str(h) for h in point["hidden"]),
        "lr": point["lr"], "batch_size": point["batch_size"],
        **{k: v for k, v in point.items() if k not in SHARED},
        "status": status, "epochs": last.get("epoch"), "drp": last.get("drp"),
        "accuracy": last.get("accuracy"),
        "best_drp": max((d for _, d in history), default=None),
        "epochs_to_98_drp": epochs_to_98(history),
        "train_seconds": last.get("train_seconds"), "resumed_from": last.get("resumed_from"),
        "error": error, "point": point,
    }


def _rows(results, spec: dict, saved: dict) -> list[dict]:
    # ResultGrid lists its results in the order of its trials; a Result lacks the trial's status,
    # and its config when the trial has reported nothing yet
    trials = getattr(getattr(results, "_experiment_analysis", None), "trials", None) or [None] * len(results)
    order = {point_name(p): i for i, p in enumerate(spec["points"])}
    points = {point_name(p): p for p in spec["points"]}
    rows = []
    for res, trial in zip(results, trials, strict=True):
        st = saved.get(getattr(trial, "trial_id", None), getattr(trial, "status", None))
        point = points[(res.config or getattr(trial, "config", {}))["point"]]
        last = res.metrics or {}
        df = res.metrics_dataframe
        history = ([] if df is None or "drp" not in df else
                   [(int(e), float(d)) for e, d in zip(df["epoch"], df["drp"], strict=True)])
        rows.append(trial_row(point, _status(res.error, st, last.get("epoch"), spec["epochs_per_trial"]),
                              last, history,
                              _error_line(res.error) if res.error is not None else ""))
    rows.sort(key=lambda r: order.get(r["trial"], len(order)))
    return rows


def best_trial(rows: list[dict], metric: str) -> dict | None:
    """The winner of ``rows`` (trial rows: status, drp, accuracy, epochs_to_98_drp) by ``metric``.

    ``drp``, ``accuracy``: the highest last value (ties: the other one) among the trials that
    trained every epoch; only when none did, among those ASHA stopped early (their last value
    comes from fewer epochs). ``epochs98``: the fewest epochs to 98 % DRP among every trial that
    reported (ASHA may stop a trial after it got there); one that never reached it ranks after
    every one that did; ties: the higher final accuracy, then the higher final DRP. A row
    without ``status`` counts as complete; errors never win. None when no trial qualifies.
    """
    if metric not in METRICS:
        raise UnknownNameError("metric", str(metric), METRICS)
    live = [r for r in rows if r.get("status", "complete") != "error" and r.get("drp") is not None]
    if metric == "epochs98":
        return min(live, key=_epochs98_key, default=None)
    other = "accuracy" if metric == "drp" else "drp"
    pool = [r for r in live if r.get("status", "complete") == "complete" and r[metric] is not None] \
        or [r for r in live if r[metric] is not None]
    return max(pool, key=lambda r: (r[metric], r[other] or 0.0), default=None)


def _epochs98_key(row: dict) -> tuple[float, float, float]:
    e = row["epochs_to_98_drp"]
    return (math.inf if e is None else e, -(row["accuracy"] or 0.0), -(row["drp"] or 0.0))


COLUMNS = ("trial", "hidden", "lr", "batch_size", "status", "epochs", "drp", "accuracy", "best_drp",
           "epochs_to_98_drp", "train_seconds", "resumed_from", "error")


def _columns(spec: dict) -> tuple[str, ...]:
    """:data:`COLUMNS` with the method's knobs after ``batch_size``."""
    at = COLUMNS.index("batch_size") + 1
    return COLUMNS[:at] + tuple(spec["knobs"]) + COLUMNS[at:]


def _budget_line(spec: dict) -> str:
    grid = (f"drawn from its {spec['grid_size']}-point grid (× "
            + " × ".join(f"{len(v)} {k}" for k, v in spec["knobs"].items()) + ")"
            if spec["knobs"] else "")
    schedule = spec.get("schedule_epochs", spec["epochs_per_trial"])
    of = f" (the first of a {schedule}-epoch schedule)" if schedule != spec["epochs_per_trial"] else ""
    return (f"Equal budget: {spec['trials']} trials of up to {spec['epochs_per_trial']} epochs{of}, "
            f"the same for every trainable method{'; ' + grid if grid else ''}")


def _write_outputs(out: Path, spec: dict, rows: list[dict], winners: dict[str, dict]) -> None:
    columns = _columns(spec)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    atomic_write_bytes(out / f"{TRIALS}.csv", buf.getvalue().encode())
    atomic_write_bytes(out / f"{TRIALS}.md", _markdown(spec, rows, winners).encode())
    for metric, row in winners.items():
        cfg = trial_config(spec["base"], row["point"])
        doc = {
            "config": cfg.to_dict(), "point": row["point"], "selected_by": metric,
            "trial": {k: row[k] for k in columns},
            "search": {k: spec[k] for k in ("scenario", "method", "budget", "metric", "asha_metric",
                                           "space_shape", "knobs", "num_samples", "trials",
                                           "epochs_per_trial", "schedule_epochs", "grace_epochs")},
            "train": f"robkinet train --config {out / best_file(metric)} "
                     f"--out runs/{cfg.method}-{cfg.scenario}-best",
        }
        atomic_write_json(out / best_file(metric), doc)
        if metric == spec["metric"]:
            atomic_write_json(out / BEST, {**doc, "train": doc["train"].replace(best_file(metric), BEST)})


def tuned_point(tune_dir: str | Path, scenario: str, method: str, budget: str, metric: str
                ) -> tuple[dict, Path]:
    """The winner by ``metric`` of a ``robkinet tune`` output for ``method`` in ``tune_dir``:
    its point (:func:`point_of`) and the file it came from.

    Reads ``tune_dir/<method>/best_<metric>.json``, else that directory's ``best.json`` when its
    search ranked by ``metric``; the file's scenario, method and budget must be these.
    """
    where = Path(tune_dir) / method
    path = where / best_file(metric)
    if not path.exists():
        path = where / BEST
    doc = _read_best(path) if path.exists() else None
    if doc is None or (path.name == BEST and doc["selected_by"] != metric):
        also = (f" ({path} ranks by {doc['selected_by']})" if doc is not None else "")
        raise RunDirectoryError(
            f"{where / best_file(metric)} not found{also}; make it with `robkinet tune --scenario "
            f"{scenario} --method {method} --budget {budget} --out {where}` (every search writes "
            f"{', '.join(best_file(m) for m in METRICS)})")
    cfg, search = doc["config"], doc["search"]
    found = (cfg.get("scenario"), cfg.get("method"), search.get("budget"))
    if found != (scenario, method, budget):
        raise InvalidInputError(f"{path} is a search of {found[1]} on {found[0]} at budget "
                                f"{found[2]}; expected {method} on {scenario} at budget {budget}")
    return point_of(TrainConfig.from_dict(cfg), method), path


def _read_best(path: Path) -> dict:
    """A winner file as written by :func:`run_search` (``selected_by`` from ``search.metric``
    for a ``best.json`` written before it was recorded)."""
    try:
        doc = json.loads(path.read_text())
        doc = {**doc, "selected_by": doc.get("selected_by", doc["search"]["metric"])}
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as exc:
        raise RunDirectoryError(f"{path} is not a winner file of `robkinet tune` ({exc})") from None
    if not isinstance(doc.get("config"), dict) or not isinstance(doc.get("search"), dict):
        raise RunDirectoryError(f"{path} is not a winner file of `robkinet tune` (no config or search)")
    return doc


def _fmt(v, pct=False):
    if v is None or v == "":
        return "—"
    if pct:
        return f"{100 * v:.2f} %"
    return f"{v:g}" if isinstance(v, float) else str(v)


def _markdown(spec: dict, rows: list[dict], winners: dict[str, dict]) -> str:
    a, b, c = spec["space_shape"]
    best = winners.get(spec["metric"])
    chosen = "; ".join(f"{m}: {r['trial']}" for m, r in winners.items()) or \
        "— (search not finished or every trial failed)"
    knobs = "".join(f" × {len(v)} {k}" for k, v in spec["knobs"].items())
    head = (f"# Tuning {spec['method']} on {spec['scenario']} (budget {spec['budget']})\n\n"
            f"Grid {a} structures × {b} learning rates × {c} batch sizes{knobs}. "
            f"{_budget_line(spec)}; ASHA on {spec['asha_metric']}, grace {spec['grace_epochs']} "
            f"epochs. Winners ({best_file('<metric>')}): {chosen}; best.json: by "
            f"{spec['metric']}.\n\n")
    knob_names = list(spec["knobs"])
    cols = (["trial", "hidden", "lr", "batch"] + knob_names +
            ["status", "epochs", "DRP", "accuracy", "best DRP", "epochs to 98 % DRP", "train s",
             "error"])
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        mark = " **best**" if best is not None and r["trial"] == best["trial"] else ""
        cells = [f"{r['trial']}{mark}", r["hidden"], _fmt(r["lr"]), str(r["batch_size"]),
                 *(_fmt(r[k]) for k in knob_names), r["status"], _fmt(r["epochs"]),
                 _fmt(r["drp"], True), _fmt(r["accuracy"], True), _fmt(r["best_drp"], True),
                 _fmt(r["epochs_to_98_drp"]),
                 _fmt(None if r["train_seconds"] is None else round(r["train_seconds"], 1)),
                 r["error"].replace("|", "/") or "—"]
        lines.append("| " + " | ".join(cells) + " |")
    return head + "\n".join(lines) + "\n"
