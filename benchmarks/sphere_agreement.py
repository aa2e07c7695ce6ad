"""The sphere model against the exact collision check, on the shipped panda-shelf scenario (the
Panda, its SRDF, the shelf): the 2x2 table of verdicts at margins 0, 1 and 2 cm, on uniform
random configurations and on configurations near the shelf (exact distance -1..3 cm).
"sphere-free but exact-colliding" must be 0: the spheres contain the robot's collision solids.

    OMP_NUM_THREADS=1 python benchmarks/sphere_agreement.py --random 10000 --near 3000
"""

from __future__ import annotations

import argparse

import torch

import robkinet as rk
from robkinet.collision import agreement, near_obstacles


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--random", type=int, default=10_000)
    p.add_argument("--near", type=int, default=3_000)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    scn = rk.scenario("panda-shelf")
    lo, hi = scn.lower, scn.upper
    g = torch.Generator().manual_seed(args.seed)
    sets = {"random": lo + (hi - lo) * torch.rand(args.random, scn.out_dim, generator=g,
                                                   dtype=torch.float64),
            "near the shelf": near_obstacles(scn.robot, scn.collision, args.near, seed=args.seed)}
    print(f"{scn.spheres.count} spheres; " + "; ".join(f"{k}: {len(v)} configurations"
                                                       for k, v in sets.items()))
    print("| configurations | margin | sphere-free & exact-colliding | sphere-colliding & exact-free "
          "| both free | both colliding |\n|---|---|---|---|---|---|")
    for label, q in sets.items():
        for m, c in agreement(scn.spheres, scn.collision, q).items():
            n = c["n"]
            print(f"| {label} | {100 * m:.0f} cm | {c['sphere_free_exact_colliding']} "
                  f"({100 * c['sphere_free_exact_colliding'] / n:.2f} %) | "
                  f"{100 * c['sphere_colliding_exact_free'] / n:.2f} % | "
                  f"{100 * c['both_free'] / n:.2f} % | {100 * c['both_colliding'] / n:.2f} % |")


if __name__ == "__main__":
    main()
