"""The fast path of :meth:`NetworkSampler.sample <robkinet.methods.Sampler.sample>`.

At batch 1 nearly all of ``sample()``'s time is torch's per-operation overhead (hundreds of
operations at 1–4 µs each), not arithmetic; in a batch it is the check of every head and the
refinement, eager torch over small per-target matrices. A sampler whose scenario and robot
describe themselves to the compiled kernels (:meth:`~robkinet.scenarios.Scenario.kernel_spec`,
:meth:`~robkinet.kinematics.Chain.kernel_spec`) answers ``attempts=1`` calls on the CPU here:

* **one target** (``(1, 4, 4)``, :meth:`Plan.sample`): validation once, in a kernel
  (:meth:`Plan.plain_poses`, a hair stricter than :func:`~robkinet.validation.check_poses`:
  whatever it refuses, and anything unusual — another type, shape, dtype or device — takes the
  batch route, whose torch validation raises the documented error); then everything in one
  kernel call (:func:`~robkinet.kinematics.kernels.sample_one`): the features, the MLP (float32,
  from the network's own weights, shared, not copied), the bounded head and the clamp into the
  limits, and what the kernels do below. (Python and torch calls cost ~0.5–2 µs each here, the
  arguments' unboxing ~0.1 µs each: one call is most of what makes batch 1 fast.)
* **a batch** (:meth:`Plan.sample_batch`): validated by that kernel where it plainly passes
  (:meth:`Plan.plain_poses`), else by the torch path itself (its errors); then on
  ``torch.get_num_threads()`` pool threads, each taking the next work as it comes free: a
  part of the batch to propose (its features and the network's body in torch, then the head
  and the clamp into the limits, :meth:`Plan.propose_batch`) or a chunk of proposed targets
  to answer (everything below, :meth:`Plan.answer`, in GIL-free kernels); torch runs a pool
  thread's operations on it alone (no OpenMP team whose spinning workers would take the cores
  the other parts need), and a thread whose core is taken a while leaves the rest to the
  others;
* in the kernels (:mod:`robkinet.kinematics.kernels`): the exact check of every head in
  float64, the ranking, the refinement (Levenberg–Marquardt from the best head, then the other
  heads best first, then the seeded random restarts) and its re-check.

It returns what the ordinary path returns — the same types, dtypes and shapes, answers in the
targets' dtype inside :meth:`~robkinet.scenarios.Scenario.inside_limits`, ``ok`` from a float64
check. The answers agree with it to rounding: float32 sums in another order and transcendental
functions a unit in the last place apart (``tests/test_lean.py``: ≤ 1e-5 rad where both pick
the same head, identical ``ok``); a batch gives the same bits on any thread count.

A scenario with a collision model is answered by :mod:`~robkinet.methods.collision_route`,
on these kernels and a batched exact collision test. Without numba (``pip install
'robkinet[fast]'``), for a network or scenario of a kind the kernels do not cover, or with
``ROBKINET_LEAN=0`` in the environment, ``sample()`` always takes the ordinary torch path; so
it does inside :func:`disabled` (the reference the tests compare against).
"""

from __future__ import annotations

import functools
import inspect
import math
import os
import threading
import warnings
from contextlib import contextmanager

import numpy as np
import torch

from .. import refine as refinement
from ..nn import BoundedHead, ConfigNet
from . import base
from .base import RESTART_ITERATIONS

__all__ = ["ENV", "Plan", "available", "disabled", "enabled", "plan", "calls"]

#: environment variable: ``ROBKINET_LEAN=0`` turns the fast path off (read at import)
ENV = "ROBKINET_LEAN"
#: how many targets the fast path answered (``"lean"``), and how many of them every refined
#: head missed, so that the random restarts ran (``"restarts"``, in the kernels too)
calls = {"lean": 0, "restarts": 0}

_ENV_ON = os.environ.get(ENV, "1").strip() != "0"
_off = 0  # depth of disabled() contexts, process-wide
_lock = threading.Lock()
_kernels = None  # the kernels module once imported, False when numba is missing or fails

#: the activations the one-target kernel computes (float32, as torch), by module type: their
#: codes there (kernels.ACT_SILU, …)
_ACTIVATIONS = {torch.nn.SiLU: 1, torch.nn.ReLU: 2, torch.nn.Tanh: 3}
#: the targets' and answers' dtypes the kernels take
_FLOATS = (np.float32, np.float64)


def enabled() -> bool:
    """Whether ``sample()`` tries the fast path now (not switched off by :data:`ENV` or
    :func:`disabled`)."""
    return _ENV_ON and _off == 0


@contextmanager
def disabled():
    """Within this block every ``sample()`` takes the ordinary torch path (process-wide)."""
    global _off
    with _lock:
        _off += 1
    try:
        yield
    finally:
        with _lock:
            _off -= 1


def available() -> bool:
    """Whether the compiled kernels can be used (numba installed and importable)."""
    return _load_kernels() is not None


def _load_kernels():
    global _kernels
    if _kernels is None:
        try:
            from ..kinematics import kernels as module
        except ImportError:  # numba is an optional extra
            module = False
        except Exception as exc:  # noqa: BLE001 - a broken numba install: run without it
            warnings.warn(f"robkinet: the fast batch-1 path is off, its kernels failed to load "
                          f"({type(exc).__name__}: {exc})", RuntimeWarning, stacklevel=3)
            module = False
        _kernels = module
    return _kernels or None


def plan(sampler) -> Plan | None:
    """The fast path's plan for a built network sampler (its network, scenario and robot as
    numpy arrays and kernel constants), or ``None`` where it does not apply."""
    if not enabled():
        return None
    k = _load_kernels()
    if k is None:
        return None
    spec = sampler.scenario.kernel_spec()
    if spec is None:  # no kernel form (e.g. a subclass overriding the scenario's hooks)
        return None
    device = sampler.device
    if device is not None and torch.device(device).type != "cpu":
        return None
    try:
        return Plan(sampler.net, sampler.scenario, spec, k)
    except _Unsupported:
        return None


class _Unsupported(Exception):
    """The network or scenario is of a kind the fast path does not compute."""


class Plan:
    """One sampler's network, head, check and refinement as the kernels' arguments.

    Built by :func:`plan`; :meth:`sample` answers one target or returns ``None`` (then the
    caller takes the ordinary path). The weights are views of the network's parameters, so
    in-place updates show through; :meth:`current` tells whether the parameters are still the
    ones it was built from.
    """

    def __init__(self, net, scenario, spec, kernels):
        if type(net) is not ConfigNet or type(net.head) is not BoundedHead:
            raise _Unsupported  # what it computes is ConfigNet's forward
        self.net, self.k, self.spec, self.scenario = net, kernels, spec, scenario
        self.heads, head = net.heads, net.head
        self.out_dim = head.out_dim
        if self.out_dim != scenario.out_dim or spec.kind not in ("joints", "base-ur"):
            raise _Unsupported
        # -- the MLP: Linear, activation, …, Linear, float32 on the CPU
        layers = list(net.body)
        self.params = [p for m in layers for p in m.parameters(recurse=False)]
        if not self.params or any(p.dtype != torch.float32 or p.device.type != "cpu"
                                  for p in self.params):
            raise _Unsupported
        Ws, bs, acts = [], [], []  # the weights as views: in-place updates show through
        for i, m in enumerate(layers):
            if i % 2 == 0:
                if type(m) is not torch.nn.Linear or m.bias is None:
                    raise _Unsupported
                Ws.append(m.weight.detach().numpy())
                bs.append(m.bias.detach().numpy())
                acts.append(0)
            elif type(m) in _ACTIVATIONS:
                acts[-1] = _ACTIVATIONS[type(m)]
            else:
                raise _Unsupported
        if len(layers) % 2 == 0 or acts[-1] != 0:
            raise _Unsupported
        if not all(x.flags.c_contiguous for x in Ws + bs):
            raise _Unsupported
        self.Ws, self.bs, self.acts = tuple(Ws), tuple(bs), np.array(acts, dtype=np.int64)
        self.ptrs = [p.data_ptr() for p in self.params]
        # -- the head (BoundedHead.forward)
        if head.bound not in ("sin", "tanh", "clamp"):
            raise _Unsupported
        ang_out, sin_col, cos_col, bnd_out, bnd_col, j = [], [], [], [], [], 0
        for i, a in enumerate(head.angular):
            if a:
                ang_out.append(i)
                cos_col.append(j)
                sin_col.append(j + 1)
                j += 2
            else:
                bnd_out.append(i)
                bnd_col.append(j)
                j += 1
        # raw columns gathered as [sin parts | cos parts | bounded]; the answers computed as
        # [angles | bounded], then put in output order (kernels.heads_batch)
        self.n_ang = len(ang_out)
        self.gather = np.array(sin_col + cos_col + bnd_col, dtype=np.int64)
        order = np.argsort(np.array(ang_out + bnd_out))
        mid = head.mid.detach().numpy()
        shift = [k for k, i in enumerate(ang_out) if not head.periodic[i]]  # about mid-range
        shift_mask = np.zeros(self.n_ang, dtype=np.bool_)
        shift_mid = np.zeros(self.n_ang, dtype=np.float32)
        if shift:
            shift_mask[shift] = True
            shift_mid[shift] = mid[ang_out][shift]
        b_mid, b_half = mid[bnd_out], head.half_range.detach().numpy()[bnd_out]
        h_lo, h_hi = head.lower.detach().numpy(), head.upper.detach().numpy()
        if not all(v.dtype == np.float32 for v in (mid, b_half, h_lo, h_hi)):
            raise _Unsupported  # the kernel's head arithmetic is float32, as the network's
        through = np.array([a and not p for p, a in zip(head.periodic, head.angular, strict=True)])
        plain_clamp = head.bound != "clamp" and tuple(head.angular) == tuple(head.periodic)
        self.head_consts = (
            shift_mask, shift_mid, *(np.ascontiguousarray(v) for v in (b_mid, b_half)),
            np.ascontiguousarray(order, dtype=np.int64),
            *(np.ascontiguousarray(v) for v in (h_lo, h_hi, through)),
            0 if plain_clamp else 1 if head.bound == "clamp" else 2)
        # -- answers: inside the limits as each dtype holds them (Scenario.inside_limits)
        self.inward = {}
        for dt, npdt in ((torch.float32, np.float32), (torch.float64, np.float64)):
            inf = torch.full((self.out_dim,), math.inf, dtype=dt)
            self.inward[npdt] = (scenario.inside_limits(-inf).numpy().copy(),
                                 scenario.inside_limits(inf).numpy().copy())
        # a batch's head (kernels.heads_batch): the raw columns, the squash, the head's
        # constants and the limits, per answers' dtype
        squash = {"clamp": 0, "sin": 1, "tanh": 2}[head.bound]
        self.batch_head = {npdt: (self.gather, self.n_ang, squash, *self.head_consts,
                                  *self.inward[npdt]) for npdt in self.inward}
        self.inward64 = {t: tuple(np.asarray(v, dtype=np.float64) for v in lim)
                         for t, lim in self.inward.items()}
        # -- features (kernels._features_one): their constants in each dtype
        if spec.features == "pose" and len(spec.feature_params) == 6:
            fkind, n_features = kernels.FEAT_POSE, 9
            feat = {t: np.array(spec.feature_params, dtype=np.float64).astype(t)
                    for t in _FLOATS}
        elif spec.features in ("planar-polar", "planar-xy") and len(spec.feature_params) == 2:
            polar = spec.features == "planar-polar"
            fkind, n_features = (kernels.FEAT_POLAR, 6) if polar else (kernels.FEAT_XY, 2)
            reach, far = (float(v) for v in spec.feature_params)
            feat = {t: np.array([far * reach, reach, 1.0, 0.0, 1e-9, 1e-12], dtype=t)
                    for t in _FLOATS}
        else:
            raise _Unsupported
        if n_features != self.Ws[0].shape[1]:
            raise _Unsupported
        self._propose_args = {t: (t is np.float32, fkind, feat[t], self.Ws, self.bs, self.acts,
                                  self.gather, self.n_ang, squash, *self.head_consts)
                              for t in _FLOATS}
        # -- the check (float64, exact limits) and the refinement's constants
        as64 = lambda x: np.ascontiguousarray(np.array(x, dtype=np.float64))  # noqa: E731
        self.lo, self.hi = as64(scenario.lower.numpy()), as64(scenario.upper.numpy())
        self.ptol = float(spec.position_tolerance)
        self.rot = spec.rotation_tolerance is not None
        self.rtol = float(spec.rotation_tolerance) if self.rot else -1.0
        self.w = as64(spec.loss_weights)
        self.region = as64(spec.region if spec.region is not None else [])
        self.chain = kernels.chain_arrays(spec.chain)
        self.c_lo, self.c_hi = as64(spec.chain.lower), as64(spec.chain.upper)
        self.turn = np.array(spec.chain.revolute, dtype=np.bool_) & (
            (self.c_hi - self.c_lo) >= 2 * math.pi - 1e-9)
        self.branch_w = 0.0
        if spec.kind == "base-ur":
            arm = spec.arm
            if arm is None or self.out_dim != 3:
                raise _Unsupported
            self.arm, self.a_lo, self.a_hi, self.dh, self.mount = kernels.ur_arm_arrays(arm)
            self.branch_w = float(arm.rotation_weight)
        self._starts = {}
        defaults = inspect.signature(refinement.refine).parameters
        self.lm_options = tuple(defaults[n].default for n in
                                ("iterations", "damping", "position_tol", "rotation_tol",
                                 "max_step"))
        # -- the batch kernels' constant arguments, made once: the check's after the chain
        # (the arm's chain and limits, DH table and mount, the limits, region, tolerances, loss
        # weights, branch weight) and the refinement's
        self.base_ur = spec.kind == "base-ur"
        if self.base_ur:
            arm = (self.arm, self.a_lo, self.a_hi, self.dh, self.mount)
        else:  # unused by the joints' check: placeholders of the same types
            arm = (self.chain, self.lo, self.hi, _NO_DH, _NO_MOUNT)
        self.check_consts = (*arm, self.lo, self.hi, self.region, self.ptol, self.rtol, self.w,
                             self.branch_w)
        self.lm_consts = (self.c_lo, self.c_hi, self.turn, self.rot, *self.lm_options,
                          RESTART_ITERATIONS)
        # the answer's arguments after the refine flag (kernels.answer_batch, after its f32
        # flag, and kernels.sample_one), before the outputs, per answers' dtype: the limits, the
        # chains packed once, the check's and the refinement's constants
        G, Ga = kernels.pack_chain(self.chain), kernels.pack_chain(arm[0])
        self._answer_args = {t: (*self.inward64[t], G, Ga, self.base_ur, *arm[1:],
                                 *self.check_consts[5:], *self.lm_consts) for t in _FLOATS}
        # -- one target in one kernel call (kernels.sample_one): the proposal's constants too
        self._one = {t: (*self._propose_args[t], self.heads) for t in _FLOATS}

    def current(self, net) -> bool:
        """Whether ``net`` is the network this plan was built from, with the same parameter
        storage (``net.to(...)``, a replaced parameter: no)."""
        return net is self.net and list(map(torch.Tensor.data_ptr, self.params)) == self.ptrs

    # -- answering ---------------------------------------------------------------------
    def sample(self, targets, refine: bool = False):
        """``sample(targets, refine=refine)`` for one CPU target ``(1, 4, 4)``: ``(configs
        (1, out_dim), ok (1,))``, or ``None`` — take the ordinary path."""
        one = self.one(targets, refine)
        return None if one is None else (torch.from_numpy(one[1]), torch.from_numpy(one[2]))

    def one(self, targets, refine: bool) -> tuple[np.ndarray, ...] | None:
        """:meth:`sample` as numpy arrays: ``(target (4, 4), Q (1, out_dim) in its dtype, ok
        (1,), which (1,), every head's answer C (1, heads, out_dim) as float64 values, the heads'
        ranking (1, heads))`` (:func:`~robkinet.kinematics.kernels.sample_one`), or ``None``."""
        a = self.plain_poses(targets)
        if a is None or len(a) != 1:
            return None
        a = np.ascontiguousarray(a[0])
        npdt = a.dtype.type
        Q = np.empty((1, self.out_dim), dtype=npdt)
        ok = np.empty(1, dtype=np.bool_)
        which = np.empty(1, dtype=np.int64)
        C = np.empty((1, self.heads, self.out_dim))
        orders = np.empty((1, self.heads), dtype=np.int64)
        self.k.sample_one(a, *self._one[npdt], self.starts(npdt), bool(refine),
                          *self._answer_args[npdt], Q, ok, which, C, orders)
        calls["lean"] += 1
        if refine:
            calls["restarts"] += int(which[0] >= self.heads or not ok[0])
        return a, Q, ok, which, C, orders

    def sample_batch(self, targets: torch.Tensor, refine: bool = False
                     ) -> tuple[torch.Tensor, torch.Tensor]:
        """``sample(targets, refine=refine)`` for a validated CPU batch ``targets (n, 4, 4)``:
        :meth:`propose_batch`'s proposal and :meth:`answer`'s answers in one pass over the
        batch (:func:`_in_parts`: on ``torch.get_num_threads()`` threads for a large batch, each
        taking the next part to propose or the next proposed targets to answer as it comes
        free). Same answers as the ordinary path to rounding, the same bits on any thread count;
        ``(configs (n, out_dim), ok (n,))``."""
        npdt = answers_dtype(targets)
        C = np.empty((len(targets), self.heads, self.out_dim))
        T = np.ascontiguousarray(targets.detach().numpy(), dtype=np.float64)
        Q, ok, _ = self.answer(C, T, npdt, refine,
                               propose=functools.partial(self._propose_part, targets, npdt, C))
        return torch.from_numpy(Q.astype(npdt)), torch.from_numpy(ok)

    def plain_poses(self, targets) -> np.ndarray | None:
        """``targets`` as numpy ``(n, 4, 4)`` in its dtype (a view) where it is a CPU tensor of
        ``n >= 1`` float32 or float64 poses that ``sample()``'s checks
        (:func:`~robkinet.validation.check_poses`, the float32 range) surely pass unchanged
        (:func:`~robkinet.kinematics.kernels.plainly_valid_poses`, a hair stricter than they
        are); else ``None``: anything unusual — another type, shape, dtype or device, a value in
        doubt — is left to them (their documented errors)."""
        if type(targets) is not torch.Tensor:
            return None
        try:  # a CPU tensor's view (each torch call costs ~0.5 µs: the checks on the view)
            a = targets.numpy()
        except (RuntimeError, TypeError):  # on another device, a dtype numpy lacks, requires
            try:  # grad, its negative bit set, …
                a = targets.detach().numpy() if targets.requires_grad else None
            except (RuntimeError, TypeError):
                a = None
            if a is None:
                return None
        if not (a.ndim == 3 and a.shape[0] > 0 and a.dtype.type in _FLOATS
                and self.k.plainly_valid_poses(a)):
            return None
        return a

    def propose_batch(self, targets: torch.Tensor) -> torch.Tensor:
        """``NetworkSampler.propose_many(targets, heads)`` for validated CPU ``targets (n, 4,
        4)``: every head's answer ``(n, heads, out_dim)`` in the targets' dtype. Split like
        :meth:`answer` (a large batch over ``torch.get_num_threads()`` threads, each part on
        one): the features and the network's body in torch, the head and the clamp into the
        limits in :func:`~robkinet.kinematics.kernels.heads_batch` (the torch head's values to
        rounding: its float32 ``atan2`` and ``sin`` may be an ulp apart; a part's body gives the
        bits of the whole batch's, so any thread count gives the same answers)."""
        npdt = answers_dtype(targets)
        C = np.empty((len(targets), self.heads, self.out_dim))
        _in_parts(len(C), functools.partial(self._propose_part, targets, npdt, C))
        return torch.from_numpy(C.astype(npdt, copy=False))

    def _propose_part(self, targets, npdt, C, first: int, last: int) -> None:
        with torch.no_grad():  # (grad mode is per thread)
            x = self.scenario.features_unchecked(targets[first:last]).to(torch.float32)
            raw = self.net.body(x)
        self.k.heads_batch(raw.numpy(), 0, last - first, *self.batch_head[npdt], C[first:last])

    @property
    def candidates(self) -> int:
        """Candidates per target with ``refine`` (:func:`~robkinet.kinematics.kernels.answer_batch`):
        the heads, then every restart round's starts."""
        return self.heads + base.RESTART_ROUNDS * base.RESTARTS

    def answer(self, C: np.ndarray, T: np.ndarray, npdt, refine: bool,
               span: np.ndarray | None = None, orders: np.ndarray | None = None,
               propose=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The kernels' answers ``(Q (n, out_dim) float64, ok (n,), which (n,))`` for every
        head's answers ``C (n, heads, out_dim)`` (float64 values of the answers' dtype
        ``npdt``) and targets ``T (n, 4, 4)`` (float64, C-contiguous): each target's first
        candidate that passes the check (``which``: its index, -1 for none) among those of
        ``span (n, 2)`` ``[begin, end)`` (default: all of them). ``orders (n, heads)`` int64:
        the targets' heads in rank order, read for a resumed target where an earlier call wrote
        them, else written (start it at -1; see :func:`~robkinet.kinematics.kernels.answer_batch`).
        ``propose(first, last)``, where given, writes rows ``[first, last)`` of ``C`` first, in
        the same schedule (:func:`_in_parts`: a part's targets are answered once it is proposed)."""
        n = C.shape[0]
        Q = np.empty((n, self.out_dim))
        ok = np.empty(n, dtype=np.bool_)
        which = np.empty(n, dtype=np.int64)
        if orders is None:
            orders = np.full(C.shape[:2], -1, dtype=np.int64)
        if span is None:
            span = np.empty((n, 2), dtype=np.int64)
            span[:, 0], span[:, 1] = 0, self.candidates
        args = (C, T, self.starts(npdt))
        rest = (span, bool(refine), npdt is np.float32, *self._answer_args[npdt], Q, ok, which,
                orders)
        _in_parts(n, propose, lambda first, last: self.k.answer_batch(*args, first, last, *rest))
        calls["lean"] += n
        if refine:
            calls["restarts"] += (int(which[0] >= self.heads or not ok[0]) if n == 1 else
                                  int(((which >= self.heads) | ~ok).sum()))
        return Q, ok, which

    def rank(self, cand: torch.Tensor, targets: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``Sampler.rank`` of CPU answers ``cand (n, k, out_dim)`` for ``targets (n, 4, 4)``
        in the kernels: ``(order (n, k), ok (n, k) in that order)``."""
        C = np.ascontiguousarray(cand.detach().numpy(), dtype=np.float64)
        T = np.ascontiguousarray(targets.detach().numpy(), dtype=np.float64)
        order = np.empty(C.shape[:2], dtype=np.int64)
        ok = np.empty(C.shape[:2], dtype=np.bool_)
        self.k.rank_batch(C, T, self.base_ur, self.chain, *self.check_consts, order, ok)
        return torch.from_numpy(order), torch.from_numpy(ok)

    def starts(self, npdt) -> np.ndarray:
        """Every restart round's starts (:func:`~robkinet.methods.base.every_restart_start`), in
        the answers' dtype (as float64 values): ``(RESTART_ROUNDS * RESTARTS, out_dim)``."""
        key = (npdt, base.RESTART_ROUNDS)
        got = self._starts.get(key)
        if got is None:
            like = torch.from_numpy(np.empty((0, self.out_dim), dtype=npdt))
            s = base.every_restart_start(self.scenario, like)
            got = self._starts[key] = np.ascontiguousarray(s.numpy(), dtype=np.float64)
        return got


def answers_dtype(targets: torch.Tensor):
    """The numpy dtype of the answers for ``targets``: the targets' own (float32 or float64)."""
    return np.float32 if targets.dtype == torch.float32 else np.float64


_NO_DH = np.zeros((4, 6))
_NO_MOUNT = np.eye(4)
#: a batch is split over threads only where each thread gets at least this many targets (below
#: it a thread's start costs more than it saves)
MIN_PER_THREAD = 32
#: the smallest chunk of answers a thread takes (:class:`_Schedule`)
MIN_CHUNK = 8
_workers = None


def _in_parts(n: int, propose=None, answer=None) -> None:
    """``propose(first, last)`` then ``answer(first, last)`` over ``[0, n)``: in the calling
    thread for a small batch, else on ``torch.get_num_threads()`` of :func:`_pool`'s threads
    (the kernels release the GIL; torch runs each part's operations on the thread alone), all
    taking work from one :class:`_Schedule` as they come free: the proposal in one part per
    thread first, then the proposed targets' answers in shrinking chunks (work that differs
    from target to target: the refinement, the restarts).
    A thread whose core is taken for a while leaves the rest of the work to the others instead
    of holding up the batch. Each target is proposed in a part of at least ``MIN_PER_THREAD``
    rows and answered alone, so the parts do not change its bits."""
    threads = torch.get_num_threads()
    k = min(threads, n // MIN_PER_THREAD)
    if k < 2:
        for stage in (propose, answer):
            if stage is not None:
                stage(0, n)
        return
    schedule = _Schedule(n, k, propose, answer)
    jobs = [_pool().submit(_on_one_thread, schedule.drain) for _ in range(k)]
    for f in jobs:
        f.result()
    if _reset[0]:  # a worker's first torch.set_num_threads(1) also set torch's default: undone
        _reset[0] = False
        torch.set_num_threads(threads)


class _Schedule:
    """The work of one batch on ``threads`` threads (:func:`_in_parts`), handed out in this
    order: the proposal's parts (``threads`` equal ones: smaller parts would cost more, as MKL
    packs the weights at every call; 1,000 Kinova targets' bodies took 4.97 ms in parts of
    250, 5.48 in parts of 125), then the proposed parts' answers in the order the parts were
    proposed, in guided chunks: a ``1 / (2 threads)`` share of the targets not yet taken, at
    least :data:`MIN_CHUNK` (a remainder under it joins the chunk before). A thread with
    nothing to take waits while another thread's proposal is under way; after a failure no
    more work is handed out."""

    def __init__(self, n: int, threads: int, propose, answer):
        self.propose, self.answer = propose, answer
        if propose is None:  # everything is ready to be answered
            self.parts, self.ready = [], [(0, n)]
        else:
            edges = [round(i * n / threads) for i in range(threads + 1)]
            self.parts, self.ready = list(zip(edges[:-1], edges[1:], strict=True))[::-1], []
        self.unanswered = n if answer is not None else 0  # not yet taken to be answered
        self.threads, self.busy, self.failed = threads, 0, False
        self.cond = threading.Condition()

    def take(self):
        """The next work, ``(proposal?, first, last)``, or ``None`` when there is none left."""
        with self.cond:
            while not self.failed:
                if self.parts:
                    self.busy += 1
                    return (True, *self.parts.pop())
                if self.ready and self.answer is not None:
                    first, end = self.ready[0]
                    size = max(MIN_CHUNK, -(-self.unanswered // (2 * self.threads)))
                    last = end if end - first - size < MIN_CHUNK else first + size
                    self.unanswered -= last - first
                    if last == end:
                        self.ready.pop(0)
                    else:
                        self.ready[0] = (last, end)
                    return (False, first, last)
                if not self.busy:
                    return None
                self.cond.wait()
            return None

    def drain(self) -> None:
        """Run work until none is left (on a pool thread)."""
        while (work := self.take()) is not None:
            proposal, first, last = work
            done = False
            try:
                (self.propose if proposal else self.answer)(first, last)
                done = True
            finally:
                if proposal or not done:  # (a waiting thread has work now, or none)
                    with self.cond:
                        self.failed = self.failed or not done
                        if proposal:
                            self.busy -= 1
                            if done:
                                self.ready.append((first, last))
                        self.cond.notify_all()


_worker = threading.local()
_reset = [False]


def _on_one_thread(kernel, *args):
    """``kernel(*args)`` on a :func:`_pool` thread whose torch operations run on it alone: two
    parts of a batch side by side, neither with a team of OpenMP threads (whose spinning
    workers would take the cores the other part runs on)."""
    if not getattr(_worker, "single", False):
        torch.set_num_threads(1)  # this thread's OpenMP and MKL settings
        _worker.single = True
        _reset[0] = True
    return kernel(*args)


def _pool():
    """The threads :func:`_in_parts` runs a batch's parts on (made once)."""
    global _workers
    with _lock:
        if _workers is None:
            from concurrent.futures import ThreadPoolExecutor

            _workers = ThreadPoolExecutor(max_workers=max(2, os.cpu_count() or 2),
                                          thread_name_prefix="robkinet-lean")
    return _workers
