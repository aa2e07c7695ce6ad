"""Anchors: RobKiNet against the numerical IK a user would reach for, on the same targets, in
the same run, every answer judged by the same check.

Solvers (budgets are constants below and are printed in the header):

* RobKiNet raw ``sampler.sample(T)`` and refined ``sampler.sample(T, refine=True)``, with the
  shipped sampler (``rk.pretrained(NAME)``); one call per batch.
* roboticstoolbox-python's C++ ``ETS.ik_LM`` (Chan's LM) and ``ETS.ik_NR`` (Newton-Raphson,
  pseudo-inverse), one call per target, their own random restarts (Eigen's ``Random``, which
  ``--seed`` does not reach), ``tol`` 5e-7 (the default 1e-6 admits errors of 1.41 mm).
* Pinocchio CLIK: damped least squares on ``log6`` over Pinocchio's C++ FK and Jacobian, a
  Python loop per target, random restarts (uniform within the limits, ``--seed``), clipped
  into the limits after each step.
* pytorch-kinematics' ``PseudoInverseIK`` (float32, batched, secondary row).

Targets: ``scn.sample_targets(n, seed, dtype=float64)``, FK of uniform configurations within the
limits. Success for every solver: ``scn.check(q.double(), T.double()).ok`` (1 mm, 1 deg, joint
limits) after each anchor's answer is put in RobKiNet's joint order; before anything is timed,
each anchor's FK of the same configurations must agree with RobKiNet's (1e-9 in float64, 1e-5
for the float32 pytorch-kinematics chain) or the script stops.

Timing: the targets are cut into batches of each ``--batches`` size; at least 1 s of untimed
calls, then timed passes over all targets: at least 3, and more until they took 1 s (the same
rule for every solver: a fast solver's 3 passes would be a few tens of milliseconds, at the
mercy of a moment's slowdown of this VM, against a slow one's second). robkinet's rows and
ik_LM's are timed in turns, 0.1 s of passes each, so that their passes spread over the same
seconds (this VM's speed drifts up to 2x within seconds); the slower anchors (ik_NR, CLIK,
PseudoInverseIK) one row after another. us/target = pass time /
targets (min and median of the passes); success = share of answers that pass, over the passes;
solutions/s = success x targets / median pass time; "x ik_LM" = solutions/s over ik_LM's in the
same block. With T >= 2 threads, ik_LM is also timed on T worker processes at once (each one
call per target over its share of the targets): "x ik_LM" at T threads compares with that
measured rate, "x bound" with T x its one-process rate (perfect scaling, which it seldom got
on this VM: 1.09-1.99x in the last suite run).

Recipe (the extra installs roboticstoolbox-python, pin, pytorch-kinematics, example-robot-data):

    pip install -e '.[bench]'
    OMP_NUM_THREADS=2 python benchmarks/anchors.py --robot panda --targets 1000 \\
        --batches 1,10,100,1000 --threads 1,2 --out results/anchors_panda.md

Other example-robot-data arms are rows of :data:`ARMS` (``--robot ur5``); an arm without a
shipped sampler gets the anchors' rows only.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import statistics
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np
import torch

import robkinet as rk
from robkinet.kinematics.urdf import EXAMPLE_PREFIX, example_urdf
from robkinet.pretrained import PRETRAINED_NAMES
from robkinet.scenarios import HELD_OUT_SEED, urdf_spec


@dataclass(frozen=True)
class Arm:
    urdf: str  #: path inside example-robot-data's robots/ folder
    end_link: str
    name: str  #: robkinet's shipped sampler for it, where there is one (``rk.pretrained(name)``)

    @property
    def pretrained(self) -> str | None:
        return self.name if self.name in PRETRAINED_NAMES else None


#: the arm suite (every chain from its URDF's root)
ARMS = {a.name: a for a in (
    Arm("panda_description/urdf/panda.urdf", "panda_hand", "panda"),
    Arm("ur_description/urdf/ur5_robot.urdf", "tool0", "ur5"),
    Arm("ur_description/urdf/ur10_robot.urdf", "tool0", "ur10"),
    Arm("kinova_description/robots/kinova.urdf", "j2s6s200_end_effector", "kinova"),
    Arm("z1_description/urdf/z1.urdf", "link06", "z1"),
    Arm("tiago_description/robots/tiago_no_hand.urdf", "arm_tool_link", "tiago"),
    Arm("baxter_description/urdf/baxter.urdf", "left_gripper", "baxter"),
)}

#: roboticstoolbox's C++ solvers, one call per target
LM = {"ilimit": 30, "slimit": 100, "tol": 5e-7, "joint_limits": True, "method": "chan", "k": 1.0}
NR = {"ilimit": 30, "slimit": 100, "tol": 5e-7, "joint_limits": True, "pinv": True}
#: Pinocchio CLIK: iterations per start, starts, stop at ||log6|| < eps, DLS damping (lambda^2)
CLIK = {"iterations": 30, "starts": 100, "eps": 1e-6, "damping": 1e-6}
#: pytorch-kinematics PseudoInverseIK
PK = {"num_retries": 10, "max_iterations": 50, "pos_tolerance": 1e-3, "rot_tolerance": math.radians(1)}
#: timed passes per row: at least REPEATS, and more until they took at least TIMED_S seconds
REPEATS = 3
TIMED_S = 1.0
#: ik_LM's row names: one process (every block), and one process per thread (blocks of >= 2)
LM_ROW = "rtb ik_LM (C++)"
LM_PROCESSES_ROW = "rtb ik_LM (C++), a process per thread"
#: one-target solvers timed on one thread only (their rows at more threads would repeat it)
SERIAL_ONLY = ("rtb ik_NR (C++)", "pinocchio CLIK")
#: the rows timed in turns, pass by pass (:func:`measure`); the others one after another
IN_TURNS = ("robkinet raw", "robkinet refined", LM_ROW, LM_PROCESSES_ROW)
#: seconds of untimed calls before each row's timed passes
WARM_UP_S = 1.0
#: seconds of one solver's passes before the next solver's turn (rows timed in turns)
SLICE_S = 0.1
FK_TOL = {"float64": 1e-9, "float32": 1e-5}

#: targets (b, 4, 4) float64, threads -> q (b, dof) in robkinet's order
Solve = Callable[[torch.Tensor, int], torch.Tensor]


@dataclass(frozen=True)
class Row:
    threads: int
    batch: int
    solver: str
    success: float
    us_min: float
    us_median: float
    per_second: float


# -- loading ------------------------------------------------------------------------------


def load(arm: Arm):
    """``(scenario, sampler or None)``; the shipped sampler must be for this arm's URDF."""
    spec = urdf_spec(EXAMPLE_PREFIX + arm.urdf, arm.end_link)
    if arm.pretrained is None:
        return rk.scenario(spec), None
    sampler = rk.pretrained(arm.pretrained)
    if sampler.config.scenario != spec:
        raise SystemExit(f"pretrained {arm.pretrained!r} is for {sampler.config.scenario!r}, "
                         f"the table says {spec!r}")
    return sampler.scenario, sampler


def share_dir() -> Path:
    """example-robot-data's package folder (its URDFs say ``package://example-robot-data/...``),
    found the way robkinet.kinematics.urdf finds the package."""
    dist = metadata.distribution("example-robot-data")
    return Path(dist.locate_file("cmeel.prefix/share/example-robot-data"))


def rtb_ets(path: Path, end_link: str):
    """roboticstoolbox's ETS from the URDF's root to ``end_link``."""
    import roboticstoolbox as rtb
    from roboticstoolbox.models.URDF.URDFRobot import URDF_file
    from xacrodoc import packages

    packages.update_package_cache({"example-robot-data": str(share_dir())})
    elinks, name, _ = URDF_file(path)
    ets = rtb.Robot(elinks, name=name).ets(end=end_link)
    # the joints keep their indices in the whole robot (TIAGo's chain: q2, q5 … q11), which its
    # C++ solvers read as indices into the chain's q: without renumbering, ik_LM never converges
    # on a chain that skips joints (0 of 20 TIAGo targets), while its FK agrees
    for k, e in enumerate(e for e in ets if e.isjoint):
        e.jindex = k
    return rtb.ETS(list(ets))


@dataclass
class PinArm:
    model: object
    data: object
    frame: int
    index: np.ndarray  #: index[k] = Pinocchio's first q index of robkinet's joint k
    turn: np.ndarray  #: turn[k]: joint k is continuous, (cos, sin) at index[k], index[k] + 1

    def to_pin(self, x: np.ndarray) -> np.ndarray:
        """robkinet's joint values → Pinocchio's ``q``."""
        qp = np.zeros(self.model.nq)
        qp[self.index] = np.where(self.turn, np.cos(x), x)
        qp[self.index[self.turn] + 1] = np.sin(x[self.turn])
        return qp

    def from_pin(self, qp: np.ndarray) -> np.ndarray:
        """Pinocchio's ``q`` → robkinet's joint values."""
        x = qp[self.index].copy()
        x[self.turn] = np.arctan2(qp[self.index[self.turn] + 1], qp[self.index[self.turn]])
        return x


def pin_arm(path: Path, end_link: str, joint_names) -> PinArm:
    """Pinocchio's model of the URDF with every joint outside robkinet's chain locked."""
    import pinocchio as pin

    full = pin.buildModelFromUrdf(str(path))
    lock = [j for j in range(1, full.njoints) if full.names[j] not in joint_names]
    model = pin.buildReducedModel(full, lock, pin.neutral(full))
    joints = [model.joints[model.getJointId(n)] for n in joint_names]
    if model.njoints - 1 != len(joint_names) or any(j.nq not in (1, 2) for j in joints):
        raise SystemExit(f"Pinocchio: joints {list(model.names)[1:]} for robkinet's {joint_names}")
    index = np.array([j.idx_q for j in joints])
    turn = np.array([j.nq == 2 for j in joints])  # continuous: (cos, sin)
    return PinArm(model, model.createData(), model.getFrameId(end_link), index, turn)


def equivalent_inside(scn, q: torch.Tensor) -> torch.Tensor:
    """Each revolute joint whose range spans a full turn (a continuous joint is robkinet's
    [-pi, pi]) and whose value lies outside it, turned by whole turns into it: the same
    configuration, as robkinet's check reads it (other values unchanged)."""
    lo, hi = scn.robot.limits_like(q)
    turn = torch.tensor(scn.robot.revolute) & ((hi - lo) >= 2 * math.pi - 1e-9)
    wrapped = lo + torch.remainder(q - lo, 2 * math.pi)
    return torch.where(turn & ((q < lo) | (q > hi)), wrapped, q)


def pk_chain(path: Path, end_link: str):
    """pytorch-kinematics' own float32 serial chain (its parser's notes on skipped attributes muted)."""
    import pytorch_kinematics as pk
    from pytorch_kinematics.urdf_parser_py import xml_reflection

    core = xml_reflection.core
    saved, core.on_error = core.on_error, lambda message: None
    try:
        return pk.build_serial_chain_from_urdf(path.read_bytes(), end_link)
    finally:
        core.on_error = saved


# -- FK agreement ---------------------------------------------------------------------------


def check_fk(scn, fks: dict[str, tuple[Callable, str]], seed: int) -> dict[str, float]:
    """Max |T_anchor - T_robkinet| per anchor on the same 100 configurations (robkinet's joint
    order); stops the script when one exceeds its tolerance."""
    q = scn.sample_configs(100, torch.Generator().manual_seed(seed), torch.zeros(1, dtype=torch.float64))
    ref = scn.robot.forward(q)
    out = {}
    for name, (fk, dtype) in fks.items():
        err = float((fk(q).double() - ref).abs().max())
        if not err <= FK_TOL[dtype]:
            raise SystemExit(f"{name}: FK differs from robkinet's by {err:.3g} (> {FK_TOL[dtype]:g}) on "
                             f"the same configurations: joint order, frames or end link do not match")
        out[name] = err
    return out


def rtb_fk(ets):
    return lambda q: torch.from_numpy(np.stack([ets.fkine(x).A for x in q.numpy()]))


def pin_fk(arm: PinArm):
    import pinocchio as pin

    def fk(q):
        out = []
        for x in q.numpy():
            pin.framesForwardKinematics(arm.model, arm.data, arm.to_pin(x))
            out.append(arm.data.oMf[arm.frame].homogeneous.copy())
        return torch.from_numpy(np.stack(out))

    return fk


def pk_fk(chain):
    return lambda q: chain.forward_kinematics(q.float()).get_matrix()


# -- solvers: targets (b, 4, 4) float64 -> q (b, dof) in robkinet's order ---------------------


def per_target(fn: Callable[[np.ndarray], np.ndarray]) -> Solve:
    """A batch solver from a one-target one: one call per target, on one thread whatever
    ``threads`` says (roboticstoolbox's C++ solvers hold the GIL: on two Python threads they
    ran slower than on one; ik_LM also runs on a process per thread, :class:`OnProcesses`)."""
    return lambda T, threads: torch.from_numpy(np.stack([fn(t) for t in T.numpy()]))


class OnProcesses:
    """``ik_LM`` on as many worker processes as the block has threads, at once: each worker
    (spawned, its own roboticstoolbox ETS from the URDF) solves its contiguous share of the
    targets one call per target, as a user with T cores would run a solver that holds the GIL.
    Called once on all targets (``whole``): a per-target solver has no batch, and one call per
    batch would time the pipes instead. Each worker has its own pipe, so the shares always run
    side by side (a ``multiprocessing.Pool`` handed both shares to one worker in the first
    passes of a scratch run); between calls the workers wait on it, taking no core."""

    whole = True

    def __init__(self, path: Path, end_link: str):
        self.path, self.end_link, self.workers = str(path), end_link, []

    def __call__(self, T: torch.Tensor, threads: int) -> torch.Tensor:
        import multiprocessing

        if len(self.workers) != threads:
            self.close()
            ctx = multiprocessing.get_context("spawn")
            for _ in range(threads):
                here, there = ctx.Pipe()
                worker = ctx.Process(target=_lm_worker, args=(there, self.path, self.end_link),
                                     daemon=True)
                worker.start()
                self.workers.append((worker, here))
        parts = np.array_split(T.numpy(), threads)
        for (_, pipe), part in zip(self.workers, parts, strict=True):
            pipe.send(part)
        return torch.from_numpy(np.concatenate([pipe.recv() for _, pipe in self.workers]))

    def close(self) -> None:
        for worker, pipe in self.workers:
            pipe.send(None)
            worker.join(timeout=10)
        self.workers.clear()


def _lm_worker(pipe, path: str, end_link: str) -> None:
    """An :class:`OnProcesses` worker: one thread, its own ETS; solves each share it is sent
    until it is sent ``None``."""
    torch.set_num_threads(1)
    ets = rtb_ets(Path(path), end_link)
    while (T := pipe.recv()) is not None:
        pipe.send(np.stack([ets.ik_LM(t, **LM).q for t in T]))
    pipe.close()
    os._exit(0)  # (roboticstoolbox's teardown report of leaked nanobind instances: skipped)


def clik(arm: PinArm, rng: np.random.Generator, iterations: int, starts: int, eps: float,
         damping: float) -> Callable[[np.ndarray], np.ndarray]:
    """Damped least squares on the frame's log6 error (Pinocchio's CLIK example, full steps),
    clipped into the limits; a new uniform start after ``iterations``, at most ``starts``."""
    import pinocchio as pin

    model, data, fid = arm.model, arm.data, arm.frame
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    damp = damping * np.eye(6)

    bounded = np.ones(model.nq, dtype=bool)  # continuous joints' (cos, sin) are not clipped
    bounded[arm.index[arm.turn]] = bounded[arm.index[arm.turn] + 1] = False
    lo, hi = np.where(bounded, lo, -np.inf), np.where(bounded, hi, np.inf)
    free = ~arm.turn

    def solve(T: np.ndarray) -> np.ndarray:
        goal = pin.SE3(T)
        for _ in range(starts):
            x = rng.random(len(arm.index))
            x[arm.turn] = -np.pi + 2 * np.pi * x[arm.turn]
            x[free] = lo[arm.index[free]] + (hi - lo)[arm.index[free]] * x[free]
            q = arm.to_pin(x)
            for _ in range(iterations):
                pin.computeJointJacobians(model, data, q)  # FK included
                gap = pin.updateFramePlacement(model, data, fid).actInv(goal)
                err = pin.log6(gap).vector
                if err @ err < eps * eps:
                    return arm.from_pin(q)
                J = pin.Jlog6(gap.inverse()) @ pin.getFrameJacobian(model, data, fid, pin.LOCAL)
                q = np.clip(pin.integrate(model, q, J.T @ np.linalg.solve(J @ J.T + damp, err)), lo, hi)
        return arm.from_pin(q)

    return solve


def pk_solver(chain) -> Solve:
    """PseudoInverseIK, batched; per target its first converged retry, else its least-error one."""
    import pytorch_kinematics as pk

    lo, hi = (torch.tensor(v, dtype=chain.dtype) for v in chain.get_joint_limits())
    ik = pk.PseudoInverseIK(chain, joint_limits=torch.stack([lo, hi], dim=1), **PK)

    def solve(T, threads):
        sol = ik.solve(pk.Transform3d(matrix=T.to(chain.dtype)))
        score = torch.where(sol.converged, torch.zeros_like(sol.err_pos), 1 + sol.err_pos + sol.err_rot)
        return sol.solutions[torch.arange(len(T)), score.argmin(dim=1)]

    return solve


def solvers(scn, sampler, arm: Arm, seed: int) -> tuple[dict[str, Solve], dict[str, float]]:
    """Every solver by its row name, after the FK agreement check (whose errors come back too)."""
    path = example_urdf(arm.urdf)
    ets = rtb_ets(path, arm.end_link)
    pa = pin_arm(path, arm.end_link, scn.robot.joint_names)
    chain = pk_chain(path, arm.end_link)
    if tuple(chain.get_joint_parameter_names()) != tuple(scn.robot.joint_names):
        raise SystemExit(f"pytorch-kinematics joints {chain.get_joint_parameter_names()} are not "
                         f"robkinet's {scn.robot.joint_names}")
    fk_err = check_fk(scn, {"roboticstoolbox": (rtb_fk(ets), "float64"),
                            "pinocchio": (pin_fk(pa), "float64"),
                            "pytorch-kinematics": (pk_fk(chain), "float32")}, seed)
    out = {}
    if sampler is not None:
        out["robkinet raw"] = lambda T, threads: sampler.sample(T)[0]  # torch's threads
        out["robkinet refined"] = lambda T, threads: sampler.sample(T, refine=True)[0]
    out[LM_ROW] = per_target(lambda t: ets.ik_LM(t, **LM).q)
    out[LM_PROCESSES_ROW] = OnProcesses(path, arm.end_link)
    out["rtb ik_NR (C++)"] = per_target(lambda t: ets.ik_NR(t, **NR).q)
    out["pinocchio CLIK"] = per_target(clik(pa, np.random.default_rng(seed), **CLIK))
    out["pytorch-kinematics PseudoInverseIK"] = pk_solver(chain)
    return out, fk_err


# -- measuring ------------------------------------------------------------------------------


def measure(group: dict[str, Solve], scn, T: torch.Tensor, batch: int, threads: int
            ) -> list[Row]:
    """The rows of ``group``'s solvers, timed in turns: a slice of passes (at least one, and
    more until :data:`SLICE_S`) of each solver in turn, until each has at least
    :data:`REPEATS` passes that took at least :data:`TIMED_S` in all. This VM's speed drifts
    up to 2x within seconds (the same 500 ik_LM targets took 45 ms in one process's loop and
    83 ms in the next one's, scratch), so rows timed one after the other would compare moments
    as much as solvers; in turns, each row's passes spread over the same seconds."""
    plan = {name: (solve, (T,) if getattr(solve, "whole", False) else T.split(batch))
            for name, solve in group.items()}

    # warm-up: at least WARM_UP_S of calls in turns (at least one of each), so that every row
    # starts as a loop of calls runs: kernels loaded, this VM's cores out of idle (a core that
    # idled for 0.5 s ran a 1,000-target call 1.5x slower for the next ~0.1 s; after a second
    # of one-thread calls, the first ~0.45 s of two-thread calls ran 1.25x slower), and
    # libgomp's workers done spinning after the last row's torch check (~10 ms, taking a core;
    # benchmarks/thread_scaling.py --between measures what they cost)
    end, i = time.perf_counter() + WARM_UP_S, 0
    while True:
        for solve, chunks in plan.values():
            solve(chunks[i % len(chunks)], threads)
        i += 1
        if time.perf_counter() >= end:
            break
    times = {name: [] for name in plan}
    answers = {name: [] for name in plan}

    def done(name):
        return len(times[name]) >= REPEATS and sum(times[name]) >= TIMED_S

    while not all(done(name) for name in plan):
        for name, (solve, chunks) in plan.items():
            if done(name):
                continue
            slice_end = time.perf_counter() + SLICE_S
            while True:
                t0 = time.perf_counter()
                answers[name].append(torch.cat([solve(c, threads) for c in chunks]))
                times[name].append(time.perf_counter() - t0)
                if time.perf_counter() >= slice_end or done(name):
                    break
    rows, n = [], len(T)
    for name in plan:
        # checked after the passes, which it would slow down in the same way
        ok = [scn.check(equivalent_inside(scn, q.double()), T.double()).ok for q in answers[name]]
        success = float(torch.cat(ok).double().mean())
        median = statistics.median(times[name])
        rows.append(Row(threads, batch, name, success, 1e6 * min(times[name]) / n,
                        1e6 * median / n, success * n / median))
    return rows


@functools.cache
def _compiled_loop():
    """:func:`two_cores`' loop, compiled once (``None`` without numba): a sum of square roots
    that releases the GIL."""
    try:
        import numba
    except ImportError:
        return None

    @numba.njit(nogil=True, cache=False)
    def loop(k):
        s = 0.0
        for i in range(k):
            s += math.sqrt(i * 1.0001)
        return s

    return loop


def two_cores(seconds: float = 3.0, n: int = 2_000_000) -> tuple[int, float, float] | None:
    """Whether this machine's two cores are both there when asked: for ``seconds``, a compiled
    loop (~6 ms) on one thread, then the same loop on two threads at once. Returns ``(pairs,
    median of slower-of-two / alone, share of pairs where the slower took >= 1.5x)``, or
    ``None`` without numba. On a VM whose second core the host takes away now and then, the
    share is what a 2-thread row's passes risk and ``ik_LM``'s credited perfect scaling never
    does."""
    loop = _compiled_loop()
    if loop is None:
        return None

    def timed(out, i):
        t0 = time.perf_counter()
        loop(n)
        out[i] = time.perf_counter() - t0

    loop(10)
    ratios, end = [], time.perf_counter() + seconds
    while time.perf_counter() < end:
        alone, pair = [0.0], [0.0, 0.0]
        timed(alone, 0)
        threads = [threading.Thread(target=timed, args=(pair, i)) for i in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        ratios.append(max(pair) / alone[0])
    return len(ratios), statistics.median(ratios), sum(r >= 1.5 for r in ratios) / len(ratios)


def run(scn, table: dict[str, Solve], T, batches, threads_list, seed: int) -> list[Row]:
    rows = []
    for threads in threads_list:
        torch.set_num_threads(threads)
        for batch in batches:
            here = {name: solve for name, solve in table.items()
                    if not ((threads > 1 and name in SERIAL_ONLY)
                            or (threads == 1 and name == LM_PROCESSES_ROW))}
            # (a one-target solver in SERIAL_ONLY runs on one thread anyway; ik_LM stays: the
            # bound's reference)
            groups = [{k: v for k, v in here.items() if k in IN_TURNS}]
            groups += [{k: v} for k, v in here.items() if k not in IN_TURNS]
            for group in groups:
                if not group:
                    continue
                torch.manual_seed(seed)  # PseudoInverseIK's random starts
                for r in measure(group, scn, T, batch, threads):
                    rows.append(r)
                    print(f"  [{threads} thr, batch {batch}] {r.solver}: {100 * r.success:.1f} %, "
                          f"{r.us_median:.1f} us/target", file=sys.stderr, flush=True)
    order = {name: k for k, name in enumerate(table)}
    return sorted(rows, key=lambda r: (r.threads, r.batch, order[r.solver]))


# -- report ---------------------------------------------------------------------------------


def cores_line(before, after) -> str:
    """The header's line on :func:`two_cores`, run before and after an arm's rows."""
    if before is None or after is None:
        return "- two cores side by side: not measured (needs numba)"
    return ("- two cores side by side (a ~6 ms compiled loop on each of two threads at once "
            "against one alone, 3 s before and after the rows): the slower of the two took "
            f">= 1.5x the lone loop in {100 * before[2]:.1f} % of {before[0]} pairs before and "
            f"{100 * after[2]:.1f} % of {after[0]} after (median ratio {before[1]:.2f} / "
            f"{after[1]:.2f}); a 2-thread row is slowed when it happens, ik_LM's row on a "
            "process per thread too, its credited perfect scaling never")


def header(args, arm: Arm, scn, fk_err: dict[str, float], n: int, cores: str) -> list[str]:
    fk = ", ".join(f"{k} {e:.1e}" for k, e in fk_err.items())
    versions = ", ".join(f"{p} {metadata.version(p)}" for p in (
        "torch", "numpy", "roboticstoolbox-python", "pin", "pytorch-kinematics", "example-robot-data"))
    return [
        f"# Anchors: {args.robot} ({arm.urdf}, end link {arm.end_link}, {scn.robot.dof} joints)",
        "",
        f"- targets: {n}, `scn.sample_targets(n, seed={args.seed}, dtype=float64)` (FK of uniform "
        "configurations within the limits); batches " + ", ".join(map(str, args.batches))
        + "; torch threads " + ", ".join(map(str, args.threads)),
        "- success: `scn.check(q.double(), T.double()).ok` for every solver: 1 mm, 1 deg, joint "
        "limits (float64), after a full-turn joint's value outside its range is turned by whole "
        "turns into it (the same configuration; a continuous joint is robkinet's [-pi, pi]); FK "
        f"agreement with robkinet before timing (max abs): {fk}",
        f"- robkinet: shipped sampler {arm.pretrained!r}, raw `sample(T)` and `sample(T, refine=True)`"
        if arm.pretrained else "- robkinet: no shipped sampler for this arm (anchors only)",
        f"- rtb ik_LM: {LM}; ik_NR: {NR} (C++, one call per target, restarts by Eigen's Random)",
        f"- pinocchio CLIK: DLS on log6, full steps, damping {CLIK['damping']:g}, clipped into the "
        f"limits, <= {CLIK['iterations']} iterations x <= {CLIK['starts']} uniform starts, stop at "
        f"||log6|| < {CLIK['eps']:g}; one call per target",
        f"- pytorch-kinematics PseudoInverseIK: float32 chain, batched, retries "
        f"{PK['num_retries']}, <= {PK['max_iterations']} iterations, its tolerances 1 mm / 1 deg",
        f"- timing: >= {REPEATS} passes over all targets, and more until they took >= {TIMED_S} s, "
        f"after >= {WARM_UP_S} s of untimed calls; the rows {', '.join(IN_TURNS)} in turns "
        f"({SLICE_S} s of passes each, so that their passes spread over the same seconds: this "
        "VM's speed drifts up to 2x within seconds), the others one after another "
        "(the cores out of idle, libgomp's workers done spinning after the last row's torch "
        "check), answers checked after the passes; us/target min / "
        "median of the passes; success over the passes; solutions/s = success x targets / median "
        "pass; x ik_LM = solutions/s over ik_LM's in the same block; with T >= 2 threads robkinet "
        "uses torch's and its kernels' threads, the one-target solvers (ik_LM, ik_NR, CLIK) hold "
        "the GIL (two Python threads ran slower than one) and run on one, and ik_LM runs a "
        "second time on T worker processes at once, each one call per target over its share "
        "(one call of the row over all targets, whatever the batch): x ik_LM at T threads "
        "compares with that measured rate, x bound with T x ik_LM's rate on one process in "
        "the same block (perfect scaling, an upper bound; this VM's speed drifts from minute "
        "to minute, so a block's rows are compared with each other, not with another block's)",
        cores,
        f"- versions: {versions}, robkinet {rk.__version__}",
        *([f"- rows left out (--skip): {args.skip}"] if args.skip else []),
        "",
    ]


def lm_rates(rows: list[Row]) -> tuple[dict, dict]:
    """ik_LM's solutions/s by ``(threads, batch)``: ``(measured, bound)``. Measured: at one
    thread its row, at T >= 2 its row on T processes. Bound: T x its row on one process in the
    same block, timed seconds from the other rows (perfect scaling)."""
    bound = {(r.threads, r.batch): r.threads * r.per_second for r in rows if r.solver == LM_ROW}
    measured = {k: v for k, v in bound.items() if k[0] == 1}
    measured.update({(r.threads, r.batch): r.per_second for r in rows
                     if r.solver == LM_PROCESSES_ROW})
    return measured, bound


def ratio(x: float, base: float | None) -> str:
    return f"{x / base:.3g}" if base else "n/a"


def table(rows: list[Row]) -> list[str]:
    measured, bound = lm_rates(rows)
    out = ["| threads | batch | solver | success % | us/target min | us/target median | solutions/s "
           "| x ik_LM | x bound |", "|---:|---:|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        key = (r.threads, r.batch)
        out.append(f"| {r.threads} | {r.batch} | {r.solver} | {100 * r.success:.1f} | {r.us_min:.1f} "
                   f"| {r.us_median:.1f} | {r.per_second:,.0f} | {ratio(r.per_second, measured.get(key))} "
                   f"| {ratio(r.per_second, bound.get(key))} |")
    ref = [(r.threads, r.batch, ratio(r.per_second, measured.get((r.threads, r.batch))),
            ratio(r.per_second, bound.get((r.threads, r.batch))))
           for r in rows if r.solver == "robkinet refined"]
    if ref:
        out += ["", "robkinet refined / ik_LM solutions/s (measured; bound where T >= 2): "
                + "; ".join(f"{t} thr batch {b}: {x}x" + (f" ({y}x)" if t > 1 else "")
                            for t, b, x, y in ref)]
    return out


def ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x.strip()]


def bench(arm: Arm, args) -> tuple[str, list[Row], object]:
    """One arm's report (markdown), rows and scenario."""
    scn, sampler = load(arm)
    T = scn.sample_targets(args.targets, seed=args.seed, dtype=torch.float64)
    batches = [b for b in args.batches if b <= len(T)]
    if len(batches) < len(args.batches):
        print(f"skipping batch sizes larger than --targets {len(T)}", file=sys.stderr)
    table_, fk_err = solvers(scn, sampler, arm, args.seed)
    skip = [w.strip() for w in args.skip.split(",") if w.strip()]
    table_ = {k: v for k, v in table_.items() if not any(w in k for w in skip)}
    before = two_cores() if max(args.threads) > 1 else None
    try:
        rows = run(scn, table_, T, batches, args.threads, args.seed)
    finally:
        for solve in table_.values():
            if isinstance(solve, OnProcesses):
                solve.close()
    cores = cores_line(before, two_cores() if before is not None else None)
    return "\n".join(header(args, arm, scn, fk_err, len(T), cores) + table(rows)) + "\n", rows, scn


def suite_table(results: dict[str, tuple[list[Row], object]]) -> list[str]:
    """One line per arm: DOF, its shipped sampler's training seconds (metrics.json), robkinet's
    raw and refined success, and refined µs/target and × ik_LM at every (threads, batch) (at T
    threads against ik_LM on T processes, then in brackets against the bound, as :func:`table`)."""
    from robkinet.pretrained import pretrained_dir

    keys = sorted({(r.threads, r.batch) for rows, _ in results.values() for r in rows})
    head = ("| arm | DOF | train s | raw % | refined % | "
            + " | ".join(f"{t} thr b{b}: µs, × ik_LM" for t, b in keys) + " |")
    out = [head, "|" + "---|" * (5 + len(keys))]
    for name, (rows, scn) in results.items():
        by = {(r.threads, r.batch, r.solver): r for r in rows}
        measured, bound = lm_rates(rows)
        summary = json.loads((pretrained_dir(name) / "metrics.json").read_text())["summary"]
        raw = [r.success for r in rows if r.solver == "robkinet raw"]
        ref = [r.success for r in rows if r.solver == "robkinet refined"]
        cells = []
        for t, b in keys:
            mine = by.get((t, b, "robkinet refined"))
            if mine is None or not measured.get((t, b)):
                cells.append("n/a")
                continue
            cell = f"{mine.us_median:.0f}, {mine.per_second / measured[t, b]:.2f}×"
            if t > 1 and bound.get((t, b)):
                cell += f" ({mine.per_second / bound[t, b]:.2f}×)"
            cells.append(cell)
        out.append(f"| {name} | {scn.robot.dof} | {summary['train_seconds']:.0f} | "
                   f"{100 * min(raw):.1f} | {100 * min(ref):.2f} | " + " | ".join(cells) + " |")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="panda", choices=[*sorted(ARMS), "all"],
                    help="an arm, or all: every arm with a shipped sampler, then the suite table")
    ap.add_argument("--targets", type=int, default=1000)
    ap.add_argument("--batches", type=ints, default=[1, 10, 100, 1000], help="e.g. 1,10,100,1000")
    ap.add_argument("--threads", type=ints, default=[1, 2],
                    help="threads, e.g. 1,2: torch's and the kernels' for robkinet, worker "
                    "processes for ik_LM's second row (the other one-target solvers: one)")
    ap.add_argument("--skip", default="", help="comma-separated solver rows to leave out, by a "
                    "word of their name (e.g. PseudoInverseIK,CLIK)")
    ap.add_argument("--seed", type=int, default=HELD_OUT_SEED, help="targets and CLIK starts")
    ap.add_argument("--out", type=Path, default=None, help="also write the report here (with "
                    "--robot all: a folder, anchors_ARM.md for each arm and suite.md)")
    args = ap.parse_args()
    if args.robot != "all":
        text, _, _ = bench(ARMS[args.robot], args)
        print(text)
        if args.out:
            args.out.write_text(text)
        return
    results = {}
    for name, arm in ARMS.items():
        if arm.pretrained is None:
            print(f"{name}: no shipped sampler, left out", file=sys.stderr)
            continue
        args.robot = name
        text, rows, scn = bench(arm, args)
        results[name] = (rows, scn)
        print(text, flush=True)
        if args.out:
            args.out.mkdir(parents=True, exist_ok=True)
            (args.out / f"anchors_{name}.md").write_text(text)
    args.robot = "all"
    lines = [f"# The arm suite against ik_LM ({args.targets} held-out targets each, seed "
             f"{args.seed}; robkinet refined = `sample(T, refine=True)` of the shipped sampler; "
             "× ik_LM = solutions/s over ik_LM's on the same targets in the same run; "
             "per-arm details in anchors_ARM.md)", "", *suite_table(results)]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        (args.out / "suite.md").write_text(text)


if __name__ == "__main__":
    main()
    # roboticstoolbox 1.5's ETS objects report "nanobind: leaked instances" at interpreter
    # teardown (ETS.ets(end=...) on an example-robot-data URDF); the report is out, skip it
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)
