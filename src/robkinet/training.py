"""The shared training loop: epochs, progress bar, per-epoch metrics, checkpoints, resume.

Every trainable method runs through :func:`fit`. Per epoch it records the training
loss, DRP and accuracy on a fixed evaluation set, and cumulative gradient steps,
samples seen and seconds; a run directory receives the resolved config, seed, git
commit, a checkpoint after every epoch (atomic) and ``metrics.json``.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import torch
from tqdm.auto import tqdm

from ._version import __version__
from .checkpoint import atomic_write_json, load_checkpoint, remove_stale_temporaries, save_checkpoint
from .config import TrainConfig, load_config
from .errors import CheckpointError, InvalidInputError, RunDirectoryError
from .metrics import GradientRecorder, drp, epochs_to, error_percentiles
from .scenarios import Scenario
from .shipped import PRETRAINED_NAMES, pretrained_dir
from .validation import check_poses

__all__ = ["fit", "evaluate", "train_seed", "CHECKPOINT", "MODEL", "METRICS", "CONFIG",
           "load_run", "git_commit"]

CHECKPOINT, MODEL, METRICS, CONFIG = "checkpoint.ckpt", "model.ckpt", "metrics.json", "config.json"


def train_seed(seed: int, epoch: int | None = None) -> int:
    """Seed of the training targets: fixed per run seed, or per (seed, epoch) when redrawn."""
    return 1_000_003 * (seed + 1) + (0 if epoch is None else 7919 * epoch)


def evaluate(sampler, targets: torch.Tensor, attempts: int = 1) -> dict:
    """Exact check of ``sampler`` on ``targets (n, 4, 4)``, n >= 1: accuracy, mean and percentile
    errors."""
    targets = check_poses(targets)
    if targets.dim() != 3 or len(targets) == 0:
        raise InvalidInputError(f"targets: expected shape (n, 4, 4) with n >= 1, got "
                                f"{tuple(targets.shape)}")
    configs, ok = sampler.sample(targets, attempts=attempts)
    res = sampler.scenario.check(configs, targets.to(configs))
    pe = res.position_error
    return {
        "accuracy": float(ok.float().mean()),
        "mean_error_m": float(pe.double().mean()),
        "position_error_m": error_percentiles(pe),
        "rotation_error_rad": error_percentiles(res.rotation_error),
        "n_targets": int(len(targets)),
        "attempts": int(attempts),
    }


def git_commit() -> str:
    """The source tree's git commit (``+dirty`` when it has changes), or ``"unknown"``."""
    here = Path(__file__).resolve().parent
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True,
                             text=True, timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=here, capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (sha + ("+dirty" if dirty else "")) if sha else "unknown"


def _run_info(config: TrainConfig, init: dict | None = None) -> dict:
    info = {
        "config": config.to_dict(),
        "seed": config.seed,
        "git_commit": git_commit(),
        "command": " ".join(["robkinet", *sys.argv[1:]]) if sys.argv else "",
        "robkinet_version": __version__,
        "torch_version": torch.__version__,
        "python": platform.python_version(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    if init is not None:
        info["init_run"] = init
    return info


def _initialise_from(sampler, source: str) -> dict:
    """Load the network weights of ``source`` (``TrainConfig.init``: a run directory, else a
    shipped sampler's name) into ``sampler``; returns where they came from (recorded in the
    run's ``config.json`` as ``init_run``: the source, its stored command and creation time,
    and the SHA-256 of its weights' file)."""
    path = Path(source).expanduser()
    if path.is_dir():
        where = path
    elif source in PRETRAINED_NAMES:
        where = pretrained_dir(source)
    else:
        raise InvalidInputError(f"init: {source!r} is neither a run directory nor a shipped "
                                f"sampler (shipped: {', '.join(PRETRAINED_NAMES)})")
    src = load_run(where)
    if type(src) is not type(sampler):
        raise InvalidInputError(f"init: {source} holds a sampler of method {src.name!r}; this "
                                f"run trains {sampler.name!r}")
    try:
        sampler.load_state_dict(src.model_state())
    except (RuntimeError, KeyError) as exc:  # torch's first line is a heading: name the layer
        lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()] or [type(exc).__name__]
        raise InvalidInputError(f"init: {source}'s network does not fit this run's "
                                f"({lines[min(1, len(lines) - 1)].rstrip('.')})") from None
    weights = _weights_file(where)
    try:
        stored = json.loads((where / CONFIG).read_text())
    except (OSError, ValueError):
        stored = {}
    stored = stored if isinstance(stored, dict) else {}
    return {"source": source, "command": stored.get("command", ""),
            "created": stored.get("created", ""),
            "weights_sha256": hashlib.sha256(weights.read_bytes()).hexdigest()}


def _prepare_dir(out_dir: Path | None, config: TrainConfig, resume: bool, overwrite: bool
                 ) -> dict | None:
    """Check the run directory; return the checkpoint to resume from (or None)."""
    if out_dir is None:
        if resume:
            raise InvalidInputError("resume needs a run directory")
        return None
    ckpt = out_dir / CHECKPOINT
    if resume:
        if not ckpt.exists():
            raise RunDirectoryError(f"nothing to resume: {ckpt} does not exist")
        state = load_checkpoint(ckpt)
        saved = load_config(out_dir / CONFIG)
        if saved != config:
            raise RunDirectoryError(f"{out_dir} was trained with a different config "
                                    f"(differs in: {_differs(saved, config)}); resume with its own "
                                    "config")
        try:
            own = TrainConfig.from_saved(state["config"]) if state.get("format") == "robkinet-train" else None
        except (KeyError, TypeError, InvalidInputError):
            own = None
        if own is None:
            raise CheckpointError(f"{ckpt} is not a training checkpoint of robkinet (no format or "
                                  "config entry); nothing was loaded or overwritten")
        if own != config:
            raise CheckpointError(f"{ckpt} belongs to another run than {out_dir / CONFIG} (differs "
                                  f"in: {_differs(own, config)}); nothing was loaded or overwritten")
        remove_stale_temporaries(out_dir)  # left by a process killed mid-write
        return state
    if (ckpt.exists() or (out_dir / MODEL).exists()) and not overwrite:
        raise RunDirectoryError(f"{out_dir} already holds a run; pass --resume to continue it "
                                "or choose another --out (nothing was overwritten)")
    return None


def _differs(a: TrainConfig, b: TrainConfig) -> str:
    da, db = a.to_dict(), b.to_dict()
    return ", ".join(k for k in db if da.get(k) != db[k])


def fit(sampler, scenario: Scenario, config: TrainConfig, *, out_dir: str | Path | None = None,
        resume: bool = False, overwrite: bool = False, progress: bool = True,
        on_step=None, on_epoch=None, on_metrics=None, stop_after: int | None = None,
        stop_at_drp: float | None = None) -> list[dict]:
    """Train ``sampler`` on ``scenario``; returns the history (one dict per epoch, 0 = untrained).

    Args:
        out_dir: run directory for config, checkpoints and metrics (``None``: keep in memory).
        resume: continue the run in ``out_dir`` from its last complete epoch.
        overwrite: allow replacing a finished or partial run in ``out_dir``.
        progress: show a progress bar on stderr.
        on_step: ``on_step(module)`` after each backward pass (gradient statistics).
        on_epoch: ``on_epoch(epoch, sampler)`` after each epoch's evaluation (figures).
        on_metrics: ``on_metrics(row)`` with the epoch's history row, once its checkpoint is
            written (reporting to a tuner that may stop the run there).
        stop_after: end after this epoch although ``config.epochs`` is larger (the schedule
            stays the full run's; ``resume`` later continues it). No ``model.ckpt`` then.
        stop_at_drp: likewise end after the first epoch whose DRP reaches this fraction
            (enough for "epochs to X % DRP" without paying for the rest of the schedule).
    """
    run = _Run.start(sampler, scenario, config, out_dir, resume, overwrite)
    last_epoch = config.epochs if stop_after is None else min(config.epochs, stop_after)
    hook = _chain_hooks(run.recorder, on_step)
    bar = tqdm(range(run.next_epoch, last_epoch + 1), desc=f"{sampler.name}/{scenario.name}",
               initial=run.next_epoch - 1, total=config.epochs, disable=not progress,
               unit="epoch", dynamic_ncols=True)
    for epoch in bar:
        row = run.train_and_evaluate(epoch, hook)
        if on_epoch is not None:
            on_epoch(epoch, sampler)
        if stop_at_drp is not None and row["drp"] >= stop_at_drp:
            last_epoch = epoch
        bar.set_postfix(loss=f"{row['loss']:.2e}", drp=f"{row['drp']:.4f}",
                        acc=f"{row['accuracy']:.4f}")
        run.checkpoint(epoch)
        if on_metrics is not None:
            on_metrics(row)
        if epoch == last_epoch:
            break
    bar.close()
    run.finish(complete=last_epoch == config.epochs)
    return run.history


class _Run:
    """One training run's state between the steps of :func:`fit`: set-up (:meth:`start`), an
    epoch (:meth:`train_and_evaluate`), its checkpoint (:meth:`checkpoint`), the end
    (:meth:`finish`)."""

    def __init__(self, sampler, scenario, config, out, eval_targets, shuffle, fixed_train):
        self.sampler, self.scenario, self.config, self.out = sampler, scenario, config, out
        self.eval_targets, self.shuffle, self.fixed_train = eval_targets, shuffle, fixed_train
        self.history: list[dict] = []
        self.recorder = (GradientRecorder(config.grad_pca)
                         if config.grad_pca and sampler.trainable else None)

    @classmethod
    def start(cls, sampler, scenario, config, out_dir, resume, overwrite) -> _Run:
        """Check the arguments and the run directory, build the sampler, draw the evaluation
        (and fixed training) targets, then either restore the checkpoint or evaluate epoch 0."""
        out = Path(out_dir) if out_dir is not None else None
        if not isinstance(config, TrainConfig):
            raise InvalidInputError(f"config: expected a TrainConfig, got {type(config).__name__}")
        if out is not None and (config.scenario, config.method) != (scenario.name, sampler.name):
            # a run directory must be loadable: load_run rebuilds what its config names
            raise InvalidInputError(
                f"config names scenario {config.scenario!r} and method {config.method!r}, but fit "
                f"got {scenario.name!r} and {sampler.name!r}; set them to match")
        state = _prepare_dir(out, config, resume, overwrite)
        if config.threads:
            torch.set_num_threads(config.threads)
        sampler.setup(scenario, config)
        eval_targets = scenario.sample_targets(config.n_eval, seed=config.eval_seed)
        shuffle = torch.Generator().manual_seed(config.seed)
        fixed = None if config.redraw_targets else sampler.training_data(train_seed(config.seed))
        run = cls(sampler, scenario, config, out, eval_targets, shuffle, fixed)
        if state is not None:
            run.restore(state)
        else:
            init = _initialise_from(sampler, config.init) if config.init else None
            ev = evaluate(sampler, eval_targets)
            run.history = [_row(0, ev, ev["mean_error_m"], None, 0, 0, 0.0)]
            if out is not None:
                out.mkdir(parents=True, exist_ok=True)
                atomic_write_json(out / CONFIG, _run_info(config, init))
        return run

    def restore(self, state: dict) -> None:
        """Load the sampler, the RNG states and the history from a training checkpoint."""
        try:
            self.sampler.load_state_dict(state["sampler"])
            self.shuffle.set_state(state["rng"]["shuffle"])
            torch.set_rng_state(state["rng"]["torch"])
            self.history = list(state["history"])
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise CheckpointError(f"{self.out / CHECKPOINT} does not fit this run "
                                  f"({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})"
                                  ) from None

    @property
    def next_epoch(self) -> int:
        return self.history[-1]["epoch"] + 1

    def train_and_evaluate(self, epoch: int, hook) -> dict:
        """Train one epoch, evaluate, append and return its history row."""
        cfg, sampler = self.config, self.sampler
        data = self.fixed_train if self.fixed_train is not None else sampler.training_data(
            train_seed(cfg.seed, epoch))
        t0 = time.perf_counter()
        stats = sampler.train_epoch(data, self.shuffle, on_step=hook)
        seconds = time.perf_counter() - t0
        prev = self.history[-1]
        ev = evaluate(sampler, self.eval_targets)
        row = _row(epoch, ev, self.history[0]["mean_error_m"], stats["loss"],
                   prev["steps"] + stats["steps"], prev["samples"] + stats["samples"],
                   prev["train_seconds"] + seconds)
        for key in stats.keys() - {"loss", "steps", "samples"}:  # method-specific counters
            row[key] = prev.get(key, 0) + stats[key]
        if self.recorder is not None:
            row["grad_pca"] = self.recorder.epoch_ratios()
        self.history.append(row)
        return row

    def checkpoint(self, epoch: int) -> None:
        """Write the resumable checkpoint of ``epoch`` (atomic), if the run has a directory."""
        if self.out is None:
            return
        save_checkpoint(self.out / CHECKPOINT, {
            "format": "robkinet-train", "epoch": epoch, "config": self.config.to_dict(),
            "sampler": self.sampler.state_dict(), "history": self.history,
            "rng": {"shuffle": self.shuffle.get_state(), "torch": torch.get_rng_state()},
        })

    def finish(self, complete: bool) -> None:
        """``model.ckpt`` when the schedule ran to its end, and ``metrics.json``."""
        if self.out is None:
            return
        if complete:
            save_checkpoint(self.out / MODEL, {"format": "robkinet-model",
                                               "config": self.config.to_dict(),
                                               "method": self.sampler.name,
                                               "model": self.sampler.model_state()})
        atomic_write_json(self.out / METRICS, {"history": self.history,
                                               "summary": summarize(self.history)})


def _chain_hooks(*hooks):
    live = [h for h in hooks if h is not None]
    if not live:
        return None

    def hook(module):
        for h in live:
            h(module)

    return hook


def _row(epoch, ev, d0, loss, steps, samples, train_seconds) -> dict:
    return {
        "epoch": epoch, "loss": loss, "drp": drp(ev["mean_error_m"], d0),
        "accuracy": ev["accuracy"], "mean_error_m": ev["mean_error_m"],
        "p99_error_m": ev["position_error_m"]["p99"], "steps": steps, "samples": samples,
        "train_seconds": train_seconds,
    }


def summarize(history: list[dict]) -> dict:
    """Epochs (and steps, samples, seconds) to 98 % DRP, and the final epoch's figures."""
    e98 = epochs_to([h["drp"] for h in history], 0.98, [h["epoch"] for h in history])
    at = next((h for h in history if h["epoch"] == e98), None)
    last = history[-1]
    return {
        "epochs_to_98_drp": e98,
        "steps_to_98_drp": at["steps"] if at else None,
        "samples_to_98_drp": at["samples"] if at else None,
        "seconds_to_98_drp": at["train_seconds"] if at else None,
        "final_epoch": last["epoch"], "final_drp": last["drp"],
        "final_accuracy": last["accuracy"], "final_mean_error_m": last["mean_error_m"],
        "train_seconds": last["train_seconds"], "steps": last["steps"],
        "samples": last["samples"],
    }


def _weights_file(run: Path) -> Path:
    """A run directory's weights: its ``model.ckpt``, else its last checkpoint."""
    return run / MODEL if (run / MODEL).exists() else run / CHECKPOINT


def load_run(run_dir: str | Path, device: str = "cpu"):
    """The trained sampler stored in ``run_dir`` (its ``model.ckpt``, else its last checkpoint)."""
    from .methods import make_sampler
    from .scenarios import scenario as make_scenario

    if not isinstance(run_dir, str | os.PathLike):
        raise InvalidInputError(f"run_dir: expected a path, got {type(run_dir).__name__}")
    run = Path(run_dir)
    if not run.is_dir():
        raise RunDirectoryError(f"run directory not found: {run}")
    path = _weights_file(run)
    state = load_checkpoint(path)
    try:
        config = TrainConfig.from_saved(state["config"]).replace(device=device)
        weights = state["model"] if "model" in state else state["sampler"]
    except (KeyError, TypeError) as exc:
        raise CheckpointError(f"{path} lacks the expected entries ({exc})") from None
    sampler = make_sampler(config.method).setup(make_scenario(config.scenario, base_dir=run), config)
    try:
        sampler.load_state_dict(weights)
    except (RuntimeError, KeyError) as exc:
        raise CheckpointError(f"{path} does not fit a {config.method} network for "
                              f"{config.scenario} ({str(exc).splitlines()[0]})") from None
    return sampler
