"""Throughput on one batch of targets: solutions per second and success at 1 mm (and 1° where the
scenario constrains orientation) for RobKiNet, RobKiNet + refine, pytorch-kinematics'
``PseudoInverseIK`` and the bare batched FK of the same robot (the floor: one FK per target,
no answer). Every answer is judged by the same exact check (``scenario.check``: tolerance and
joint limits). Ratios are printed at the end of each robot's block.

Robots: ``planar2`` (the shipped sampler; for pytorch-kinematics the same arm written as a
two-joint URDF, its FK checked against robkinet's) and, with ``--panda-run DIR``, the 7-DOF
Panda from example-robot-data (a RobKiNet run trained on it, see benchmarks/panda_urdf.py).

PseudoInverseIK settings: ``--pk-retries`` random starts per target (uniform within the limits)
and ``--pk-iterations``; its own defaults otherwise (lr 1, LM damping 0.1, joint limits
enforced). A target counts as solved by it when one of its converged retries passes the check.

Usage: OMP_NUM_THREADS=2 python benchmarks/ik_throughput.py [--targets 10000] [--threads 2]
       [--panda-run src/robkinet/pretrained/panda runs/urdf/panda-h1]
       [--planar2-run runs/planar2-32x2]
"""

from __future__ import annotations

import argparse
import copy
import math
import time
from pathlib import Path

import torch

import robkinet as rk
from robkinet.scenarios import HELD_OUT_SEED

PLANAR2_URDF = """<robot name="planar2">
  <link name="base"/><link name="link1"/><link name="link2"/><link name="tip"/>
  <joint name="theta1" type="revolute"><parent link="base"/><child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="{lo1}" upper="{hi1}" effort="1" velocity="1"/></joint>
  <joint name="theta2" type="revolute"><parent link="link1"/><child link="link2"/>
    <origin xyz="{l1} 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="{lo2}" upper="{hi2}" effort="1" velocity="1"/></joint>
  <joint name="tip" type="fixed"><parent link="link2"/><child link="tip"/>
    <origin xyz="{l2} 0 0" rpy="0 0 0"/></joint>
</robot>"""


def timed(fn, repeats: int):
    """Best wall time of ``repeats`` calls (after one warm-up call) and the last result."""
    out = fn()
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def pk_solver(pk_chain, retries: int, iterations: int, position_only: bool):
    import pytorch_kinematics as pk

    lo, hi = (torch.tensor(v, dtype=pk_chain.dtype) for v in pk_chain.get_joint_limits())
    kw = {"orientation_weight": 0.0, "rot_tolerance": 1e9} if position_only else {
        "rot_tolerance": math.radians(1.0)}
    return pk.PseudoInverseIK(pk_chain, num_retries=retries, max_iterations=iterations,
                              joint_limits=torch.stack([lo, hi], dim=1), pos_tolerance=1e-3, **kw)


def pk_answers(solver, T: torch.Tensor) -> torch.Tensor:
    """One configuration per target: its first converged retry, else its least-error retry."""
    import pytorch_kinematics as pk

    sol = solver.solve(pk.Transform3d(matrix=T))
    score = torch.where(sol.converged, torch.zeros_like(sol.err_pos), 1.0 + sol.err_pos + sol.err_rot)
    best = score.argmin(dim=1)
    return sol.solutions[torch.arange(len(T)), best]


def block(name, scn, sampler, pk_chain, T, args, position_only):
    n = len(T)
    rows = []

    def add(label, seconds, configs):
        acc = scn.check(configs.to(T), T).accuracy if configs is not None else float("nan")
        rows.append((label, seconds, acc))
        print(f"  {label:<44} {n / seconds:14,.0f} solutions/s   success {100 * acc:6.2f} %   "
              f"({1e6 * seconds / n:9.2f} us each)")

    print(f"{name}: {n} held-out targets, torch threads {torch.get_num_threads()}")
    lo, hi = scn.lower, scn.upper
    q_rand = (lo + (hi - lo) * torch.rand(n, scn.out_dim, generator=torch.Generator().manual_seed(1),
                                            dtype=torch.float64)).to(T)
    t, _ = timed(lambda: scn.robot.forward_unchecked(q_rand), args.repeats)
    add("bare batched FK (floor, no answer)", t, None)
    t_fk = t
    def network():  # every head, unchecked, without autograd (as sample() runs it)
        with torch.no_grad():
            return sampler.propose_many(T, 1)

    t, every = timed(network, args.repeats)
    add("RobKiNet network only (no check" + (", head 0's success)" if every.shape[1] > 1 else ")"),
        t, every[:, 0])
    t_net = t
    t, (q, _) = timed(lambda: sampler.sample(T), args.repeats)
    add("RobKiNet sample() (answer + exact check)", t, q)
    t_rk = t
    t, (q, _) = timed(lambda: sampler.sample(T, refine=True), args.repeats)
    add("RobKiNet + refine sample(refine=True)", t, q)
    t_ref, acc_ref = t, rows[-1][2]
    solver = pk_solver(pk_chain, args.pk_retries, args.pk_iterations, position_only)
    t, q = timed(lambda: pk_answers(solver, T.to(pk_chain.dtype)), max(1, args.repeats // 2))
    add(f"pytorch-kinematics PseudoInverseIK ({args.pk_retries} retries, <= {args.pk_iterations} it.)",
        t, q)
    t_pk, acc_pk = t, rows[-1][2]
    print(f"  ratios: RobKiNet + refine / PseudoInverseIK throughput {t_pk / t_ref:.1f}x "
          f"(success {100 * acc_ref:.2f} % vs {100 * acc_pk:.2f} %); RobKiNet network time / bare FK "
          f"{t_net / t_fk:.2f}x; sample() time / bare FK {t_rk / t_fk:.2f}x; RobKiNet + refine / "
          f"bare FK {t_ref / t_fk:.2f}x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--targets", type=int, default=10_000)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3, help="timed calls per method (best is kept)")
    ap.add_argument("--pk-retries", type=int, default=10)
    ap.add_argument("--pk-iterations", type=int, default=50)
    ap.add_argument("--planar2-run", nargs="*", default=[],
                    help="more planar2 runs, e.g. a smaller network (one block each)")
    ap.add_argument("--panda-run", nargs="*", default=[],
                    help="RobKiNet runs on the Panda URDF (one block each)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    import pytorch_kinematics as pk

    from robkinet.kinematics.urdf import UrdfChain

    sampler = rk.pretrained("planar2")
    scn = sampler.scenario
    lo, hi = scn.lower.tolist(), scn.upper.tolist()
    l1, l2 = scn.robot.lengths.tolist()
    urdf = Path("/tmp") / "robkinet-planar2.urdf"
    urdf.write_text(PLANAR2_URDF.format(lo1=lo[0], hi1=hi[0], lo2=lo[1], hi2=hi[1], l1=l1, l2=l2))
    same = UrdfChain(urdf, "tip")
    q = torch.rand(100, 2, dtype=torch.float64) * 4 - 2
    assert float((same.forward(q) - scn.robot.forward(q)).abs().max()) < 1e-12, "planar2 URDF differs"
    chain32 = pk.build_serial_chain_from_urdf(urdf.read_text(), "tip")  # float32, like the sampler
    T = scn.sample_targets(args.targets, seed=HELD_OUT_SEED)
    block("planar2 (shipped)", scn, sampler, chain32, T, args, position_only=True)

    from robkinet.training import load_run

    for run in args.planar2_run:  # e.g. a smaller network: speed against accuracy
        block(f"planar2 ({run})", scn, load_run(run), chain32, T, args, position_only=True)

    for run in args.panda_run:
        sampler = load_run(run)
        scn = sampler.scenario
        # pytorch-kinematics' own chain of the same file (as parsed for robkinet), in float32
        chain32 = copy.deepcopy(scn.robot.pk_chain).to(dtype=torch.float32)
        T = scn.sample_targets(args.targets, seed=HELD_OUT_SEED)
        block(f"Panda ({run}, {sampler.heads} head(s))", scn, sampler, chain32, T, args,
              position_only=False)


if __name__ == "__main__":
    main()
