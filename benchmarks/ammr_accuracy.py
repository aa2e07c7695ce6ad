"""Shipped AMMR samplers on held-out bolt targets: accuracy (1 mm, 1°, limits, keep-out) at
attempt 1, error percentiles and the failures by cause.

Usage: python benchmarks/ammr_accuracy.py [--targets 2000] [--scenarios ammr-dc ammr-wbc]
"""

from __future__ import annotations

import argparse
import math
import time
from collections import Counter

import robkinet as rk
from robkinet.metrics import error_percentiles
from robkinet.pretrained import PRETRAINED_NAMES
from robkinet.scenarios import HELD_OUT_SEED

PAPER = {"ammr-dc": 96.67, "ammr-wbc": 98.40}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--targets", type=int, default=2000)
    ap.add_argument("--scenarios", nargs="+", default=["ammr-dc", "ammr-wbc"])
    args = ap.parse_args()
    for name in args.scenarios:
        if name not in PRETRAINED_NAMES:
            print(f"{name}: no shipped sampler yet")
            continue
        sampler = rk.pretrained(name)
        scn = sampler.scenario
        T = scn.sample_targets(args.targets, seed=HELD_OUT_SEED)
        t0 = time.perf_counter()
        configs, ok = sampler.sample(T)
        dt = time.perf_counter() - t0
        res = scn.check(configs, T)
        pe = error_percentiles(res.position_error)
        re = error_percentiles(res.rotation_error)
        print(f"{name}: {100 * res.accuracy:.2f} % of {args.targets} held-out bolts within 1 mm, "
              f"1 deg, limits and keep-out at attempt 1 (paper {PAPER[name]} %, target >= 99 %); "
              f"{args.targets / dt:,.0f} targets/s")
        print("  position error (mm): " + "  ".join(f"{k} {1e3 * v:.3f}" for k, v in pe.items()))
        print("  rotation error (deg): " + "  ".join(f"{k} {math.degrees(v):.3f}"
                                                  for k, v in re.items()))
        causes = Counter(r for r in res.reasons() if r != "ok")
        kinds = Counter()
        for r, n in causes.items():
            for part in r.split("; "):
                kinds[part.split(" ")[0] + " " + part.split(" ")[1]] += n
        print(f"  failures by cause: {dict(kinds) or 'none'}")


if __name__ == "__main__":
    main()
