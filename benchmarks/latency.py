"""Batch-1 latency of every shipped sampler: ``sample(T)`` and ``sample(T, refine=True)`` for one
target at a time, on 1 thread, through the fast path (:mod:`robkinet.methods.lean`: numpy MLP,
numba check and refinement) and forced through the ordinary torch path
(:func:`robkinet.methods.lean.disabled`), in one run, with the success rate of each.

Targets: ``--targets`` held-out targets (``HELD_OUT_SEED``, float32), each timed as its own
``(1, 4, 4)`` call, ``--rounds`` times; the modes alternate round by round so that machine noise
falls on all of them alike. Percentiles are over all timed calls (µs); the first call of each
mode (numba's compile or cache load, torch's caches) is a separate warm-up, not timed.
``lean calls`` counts the calls the fast path answered itself; the rest (a target that every
refined head misses: the random restarts) ran the torch path inside the same call.

Usage: python benchmarks/latency.py [--targets 200] [--rounds 3] [--names planar2 panda]
Run it on a quiet machine (the load average is printed; above 1.5 the numbers are noisy).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # numpy's BLAS on one thread too, before numpy loads

import argparse  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

import robkinet as rk  # noqa: E402
from robkinet.methods import lean  # noqa: E402
from robkinet.pretrained import PRETRAINED_NAMES  # noqa: E402
from robkinet.scenarios import HELD_OUT_SEED  # noqa: E402

MODES = (("lean", False), ("lean", True), ("torch", False), ("torch", True))


def _load() -> str:
    try:
        return " ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        return "n/a"


def measure(sampler, targets: list[torch.Tensor], rounds: int) -> dict:
    """Per mode: call times (µs), ok flags of the last round, fast-path answers."""
    out = {m: {"us": [], "ok": [], "lean": 0} for m in MODES}

    def call(mode, t):
        path, refine = mode
        if path == "torch":
            with lean.disabled():
                return sampler.sample(t, refine=refine)
        return sampler.sample(t, refine=refine)

    for mode in MODES:  # warm-up: compile / load the kernels, fill torch's caches
        for t in targets[:5]:
            call(mode, t)
    for r in range(rounds):
        for mode in MODES:
            rec, oks = out[mode], []
            before = lean.calls["lean"]
            for t in targets:
                t0 = time.perf_counter_ns()
                _, ok = call(mode, t)
                rec["us"].append((time.perf_counter_ns() - t0) / 1e3)
                oks.append(bool(ok))
            rec["lean"] += lean.calls["lean"] - before
            if r == rounds - 1:
                rec["ok"] = oks
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--targets", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--names", nargs="+", default=list(PRETRAINED_NAMES))
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    print(f"batch-1 latency, 1 thread: torch {torch.__version__}, numpy {np.__version__}, "
          f"{platform.processor() or platform.machine()}, fast path available: {lean.available()}")
    print(f"{args.targets} held-out float32 targets x {args.rounds} rounds per mode; "
          f"load average at start {_load()}")
    head = (f"{'sampler':10s} {'call':22s} {'path':6s} {'p50 us':>9s} {'p90 us':>9s} "
            f"{'p99 us':>9s} {'success':>8s} {'lean calls':>11s}")
    print(head)
    print("-" * len(head))
    speedups = []
    for name in args.names:
        s = rk.pretrained(name)
        T = s.scenario.sample_targets(args.targets, seed=HELD_OUT_SEED, dtype=torch.float32)
        targets = [T[i : i + 1].clone() for i in range(len(T))]
        res = measure(s, targets, args.rounds)
        p50 = {}
        for mode in MODES:
            path, refine = mode
            rec = res[mode]
            q = np.percentile(rec["us"], [50, 90, 99])
            p50[mode] = q[0]
            lean_calls = f"{rec['lean']}/{len(rec['us'])}" if path == "lean" else "-"
            print(f"{name:10s} {'sample(T, refine=True)' if refine else 'sample(T)':22s} {path:6s} "
                  f"{q[0]:9.1f} {q[1]:9.1f} {q[2]:9.1f} {100 * np.mean(rec['ok']):7.2f}% "
                  f"{lean_calls:>11s}")
        for refine in (False, True):
            speedups.append(f"{name} {'refine' if refine else 'sample'} "
                            f"{p50[('torch', refine)] / p50[('lean', refine)]:.0f}x")
    print("p50 speed-up of the fast path: " + ", ".join(speedups))
    print(f"load average at end {_load()}")


if __name__ == "__main__":
    main()
