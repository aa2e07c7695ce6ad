"""planar2 multi-head samplers: both-elbow coverage and single-answer success on held-out targets.

For each run directory given (and the shipped ``rk.pretrained("planar2")`` with ``--shipped``),
on ``--targets`` held-out targets of each seed in ``--seeds`` (default: the scenarios'
``HELD_OUT_SEED``, on which the shipped run was chosen, and ``HELD_OUT_SEED + 21``, a fresh set
no choice was made on):

* **coverage**: among the targets where both elbows are feasible (the closed-form solution of
  each elbow passes the exact check and the two are distinct), the share for which
  ``sample_many(T, K)`` (K = the network's heads, raw answers) holds a passing answer on *each*
  elbow (sign of θ2); the same rule as ``benchmarks/diverse_coverage.py``, whose function it uses;
* **sample(T)**: the share of all targets whose single answer passes (1 mm, joint limits),
  raw, with the position error's p99 and max; and ``sample(T, refine=True)``;
* the run's ``wta_share``, heads, epochs and training seconds (its ``metrics.json``).

Usage: python benchmarks/planar2_coverage.py RUN_DIR ... [--shipped] [--targets 10000]
       [--seeds S ...] [--threads 1]
The shipped run's command is in ``src/robkinet/pretrained/planar2/config.json``; the runs compared
for it were made by that command with ``--wta-share`` 0.5, 0.6 and 0.7 (README, "Several answers").
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

import robkinet as rk
from diverse_coverage import planar2_coverage
from robkinet.pretrained import pretrained_dir
from robkinet.scenarios import HELD_OUT_SEED

FRESH_SEED = HELD_OUT_SEED + 21  #: held-out targets that no choice of run was made on


def measure(sampler, targets: torch.Tensor) -> dict:
    """Coverage (see the module doc) and raw / refined single-answer success on ``targets``."""
    scn = sampler.scenario
    cov = planar2_coverage(sampler, targets)
    q, ok = sampler.sample(targets)
    err = scn.check(q, targets).position_error.double()
    _, ok_refined = sampler.sample(targets, refine=True)
    return {**cov, "sample": float(ok.float().mean()),
            "p99_mm": 1e3 * float(torch.quantile(err, 0.99)), "max_mm": 1e3 * float(err.max()),
            "refined": float(ok_refined.float().mean())}


def describe(run: Path) -> dict:
    """wta_share, heads, epochs and training seconds of the run directory ``run``."""
    cfg = json.loads((run / "config.json").read_text())["config"]
    summary = json.loads((run / "metrics.json").read_text())["summary"]
    return {"wta_share": cfg.get("wta_share"), "heads": cfg.get("heads", 1),
            "epochs": summary["final_epoch"], "train_s": summary["train_seconds"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="*", type=Path, help="planar2 run directories")
    ap.add_argument("--shipped", action="store_true", help="also the shipped planar2 sampler")
    ap.add_argument("--targets", type=int, default=10_000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[HELD_OUT_SEED, FRESH_SEED])
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    runs = [(str(r), r) for r in args.runs]
    if args.shipped:
        runs.append(("shipped planar2", pretrained_dir("planar2")))
    if not runs:
        ap.error("give run directories and/or --shipped")

    scn = rk.scenario("planar2")
    print(f"planar2, {args.targets} held-out targets per seed, {args.threads} thread(s); "
          "coverage = both elbows among the K raw answers, where both are feasible")
    print()
    print("| run | heads | wta_share | epochs | train s | targets seed | both feasible | "
          "coverage | sample() raw | p99 / max mm | sample(refine=True) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, run in runs:
        info = describe(run)
        sampler = rk.load_run(run)
        for seed in args.seeds:
            T = scn.sample_targets(args.targets, seed=seed)
            m = measure(sampler, T)
            print(f"| {name} | {info['heads']} | {info['wta_share']} | {info['epochs']} | "
                  f"{info['train_s']:.0f} | {seed} | {100 * m['both_feasible']:.2f} % | "
                  f"{100 * m['coverage_where_both_feasible']:.2f} % | {100 * m['sample']:.2f} % | "
                  f"{m['p99_mm']:.3f} / {m['max_mm']:.3f} | {100 * m['refined']:.2f} % |",
                  flush=True)
    print()
    print("Goals (issue: shipped planar2 answers alternatives): coverage >= 99 %, sample() raw "
          ">= 99.9 %.")


if __name__ == "__main__":
    main()
