"""RobKiNet + refine: share of held-out targets within 0.01 mm and 0.01° (and every constraint)
after k Levenberg–Marquardt iterations, and the time refinement adds per solution.

Sources: the shipped planar2 sampler; the shipped ammr-wbc sampler (or ``--wbc-run DIR``, a run
directory's model or latest checkpoint, read-only); the shipped ammr-dc sampler, refined
in the whole-body sense from its base + best closed-form IK branch. Failures left after
refinement are described (where the base sits, how far the bolt is from it).

Usage: OMP_NUM_THREADS=1 python benchmarks/refine_accuracy.py [--wbc-run DIR] [--threads 1]
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import torch

import robkinet as rk
from robkinet.checkpoint import load_checkpoint
from robkinet.refine import refine
from robkinet.scenarios import HELD_OUT_SEED
from robkinet.training import load_run

POS_TIGHT, ROT_TIGHT = 1e-5, math.radians(0.01)


def tight_share(scn, configs, T) -> tuple[float, torch.Tensor]:
    res = scn.check(configs, T)
    ok = res.ok & (res.position_error <= POS_TIGHT)
    if scn.rotation_tolerance is not None:
        ok &= res.rotation_error <= ROT_TIGHT
    return float(ok.double().mean()), ok


def bench(label: str, sampler, n: int, iterations: list[int]) -> None:
    scn = sampler.scenario
    T = scn.sample_targets(n, seed=HELD_OUT_SEED)
    refine(scn, sampler.sample(T[:8])[0], T[:8])  # warm-up: torch builds its jvp rules once
    t0 = time.perf_counter()
    raw, ok = sampler.sample(T)
    t_raw = time.perf_counter() - t0
    res = scn.check(raw, T)
    share, _ = tight_share(scn, raw, T)
    rot = f", {math.degrees(float(res.rotation_error.max())):.3g} deg" if scn.rotation_tolerance else ""
    print(f"{label}: {n} held-out targets; raw: {100 * res.accuracy:.2f} % pass the check, "
          f"{100 * share:.2f} % within 0.01 mm/0.01 deg; worst {1e3 * float(res.position_error.max()):.3g} mm"
          f"{rot}; {1e6 * t_raw / n:.1f} us per solution")
    for k in iterations:
        t0 = time.perf_counter()
        q = refine(scn, raw, T, iterations=k)
        dt = time.perf_counter() - t0
        share, good = tight_share(scn, q, T)
        res = scn.check(q, T)
        print(f"  {k:2d} iterations: {100 * share:6.2f} % within 0.01 mm and 0.01 deg "
              f"({100 * res.accuracy:.2f} % pass the 1 mm check); worst of those "
              f"{1e6 * float(res.position_error[good].max()) if good.any() else float('nan'):.3g} um; "
              f"+{1e6 * dt / n:.1f} us per solution")
    t0 = time.perf_counter()
    q, ok = sampler.sample(T, refine=True)
    dt = time.perf_counter() - t0
    share, good = tight_share(scn, q, T)
    print(f"  sample(refine=True) (10 iterations, re-checked): {100 * share:.2f} % within 0.01 mm and "
          f"0.01 deg, {100 * float(ok.double().mean()):.2f} % ok; {1e6 * dt / n:.1f} us per solution "
          f"(+{1e6 * (dt - t_raw) / n:.1f} over sample())")
    if not bool(good.all()) and hasattr(scn, "ws"):
        bad = ~good
        base = q[bad][:, :3]
        fd = scn.ws.footprint_distance(base[:, 1:3])
        reach = (T[bad][:, :2, 3] - base[:, 1:3]).norm(dim=-1)
        on_line = float((fd < scn.ws.keep_out_margin + 1e-4).double().mean())
        print(f"  left: {int(bad.sum())} targets; {100 * on_line:.0f} % with the base on the keep-out "
              f"line, bolt {float(reach.min()):.2f}-{float(reach.max()):.2f} m from the base "
              f"horizontally (median {float(reach.median()):.2f} m): a local minimum on the wrong "
              "side of the pack, out of the arm's reach (refinement is local)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--planar2-targets", type=int, default=10_000)
    ap.add_argument("--ammr-targets", type=int, default=2_000)
    ap.add_argument("--wbc-run", default=None, help="an ammr-wbc run directory instead of the "
                    "shipped sampler")
    ap.add_argument("--iterations", type=int, nargs="+", default=[1, 2, 3, 5, 10])
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch threads: {torch.get_num_threads()}")
    bench("planar2 (shipped)", rk.pretrained("planar2"), args.planar2_targets, args.iterations)
    run = Path(args.wbc_run) if args.wbc_run else None
    if run is None:
        bench("ammr-wbc (shipped)", rk.pretrained("ammr-wbc"), args.ammr_targets, args.iterations)
    elif (run / "model.ckpt").exists() or (run / "checkpoint.ckpt").exists():
        sampler = load_run(run)
        which = ("model.ckpt" if (run / "model.ckpt").exists()
                 else f"checkpoint of epoch {load_checkpoint(run / 'checkpoint.ckpt')['epoch']}")
        bench(f"ammr-wbc ({run}, {which})", sampler, args.ammr_targets, args.iterations)
    else:
        print(f"ammr-wbc: no run in {run}")
    bench("ammr-dc (shipped, refined whole-body)", rk.pretrained("ammr-dc"), args.ammr_targets,
          args.iterations)


if __name__ == "__main__":
    main()
