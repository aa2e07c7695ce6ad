"""The shipped AMMR samplers under the collision-aware scenarios (``ammr-dc#collide``,
``ammr-wbc#collide``: the arm against itself and the base, the arm and the base against the pack
under the tool, by :class:`~robkinet.collision.AmmrChecker`), measured.

Each shipped sampler (trained on the plain scenario, no collision term) is rebuilt on the
collision-aware scenario with its weights; on the same held-out targets this reports the share
of answers that are collision-free and that pass every constraint (1 mm, 1°, limits, base
rules, no contact), raw and with ``sample(refine=True)``; the worst pairs of the colliding
answers; the p50 latency of ``sample()`` and ``sample(refine=True)`` at batch 1 and the µs per
target at batch 1,000, with the collision check (``#collide``) and without (the plain
scenario); and the checker's own cost (``check(distances=False)``'s loop over pairs against
``collision_free``'s one call) per row::

    OMP_NUM_THREADS=1 python benchmarks/ammr_collisions.py --out results/benchmarks/ammr_collisions.md
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections import Counter
from pathlib import Path

import torch

import robkinet as rk
from robkinet.scenarios import HELD_OUT_SEED


def collision_aware(name: str):
    """``(shipped sampler, the same weights on NAME#collide)``."""
    shipped = rk.pretrained(name)
    config = shipped.config.replace(scenario=f"{name}#collide")
    sampler = rk.make_sampler(config.method).setup(rk.scenario(config.scenario), config)
    sampler.load_state_dict(shipped.model_state())
    return shipped, sampler


def _p50_batch1(sampler, T, refine: bool, n: int) -> float:
    times = []
    for i in range(n):
        t = T[i:i + 1]
        t0 = time.perf_counter()
        sampler.sample(t, refine=refine)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e6


def _us_batch(sampler, T, refine: bool, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        sampler.sample(T, refine=refine)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) / len(T) * 1e6


def measure(name: str, n: int, seed: int, batch: int, singles: int, repeats: int) -> dict:
    shipped, sampler = collision_aware(name)
    scn = sampler.scenario
    T = scn.sample_targets(n, seed=seed, dtype=torch.float64)
    out = {"name": name}
    for refine in (False, True):
        key = "refined" if refine else "raw"
        q, ok = sampler.sample(T, refine=refine)
        res = scn.check(q, T)
        assert torch.equal(res.ok, ok)
        out[f"{key}_free"] = float(res.collision_free.double().mean())
        out[f"{key}_ok"] = float(ok.double().mean())
        out[f"{key}_plain_ok"] = float(shipped.sample(T, refine=refine)[1].double().mean())
        colliding = (~res.collision_free).nonzero().flatten()
        out[f"{key}_pairs"] = Counter(res.collision_pair[i] for i in colliding)
        # how far each answer's base is from its bolt, horizontally (m): colliding vs free
        reach = torch.linalg.vector_norm(q[:, 1:3].double() - T[:, :2, 3], dim=-1)
        out[f"{key}_reach"] = tuple(float(reach[m].median()) if bool(m.any()) else float("nan")
                                    for m in (~res.collision_free, res.collision_free))
        out[f"{key}_failed"] = [scn.check(q[i:i + 1], T[i:i + 1]).reasons()[0]
                                for i in (~ok).nonzero().flatten()[:10]]
    Tb = T[:batch]
    for label, s in (("collide", sampler), ("plain", shipped)):
        for refine in (False, True):
            key = f"{label}_{'refined' if refine else 'raw'}"
            s.sample(T[:1], refine=refine)  # warm: compiled kernels, plans
            s.sample(Tb[:16], refine=refine)
            out[f"{key}_b1_p50_us"] = _p50_batch1(s, T, refine, singles)
            out[f"{key}_b{batch}_us"] = _us_batch(s, Tb, refine, repeats)
    # the checker itself, on the refined answers' whole configurations
    q, _ = sampler.sample(Tb, refine=True)
    Q = scn.full_configuration(q, Tb).double()
    t0 = time.perf_counter()
    slow = scn.collision.check(Q, distances=False).collision_free
    t1 = time.perf_counter()
    fast = scn.collision.collision_free(Q)
    t2 = time.perf_counter()
    assert torch.equal(slow, fast)
    out["check_us"], out["collision_free_us"] = (t1 - t0) / len(Q) * 1e6, (t2 - t1) / len(Q) * 1e6
    return out


def markdown(rows: list[dict], n: int, seed: int, batch: int, singles: int, threads: int) -> str:
    lines = [
        "# Shipped AMMR samplers under the collision-aware scenarios\n",
        f"{n} held-out targets (seed {seed}); the shipped weights (trained on the plain scenario, "
        "no collision term) rebuilt on `NAME#collide`: ok = 1 mm, 1 deg, joint limits, base rules "
        "and no contact by AmmrChecker (arm vs itself and the mobile base, arm and base vs the pack "
        "under the tool: its box top 1 cm below the flange, i.e. the lid).\n",
        "| scenario | collision-free raw | refined | all constraints raw | refined "
        "| plain scenario's ok raw | refined |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['name']}#collide | {100 * r['raw_free']:.2f} % | {100 * r['refined_free']:.2f} % "
                     f"| {100 * r['raw_ok']:.2f} % | {100 * r['refined_ok']:.2f} % "
                     f"| {100 * r['raw_plain_ok']:.2f} % | {100 * r['refined_plain_ok']:.2f} % |")
    lines += ["", "Worst pair of each colliding answer (raw → refined):", ""]
    for r in rows:
        for key in ("raw", "refined"):
            pairs = ", ".join(f"{p}: {c}" for p, c in r[f"{key}_pairs"].most_common()) or "none"
            lines.append(f"- {r['name']} {key}: {pairs}")
            if r[f"{key}_pairs"]:
                far, near = r[f"{key}_reach"]
                lines.append(f"  - median horizontal base-to-bolt distance: {far:.2f} m colliding, "
                             f"{near:.2f} m free")
            if r[f"{key}_failed"]:
                lines += [f"  - failed: {why}" for why in r[f"{key}_failed"]]
    lines += ["", f"Latency (torch threads = {threads}, OMP_NUM_THREADS=1; a shared 2-core machine "
              "with a background job on the other core: indicative, to be re-timed): p50 of "
              f"`sample()` at batch 1 over {singles} targets one at a time, and µs per target at "
              f"batch {batch} (median of the repeats).", "",
              f"| scenario | collisions | sample() b1 p50 µs | refine=True b1 p50 µs "
              f"| sample() b{batch} µs/target | refine=True b{batch} µs/target |",
              "|---|---|---|---|---|---|"]
    for r in rows:
        for label, title in (("plain", "no (plain scenario)"), ("collide", "yes (#collide)")):
            lines.append(f"| {r['name']} | {title} | {r[f'{label}_raw_b1_p50_us']:.0f} "
                         f"| {r[f'{label}_refined_b1_p50_us']:.0f} | {r[f'{label}_raw_b{batch}_us']:.1f} "
                         f"| {r[f'{label}_refined_b{batch}_us']:.1f} |")
    lines += ["", f"The check alone, per row at batch {batch} (the refined answers' whole configurations): "
              "`AmmrChecker.check(distances=False)` (coal per pair) against `collision_free` "
              "(Pinocchio's broad phase, one C++ call; the same answers):", ""]
    lines += [f"- {r['name']}: check {r['check_us']:.0f} µs, collision_free {r['collision_free_us']:.1f} µs"
              for r in rows]
    return "\n".join(lines) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenarios", nargs="*", default=["ammr-dc", "ammr-wbc"])
    p.add_argument("--targets", type=int, default=2000)
    p.add_argument("--batch", type=int, default=1000)
    p.add_argument("--singles", type=int, default=300, help="targets timed one at a time")
    p.add_argument("--repeats", type=int, default=5, help="timed batches")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=HELD_OUT_SEED, help="seed of the targets")
    p.add_argument("--out", help="also write the table here")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    rows = [measure(n, args.targets, args.seed, args.batch, args.singles, args.repeats)
            for n in args.scenarios]
    table = markdown(rows, args.targets, args.seed, args.batch, args.singles, args.threads)
    print(table, end="")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(table)


if __name__ == "__main__":
    main()
