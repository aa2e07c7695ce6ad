"""Diverse solutions: how often K answers per target cover every distinct feasible branch.

* planar2: a RobKiNet with ``--heads`` heads (default 8) trained here with the shipped recipe
  otherwise; on held-out targets the distinct feasible branches are the closed-form elbows that
  pass the exact check (1 mm, limits); a branch is covered when one of the K = heads answers
  passes the check on that elbow (same sign of θ2). Coverage = share of targets with every
  feasible branch covered; also the share with both elbows feasible.
* ammr-dc (the shipped sampler, if it has >= 2 heads): share of bolts where two answers pass
  the check, and where two passing bases stand >= 0.5 m apart (different sides of the pack).

Usage: python benchmarks/diverse_coverage.py [--targets 10000] [--heads 8] [--epochs 60]
       [--wta-share 0.05]
"""

from __future__ import annotations

import argparse
import time

import torch

import robkinet as rk
from robkinet.scenarios import HELD_OUT_SEED


def planar2_coverage(sampler, targets) -> dict:
    scn = sampler.scenario
    k = sampler.net.heads
    sols = scn.solutions(targets.double())                      # (n, 2, 2) both elbows
    feasible = torch.stack([scn.check(sols[:, b].float(), targets).ok for b in (0, 1)], 1)
    # at θ2 = 0 (stretched arm) the two elbows coincide: one branch, not two
    feasible[:, 1] &= sols[:, 0, 1].abs() > 1e-3
    configs, ok = sampler.sample_many(targets, k)                   # (n, k, 2), (n, k)
    sign = torch.sign(configs[..., 1])
    covered = torch.stack([(ok & (sign > 0)).any(1), (ok & (sign < 0)).any(1)], 1)
    all_covered = ((~feasible) | covered).all(1)
    return {"heads": k, "coverage": float(all_covered.float().mean()),
            "both_feasible": float(feasible.all(1).float().mean()),
            "coverage_where_both_feasible": float(all_covered[feasible.all(1)].float().mean()),
            "any_ok": float(ok.any(1).float().mean())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--targets", type=int, default=10_000)
    ap.add_argument("--heads", type=int, default=8)
    ap.add_argument("--epochs", type=int, default=60)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--wta-share", type=float, default=rk.TrainConfig().wta_share)
    args = ap.parse_args()

    scn = rk.scenario("planar2")
    cfg = rk.TrainConfig(scenario="planar2", heads=args.heads, epochs=args.epochs, seed=args.seed,
                         wta_share=args.wta_share)
    t0 = time.perf_counter()
    sampler = rk.make_sampler("robkinet")
    hist = rk.fit(sampler, scn, cfg, progress=False)
    train_s = time.perf_counter() - t0
    T = scn.sample_targets(args.targets, seed=HELD_OUT_SEED)
    c = planar2_coverage(sampler, T)
    print(f"planar2, {c['heads']} heads, wta_share {args.wta_share}, {args.epochs} epochs "
          f"(seed {args.seed}, "
          f"{train_s:.0f} s): coverage of all feasible elbows among K = {c['heads']} answers "
          f"{100 * c['coverage']:.2f} % of {args.targets} held-out targets "
          f"(both elbows feasible at {100 * c['both_feasible']:.2f} %; coverage there "
          f"{100 * c['coverage_where_both_feasible']:.2f} %); some answer passes "
          f"{100 * c['any_ok']:.2f} %; final eval accuracy {100 * hist[-1]['accuracy']:.2f} %")

    dc = rk.pretrained("ammr-dc")
    heads = dc.net.heads
    if heads < 2:
        print("ammr-dc: the shipped sampler has one head")
        return
    T = dc.scenario.sample_targets(2000, seed=HELD_OUT_SEED)
    configs, ok = dc.sample_many(T, heads)
    two = ok[:, :2].all(1)
    apart = two & ((configs[:, 0, 1:3] - configs[:, 1, 1:3]).norm(dim=-1) >= 0.5)
    print(f"ammr-dc (shipped, {heads} heads): two passing bases for "
          f"{100 * float(two.float().mean()):.2f} % of 2000 held-out bolts, >= 0.5 m apart for "
          f"{100 * float(apart.float().mean()):.2f} %; at least one for "
          f"{100 * float(ok.any(1).float().mean()):.2f} %")


if __name__ == "__main__":
    main()
