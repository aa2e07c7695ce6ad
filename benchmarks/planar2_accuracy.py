"""planar2 figures for the shipped RobKiNet and for fresh training runs.

Prints:
  * the shipped sampler's accuracy on 10,000 held-out targets (1 mm, joint limits, attempt 1)
    and its position-error percentiles;
  * epochs to 98 % DRP over --seeds fresh runs of the shipped recipe (mean and per seed),
    with gradient steps, samples and training seconds at that point;
  * the shipped run's own training time, read from its metrics.json.

Usage: python benchmarks/planar2_accuracy.py [--targets 10000] [--seeds 3] [--epochs 10]
"""

from __future__ import annotations

import argparse
import json
import time

import torch

import robkinet as rk
from robkinet.config import load_config
from robkinet.pretrained import pretrained_dir
from robkinet.scenarios import HELD_OUT_SEED
from robkinet.training import summarize

PAPER_ACCURACY, PAPER_EPOCHS = 0.9925, 4.33


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--targets", type=int, default=10_000)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--epochs", type=int, default=10, help="epochs per fresh run (98 %% DRP "
                    "comes early; the schedule is the shipped one, truncated)")
    args = ap.parse_args()

    sampler = rk.pretrained("planar2")
    scn = sampler.scenario
    targets = scn.sample_targets(args.targets, seed=HELD_OUT_SEED)
    t0 = time.perf_counter()
    ev = rk.evaluate(sampler, targets)
    dt = time.perf_counter() - t0
    pe = {k: 1e3 * v for k, v in ev["position_error_m"].items()}
    print(f"shipped planar2 RobKiNet, {args.targets} held-out targets (seed {HELD_OUT_SEED}):")
    print(f"  accuracy at 1 mm + limits, attempt 1: {100 * ev['accuracy']:.2f} %   "
          f"(paper {100 * PAPER_ACCURACY:.2f} %, target >= 99.50 %)")
    print("  position error (mm): " + "  ".join(f"{k} {v:.4f}" for k, v in pe.items()))
    print(f"  answered in {dt:.3f} s ({args.targets / dt:,.0f} targets/s incl. the exact check)")
    shipped = json.loads((pretrained_dir("planar2") / "metrics.json").read_text())["summary"]
    print(f"  shipped run: {shipped['final_epoch']} epochs, {shipped['train_seconds']:.1f} s of "
          f"training (as recorded when it was trained), {shipped['steps']} gradient steps")

    recipe = load_config(pretrained_dir("planar2") / "config.json")
    print(f"\nepochs to 98 % DRP, {args.seeds} fresh runs of the shipped recipe "
          f"(first {args.epochs} epochs of its schedule):")
    rows = []
    for seed in range(args.seeds):
        cfg = recipe.replace(seed=seed)
        s = rk.make_sampler(cfg.method)
        # only the first epochs of the full schedule: the same learning rates as the recipe
        hist = rk.fit(s, scn, cfg, progress=False, stop_after=args.epochs)
        sm = summarize(hist)
        rows.append(sm)
        print(f"  seed {seed}: epoch {sm['epochs_to_98_drp']}, {sm['steps_to_98_drp']} steps, "
              f"{sm['samples_to_98_drp']} samples, {sm['seconds_to_98_drp']:.2f} s")
    reached = [r["epochs_to_98_drp"] for r in rows]
    if all(e is not None for e in reached):
        mean = sum(reached) / len(reached)
        secs = sum(r["seconds_to_98_drp"] for r in rows) / len(rows)
        print(f"  mean: {mean:.2f} epochs (paper {PAPER_EPOCHS}), {secs:.2f} s on "
              f"{torch.get_num_threads()} CPU thread(s)")
    else:
        print(f"  not reached within {args.epochs} epochs by every seed: {reached}")


if __name__ == "__main__":
    main()
