"""RobKiNet on the 7-DOF Franka Panda loaded from its URDF (example-robot-data, end link
``panda_hand``): position and rotation error on held-out 6-D targets, without and with
refinement, beside IKFlow's published Panda figures.

The runs behind the README's figures (1 torch thread each):

    OMP_NUM_THREADS=1 robkinet train --urdf example-robot-data:panda_description/urdf/panda.urdf \\
        --end-link panda_hand --redraw-targets --grad-pca 0 --lr 1e-3 --epochs 1200 --seed 0 \\
        --threads 1 --heads 8 --batch-size 128 --out runs/urdf/panda-h8
    (one head: --heads 1 --batch-size 64 --out runs/urdf/panda-h1)

(or pass ``--train-epochs N`` here for a run with the default settings). Usage:
OMP_NUM_THREADS=1 python benchmarks/panda_urdf.py [--run RUN_DIR] [--targets 2000]
(default: the shipped sampler, ``src/robkinet/pretrained/panda``, a copy of runs/urdf/panda-h8)
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

import robkinet as rk
from robkinet.pretrained import pretrained_dir
from robkinet.refine import refine
from robkinet.scenarios import HELD_OUT_SEED, urdf_spec
from robkinet.training import load_run

#: IKFlow's published Panda figures (as quoted in issue 7): position mm / rotation deg, raw and refined
IKFLOW = {"raw": (7.6, 1.26), "refined": (0.66, 0.61)}


def describe(label, scn, configs, T, seconds):
    """One line: mean / median errors, shares within 1 mm & 1° and 0.01 mm & 0.01°, time."""
    res = scn.check(configs, T)
    pe, re = 1e3 * res.position_error.double(), torch.rad2deg(res.rotation_error.double())
    tight = 100 * float((res.ok & (pe <= 0.01) & (re <= 0.01)).double().mean())
    print(f"  {label:<44} mean {float(pe.mean()):8.3f} mm {float(re.mean()):7.3f} deg | median "
          f"{float(pe.median()):8.3f} mm {float(re.median()):7.3f} deg | within 1 mm & 1 deg "
          f"{100 * res.accuracy:6.2f} % | within 0.01 mm & 0.01 deg {tight:6.2f} % "
          + (f"| {1e6 * seconds / len(T):.0f} us/solution" if seconds == seconds else ""))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", default=None, help="a run directory [the shipped panda sampler]")
    ap.add_argument("--targets", type=int, default=2000)
    ap.add_argument("--iterations", type=int, nargs="+", default=[3, 10])
    ap.add_argument("--train-epochs", type=int, default=0, help="train the run first if missing")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    run = Path(args.run) if args.run else pretrained_dir("panda")
    if not ((run / "model.ckpt").exists() or (run / "checkpoint.ckpt").exists()):
        if not args.train_epochs:
            raise SystemExit(f"no run in {run}: train one (see this script's docstring) or pass "
                             "--train-epochs N")
        spec = urdf_spec("example-robot-data:panda_description/urdf/panda.urdf", "panda_hand")
        cfg = rk.TrainConfig(scenario=spec, epochs=args.train_epochs, threads=args.threads)
        rk.fit(rk.make_sampler("robkinet"), rk.scenario(spec), cfg, out_dir=run, progress=False)
    sampler = load_run(run)
    scn = sampler.scenario
    which = "model.ckpt" if (run / "model.ckpt").exists() else "last checkpoint (unfinished)"
    hist = (json.loads((run / "metrics.json").read_text())["history"]
            if (run / "metrics.json").exists() else None)
    trained = (f"{hist[-1]['epoch']} epochs, {hist[-1]['train_seconds']:.0f} s of training"
               if hist else "")
    print(f"Panda (URDF, 7 DOF) RobKiNet from {run} ({which}; {trained}); {args.targets} held-out "
          f"targets (FK of uniform configurations); torch threads {torch.get_num_threads()}")
    T = scn.sample_targets(args.targets, seed=HELD_OUT_SEED)
    heads = sampler.heads
    if heads > 1:  # each head on its own: the figure comparable with one IKFlow sample
        every = sampler.propose_many(T, heads)
        for k in range(heads):
            describe(f"head {k} alone (no check)", scn, every[:, k], T, float("nan"))
    t0 = time.perf_counter()
    raw, _ = sampler.sample(T)
    t_raw = time.perf_counter() - t0
    describe("RobKiNet sample()" + (f" (best of {heads})" if heads > 1 else ""), scn, raw, T, t_raw)
    for k in args.iterations:
        t0 = time.perf_counter()
        q = refine(scn, raw, T, iterations=k)
        describe(f"  + refine ({k} it.)", scn, q, T, t_raw + time.perf_counter() - t0)
    t0 = time.perf_counter()
    q, _ = sampler.sample(T, refine=True)
    describe("sample(refine=True)" + (" (other heads if needed)" if heads > 1 else ""), scn, q, T,
             time.perf_counter() - t0)
    print(f"  IKFlow (published, Panda)    mean {IKFLOW['raw'][0]:8.3f} mm {IKFLOW['raw'][1]:7.3f} deg "
          f"raw; {IKFLOW['refined'][0]:.2f} mm {IKFLOW['refined'][1]:.2f} deg refined")
    print("  (IKFlow's figures as quoted in issue 7, not re-measured here; each is the mean over "
          "its samples, like one head alone here)")


if __name__ == "__main__":
    main()
