"""The fast path of :meth:`NetworkSampler.sample <robkinet.methods.Sampler.sample>`.

At batch 1 nearly all of ``sample()``'s time is torch's per-operation overhead (hundreds of
operations at 1–4 µs each), not arithmetic; in a batch it is the check of every head and the
refinement, eager torch over small per-target matrices. A sampler whose scenario and robot
describe themselves to the compiled kernels (:meth:`~robkinet.scenarios.Scenario.kernel_spec`,
:meth:`~robkinet.kinematics.Chain.kernel_spec`) answers ``attempts=1`` calls on the CPU here:

* **one target** (``(1, 4, 4)``, :meth:`Plan.sample`): validation once, in a kernel
  (:meth:`Plan.plain_poses`, a hair stricter than :func:`~robkinet.validation.check_poses`:
  whatever it refuses, and anything unusual — another type, shape, dtype or device — takes the
  batch route, whose torch validation raises the documented error); the features, the MLP
  (float32, from the network's own weights, shared, not copied) and the bounded head's atan2
  and sin / tanh in numpy, the rest of the head and the clamp into the limits in one kernel call
  (:func:`~robkinet.kinematics.kernels.head_answers`: numpy's float32 operations, the same
  bytes); then the kernels;
* **a batch**: validated by that kernel where it plainly passes (:meth:`Plan.plain_poses`),
  else by the torch path itself (its errors); the batch cut in ``torch.get_num_threads()``
  parts, each part's features and MLP in torch, then the head and the clamp into the limits
  (:meth:`Plan.propose_batch`) and everything below (:meth:`Plan.answer_batch`) per target in
  GIL-free kernels, on a pool thread whose torch operations run on it alone (no OpenMP team
  whose spinning workers would take the cores the other parts need);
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

#: the activations the numpy MLP computes (float32), by module type
def _silu(x: np.ndarray) -> np.ndarray:
    """``x / (1 + exp(-x))`` (torch's SiLU), in place of a temporary."""
    t = np.negative(x)
    np.exp(t, out=t)
    t += np.float32(1.0)
    return np.divide(x, t, out=t)


_ACTIVATIONS = {
    torch.nn.SiLU: _silu,
    torch.nn.ReLU: lambda x: np.maximum(x, np.float32(0.0)),
    torch.nn.Tanh: np.tanh,
}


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
    """One sampler's network, head, check and refinement in numpy and kernel form.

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
        self.layers = []
        for i, m in enumerate(layers):
            if i % 2 == 0:
                if type(m) is not torch.nn.Linear or m.bias is None:
                    raise _Unsupported
                self.layers.append((m.weight.detach().numpy(), m.bias.detach().numpy(), None))
            elif type(m) in _ACTIVATIONS:
                w, b, _ = self.layers[-1]
                self.layers[-1] = (w, b, _ACTIVATIONS[type(m)])
            else:
                raise _Unsupported
        if len(layers) % 2 == 0 or self.layers[-1][2] is not None:
            raise _Unsupported
        self.ptrs = [p.data_ptr() for p in self.params]
        # -- the head (BoundedHead.forward)
        if head.bound not in ("sin", "tanh", "clamp"):
            raise _Unsupported
        self.bound, self.raw_dim = head.bound, head.raw_dim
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
        # [angles | bounded], then put in output order
        self.n_ang = len(ang_out)
        self.gather = np.array(sin_col + cos_col + bnd_col, dtype=np.int64)
        order = np.argsort(np.array(ang_out + bnd_out))
        self.order = None if (order == np.arange(len(order))).all() else order
        mid = head.mid.detach().numpy()
        shift = [k for k, i in enumerate(ang_out) if not head.periodic[i]]  # about mid-range
        self.shift_mid = mid[ang_out][shift] if shift else None
        self.shift = (slice(shift[0], shift[-1] + 1) if shift == list(range(shift[0], shift[-1] + 1))
                      else np.array(shift, dtype=np.int64)) if shift else None
        self.b_mid, self.b_half = mid[bnd_out], head.half_range.detach().numpy()[bnd_out]
        self.h_lo, self.h_hi = head.lower.detach().numpy(), head.upper.detach().numpy()
        self.through = np.array([a and not p for p, a in zip(head.periodic, head.angular,
                                                              strict=True)])
        self.plain_clamp = head.bound != "clamp" and tuple(head.angular) == tuple(head.periodic)
        # the head's arithmetic after atan2 and sin / tanh in one kernel call
        # (kernels.head_answers), where its constants are float32 as the numpy head's
        shift_mask = np.zeros(self.n_ang, dtype=np.bool_)
        shift_mid = np.zeros(self.n_ang, dtype=np.float32)
        if shift:
            shift_mask[shift] = True
            shift_mid[shift] = self.shift_mid
        f32 = (self.b_mid, self.b_half, self.h_lo, self.h_hi,
               *(() if self.shift_mid is None else (self.shift_mid,)))
        self.head_consts = None
        if all(v.dtype == np.float32 for v in f32):
            order = self.order if self.order is not None else np.arange(self.out_dim)
            self.head_consts = (
                shift_mask, shift_mid, *(np.ascontiguousarray(v) for v in (self.b_mid, self.b_half)),
                np.ascontiguousarray(order, dtype=np.int64),
                *(np.ascontiguousarray(v) for v in (self.h_lo, self.h_hi, self.through)),
                0 if self.plain_clamp else 1 if head.bound == "clamp" else 2)
        # -- answers: inside the limits as each dtype holds them (Scenario.inside_limits)
        self.inward = {}
        for dt, npdt in ((torch.float32, np.float32), (torch.float64, np.float64)):
            inf = torch.full((self.out_dim,), math.inf, dtype=dt)
            self.inward[npdt] = (scenario.inside_limits(-inf).numpy().copy(),
                                 scenario.inside_limits(inf).numpy().copy())
        # a batch's head (kernels.heads_batch): the raw columns, the squash, head_answers'
        # constants and the limits, per answers' dtype
        if self.head_consts is not None:
            squash = {"clamp": 0, "sin": 1, "tanh": 2}[head.bound]
            self.batch_head = {npdt: (self.gather, self.n_ang, squash, *self.head_consts,
                                      *self.inward[npdt]) for npdt in self.inward}
        self.inward64 = {t: tuple(np.asarray(v, dtype=np.float64) for v in lim)
                         for t, lim in self.inward.items()}
        # -- features
        if spec.features == "pose" and len(spec.feature_params) == 6:
            c = np.array(spec.feature_params[:3], dtype=np.float64)
            s = np.array(spec.feature_params[3:], dtype=np.float64)
            self.f_pose = {np.float32: (c.astype(np.float32), s.astype(np.float32)),
                           np.float64: (c, s)}
        elif spec.features in ("planar-polar", "planar-xy") and len(spec.feature_params) == 2:
            reach, far = (float(v) for v in spec.feature_params)
            self.f_planar = (far * reach, reach)
        else:
            raise _Unsupported
        if len(self.features(np.eye(4, dtype=np.float32))) != self.layers[0][0].shape[1]:
            raise _Unsupported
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
                                ("iterations", "damping", "position_tol", "rotation_tol"))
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
        # answer_batch's arguments after the span, before the outputs, per (dtype, refine)
        self._fixed = {(npdt, r): (self.base_ur, r, npdt is np.float32, *self.inward64[npdt],
                                   self.chain, *self.check_consts, *self.lm_consts)
                       for npdt in (np.float32, np.float64) for r in (False, True)}
        self._span1 = {}  # one target's span over all candidates, by their number

    def current(self, net) -> bool:
        """Whether ``net`` is the network this plan was built from, with the same parameter
        storage (``net.to(...)``, a replaced parameter: no)."""
        return net is self.net and [p.data_ptr() for p in self.params] == self.ptrs

    # -- answering ---------------------------------------------------------------------
    def sample(self, targets, refine: bool = False):
        """``sample(targets, refine=refine)`` for one CPU target ``(1, 4, 4)``: ``(configs
        (1, out_dim), ok (1,))``, or ``None`` — take the ordinary path."""
        one = self.proposed(targets)
        if one is None:
            return None
        a, cand = one
        npdt = cand.dtype.type
        Q, ok, _ = self.answer(cand[None].astype(np.float64), a[None].astype(np.float64),
                               npdt, refine)
        return torch.from_numpy(Q.astype(npdt) if npdt is np.float32 else Q), torch.from_numpy(ok)

    def proposed(self, targets) -> tuple[np.ndarray, np.ndarray] | None:
        """One CPU target ``(1, 4, 4)`` as ``(target (4, 4), every head's answer (heads,
        out_dim))`` numpy arrays in its dtype (:meth:`propose`), or ``None`` where the fast path
        leaves it to the ordinary one (see :meth:`plain_poses`)."""
        a = self.plain_poses(targets)
        if a is None or len(a) != 1:
            return None
        a = np.ascontiguousarray(a[0])
        return a, self.propose(a)

    def answer_batch(self, cand: torch.Tensor, targets: torch.Tensor, refine: bool = False
                     ) -> tuple[torch.Tensor, torch.Tensor]:
        """``sample(targets, refine=refine)`` for a validated CPU batch from every head's
        answers ``cand (n, heads, out_dim)`` (:meth:`propose_batch`, in the targets'
        dtype): the ranking, the refinement, the other heads and the restarts of every target
        in the kernels (:func:`~robkinet.kinematics.kernels.answer_batch`), split over
        ``torch.get_num_threads()`` threads for large batches. Same answers as the ordinary
        path to rounding; ``(configs (n, out_dim), ok (n,))``."""
        npdt = np.float32 if cand.dtype == torch.float32 else np.float64
        C = np.ascontiguousarray(cand.detach().numpy(), dtype=np.float64)
        T = np.ascontiguousarray(targets.detach().numpy(), dtype=np.float64)
        Q, ok, _ = self.answer(C, T, npdt, refine)
        return torch.from_numpy(Q.astype(npdt)), torch.from_numpy(ok)

    def plain_poses(self, targets) -> np.ndarray | None:
        """``targets`` as numpy ``(n, 4, 4)`` in its dtype (a view) where it is a CPU tensor of
        ``n >= 1`` float32 or float64 poses that ``sample()``'s checks
        (:func:`~robkinet.validation.check_poses`, the float32 range) surely pass unchanged
        (:func:`~robkinet.kinematics.kernels.plainly_valid_poses`, a hair stricter than they
        are); else ``None``: anything unusual — another type, shape, dtype or device, a value in
        doubt — is left to them (their documented errors)."""
        if not (type(targets) is torch.Tensor and targets.is_cpu and targets.dim() == 3
                and targets.shape[0] > 0 and targets.shape[1:] == (4, 4)
                and targets.dtype in (torch.float32, torch.float64)):
            return None
        try:
            a = (targets.detach() if targets.requires_grad else targets).numpy()
        except (RuntimeError, TypeError):  # e.g. a tensor with its negative bit set
            return None
        return a if self.k.plainly_valid_poses(a) else None

    def propose_batch(self, targets: torch.Tensor) -> torch.Tensor | None:
        """``NetworkSampler.propose_many(targets, heads)`` for validated CPU ``targets (n, 4,
        4)``: every head's answer ``(n, heads, out_dim)`` in the targets' dtype, or ``None``
        where the head has constants the kernel does not take (torch's head then). Split like
        :meth:`answer` (a large batch over ``torch.get_num_threads()`` threads, each part on
        one): the features and the network's body in torch, the head and the clamp into the
        limits in :func:`~robkinet.kinematics.kernels.heads_batch` (the torch head's values to
        rounding: its float32 ``atan2`` and ``sin`` may be an ulp apart; a part's body gives the
        bits of the whole batch's, so any thread count gives the same answers)."""
        if self.head_consts is None:
            return None
        npdt = np.float32 if targets.dtype == torch.float32 else np.float64
        C = np.empty((len(targets), self.heads, self.out_dim))
        _in_parts(len(C), self._propose_part, targets, npdt, C)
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
               span: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The kernels' answers ``(Q (n, out_dim) float64, ok (n,), which (n,))`` for every
        head's answers ``C (n, heads, out_dim)`` (float64 values of the answers' dtype
        ``npdt``) and targets ``T (n, 4, 4)`` (float64, C-contiguous): each target's first
        candidate that passes the check (``which``: its index, -1 for none) among those of
        ``span (n, 2)`` ``[begin, end)`` (default: all of them; see
        :func:`~robkinet.kinematics.kernels.answer_batch`)."""
        n = C.shape[0]
        Q = np.empty((n, self.out_dim))
        ok = np.empty(n, dtype=np.bool_)
        which = np.empty(n, dtype=np.int64)
        if span is None:
            if n == 1:  # read only by the kernel: made once
                c = self.candidates
                span = self._span1.get(c)
                if span is None:
                    span = self._span1[c] = np.array([[0, c]], dtype=np.int64)
            else:
                span = np.empty((n, 2), dtype=np.int64)
                span[:, 0], span[:, 1] = 0, self.candidates
        refine = bool(refine)
        _in_parts(n, self.k.answer_batch, C, T, self.starts(npdt),
                  rest=(span, *self._fixed[npdt, refine], Q, ok, which))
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
        """Every restart round's starts, round after round (:func:`~robkinet.methods.base.restart_starts`), in
        the answers' dtype (as float64 values): ``(RESTART_ROUNDS * RESTARTS, out_dim)``."""
        key = (npdt, base.RESTART_ROUNDS)
        got = self._starts.get(key)
        if got is None:
            like = torch.from_numpy(np.empty((0, self.out_dim), dtype=npdt))
            s = torch.cat([base.restart_starts(self.scenario, k, like)
                           for k in range(base.RESTART_ROUNDS)])
            got = self._starts[key] = np.ascontiguousarray(s.numpy(), dtype=np.float64)
        return got

    def propose(self, a: np.ndarray) -> np.ndarray:
        """Every head's answer ``(heads, out_dim)`` for the target ``a (4, 4)``, in ``a``'s
        dtype inside the limits (``NetworkSampler.propose_many``)."""
        x = self.features(a).astype(np.float32, copy=False)
        for w, b, act in self.layers:
            x = np.dot(w, x)  # the BLAS call ``w @ x`` makes (the same bits), a little cheaper
            x += b
            if act is not None:
                x = act(x)
        raw = x.reshape(self.heads, self.raw_dim)
        lo, hi = self.inward[a.dtype.type]
        if self.head_consts is None:
            q = self.head(raw).astype(a.dtype, copy=False)
            return np.minimum(np.maximum(q, lo), hi)
        # numpy's atan2 and sin / tanh on the arrays :meth:`head` has (the same bits), the rest
        # of the head and the clamp into the limits in one kernel call
        g = raw.take(self.gather, axis=1)
        na = self.n_ang
        at = np.arctan2(g[:, :na].astype(np.float64), g[:, na : 2 * na].astype(np.float64))
        u = g[:, 2 * na :]
        if self.bound == "sin":
            u = np.sin(u)
        elif self.bound == "tanh":
            u = np.tanh(u)
        out = np.empty((self.heads, self.out_dim), dtype=a.dtype)
        self.k.head_answers(at, np.ascontiguousarray(u), *self.head_consts, lo, hi, out)
        return out

    def features(self, a: np.ndarray) -> np.ndarray:
        """``Scenario.features_unchecked`` of one target, in its dtype."""
        dt = a.dtype.type
        if self.spec.features == "pose":
            c, s = self.f_pose[dt]
            return np.concatenate([(a[:3, 3] - c) / s, a[:3, 0], a[:3, 2]])
        # scalar arithmetic in the targets' dtype, operation for operation as torch does it
        far_reach, reach = self.f_planar
        x, y = a[0, 3], a[1, 3]
        amax = max(abs(x), abs(y))
        one = dt(1.0)
        # torch's ``far_reach / amax`` is ``reciprocal(amax) * far_reach``; clamped at 1
        pull = min(one / amax * dt(far_reach), one) if amax != 0 else one
        x, y = x * pull / dt(reach), y * pull / dt(reach)
        if self.spec.features == "planar-xy":
            return np.array([x, y], dtype=dt)
        if dt is np.float32:  # torch's float32 norm: fma(y, y, x·x)
            r = np.sqrt(np.float32(float(y) * float(y) + float(x * x)))
        else:
            r = np.sqrt(x * x + y * y)
        d = max(r, dt(1e-9))
        edge = np.sqrt(max(one - r, dt(0.0)) + dt(1e-12))
        return np.array([x, y, x / d, y / d, r, edge], dtype=dt)

    def head(self, raw: np.ndarray) -> np.ndarray:
        """``BoundedHead.forward`` of raw outputs ``(heads, raw_dim)`` (float32)."""
        g = raw.take(self.gather, axis=1)
        na = self.n_ang
        q = np.empty((raw.shape[0], self.out_dim), dtype=np.float32)
        if na:  # atan2 in float64, rounded: torch's float32 atan2 is within 1 ulp of it
            q[:, :na] = np.arctan2(g[:, :na].astype(np.float64), g[:, na : 2 * na].astype(np.float64))
            if self.shift_mid is not None:
                q[:, self.shift] += self.shift_mid
        if na < self.out_dim:
            u = g[:, 2 * na :]
            if self.bound == "sin":
                u = np.sin(u)
            elif self.bound == "tanh":
                u = np.tanh(u)
            q[:, na:] = self.b_mid + self.b_half * u
        if self.order is not None:
            q = q.take(self.order, axis=1)
        clamped = np.minimum(np.maximum(q, self.h_lo), self.h_hi)
        if self.plain_clamp:
            return clamped
        through = q + (clamped - q)  # the straight-through clamp, bit for bit
        return through if self.bound == "clamp" else np.where(self.through, through, clamped)


_NO_DH = np.zeros((4, 6))
_NO_MOUNT = np.eye(4)
#: a batch is split over threads only in parts of at least this many targets (below it a
#: thread's start costs more than it saves)
MIN_PER_THREAD = 32
_workers = None


def _in_parts(n: int, kernel, *args, rest=()) -> None:
    """``kernel(*args, first, last, *rest)`` over ``[0, n)``: one call, or for a large batch
    disjoint ranges on ``torch.get_num_threads()`` of :func:`_pool`'s threads (the kernels
    release the GIL; torch runs each part's operations on the thread alone)."""
    threads = torch.get_num_threads()
    parts = _split(n, threads) if n >= 2 * MIN_PER_THREAD else [(0, n)]
    if len(parts) == 1:
        kernel(*args, 0, n, *rest)
        return
    for f in [_pool().submit(_on_one_thread, kernel, *args, a, b, *rest) for a, b in parts]:
        f.result()
    if _reset[0]:  # a worker's first torch.set_num_threads(1) also set torch's default: undone
        _reset[0] = False
        torch.set_num_threads(threads)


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


def _split(n: int, threads: int) -> list[tuple[int, int]]:
    """``[first, last)`` ranges of ``n`` targets, one per thread used."""
    k = max(1, min(threads, n // MIN_PER_THREAD))
    edges = [round(i * n / k) for i in range(k + 1)]
    return list(zip(edges[:-1], edges[1:], strict=True))


def _pool():
    """The threads :meth:`Plan.answer_batch` runs parts of a batch on (made once)."""
    global _workers
    with _lock:
        if _workers is None:
            from concurrent.futures import ThreadPoolExecutor

            _workers = ThreadPoolExecutor(max_workers=max(2, os.cpu_count() or 2),
                                          thread_name_prefix="robkinet-lean")
    return _workers
