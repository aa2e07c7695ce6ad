"""What gets the planar2 tail: one run per recipe change, same seed, same held-out targets.

Each row trains RobKiNet on planar2 for --epochs epochs (seed 0) and reports accuracy at
1 mm on 10,000 held-out targets, p99 and max error. Rows add one change at a time, from a
plain MLP on (x, y) to the shipped recipe. About 1 minute per row on 2 CPU cores.

Usage: python benchmarks/planar2_ablation.py [--epochs 100] [--targets 10000]
"""

from __future__ import annotations

import argparse
import time

import robkinet as rk
from robkinet.scenarios import HELD_OUT_SEED, Planar2

ROWS = [
    ("xy input, sin head, distance loss, random start", "xy",
     dict(bound="sin", loss="distance", start_at_home=False)),
    ("+ polar input with sqrt(1 - r/reach)", "polar",
     dict(bound="sin", loss="distance", start_at_home=False)),
    ("+ start at the home configuration", "polar", dict(bound="sin", loss="distance")),
    ("+ straight-through clamp head", "polar", dict(bound="clamp", loss="distance")),
    ("sin head + tail-weighted loss", "polar", dict(bound="sin", loss="tail")),
    ("clamp head + tail-weighted loss (shipped recipe)", "polar", dict()),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--epochs", type=int, default=100)
    ap.add_argument("--targets", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    print(f"| recipe ({args.epochs} epochs, seed {args.seed}) | accuracy | p99 (mm) | max (mm) "
          "| train s |")
    print("|---|---|---|---|---|")
    for label, features, changes in ROWS:
        scn = Planar2(features=features)
        cfg = rk.TrainConfig(epochs=args.epochs, seed=args.seed, **changes)
        s = rk.make_sampler("robkinet")
        t0 = time.perf_counter()
        rk.fit(s, scn, cfg, progress=False)
        secs = time.perf_counter() - t0
        ev = rk.evaluate(s, scn.sample_targets(args.targets, seed=HELD_OUT_SEED))
        pe = ev["position_error_m"]
        print(f"| {label} | {100 * ev['accuracy']:.2f} % | {1e3 * pe['p99']:.3f} | "
              f"{1e3 * pe['p100']:.3f} | {secs:.0f} |", flush=True)


if __name__ == "__main__":
    main()
