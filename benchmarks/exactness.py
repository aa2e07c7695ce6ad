"""Exactness of ``sample(refine=True)``: share of fresh held-out targets (seeds ``HELD_OUT_SEED +
11, 12, 13`` by default) whose answer passes the scenario's float64 check, per shipped sampler;
float64 targets in, float64 answers out.

    OMP_NUM_THREADS=1 python benchmarks/exactness.py --names panda ur5 --targets 2000
"""

from __future__ import annotations

import argparse
import time

import torch

import robkinet as rk
from robkinet.pretrained import PRETRAINED_NAMES
from robkinet.scenarios import HELD_OUT_SEED


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--names", nargs="+", default=list(PRETRAINED_NAMES))
    p.add_argument("--targets", type=int, default=2000)
    p.add_argument("--seeds", type=int, nargs="+", default=[HELD_OUT_SEED + k for k in (11, 12, 13)])
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    print(f"{args.targets} float64 targets per seed; sample(refine=True); 1 mm, 1 deg, limits "
          "(and no collision where the scenario has a collision model), checked in float64")
    for name in args.names:
        s = rk.pretrained(name)
        for seed in args.seeds:
            T = s.scenario.sample_targets(args.targets, seed=seed, dtype=torch.float64)
            t0 = time.perf_counter()
            q, ok = s.sample(T, refine=True)
            seconds = time.perf_counter() - t0
            assert q.dtype == torch.float64 and torch.equal(ok, s.scenario.check(q, T).ok)
            print(f"{name:10s} seed {seed}: {100 * ok.double().mean():.2f} % "
                  f"({int((~ok).sum())} missed), {seconds / len(T) * 1e6:.0f} us/target", flush=True)


if __name__ == "__main__":
    main()
