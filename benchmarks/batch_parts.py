"""Where a batch's time goes in the fast path (:mod:`robkinet.methods.lean`), part by part, for
one shipped joints sampler on 1 thread: the network's body (torch), the head
(``kernels.heads_batch``), every head's check and ranking (``kernels.rank_batch``), the answer
with refinement (``Plan.answer``: the best head's LM, the other heads, the restarts) split by
which candidate answered, the whole ``sample(T, refine=True)``; and the lane kernels against
their scalar twins on the same inputs (``kernels.fk_lanes`` against ``kernels._fk`` one answer
at a time, ``kernels.atan2_lanes`` against ``math.atan2``).

Each figure is the minimum over ``--repeats`` calls (ms), after one untimed call. Targets:
``--targets`` held-out targets (``--seed``, float64, the anchors' seed by default).

Usage: python benchmarks/batch_parts.py [--name kinova] [--targets 1000] [--repeats 30]
Run it on a quiet machine: this VM's speed drifts 1.5-4x from minute to minute.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # before numpy and torch load

import argparse  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402

import numba  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

import robkinet as rk  # noqa: E402
from robkinet.kinematics import kernels as K  # noqa: E402
from robkinet.methods import lean  # noqa: E402


def best_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * min(times)


@numba.njit
def _fk_scalar(C, G):
    acc = 0.0
    for i in range(C.shape[0]):
        for r in range(C.shape[1]):
            acc += K._fk(C[i], r, G)[3]
    return acc


@numba.njit
def _fk_in_lanes(C, G, F):
    acc = 0.0
    for i in range(C.shape[0]):
        K._fk_lanes(C[i], 0, C.shape[1], G, F)
        acc += F[3 * K.LANES]
    return acc


@numba.njit
def _atan2_scalar(Y, X, out):
    for k in range(Y.shape[0]):
        out[k] = math.atan2(Y[k], X[k])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--name", default="kinova", help="a shipped joints sampler (not ammr-dc)")
    ap.add_argument("--targets", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--seed", type=int, default=20260001)
    args = ap.parse_args()
    torch.set_num_threads(1)
    s = rk.pretrained(args.name)
    plan = lean.plan(s)
    if plan is None or plan.base_ur:
        raise SystemExit(f"{args.name}: no fast-path plan over joints")
    T = s.scenario.sample_targets(args.targets, seed=args.seed, dtype=torch.float64)
    Tn = np.ascontiguousarray(T.numpy())
    C = np.ascontiguousarray(plan.propose_batch(T).numpy(), dtype=np.float64)
    x = s.scenario.features_unchecked(T).to(torch.float32)
    with torch.no_grad():
        raw = s.net.body(x).numpy()
    heads_out = np.empty_like(C)
    order = np.empty(C.shape[:2], dtype=np.int64)
    ok = np.empty(C.shape[:2], dtype=np.bool_)
    r = args.repeats
    rows = []

    def body():
        with torch.no_grad():
            s.net.body(x)

    rows.append(("network body (torch)", best_ms(body, r)))
    rows.append(("head (heads_batch)", best_ms(
        lambda: plan.k.heads_batch(raw, 0, len(raw), *plan.batch_head[np.float64], heads_out), r)))
    rows.append(("every head's check + ranking (rank_batch)", best_ms(
        lambda: plan.k.rank_batch(C, Tn, False, plan.chain, *plan.check_consts, order, ok), r)))
    rows.append(("answer, refined (Plan.answer)", best_ms(
        lambda: plan.answer(C, Tn, np.float64, True), r)))
    _, _, which = plan.answer(C, Tn, np.float64, True)
    for label, mask in (("  targets the best head answers", which == 0),
                        ("  targets another head answers", (which > 0) & (which < plan.heads)),
                        ("  targets the restarts answer or none", (which >= plan.heads) | (which < 0))):
        idx = np.nonzero(mask)[0]
        if len(idx):
            Ci, Ti = np.ascontiguousarray(C[idx]), np.ascontiguousarray(Tn[idx])
            rows.append((f"{label} ({len(idx)})", best_ms(
                lambda Ci=Ci, Ti=Ti: plan.answer(Ci, Ti, np.float64, True), r)))
    rows.append(("sample(T, refine=True), whole", best_ms(lambda: s.sample(T, refine=True), r)))
    G = K.pack_chain(plan.chain)
    F = np.empty(K.LANE_SCRATCH)
    rows.append((f"FK of every head's answer, {C.shape[0] * C.shape[1]}: one at a time (_fk)",
                 best_ms(lambda: _fk_scalar(C, G), r)))
    rows.append(("  the same in lanes (_fk_lanes)", best_ms(lambda: _fk_in_lanes(C, G, F), r)))
    rng = np.random.default_rng(0)
    Y, X = rng.standard_normal(96_000), rng.standard_normal(96_000)
    out = np.empty_like(Y)
    rows.append(("atan2 of 96,000: math.atan2", best_ms(lambda: _atan2_scalar(Y, X, out), r)))
    rows.append(("  the same in lanes (atan2_lanes)", best_ms(lambda: K.atan2_lanes(Y, X), r)))
    print(f"{args.name}: {args.targets} targets (seed {args.seed}), {plan.heads} heads, 1 thread, "
          f"min of {r} calls; load average at end {os.getloadavg()[0]:.2f}")
    width = max(len(label) for label, _ in rows)
    for label, ms in rows:
        print(f"{label:<{width}}  {ms:8.3f} ms")


if __name__ == "__main__":
    main()
