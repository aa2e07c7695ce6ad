"""Time to the first answer that meets every constraint on panda-shelf (1 mm, 1 deg, joint limits,
no collision by the exact check): the shipped collision-aware sampler against roboticstoolbox's
C++ ``ik_LM`` with restarts, rejecting colliding answers with the same exact checker.

Solvers, on the same held-out targets (``panda-shelf``'s, seed ``HELD_OUT_SEED``), 1 thread:

* **robkinet**: ``rk.pretrained("panda-shelf").sample(T, refine=True)`` (the compiled collision
  route, ``robkinet.methods.collision_route``: kernels for pose and limits, the batched exact
  collision test, colliding candidates resumed past), one call per batch: at batch 1 one call
  per target, at batch ``--batch`` one call for them all.
* **ik_LM + reject**: ``ets.ik_LM(T, **anchors.LM)`` on the Panda URDF (roboticstoolbox's C++
  Levenberg-Marquardt, tol 5e-7, joint limits on, its own up to 100 random restarts a call),
  set up exactly as ``benchmarks/anchors.py`` does; an answer it calls a success is kept if the
  scenario's exact checker (Pinocchio + coal, ``scn.collision.collision_free_unchecked``, the
  cheapest exact test: the same one robkinet's route calls) finds it collision-free, else
  ``ik_LM`` is called again (new random
  restarts), up to ``--attempts`` calls a target. It has no batched API: a batch is a loop over
  its targets, so its time per target does not depend on the batch size.

Every answer is then judged by the same ``scn.check`` in float64 (untimed). Time per target =
the solver's wall time over the block / targets (batch 1: also the median and p95 of the calls).
Each block runs ``--repeats`` times (default 3), ik_LM and robkinet alternating, so that the
machine's slow minutes fall on both; the table gives the median run's time per target (one
batch of 1,000 takes ~0.1 s: a single run of it moves by tens of percent with the machine's
noise), success and ik_LM's calls averaged over the runs (ik_LM's restarts are random; robkinet
answers the same every run). "x ik_LM" = ik_LM's time per target / robkinet's, in the same
block, on the same targets.
The machine's load average is printed before and after (quiet: below 1 + a quarter of the
cores, i.e. little beyond this run itself).

    OMP_NUM_THREADS=1 python benchmarks/collision_anchor.py --targets 1000 --batch 1000 \\
        --batch1 200 --out results/benchmarks/collision_anchor.md
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import numpy as np
import torch

import robkinet as rk
from anchors import ARMS, LM, check_fk, rtb_ets, rtb_fk
from robkinet.kinematics.urdf import example_urdf
from robkinet.scenarios import HELD_OUT_SEED

#: ik_LM calls per target at most (each with its own random restarts)
ATTEMPTS = 100


def ik_lm_rejecting(ets, scn, attempts: int):
    """``T (4, 4)`` float64 numpy → ``(q (dof,), calls)``: the first ``ik_LM`` success that the
    exact checker finds collision-free, else the last answer."""

    def solve(T: np.ndarray):
        calls = 0
        while calls < attempts:
            calls += 1
            sol = ets.ik_LM(T, **LM)
            q = np.asarray(sol.q, dtype=np.float64)[None]
            if sol.success and bool(scn.collision.collision_free_unchecked(q)[0]):
                break
        return torch.from_numpy(q[0]), calls

    return solve


def _load() -> str:
    """The load average, called quiet when little beyond this one-thread run (1.0) is running."""
    one, five, _ = os.getloadavg()
    cores = os.cpu_count() or 1
    quiet = "quiet" if one < 1.0 + 0.25 * cores else "busy (other jobs share the cores)"
    return f"load average {one:.2f} (1 min) / {five:.2f} (5 min) on {cores} cores: {quiet}"


def _row(solver, batch, n, seconds, ok, calls=None, per_call=None) -> dict:
    row = {"solver": solver, "batch": batch, "targets": n, "success": float(ok.double().mean()),
           "us": 1e6 * seconds / n, "per_call": per_call}
    if calls is not None:
        row["calls"] = float(np.mean(calls))
    return row


def _combined(rows: list[dict]) -> dict:
    """One row from the repeats of a block: the median time per target, success and ik_LM
    calls averaged over the repeats, p50 and p95 over every repeat's calls (batch 1)."""
    out = dict(rows[0], us=statistics.median(r["us"] for r in rows),
               success=float(np.mean([r["success"] for r in rows])), repeats=len(rows))
    if "calls" in out:
        out["calls"] = float(np.mean([r["calls"] for r in rows]))
    if rows[0]["per_call"] is not None:
        calls = [c for r in rows for c in r["per_call"]]
        out["p50_us"] = 1e6 * statistics.median(calls)
        out["p95_us"] = 1e6 * float(np.percentile(calls, 95))
    return out


def robkinet_block(sampler, T: torch.Tensor, batch: int) -> dict:
    scn = sampler.scenario
    sampler.sample(T[:1], refine=True)  # warm-up
    answers, per_call = [], []
    t0 = time.perf_counter()
    for chunk in T.split(batch):
        t1 = time.perf_counter()
        answers.append(sampler.sample(chunk, refine=True)[0])
        per_call.append(time.perf_counter() - t1)
    seconds = time.perf_counter() - t0
    ok = scn.check(torch.cat(answers), T).ok
    return _row("robkinet sample(refine=True)", batch, len(T), seconds, ok,
                per_call=per_call if batch == 1 else None)


def ik_lm_block(solve, scn, T: torch.Tensor, batch: int) -> dict:
    solve(T[0].numpy())  # warm-up
    answers, calls, per_call = [], [], []
    t0 = time.perf_counter()
    for t in T.numpy():
        t1 = time.perf_counter()
        q, c = solve(t)
        per_call.append(time.perf_counter() - t1)
        answers.append(q)
        calls.append(c)
    seconds = time.perf_counter() - t0
    ok = scn.check(torch.stack(answers), T).ok
    return _row("rtb ik_LM + reject colliding", batch, len(T), seconds, ok, calls,
                per_call if batch == 1 else None)


def _markdown(rows: list[dict], header: str) -> str:
    out = [header, "", "| batch | targets | solver | success (all constraints) | us/target "
           "| p50 us | p95 us | ik_LM calls/target | x ik_LM |", "|---" * 9 + "|"]
    for r in rows:
        lm = next(x for x in rows if x["batch"] == r["batch"] and x["solver"].startswith("rtb"))
        ratio = lm["us"] / r["us"]
        out.append(f"| {r['batch']} | {r['targets']} | {r['solver']} | {100 * r['success']:.2f} % "
                   f"| {r['us']:.0f} | {r.get('p50_us', float('nan')):.0f} "
                   f"| {r.get('p95_us', float('nan')):.0f} | "
                   + (f"{r['calls']:.2f}" if "calls" in r else "-") + f" | {ratio:.3f}x |")
    return "\n".join(out) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--targets", type=int, default=1000, help="held-out targets of the batched block")
    p.add_argument("--batch", type=int, default=1000, help="robkinet's batch in the batched block")
    p.add_argument("--batch1", type=int, default=200, help="targets of the batch-1 block (the first of them)")
    p.add_argument("--attempts", type=int, default=ATTEMPTS, help="ik_LM calls per target at most")
    p.add_argument("--repeats", type=int, default=3,
                   help="runs of each block, ik_LM and robkinet alternating; the median is reported")
    p.add_argument("--out", help="also write the table here")
    args = p.parse_args()
    torch.set_num_threads(1)
    sampler = rk.pretrained("panda-shelf")
    scn = sampler.scenario
    arm = ARMS["panda"]
    urdf = example_urdf(arm.urdf)
    if scn.robot.joint_names != rk.robot_from_urdf(urdf, arm.end_link).joint_names:
        raise SystemExit("panda-shelf's robot is not anchors.ARMS['panda']")
    ets = rtb_ets(urdf, arm.end_link)
    fk_err = check_fk(scn, {"roboticstoolbox": (rtb_fk(ets), "float64")}, HELD_OUT_SEED)
    T = scn.sample_targets(args.targets, seed=HELD_OUT_SEED, dtype=torch.float64)
    solve = ik_lm_rejecting(ets, scn, args.attempts)
    before = _load()
    rows = []
    T1 = T[: args.batch1]
    for targets, batch in ((T1, 1), (T, args.batch)):
        lm, rk_ = [], []
        for _ in range(args.repeats):  # alternating, so that a slow minute hits both
            lm.append(ik_lm_block(solve, scn, targets, batch))
            rk_.append(robkinet_block(sampler, targets, batch))
        rows += [_combined(lm), _combined(rk_)]
    header = (f"panda-shelf, held-out targets (seed {HELD_OUT_SEED}), 1 thread (torch and "
              f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}); success = scn.check "
              f"(1 mm, 1 deg, limits, no collision: Pinocchio + coal) of every answer\n\n"
              f"ik_LM: {LM}, up to {args.attempts} calls a target, each success kept only if "
              f"collision-free by the same checker; it has no batched API (a batch is a loop)\n\n"
              f"each block run {args.repeats} times, ik_LM and robkinet alternating: us/target is "
              f"the median of the runs, success and ik_LM calls their mean, p50 and p95 over "
              f"every run's calls\n\n"
              f"FK agreement rtb vs robkinet: {fk_err['roboticstoolbox']:.1e}\n\n"
              f"before: {before}\n\nafter: {_load()}")
    table = _markdown(rows, header)
    print(table, end="")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(table)


if __name__ == "__main__":
    main()
