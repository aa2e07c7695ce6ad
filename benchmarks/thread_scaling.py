"""Batched ``sample(T, refine=True)`` of shipped samplers on 1 and 2 threads, without any anchor:
what the code itself costs, so that two versions of it can be compared on a noisy machine.

For each sampler, on ``--targets`` held-out float64 targets (seed 123) in one batch:

* **1-thread CPU time**: the calling thread's CPU time (``time.thread_time``; on 1 thread the
  whole call runs on it), minimum of ``--reps`` calls: another process on the machine changes
  it far less than wall time;
* **1 against 2 threads**: ``--reps`` pairs of calls alternating ``torch.set_num_threads(1)``
  and ``(2)`` in one process (wall time), the minimum and p25 of each and their ratio (the
  2-thread speed-up), so that a change of machine state falls on both.

Compare two versions by running this file with each one's sources first on the path,
alternating, e.g. (``/tmp/old`` a checkout of the older commit)::

    git archive OLD src | tar -x -C /tmp/old
    for i in 1 2 3; do for P in /tmp/old/src src; do
        PYTHONPATH=$P OMP_NUM_THREADS=2 python benchmarks/thread_scaling.py --names kinova ur5 z1
    done; done

``--between`` runs a parallel torch operation on the calling thread before every timed call
(a sum over 2e6 floats), as a pipeline doing other torch work between calls would: afterwards
libgomp's idle workers spin for milliseconds (its ``GOMP_SPINCOUNT``, unless
``OMP_WAIT_POLICY=PASSIVE``) and take a core from the batch's second part. Run it with and
without ``GOMP_SPINCOUNT=10000`` in the environment to see what that costs.

Run it on a quiet machine (the load average is printed).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

import robkinet as rk


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--names", nargs="+", default=["kinova", "ur5", "z1"])
    ap.add_argument("--targets", type=int, default=1000)
    ap.add_argument("--reps", type=int, default=25)
    ap.add_argument("--between", action="store_true",
                    help="a parallel torch operation on the calling thread before every call")
    args = ap.parse_args()
    other = torch.ones(2_000_000)
    print(f"robkinet from {os.path.dirname(rk.__file__)}; load average {os.getloadavg()[0]:.2f}; "
          f"{args.targets} targets, sample(T, refine=True), ms per call"
          + ("; a parallel torch operation before each call" if args.between else "")
          + "".join(f"; {v}={os.environ[v]}" for v in ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY")
                    if v in os.environ))
    for name in args.names:
        s = rk.pretrained(name)
        T = s.scenario.sample_targets(args.targets, seed=123, dtype=torch.float64)
        for threads in (1, 2):  # warm-up: kernels compiled or loaded, the thread pool made
            torch.set_num_threads(threads)
            s.sample(T, refine=True)
        torch.set_num_threads(1)
        cpu = []
        for _ in range(args.reps):
            t0 = time.thread_time()
            s.sample(T, refine=True)
            cpu.append(time.thread_time() - t0)
        wall = {1: [], 2: []}
        for _ in range(args.reps):
            for threads in (1, 2):
                torch.set_num_threads(threads)
                if args.between:
                    other.sum()
                t0 = time.perf_counter()
                s.sample(T, refine=True)
                wall[threads].append(time.perf_counter() - t0)
        one, two = (1e3 * np.array(wall[k]) for k in (1, 2))
        print(f"{name}: 1-thread CPU min {1e3 * min(cpu):.2f} | wall 1 thread min {one.min():.2f} "
              f"p25 {np.percentile(one, 25):.2f}, 2 threads min {two.min():.2f} "
              f"p25 {np.percentile(two, 25):.2f} | 2-thread speed-up {one.min() / two.min():.2f} "
              f"(p25 {np.percentile(one, 25) / np.percentile(two, 25):.2f})", flush=True)
    print(f"load average at end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
