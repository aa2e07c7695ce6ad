"""Collision-free sampling, measured: runs trained with and without the sphere model's collision
cost, on the same held-out targets, judged by the exact check (Pinocchio + coal).

For each run: where its training took the collision cost (``collision_at``); the share of
answers that are collision-free (exact), and that pass every constraint (1 mm, 1°, limits, no
collision), raw and with ``sample(refine=True)``; the share whose raw answer, refined for the pose
alone (:func:`robkinet.refine.refine`), passes every constraint (what ``sample(refine=True)``
tries first: every target that fails it goes on to the other heads, the walks and the
restarts, which is where its time goes); the mean position error; the seconds per target; and
how the sphere model and the exact check disagree on the raw answers (sphere-free but
exact-colliding must be ~0: the spheres contain the robot).

    python benchmarks/collision_free.py --runs runs/shelf/with runs/shelf/without \\
        --targets 2000 --out results/benchmarks/collision_free.md
    python benchmarks/collision_free.py --pretrained panda-shelf --targets 2000 --seed 20260002
    python benchmarks/collision_free.py --runs OLD_SHIPPED_DIR --pretrained panda-shelf \
        --targets 2000 --out results/benchmarks/collision_free_step.md
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

import robkinet as rk
from robkinet import refine as refinement
from robkinet.scenarios import HELD_OUT_SEED


def _row(label: str, sampler, T: torch.Tensor) -> dict:
    scn = sampler.scenario
    out = {"run": label, "collision_weight": sampler.config.collision_weight,
           "collision_at": sampler.config.collision_at}
    for refine in (False, True):
        sampler.sample(T[:2], refine=refine)  # untimed: the first call builds the fast path
        t0 = time.perf_counter()
        q, ok = sampler.sample(T, refine=refine)
        seconds = time.perf_counter() - t0
        res = scn.check(q, T)
        key = "refined" if refine else "raw"
        out[f"{key}_free"] = float(res.collision_free.double().mean())
        out[f"{key}_ok"] = float(ok.double().mean())
        out[f"{key}_mean_mm"] = float(res.position_error.mean()) * 1e3
        out[f"{key}_us"] = seconds / len(T) * 1e6
        if not refine:
            sphere_free = scn.spheres.free(q.double(), 0.0)
            exact_free = res.collision_free
            out["sphere_free_exact_colliding"] = float((sphere_free & ~exact_free).double().mean())
            out["sphere_colliding_exact_free"] = float((~sphere_free & exact_free).double().mean())
            out["first_ok"] = float(scn.check(refinement.refine(scn, q, T), T).ok.double().mean())
    return out


def _markdown(rows: list[dict], n: int, seed: int) -> str:
    head = (f"{n} held-out targets (seed {seed}); exact check = Pinocchio + coal, "
            "1 mm / 1 deg / limits / no collision\n\n"
            "| run | collision weight | collision at | collision-free raw | refined "
            "| all constraints raw | raw refined for the pose alone | refined "
            "| mean mm raw | refined | us/target raw | refined | sphere-free & exact-colliding "
            "| sphere-colliding & exact-free |\n" + "|---" * 14 + "|\n")
    return head + "".join(
        f"| {r['run']} | {r['collision_weight']:g} | {r['collision_at']} | "
        f"{100 * r['raw_free']:.2f} % | {100 * r['refined_free']:.2f} % | {100 * r['raw_ok']:.2f} % | "
        f"{100 * r['first_ok']:.2f} % | {100 * r['refined_ok']:.2f} % | "
        f"{r['raw_mean_mm']:.2f} | {r['refined_mean_mm']:.3f} | {r['raw_us']:.0f} | "
        f"{r['refined_us']:.0f} | {100 * r['sphere_free_exact_colliding']:.2f} % | "
        f"{100 * r['sphere_colliding_exact_free']:.2f} % |\n" for r in rows)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", nargs="*", default=[], help="run directories")
    p.add_argument("--pretrained", nargs="*", default=[], help="shipped samplers")
    p.add_argument("--targets", type=int, default=2000)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=HELD_OUT_SEED, help="seed of the targets")
    p.add_argument("--out", help="also write the table here")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    samplers = [(r, rk.load_run(r)) for r in args.runs] + [(n, rk.pretrained(n)) for n in args.pretrained]
    if not samplers:
        p.error("give --runs or --pretrained")
    T = samplers[0][1].scenario.sample_targets(args.targets, seed=args.seed, dtype=torch.float64)
    rows = [_row(label, s, T) for label, s in samplers]
    table = _markdown(rows, args.targets, args.seed)
    print(table, end="")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(table)


if __name__ == "__main__":
    main()
