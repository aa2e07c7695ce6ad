"""Exactness of ``sample(refine=True)``: share of fresh held-out targets (seeds ``HELD_OUT_SEED +
11, 12, 13`` by default) whose answer passes the scenario's float64 check, per shipped sampler;
float64 targets in, float64 answers out. Beside it, the raw network's (``sample(T)``) success
and the mean position / rotation errors of both answers. ``--runs`` judges run directories
written by ``robkinet train`` the same way (e.g. the default URDF recipe's runs).

    OMP_NUM_THREADS=1 python benchmarks/exactness.py --names panda ur5 --targets 2000
    OMP_NUM_THREADS=1 python benchmarks/exactness.py --runs runs/default/panda
"""

from __future__ import annotations

import argparse
import math
import time

import torch

import robkinet as rk
from robkinet.pretrained import PRETRAINED_NAMES
from robkinet.scenarios import HELD_OUT_SEED


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--names", nargs="+", default=None,
                   help="shipped samplers (default: all, unless --runs is given)")
    p.add_argument("--runs", nargs="+", default=[],
                   help="run directories written by `robkinet train` (their final weights)")
    p.add_argument("--targets", type=int, default=2000)
    p.add_argument("--seeds", type=int, nargs="+", default=[HELD_OUT_SEED + k for k in (11, 12, 13)])
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    print(f"{args.targets} float64 targets per seed; sample(refine=True); 1 mm, 1 deg, limits "
          "(and no collision where the scenario has a collision model), checked in float64")
    names = args.names if args.names is not None else ([] if args.runs else list(PRETRAINED_NAMES))
    for name, load in [*((n, rk.pretrained) for n in names), *((r, rk.load_run) for r in args.runs)]:
        s = load(name)
        for seed in args.seeds:
            T = s.scenario.sample_targets(args.targets, seed=seed, dtype=torch.float64)
            raw = _judged(s, T, refine=False)[0]
            res, seconds = _judged(s, T, refine=True)
            rot = s.scenario.rotation_tolerance is not None
            print(f"{name:10s} seed {seed}: {100 * res.ok.double().mean():.2f} % "
                  f"({int((~res.ok).sum())} missed), {seconds / len(T) * 1e6:.0f} us/target; "
                  f"mean error {_errors(res, rot)} | raw {100 * raw.ok.double().mean():.2f} %, "
                  f"mean error {_errors(raw, rot)}", flush=True)


def _judged(sampler, T, refine):
    """The float64 check of ``sampler.sample(T, refine)``'s answers (whose ok must be its
    verdict) and the seconds the call took."""
    t0 = time.perf_counter()
    q, ok = sampler.sample(T, refine=refine)
    seconds = time.perf_counter() - t0
    res = sampler.scenario.check(q, T)
    assert q.dtype == torch.float64 and torch.equal(ok, res.ok)
    return res, seconds


def _errors(res, with_rotation: bool) -> str:
    rot = f" / {math.degrees(float(res.rotation_error.mean())):.3g} deg" if with_rotation else ""
    return f"{1e3 * float(res.position_error.mean()):.3g} mm{rot}"


if __name__ == "__main__":
    main()
