"""Compiled float64 kernels, target by target: chains in product form, the UR closed form, pose
errors, the exact check of a few candidate answers, a whole Levenberg–Marquardt run, and the
answering of a whole batch (rank, refine, other heads, restarts; :func:`answer_batch`,
:func:`rank_batch`, which release the GIL).

They serve the fast path of ``sample()`` (:mod:`robkinet.methods.lean`), where torch's
per-operation overhead (1–4 µs each, hundreds of operations per call) costs far more than the
arithmetic. Each kernel is a scalar loop that follows the torch formulas it replaces operation
for operation (:mod:`.chains`, :mod:`.urdf`, :mod:`.ur_ik`, :mod:`.transforms`,
:mod:`robkinet.refine`), so the two agree to rounding (1e-15 on FK and Jacobians); a few loops
run several values side by side in SIMD lanes (every head's FK, :func:`_fk_lanes`, with the
scalar FK's bits; the heads' angles, :func:`_atan2_lanes`), written without branches or calls
so that the compiler can; everything a scenario adds (tolerances, loss weights, a mobile base's
allowed region) comes in as plain numbers (:class:`~robkinet.scenarios.base.ScenarioKernelSpec`).

This module needs numba (``pip install 'robkinet[fast]'``) and is imported only on the first
fast call, never by ``import robkinet``. Kernels compile on their first call and are cached on
disk (``cache=True``: next to this file, else in the user's cache directory, else — where
neither is writable and ``NUMBA_CACHE_DIR`` is unset — in a per-user folder of the temporary
directory); the first call of a fresh install takes ~10–30 s, later processes load them in
well under a second.

The batch kernels make their scratch arrays once per call (a workspace passed down: nothing is
allocated per target) and pack each chain in one array (:func:`_pack`); inside, poses are 12
register values. Every array argument of a compiled helper costs two reference-count calls per
call, which in the first version of these kernels was most of an FK's time: the hot helpers
take one or two arrays, the rest of their inputs as values.

A chain is passed as the arrays of :func:`chain_arrays` (``*chain`` below): ``pre (m, 4, 4)``,
``rk``, ``rk2 (m, 3, 3)`` (the fixed rotation times ``[axis]×`` and ``[axis]×²``), ``ra (m, 3)``
(the fixed rotation times the axis), ``axis (m, 3)``, ``prismatic (m,)``, ``index (m,)``,
``offset (m,)``, ``tail (4, 4)``: joint ``j`` of the product is
``pre[j] · motion(q[index[j]] + offset[j])`` (see
:class:`~robkinet.kinematics.chains.ChainKernelSpec`).
"""

from __future__ import annotations

import getpass
import math
import os
import tempfile

import numba
import numpy as np
import torch

from .chains import ChainKernelSpec
from .transforms import hat_so3

__all__ = ["chain_arrays", "ur_arm_arrays", "forward", "jacobian", "ur_ik_clamped", "check_joints",
           "check_base_ur", "lm", "answer_batch", "rank_batch", "head_answers", "heads_batch",
           "plainly_valid_poses", "atan2_lanes", "fk_lanes", "propose_one", "sample_one", "CHECK_COLUMNS"]

HALF_PI = math.pi / 2
QUARTER_PI = math.pi / 4
TWO_PI = 2 * math.pi
#: columns of the check kernels' result rows: ok (1.0 / 0.0), position error, rotation error,
#: loss; :func:`check_base_ur` appends the chosen arm branch (6 values)
CHECK_COLUMNS = 4
#: scratch 4 x 4s of a workspace (``S (SCRATCH, 4, 4)``, made once per batch and passed down, so
#: that no kernel allocates per target): 8-11 the mounted base's frames, 12-16 the UR closed
#: form (0-7: unused; the chains' poses are register values)
SCRATCH = 17
#: answers whose poses :func:`_fk_lanes` computes at once (a check of more: in blocks of it)
LANES = 16
#: the size of :func:`_fk_lanes`' scratch: the poses (12 rows of LANES), a joint's transforms
#: (12 rows), its coordinates, sines and cosines (3 rows)
LANE_SCRATCH = 27 * LANES
#: a placeholder pose (12 values) where none is known
_NO_POSE = (1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0)


def _cache_dir_fallback() -> None:
    """Point numba's cache at a per-user folder of the temporary directory (only called when
    numba found no writable place for this file's cache and ``NUMBA_CACHE_DIR`` is unset)."""
    try:
        user = getpass.getuser()
    except (KeyError, OSError):  # no user name (a container with an unknown uid)
        user = str(os.getuid()) if hasattr(os, "getuid") else "user"
    numba.config.CACHE_DIR = os.path.join(tempfile.gettempdir(), f"robkinet-numba-{user}")


def _jit(f=None, *, inline: bool = False, nogil: bool = False, reassociate: bool = False):
    """``numba.njit`` with an on-disk cache and numpy's error model (a division by zero gives
    inf or NaN, as in torch, instead of raising); ``inline``: inlined where it is called (the
    innermost helpers: no call, no reference counting of their array arguments; FK ~20 %
    faster); ``nogil``: releases the GIL (an entry point that threads run side by side);
    ``reassociate``: sums may be taken in another order (and multiply-adds fused), so that a
    dot product runs in SIMD lanes, as BLAS sums it (NaN and inf keep their meaning)."""
    if f is None:
        return lambda g: _jit(g, inline=inline, nogil=nogil, reassociate=reassociate)
    options = {"cache": True, "error_model": "numpy", "nogil": nogil,
               **({"inline": "always"} if inline else {}),
               **({"fastmath": {"reassoc", "contract", "nsz"}} if reassociate else {})}
    try:
        return numba.njit(**options)(f)
    except RuntimeError:  # "cannot cache function ...: no locator available"
        if not numba.config.CACHE_DIR:
            _cache_dir_fallback()
            try:
                return numba.njit(**options)(f)
            except RuntimeError:
                pass
        options.pop("cache")
        return numba.njit(**options)(f)  # compiled in every process


def chain_arrays(spec: ChainKernelSpec) -> tuple[np.ndarray, ...]:
    """The kernels' arrays of a chain (``*chain``), writable C-contiguous copies; ``rk``,
    ``rk2`` and ``ra`` computed as :class:`~robkinet.kinematics.UrdfChain` computes them."""
    if spec.kind != "product":
        raise ValueError(f"chain kernel spec of kind {spec.kind!r}: only 'product' is compiled")
    pre = torch.from_numpy(np.array(spec.pre, dtype=np.float64))
    a = torch.from_numpy(np.array(spec.axis, dtype=np.float64))
    K = hat_so3(a)
    R = pre[:, :3, :3]
    out = (pre, R @ K, R @ K @ K, (R @ a[..., None])[..., 0], a)
    return (*(np.ascontiguousarray(t.numpy()) for t in out),
            np.array(spec.prismatic, dtype=np.bool_), np.array(spec.index, dtype=np.int64),
            np.array(spec.offset, dtype=np.float64), np.array(spec.tail, dtype=np.float64))


def ur_arm_arrays(spec) -> tuple:
    """A mounted UR arm's kernel arrays (:class:`~robkinet.scenarios.UrArmKernelSpec`):
    ``(chain, lower, upper, dh, mount)`` — its chain's :func:`chain_arrays`, its joint limits,
    the DH table as rows (a, d, cos α, sin α) and the mount's 4 x 4 pose, float64 C-contiguous."""
    as64 = lambda x: np.ascontiguousarray(np.array(x, dtype=np.float64))  # noqa: E731
    dh = torch.tensor(spec.dh, dtype=torch.float64).view(3, 6)
    rows = torch.stack([dh[0], dh[1], torch.cos(dh[2]), torch.sin(dh[2])]).numpy()
    return (chain_arrays(spec.chain), as64(spec.chain.lower), as64(spec.chain.upper), as64(rows),
            as64(np.reshape(spec.mount, (4, 4))))


# -- 4 x 4 rigid transforms ------------------------------------------------------------------
@_jit
def _pack(pre, rk, rk2, ra, axis, prism, index, offset, tail):
    """A chain's arrays (``*chain``) packed in one ``(m + 1, 39)`` array, so that the hot loops
    pass one array instead of nine (each array argument of a compiled helper costs reference
    counting on every call): row ``j < m`` = ``pre[j]``'s top 3 x 4 (0–11), ``rk[j]`` (12–20),
    ``rk2[j]`` (21–29), ``ra[j]`` (30–32), ``axis[j]`` (33–35), prismatic (36), index (37),
    offset (38); row ``m`` = ``tail``'s top 3 x 4 (36: 2, fixed). The same values: the same
    bits."""
    m = pre.shape[0]
    G = np.zeros((m + 1, 39))
    for j in range(m):
        for r in range(3):
            for c in range(4):
                G[j, 4 * r + c] = pre[j, r, c]
            for c in range(3):
                G[j, 12 + 3 * r + c] = rk[j, r, c]
                G[j, 21 + 3 * r + c] = rk2[j, r, c]
            G[j, 30 + r] = ra[j, r]
            G[j, 33 + r] = axis[j, r]
        G[j, 36] = 1.0 if prism[j] else 0.0
        G[j, 37] = index[j]
        G[j, 38] = offset[j]
    for r in range(3):
        for c in range(4):
            G[m, 4 * r + c] = tail[r, c]
    G[m, 36] = 2.0  # a fixed transform
    return G


# -- sin and cos together (what a joint's transform needs) ---------------------------------------
# fdlibm's (Sun's freely distributable libm) polynomials on [-pi/4, pi/4] and its Cody–Waite
# reduction by pi/2 (a 33-bit leading part, so n · PIO2_1 is exact for |n| < 2^20)
_S1, _S2, _S3, _S4, _S5, _S6 = (-1.66666666666666324348e-01, 8.33333333332248946124e-03,
                                -1.98412698298579493134e-04, 2.75573137070700676789e-06,
                                -2.50507602534068634195e-08, 1.58969099521155010221e-10)
_C1, _C2, _C3, _C4, _C5, _C6 = (4.16666666666666019037e-02, -1.38888888888741095749e-03,
                                2.48015872894767294178e-05, -2.75573143513906633035e-07,
                                2.08757232129817482790e-09, -1.13596475577881948265e-11)
_INV_PIO2 = 6.36619772367581382433e-01
_PIO2_1, _PIO2_1T = 1.57079632673412561417e00, 6.07710050650619224932e-11
#: beyond this |x| the reduction above loses bits: libm's sin and cos instead
SINCOS_REDUCED = 1e5


@_jit(inline=True)
def _reduced_sincos(x):
    """``(n, s, c)``: ``x`` reduced by ``n`` quarter turns (``n`` an integer value, a float) and
    fdlibm's sine and cosine polynomials of what is left (:func:`_sincos` and
    :func:`_sincos_lanes` then pick and sign them by the quadrant)."""
    n = np.floor(x * _INV_PIO2 + 0.5)
    r = x - n * _PIO2_1
    w = n * _PIO2_1T
    y0 = r - w  # x - n pi/2 = y0 + y1
    y1 = (r - y0) - w
    z = y0 * y0
    v = z * y0
    p = _S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))
    s = y0 - ((z * (0.5 * y1 - v * p) - y1) - v * _S1)
    p = z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6)))))
    hz = 0.5 * z
    u = 1.0 - hz
    c = u + (((1.0 - u) - hz) + (z * p - y0 * y1))
    return n, s, c


@_jit(inline=True)
def _sincos(x):
    """``(sin x, cos x)`` within 1.2e-16 of libm's (``tests/test_lean.py``), about twice as
    fast as the two libm calls (one reduction, no branch on the quadrant): the FK's joints
    spend most of their time here. ``|x| >= SINCOS_REDUCED``, inf and NaN: libm's."""
    if not abs(x) < SINCOS_REDUCED:
        return math.sin(x), math.cos(x)
    n, s, c = _reduced_sincos(x)
    k = int(n)  # the quadrant: sin, cos = (s, c), (c, -s), (-s, -c), (-c, s)
    odd = (k & 1) == 1
    a = c if odd else s
    b = s if odd else c
    return (1.0 - 2.0 * ((k >> 1) & 1)) * a, (1.0 - 2.0 * (((k + 1) >> 1) & 1)) * b


@_jit
def sincos(x):
    """:func:`_sincos` of one float (the tests' entry point)."""
    return _sincos(x)


@_jit(inline=True)
def _joint(G, j, x):
    """Joint ``j``'s transform at coordinate ``x``, ``pre[j] · motion(x)`` (the tail, row ``m``:
    fixed), as the 12 values of its top 3 x 4 rows (row by row: they stay in registers)."""
    kind = G[j, 36]
    if kind == 2.0:
        return (G[j, 0], G[j, 1], G[j, 2], G[j, 3], G[j, 4], G[j, 5], G[j, 6], G[j, 7],
                G[j, 8], G[j, 9], G[j, 10], G[j, 11])
    if kind == 1.0:
        return (G[j, 0], G[j, 1], G[j, 2], G[j, 3] + x * G[j, 30],
                G[j, 4], G[j, 5], G[j, 6], G[j, 7] + x * G[j, 31],
                G[j, 8], G[j, 9], G[j, 10], G[j, 11] + x * G[j, 32])
    s, c = _sincos(x)
    c1 = 1.0 - c
    return (G[j, 0] + s * G[j, 12] + c1 * G[j, 21], G[j, 1] + s * G[j, 13] + c1 * G[j, 22],
            G[j, 2] + s * G[j, 14] + c1 * G[j, 23], G[j, 3],
            G[j, 4] + s * G[j, 15] + c1 * G[j, 24], G[j, 5] + s * G[j, 16] + c1 * G[j, 25],
            G[j, 6] + s * G[j, 17] + c1 * G[j, 26], G[j, 7],
            G[j, 8] + s * G[j, 18] + c1 * G[j, 27], G[j, 9] + s * G[j, 19] + c1 * G[j, 28],
            G[j, 10] + s * G[j, 20] + c1 * G[j, 29], G[j, 11])


@_jit
def _tmul(A, B):
    """``A @ B`` of two transforms as :func:`_joint`'s 12 values (:func:`_mul`'s arithmetic:
    the same bits)."""
    return (A[0] * B[0] + A[1] * B[4] + A[2] * B[8], A[0] * B[1] + A[1] * B[5] + A[2] * B[9],
            A[0] * B[2] + A[1] * B[6] + A[2] * B[10],
            A[0] * B[3] + A[1] * B[7] + A[2] * B[11] + A[3],
            A[4] * B[0] + A[5] * B[4] + A[6] * B[8], A[4] * B[1] + A[5] * B[5] + A[6] * B[9],
            A[4] * B[2] + A[5] * B[6] + A[6] * B[10],
            A[4] * B[3] + A[5] * B[7] + A[6] * B[11] + A[7],
            A[8] * B[0] + A[9] * B[4] + A[10] * B[8], A[8] * B[1] + A[9] * B[5] + A[10] * B[9],
            A[8] * B[2] + A[9] * B[6] + A[10] * B[10],
            A[8] * B[3] + A[9] * B[7] + A[10] * B[11] + A[11])


@_jit(inline=True)
def _pose(T):
    """The 12 values of the transform ``T (4, 4)``'s top 3 x 4 rows."""
    return (T[0, 0], T[0, 1], T[0, 2], T[0, 3], T[1, 0], T[1, 1], T[1, 2], T[1, 3], T[2, 0],
            T[2, 1], T[2, 2], T[2, 3])


@_jit(inline=True)
def _store(P, T):
    """``T`` (4 x 4) = the transform of the 12 values ``P``."""
    T[0, 0], T[0, 1], T[0, 2], T[0, 3] = P[0], P[1], P[2], P[3]
    T[1, 0], T[1, 1], T[1, 2], T[1, 3] = P[4], P[5], P[6], P[7]
    T[2, 0], T[2, 1], T[2, 2], T[2, 3] = P[8], P[9], P[10], P[11]
    T[3, 0] = 0.0
    T[3, 1] = 0.0
    T[3, 2] = 0.0
    T[3, 3] = 1.0


@_jit(inline=True)
def _mul(A, B, out):
    """``out = A @ B`` for 4 x 4 transforms whose last row is ``[0, 0, 0, 1]``."""
    for r in range(3):
        for c in range(4):
            s = A[r, 0] * B[0, c] + A[r, 1] * B[1, c] + A[r, 2] * B[2, c]
            out[r, c] = s + A[r, 3] if c == 3 else s
    out[3, 0] = 0.0
    out[3, 1] = 0.0
    out[3, 2] = 0.0
    out[3, 3] = 1.0


@_jit
def _inverse(A, out):
    """``out`` = the inverse of the rigid transform ``A`` (``[Rᵀ | −Rᵀ p]``)."""
    for r in range(3):
        for c in range(3):
            out[r, c] = A[c, r]
    for r in range(3):
        out[r, 3] = -(out[r, 0] * A[0, 3] + out[r, 1] * A[1, 3] + out[r, 2] * A[2, 3])
    out[3, 0] = 0.0
    out[3, 1] = 0.0
    out[3, 2] = 0.0
    out[3, 3] = 1.0


@_jit(inline=True)
def _fk(Q, i, G):
    """The end pose of the packed chain ``G`` (:func:`_pack`) at ``Q[i]``, as 12 values
    (:func:`_joint`'s): ``((L_0 · L_1) · …) · tail``."""
    F = _NO_POSE
    for j in range(G.shape[0]):  # the tail's row reads Q[i, 0], unused
        L = _joint(G, j, Q[i, int(G[j, 37])] + G[j, 38])
        F = L if j == 0 else _tmul(F, L)
    return F


@_jit(inline=True)
def _sincos_lanes(X, S, C, n):
    """``S[:n], C[:n]`` = :func:`_sincos` of ``X[:n]``, bit for bit, in a loop without branches
    or calls (SIMD lanes): the quadrant's parity and signs from the float ``q`` (an integer
    value: :func:`_sincos`'s ``n``) instead of its bits; libm's where ``|x| >= SINCOS_REDUCED``,
    inf or NaN (a second pass, as :func:`_sincos`)."""
    for k in range(n):
        q, sn, cs = _reduced_sincos(X[k])
        half = np.floor(q * 0.5)  # q = 2 half + (q & 1); (q >> 1) & 1 = half mod 2
        odd = q - 2.0 * half != 0.0
        up = np.floor((q + 1.0) * 0.5)  # (q + 1) >> 1
        S[k] = (1.0 - 2.0 * (half - 2.0 * np.floor(half * 0.5))) * (cs if odd else sn)
        C[k] = (1.0 - 2.0 * (up - 2.0 * np.floor(up * 0.5))) * (sn if odd else cs)
    unusual = False
    for k in range(n):
        unusual |= not abs(X[k]) < SINCOS_REDUCED
    if unusual:
        for k in range(n):
            if not abs(X[k]) < SINCOS_REDUCED:
                S[k], C[k] = math.sin(X[k]), math.cos(X[k])


@_jit(inline=True)
def _fk_lanes(Q, first, k, G, F):
    """:func:`_fk` of ``Q[first] … Q[first + k - 1]`` (``k <= LANES``) at once, bit for bit (the
    same operations), in SIMD lanes: pose ``e``'s value ``v`` (of 12) in ``F[v · LANES + e]``;
    ``F[12 · LANES:]``: scratch (each joint's transforms, coordinates, sines and cosines). Rows
    a constant ``LANES`` apart and one kind of joint per loop: the compiler sees that no lane's
    store meets another lane's load, and runs each loop in lanes."""
    B = 12 * LANES  # the joint's transforms, then X, S, C
    X, S, C = F[B + 12 * LANES:B + 13 * LANES], F[B + 13 * LANES:B + 14 * LANES], F[B + 14 * LANES:]
    for j in range(G.shape[0]):
        kind, col, off = G[j, 36], int(G[j, 37]), G[j, 38]
        g = G[j]
        o = 0 if j == 0 else B  # the first joint's transforms are the poses so far
        if kind == 0.0:
            for e in range(k):
                X[e] = Q[first + e, col] + off
            _sincos_lanes(X, S, C, k)
            for e in range(k):
                sn, c1 = S[e], 1.0 - C[e]
                for v in (0, 1, 2, 4, 5, 6, 8, 9, 10):
                    F[o + v * LANES + e] = g[v] + sn * g[12 + v - v // 4] + c1 * g[21 + v - v // 4]
                for v in (3, 7, 11):
                    F[o + v * LANES + e] = g[v]
        elif kind == 1.0:
            for e in range(k):
                x = Q[first + e, col] + off
                for v in (0, 1, 2, 4, 5, 6, 8, 9, 10):
                    F[o + v * LANES + e] = g[v]
                for r in range(3):
                    F[o + (4 * r + 3) * LANES + e] = g[4 * r + 3] + x * g[30 + r]
        else:
            for e in range(k):
                for v in range(12):
                    F[o + v * LANES + e] = g[v]
        if j > 0:  # the poses so far times the joint's transforms (_tmul's arithmetic)
            for e in range(k):
                b0, b1, b2, b3 = F[B + e], F[B + LANES + e], F[B + 2 * LANES + e], F[B + 3 * LANES + e]
                b4, b5, b6, b7 = (F[B + 4 * LANES + e], F[B + 5 * LANES + e], F[B + 6 * LANES + e],
                                  F[B + 7 * LANES + e])
                b8, b9, b10, b11 = (F[B + 8 * LANES + e], F[B + 9 * LANES + e],
                                    F[B + 10 * LANES + e], F[B + 11 * LANES + e])
                for r in range(3):
                    i = 4 * r * LANES + e
                    a0, a1, a2, a3 = F[i], F[i + LANES], F[i + 2 * LANES], F[i + 3 * LANES]
                    F[i] = a0 * b0 + a1 * b4 + a2 * b8
                    F[i + LANES] = a0 * b1 + a1 * b5 + a2 * b9
                    F[i + 2 * LANES] = a0 * b2 + a1 * b6 + a2 * b10
                    F[i + 3 * LANES] = a0 * b3 + a1 * b7 + a2 * b11 + a3


@_jit(inline=True)
def _lane_pose(F, e):
    """Pose ``e`` of :func:`_fk_lanes`' ``F`` as :func:`_fk`'s 12 values."""
    return (F[e], F[LANES + e], F[2 * LANES + e], F[3 * LANES + e], F[4 * LANES + e],
            F[5 * LANES + e], F[6 * LANES + e], F[7 * LANES + e], F[8 * LANES + e],
            F[9 * LANES + e], F[10 * LANES + e], F[11 * LANES + e])


@_jit
def fk_lanes(Q, pre, rk, rk2, ra, axis, prism, index, offset, tail):
    """The end poses ``(k, 4, 4)`` of ``Q (k, dof)`` by :func:`_fk_lanes`, :data:`LANES` at a
    time (the tests' entry point)."""
    k = Q.shape[0]
    F = np.empty(LANE_SCRATCH)
    G = _pack(pre, rk, rk2, ra, axis, prism, index, offset, tail)
    T = np.zeros((k, 4, 4))
    for first in range(0, k, LANES):
        n = min(LANES, k - first)
        _fk_lanes(Q, first, n, G, F)
        for e in range(n):
            P = _lane_pose(F, e)
            for v in range(12):
                T[first + e, v // 4, v % 4] = P[v]
            T[first + e, 3, 3] = 1.0
    return T


@_jit(inline=True)
def _frames(Q, i, G, ZO):
    """:func:`_fk` (the same operations: the same bits), and every joint's axis ``ZO[j, :3]``
    and origin ``ZO[j, 3:]`` in the base frame (what :func:`_jac_from` needs)."""
    m = G.shape[0] - 1
    F = _NO_POSE
    for j in range(m + 1):
        L = _joint(G, j, Q[i, int(G[j, 37])] + G[j, 38])
        F = L if j == 0 else _tmul(F, L)
        if j < m:
            # the joint's motion leaves its axis fixed: in the base frame it is R_j a_j through
            # the frame's origin
            a0, a1, a2 = G[j, 33], G[j, 34], G[j, 35]
            ZO[j, 0] = F[0] * a0 + F[1] * a1 + F[2] * a2
            ZO[j, 1] = F[4] * a0 + F[5] * a1 + F[6] * a2
            ZO[j, 2] = F[8] * a0 + F[9] * a1 + F[10] * a2
            ZO[j, 3], ZO[j, 4], ZO[j, 5] = F[3], F[7], F[11]
    return F


@_jit(inline=True)
def _jac_from(P, ZO, G, J):
    """``J (6, dof)`` = the geometric Jacobian (linear rows first) from :func:`_frames`' pose
    ``P`` and ``ZO``."""
    for r in range(6):
        for c in range(J.shape[1]):
            J[r, c] = 0.0
    px, py, pz = P[3], P[7], P[11]
    for j in range(G.shape[0] - 1):
        c = int(G[j, 37])
        if G[j, 36] != 0.0:
            for r in range(3):
                J[r, c] += ZO[j, r]
        else:
            vx, vy, vz = px - ZO[j, 3], py - ZO[j, 4], pz - ZO[j, 5]
            J[0, c] += ZO[j, 1] * vz - ZO[j, 2] * vy
            J[1, c] += ZO[j, 2] * vx - ZO[j, 0] * vz
            J[2, c] += ZO[j, 0] * vy - ZO[j, 1] * vx
            for r in range(3):
                J[3 + r, c] += ZO[j, r]


@_jit
def forward(q, pre, rk, rk2, ra, axis, prism, index, offset, tail):
    """The end pose ``(4, 4)`` of the chain ``(pre, …, tail)`` at ``q (dof,)``."""
    T = np.empty((4, 4))
    Q = np.empty((1, q.shape[0]))
    Q[0, :] = q
    _store(_fk(Q, 0, _pack(pre, rk, rk2, ra, axis, prism, index, offset, tail)), T)
    return T


@_jit
def jacobian(q, pre, rk, rk2, ra, axis, prism, index, offset, tail):
    """``(T (4, 4), J (6, dof))``: the end pose and its geometric Jacobian at ``q (dof,)``
    (:meth:`~robkinet.kinematics.Chain.jacobian`'s convention)."""
    T = np.empty((4, 4))
    J = np.empty((6, q.shape[0]))
    ZO = np.empty((pre.shape[0], 6))
    Q = np.empty((1, q.shape[0]))
    Q[0, :] = q
    G = _pack(pre, rk, rk2, ra, axis, prism, index, offset, tail)
    P = _frames(Q, 0, G, ZO)
    _store(P, T)
    _jac_from(P, ZO, G, J)
    return T, J


# -- the network's bounded head (the arithmetic after atan2 and sin / tanh) ---------------------
#: Cephes' atan: ``atan(u) = u + u·z·P(z)/Q(z)``, ``z = u²``, for ``|u| <= 0.66`` (Q monic)
_AT_P = (-8.750608600031904122785e-1, -1.615753718733365076637e1, -7.500855792314704667340e1,
         -1.228866684490136173410e2, -6.485021904942025371773e1)
_AT_Q = (2.485846490142306297962e1, 1.650270098316988542046e2, 4.328810604912902668951e2,
         4.853903996359136964868e2, 1.945506571482613964425e2)
_AT_MOREBITS = 6.123233995736765886130e-17  # pi/4 - float(pi/4), twice


@_jit(inline=True)
def _atan2_lanes(Y, X, out, n):
    """``out[:n] = atan2(Y[:n], X[:n])`` (float64) within 4.5e-16 of libm's, in a loop without
    branches or calls, which the compiler runs in SIMD lanes (~6x libm's speed here): the
    ratio of the smaller to the larger magnitude reduced by ``(t - 1) / (t + 1)`` above 0.66,
    Cephes' rational atan, then the octant. Where a value is 0, infinite or NaN, libm's
    ``atan2`` instead (signed zeros and infinities as it defines them)."""
    p0, p1, p2, p3, p4 = _AT_P
    q0, q1, q2, q3, q4 = _AT_Q
    for k in range(n):
        y, x = Y[k], X[k]
        a = x if x >= 0.0 else -x
        b = y if y >= 0.0 else -y
        swap = b > a
        t = (a if swap else b) / (b if swap else a)
        big = t > 0.66
        u = (t - 1.0) / (t + 1.0) if big else t
        z = u * u
        r = u * (z * ((((p0 * z + p1) * z + p2) * z + p3) * z + p4)
                 / (((((z + q0) * z + q1) * z + q2) * z + q3) * z + q4)) + u
        r = QUARTER_PI + (r + 0.5 * _AT_MOREBITS) if big else r
        r = HALF_PI - r if swap else r
        r = math.pi - r if x < 0.0 else r
        out[k] = -r if y < 0.0 else r
    unusual = False  # (a separate pass: a store under a branch keeps the loop above in lanes)
    for k in range(n):
        unusual |= _atan2_unusual(Y[k], X[k])
    if unusual:
        for k in range(n):
            if _atan2_unusual(Y[k], X[k]):
                out[k] = math.atan2(Y[k], X[k])


@_jit(inline=True)
def _atan2_unusual(y, x):
    """Whether :func:`_atan2_lanes` leaves ``atan2(y, x)`` to libm: a zero, inf or NaN."""
    return not (abs(x) < math.inf and abs(y) < math.inf) or x == 0.0 or y == 0.0


@_jit
def atan2_lanes(Y, X):
    """:func:`_atan2_lanes` of two float64 arrays of one length (the tests' entry point)."""
    out = np.empty(Y.shape[0])
    _atan2_lanes(Y, X, out, Y.shape[0])
    return out


@_jit(inline=True)
def _np_max(a, b):
    """``np.maximum(a, b)``: NaN if either is, else ``b`` where they are equal (±0)."""
    return a if (a > b or a != a) else b


@_jit(inline=True)
def _np_min(a, b):
    """``np.minimum(a, b)``: NaN if either is, else ``b`` where they are equal (±0)."""
    return a if (a < b or a != a) else b


@_jit
def head_answers(at, u, shift, shift_mid, b_mid, b_half, order, h_lo, h_hi, through, mode, lo,
                 hi, out):
    """``out (heads, out_dim)`` = :class:`~robkinet.nn.BoundedHead`'s answers in ``out``'s dtype,
    clamped into ``lo``/``hi`` (``np.minimum(np.maximum(·))``, in that dtype), from the angles
    ``at (heads, na)`` (float64 ``atan2``, rounded to float32 here) and the bounded outputs ``u
    (heads, nb)`` (float32, ``sin`` / ``tanh`` already applied): float32 arithmetic element by
    element as :class:`~robkinet.nn.BoundedHead`'s — the angle plus ``shift_mid`` where ``shift``,
    ``b_mid + b_half · u``, put in output order (``out[:, j]`` = value ``order[j]``), clamped
    into ``h_lo``/``h_hi``; ``mode`` 0: the clamped value, 1: the straight-through ``q + (clamped
    − q)``, 2: the straight-through where ``through``, else the clamped value."""
    na = at.shape[1]
    for k in range(out.shape[0]):
        for j in range(out.shape[1]):
            i = order[j]
            if i < na:
                v = np.float32(at[k, i])
                if shift[i]:
                    v = v + shift_mid[i]
            else:
                v = b_mid[i - na] + b_half[i - na] * u[k, i - na]
            c = _np_min(_np_max(v, h_lo[j]), h_hi[j])
            if mode == 1 or (mode == 2 and through[j]):
                c = v + (c - v)
            out[k, j] = _np_min(_np_max(c, lo[j]), hi[j])  # c exactly, in lo's dtype


@_jit(nogil=True)
def heads_batch(raw, first, last, gather, n_ang, squash, shift, shift_mid, b_mid, b_half, order,
                h_lo, h_hi, through, mode, lo, hi, C):
    """``C[i] (heads, out_dim)`` for targets ``first … last - 1``: every head's answer from the
    network body's raw outputs ``raw (n, heads · raw_dim)`` (float32), as float64 values of
    ``lo``'s dtype (the answers'), inside ``lo``/``hi``. Per head: the raw columns
    ``gather`` (``[sin parts | cos parts | bounded]``, ``n_ang`` angles), ``atan2`` in float64 of
    the float32 values (:func:`_atan2_lanes`: every head's angles of a target at once),
    ``squash`` (0 none, 1 ``sin``, 2 ``tanh``) of the bounded ones in
    float32, then :func:`head_answers`. :class:`~robkinet.nn.BoundedHead` followed by
    ``Scenario.inside_limits`` (torch's float32 ``atan2`` and ``sin`` are within an ulp of
    these). Releases the GIL: threads may fill disjoint ranges."""
    h = C.shape[1]
    raw_dim = raw.shape[1] // h
    nb = gather.shape[0] - 2 * n_ang
    na = h * n_ang
    ys, xs, flat = np.empty(na), np.empty(na), np.empty(na)
    at = flat.reshape((h, n_ang))
    u = np.empty((h, nb), dtype=np.float32)
    for i in range(first, last):
        for k in range(h):
            o = k * raw_dim
            for a in range(n_ang):
                ys[k * n_ang + a] = np.float64(raw[i, o + gather[a]])
                xs[k * n_ang + a] = np.float64(raw[i, o + gather[n_ang + a]])
        _atan2_lanes(ys, xs, flat, na)
        for k in range(h):
            o = k * raw_dim
            for b in range(nb):
                x = raw[i, o + gather[2 * n_ang + b]]
                if squash == 1:
                    x = np.sin(x)
                elif squash == 2:
                    x = np.tanh(x)
                u[k, b] = x
        head_answers(at, u, shift, shift_mid, b_mid, b_half, order, h_lo, h_hi, through, mode, lo,
                     hi, C[i])


# -- one target: the features, the network and its head, then the answer (lean.Plan.sample) -----
#: the network body's activation after layer ``l`` (``acts[l]``)
ACT_NONE, ACT_SILU, ACT_RELU, ACT_TANH = 0, 1, 2, 3
#: the features (``fkind``): a pose's (the position centred and scaled, the rotation's x and z
#: columns), the planar arm's polar and xy encodings
FEAT_POSE, FEAT_POLAR, FEAT_XY = 0, 1, 2


@_jit(reassociate=True)
def _dense(W, b, x, y):
    """``y = W x + b`` in float32 (``W (o, i)``): a BLAS matrix-vector product's values to
    rounding (the sum's order is the vector units')."""
    for r in range(W.shape[0]):
        acc = np.float32(0.0)
        for c in range(W.shape[1]):
            acc += W[r, c] * x[c]
        y[r] = acc + b[r]


@_jit
def _features_one(a, fkind, feat, f32):
    """``Scenario.features_unchecked`` of the target ``a (4, 4)`` in its dtype, as float32:
    ``feat`` (in ``a``'s dtype) the pose features' centre and scale ``[c (3), s (3)]``, or the
    planar features' ``[far · reach, reach, 1, 0, 1e-9, 1e-12]``; the same operations, one by
    one, as the scenarios' torch features (:meth:`~robkinet.scenarios.Planar2.features_unchecked`
    among them; ``f32``: ``a`` is float32)."""
    if fkind == FEAT_POSE:
        x = np.empty(9, dtype=np.float32)
        for r in range(3):
            x[r] = np.float32((a[r, 3] - feat[r]) / feat[3 + r])
            x[3 + r] = np.float32(a[r, 0])
            x[6 + r] = np.float32(a[r, 2])
        return x
    far_reach, reach, one, zero = feat[0], feat[1], feat[2], feat[3]
    px, py = a[0, 3], a[1, 3]
    ax, ay = abs(px), abs(py)
    amax = ay if ay > ax else ax  # Python's max and min: the first unless the second wins
    pull = one
    if amax != 0:  # torch's ``far_reach / amax`` is ``reciprocal(amax) * far_reach``
        pull = one / amax * far_reach
        if one < pull:
            pull = one
    px, py = px * pull / reach, py * pull / reach
    if fkind == FEAT_XY:
        x = np.empty(2, dtype=np.float32)
        x[0], x[1] = np.float32(px), np.float32(py)
        return x
    if f32:  # torch's float32 norm: fma(y, y, x·x)
        r = np.sqrt(np.float32(np.float64(py) * np.float64(py) + np.float64(px * px)))
    else:
        r = np.sqrt(px * px + py * py)
    dd = feat[4] if feat[4] > r else r
    e = one - r
    edge = np.sqrt((zero if zero > e else e) + feat[5])
    x = np.empty(6, dtype=np.float32)
    x[0], x[1], x[2], x[3] = np.float32(px), np.float32(py), np.float32(px / dd), np.float32(py / dd)
    x[4], x[5] = np.float32(r), np.float32(edge)
    return x


@_jit
def _body_one(x, Ws, bs, acts):
    """The network body's raw outputs ``(1, heads · raw_dim)`` float32 for the features ``x``:
    per layer ``l``, :func:`_dense` with ``Ws[l]``, ``bs[l]`` (float32, the network's own
    parameters), then the activation ``acts[l]`` in float32 as torch's (SiLU ``x / (1 +
    exp(-x))``)."""
    for layer in range(len(Ws)):
        W = Ws[layer]
        act = acts[layer]
        y = np.empty(W.shape[0], dtype=np.float32)
        _dense(W, bs[layer], x, y)
        if act == ACT_SILU:
            for r in range(y.shape[0]):
                y[r] = y[r] / (np.float32(1.0) + np.exp(-y[r]))
        elif act == ACT_RELU:
            for r in range(y.shape[0]):
                y[r] = _np_max(y[r], np.float32(0.0))
        elif act == ACT_TANH:
            for r in range(y.shape[0]):
                y[r] = np.tanh(y[r])
        x = y
    return x.reshape((1, x.shape[0]))


@_jit
def propose_one(a, f32, fkind, feat, Ws, bs, acts, gather, n_ang, squash, shift, shift_mid, b_mid,
                b_half, order, h_lo, h_hi, through, mode, lo, hi, C):
    """``C (1, heads, out_dim)`` = every head's answer for the one target ``a (4, 4)`` (float64
    values of ``lo``'s dtype, inside ``lo``/``hi``): :func:`_features_one`, the body
    (:func:`_body_one`), then :func:`heads_batch`'s head."""
    raw = _body_one(_features_one(a, fkind, feat, f32), Ws, bs, acts)
    heads_batch(raw, 0, 1, gather, n_ang, squash, shift, shift_mid, b_mid, b_half, order, h_lo,
                h_hi, through, mode, lo, hi, C)


@_jit
def sample_one(a, f32, fkind, feat, Ws, bs, acts, gather, n_ang, squash, shift, shift_mid, b_mid,
               b_half, order, h_lo, h_hi, through, mode, heads, starts, refine, in_lo, in_hi, G,
               Ga, base_ur, arm_lo, arm_hi, dh, mount, lo, hi, region, ptol, rtol, w,
               branch_weight, c_lo, c_hi, turn, rotation, iterations, damping, lm_ptol, lm_rtol,
               max_step, restart_iterations, Q, ok, which, C, orders):
    """``sample(a, refine=refine)`` for one target ``a (4, 4)`` in one call: its heads
    (:func:`propose_one`, inside ``in_lo``/``in_hi``: the answers' dtype) into ``C (1, heads,
    d)`` and then :func:`answer_batch`'s answer over all its candidates (``G``, ``Ga``: the
    chains packed by :func:`pack_chain`) into ``Q (1, d)`` (the answers' dtype), ``ok (1,)``,
    ``which (1,)`` and the heads' ranking ``orders (1, heads)``."""
    d = in_lo.shape[0]
    propose_one(a, f32, fkind, feat, Ws, bs, acts, gather, n_ang, squash, shift, shift_mid, b_mid,
                b_half, order, h_lo, h_hi, through, mode, in_lo, in_hi, C)
    T = np.empty((1, 4, 4))
    for r in range(4):
        for c in range(4):
            T[0, r, c] = a[r, c]
    scratch = _answer_scratch(heads, d, starts.shape[0], base_ur, G.shape[0] - 1)
    Q64 = np.empty((1, d))
    _answer_target(C, T, starts, 0, 0, heads + starts.shape[0], base_ur, refine, f32, in_lo,
                   in_hi, G, Ga, arm_lo, arm_hi, dh, mount, lo, hi, region, ptol, rtol, w,
                   branch_weight, c_lo, c_hi, turn, rotation, iterations, damping, lm_ptol,
                   lm_rtol, max_step, restart_iterations, Q64, ok, which, orders, scratch)
    for j in range(d):  # (values of Q's dtype)
        Q[0, j] = Q64[0, j]


def pack_chain(chain) -> np.ndarray:
    """A chain's arrays (:func:`chain_arrays`) packed as the kernels pass them (made once)."""
    return _pack(*chain)


@_jit
def plainly_valid_poses(T):
    """Whether every pose of ``T (n, 4, 4)`` surely passes :func:`~robkinet.validation.check_poses`
    and the samplers' float32-range check, a hair stricter than they are (computed in float64):
    finite, every value below 3e38 in size, last row within 0.9e-6 of ``[0, 0, 0]`` and 1e-5 of
    1, rotation columns orthonormal within 0.99e-4. ``False`` says only "let torch decide"."""
    if T.shape[1] != 4 or T.shape[2] != 4:
        return False
    for i in range(T.shape[0]):
        big = 0.0
        for r in range(4):
            for c in range(4):
                v = abs(np.float64(T[i, r, c]))
                if not v <= 3e38:  # NaN too
                    return False
        if not (abs(np.float64(T[i, 3, 0])) <= 0.9e-6 and abs(np.float64(T[i, 3, 1])) <= 0.9e-6
                and abs(np.float64(T[i, 3, 2])) <= 0.9e-6
                and abs(np.float64(T[i, 3, 3]) - 1.0) <= 1.0e-5):
            return False
        for a in range(3):
            for b in range(a + 1):
                d = 0.0
                for r in range(3):
                    d += np.float64(T[i, r, a]) * np.float64(T[i, r, b])
                big = max(big, abs(d - 1.0) if a == b else abs(d))
        if big > 0.99e-4:
            return False
    return True


# -- pose errors and SO(3) ---------------------------------------------------------------------
@_jit
def _position_error(A, B):
    """The distance between the poses ``A`` and ``B`` (12 values each)."""
    dx, dy, dz = A[3] - B[3], A[7] - B[7], A[11] - B[11]
    return math.sqrt(dx * dx + dy * dy + dz * dz)


@_jit
def _angle(r00, r11, r22, w0, w1, w2):
    """:func:`~robkinet.kinematics.rotation_angle` from the trace terms and the skew part."""
    cos = 0.5 * (r00 + r11 + r22 - 1.0)
    return math.atan2(0.5 * math.sqrt(w0 * w0 + w1 * w1 + w2 * w2 + 1e-12 * 1e-12), cos)


@_jit
def _dot_cols(A, B, i, j):
    """``(A_Rᵀ B_R)[i, j]`` of the poses ``A`` and ``B`` (12 values each)."""
    return A[i] * B[j] + A[4 + i] * B[4 + j] + A[8 + i] * B[8 + j]


@_jit
def _rotation_error(A, B):
    """The geodesic angle of ``A_Rᵀ B_R`` (:func:`~robkinet.kinematics.pose_error`)."""
    return _angle(_dot_cols(A, B, 0, 0), _dot_cols(A, B, 1, 1), _dot_cols(A, B, 2, 2),
                  _dot_cols(A, B, 2, 1) - _dot_cols(A, B, 1, 2),
                  _dot_cols(A, B, 0, 2) - _dot_cols(A, B, 2, 0),
                  _dot_cols(A, B, 1, 0) - _dot_cols(A, B, 0, 1))


@_jit
def _log_so3(R):
    """:func:`~robkinet.kinematics.log_so3` of ``R`` (9 values, row by row): 3 values."""
    w0, w1, w2 = R[7] - R[5], R[2] - R[6], R[3] - R[1]
    theta = _angle(R[0], R[4], R[8], w0, w1, w2)
    if theta > HALF_PI:  # the axis from the symmetric part, its sign from w
        c = math.cos(theta)
        denom = 1.0 - c
        best, bd = 0, 0.0
        for i in range(3):
            d = (R[4 * i] - c) / denom
            if i == 0 or d > bd:
                best, bd = i, d
        sq = math.sqrt(max(bd, 1e-12))
        a0 = ((0.5 * (R[best] + R[3 * best]) - (c if best == 0 else 0.0)) / denom) / sq
        a1 = ((0.5 * (R[3 + best] + R[3 * best + 1]) - (c if best == 1 else 0.0)) / denom) / sq
        a2 = ((0.5 * (R[6 + best] + R[3 * best + 2]) - (c if best == 2 else 0.0)) / denom) / sq
        sign = -1.0 if a0 * w0 + a1 * w1 + a2 * w2 < 0 else 1.0
        return sign * a0 * theta, sign * a1 * theta, sign * a2 * theta
    f = 0.5 + theta * theta / 12 if theta < 1e-4 else theta / (2 * math.sin(theta))
    return f * w0, f * w1, f * w2


@_jit
def _jl_entry(K, coef, i, j):
    """Entry ``(i, j)`` of :func:`_left_jacobian_inv` from ``K = [x]×`` (9 values)."""
    kk = K[3 * i] * K[j] + K[3 * i + 1] * K[3 + j] + K[3 * i + 2] * K[6 + j]
    return ((1.0 if i == j else 0.0) - 0.5 * K[3 * i + j]) + coef * kk


@_jit
def _left_jacobian_inv(x, y, z):
    """:func:`~robkinet.kinematics.transforms.left_jacobian_inv_so3` at ``(x, y, z)``: 9
    values, row by row."""
    theta = math.sqrt(x * x + y * y + z * z)
    if theta < 1e-4:
        coef = 1 / 12 + theta * theta / 720
    else:
        coef = 1 / (theta * theta) - (1 + math.cos(theta)) / (2 * theta * math.sin(theta))
    K = (0.0, -z, y, z, 0.0, -x, -y, x, 0.0)  # [x]×
    return (_jl_entry(K, coef, 0, 0), _jl_entry(K, coef, 0, 1), _jl_entry(K, coef, 0, 2),
            _jl_entry(K, coef, 1, 0), _jl_entry(K, coef, 1, 1), _jl_entry(K, coef, 1, 2),
            _jl_entry(K, coef, 2, 0), _jl_entry(K, coef, 2, 1), _jl_entry(K, coef, 2, 2))


# -- a planar base's allowed region (Workstation) -----------------------------------------------
@_jit
def _footprint_distance(x, y, rg):
    """Signed distance of ``(x, y)`` from the rectangle ``rg[:4] = (cx, cy, hx, hy)``."""
    dx, dy = abs(x - rg[0]) - rg[2], abs(y - rg[1]) - rg[3]
    ox, oy = max(dx, 0.0) + 1e-12, max(dy, 0.0) + 1e-12
    return math.sqrt(ox * ox + oy * oy) + min(max(dx, dy), 0.0)


@_jit
def _centre_distance(x, y, rg):
    vx, vy = x - rg[0], y - rg[1]
    return math.sqrt(vx * vx + vy * vy)


@_jit
def _region_ok(x, y, rg):
    return _footprint_distance(x, y, rg) >= rg[4] and _centre_distance(x, y, rg) <= rg[5]


@_jit
def _region_violation(x, y, rg):
    """The loss's hinge (metres), each rule tightened by ``rg[6]``."""
    keep = max(rg[4] + rg[6] - _footprint_distance(x, y, rg), 0.0)
    return keep + max(_centre_distance(x, y, rg) - rg[5] + rg[6], 0.0)


@_jit
def _region_project(q, rg):
    """``q[1], q[2]`` moved the least distance that puts them ``rg[7]`` inside the region
    (:meth:`~robkinet.scenarios.Workstation.project_base`)."""
    cx, cy, slack = rg[0], rg[1], rg[7]
    x, y = q[1], q[2]
    dx, dy = abs(x - cx) - rg[2], abs(y - cy) - rg[3]
    need = rg[4] + slack - _footprint_distance(x, y, rg)
    if need > 0:
        sx = 1.0 if x >= cx else -1.0
        sy = 1.0 if y >= cy else -1.0
        if dx > 0 or dy > 0:  # outside the rectangle: along the clamped offset
            ox, oy = max(dx, 0.0), max(dy, 0.0)
            nrm = max(math.sqrt(ox * ox + oy * oy), 1e-300)
            ex, ey = ox / nrm, oy / nrm
        elif dx >= dy:  # inside: along the axis of the nearest side
            ex, ey = 1.0, 0.0
        else:
            ex, ey = 0.0, 1.0
        x, y = x + need * (sx * ex), y + need * (sy * ey)
    vx, vy = x - cx, y - cy
    r = math.sqrt(vx * vx + vy * vy)
    limit = rg[5] - slack
    if r > limit:
        x, y = cx + vx * (limit / r), cy + vy * (limit / r)
    q[1] = x
    q[2] = y


# -- the exact check -----------------------------------------------------------------------------
@_jit(inline=True)
def _limits(v, lo, hi):
    """``(inside, violation)`` of ``v`` against ``lo``, ``hi``."""
    inside, viol = True, 0.0
    for j in range(v.shape[0]):
        if not (v[j] >= lo[j] and v[j] <= hi[j]):
            inside = False
        viol += max(lo[j] - v[j], 0.0) + max(v[j] - hi[j], 0.0)
    return inside, viol


@_jit
def check_joints(Q, T, pre, rk, rk2, ra, axis, prism, index, offset, tail, lo, hi, region,
                 ptol, rtol, w):
    """The exact check of answers ``Q (k, dof)`` that are the robot's joints against one
    target ``T (4, 4)``: rows ``(ok, position error, rotation error, loss)``.

    ``ok``: inside ``lo``/``hi``, position within ``ptol``, rotation within ``rtol`` (``rtol``
    < 0: not required), the base inside ``region`` (``region`` empty: no such rule); loss:
    ``position + w[0]·rotation + w[1]·limit violation + w[2]·region violation``.
    """
    out = np.empty((Q.shape[0], 4))
    _check_joints(Q, T, _pack(pre, rk, rk2, ra, axis, prism, index, offset, tail), lo, hi,
                  region, ptol, rtol, w, out, False, _NO_POSE, np.empty(LANE_SCRATCH))
    return out


@_jit(inline=True)
def _check_joints(Q, T, G, lo, hi, region, ptol, rtol, w, out, known, P0, F):
    """:func:`check_joints` of the packed chain ``G`` into ``out`` (its first 4 columns); with
    ``known``, ``P0`` is the pose of ``Q[0]`` (the bits FK gives), not computed again; else
    the poses of several rows come from :func:`_fk_lanes` in ``F (LANE_SCRATCH,)``."""
    Tp = _pose(T)
    k = Q.shape[0]
    lanes = k > 1 and not known
    for i in range(k):
        if lanes:
            if i % LANES == 0:
                _fk_lanes(Q, i, min(LANES, k - i), G, F)
            P = _lane_pose(F, i % LANES)
        else:
            P = P0 if known and i == 0 else _fk(Q, i, G)
        pos, rot = _position_error(P, Tp), _rotation_error(P, Tp)
        inside, viol = True, 0.0
        for j in range(Q.shape[1]):  # _limits
            v = Q[i, j]
            if not (v >= lo[j] and v <= hi[j]):
                inside = False
            viol += max(lo[j] - v, 0.0) + max(v - hi[j], 0.0)
        ok = inside and pos <= ptol and (rtol < 0 or rot <= rtol)
        loss = pos + w[0] * rot + w[1] * viol
        if region.shape[0]:
            ok = ok and _region_ok(Q[i, 1], Q[i, 2], region)
            loss += w[2] * _region_violation(Q[i, 1], Q[i, 2], region)
        out[i, 0] = 1.0 if ok else 0.0
        out[i, 1] = pos
        out[i, 2] = rot
        out[i, 3] = loss


@_jit
def _dh_link(th, a, d, ca, sa, A):
    """``A`` = a standard DH link (:meth:`~robkinet.kinematics.DHChain.link_transforms`)."""
    st, ct = _sincos(th)
    A[0, 0], A[0, 1], A[0, 2], A[0, 3] = ct, -st * ca, st * sa, a * ct
    A[1, 0], A[1, 1], A[1, 2], A[1, 3] = st, ct * ca, -ct * sa, a * st
    A[2, 0], A[2, 1], A[2, 2], A[2, 3] = 0.0, sa, ca, d
    A[3, 0], A[3, 1], A[3, 2], A[3, 3] = 0.0, 0.0, 0.0, 1.0


@_jit
def _acos_clamped(x):
    return math.acos(min(max(x, -1.0), 1.0))


@_jit
def _wrap(a):
    return math.atan2(math.sin(a), math.cos(a))


@_jit
def _ur_ik(T, dh, Q, S):
    """``Q (8, 6)`` = the clamped closed-form branches of :mod:`~robkinet.kinematics.ur_ik`
    for ``T`` in the arm's base frame; ``dh (4, 6)``: a, d, cos α, sin α; scratch
    ``S[12:17]``."""
    a2, a3, d4, d6 = dh[0, 1], dh[0, 2], dh[1, 3], dh[1, 5]
    px, py = T[0, 3], T[1, 3]
    p5x, p5y = px - d6 * T[0, 2], py - d6 * T[1, 2]
    r = math.sqrt(p5x * p5x + p5y * p5y + 1e-12)
    psi = math.atan2(p5y, p5x)
    phi = _acos_clamped(d4 / r)
    A, Ai, M1, M2, T14 = S[12], S[13], S[14], S[15], S[16]
    b = 0
    for i1 in range(2):
        t1 = psi + (1.0 if i1 == 0 else -1.0) * phi + HALF_PI
        u0, u1 = math.sin(t1), -math.cos(t1)
        c5 = ((px * u0 + py * u1 + T[2, 3] * 0.0) - d4) / d6
        t5a = _acos_clamped(c5)
        u6x = T[0, 0] * u0 + T[1, 0] * u1 + T[2, 0] * 0.0  # u in the flange frame
        u6y = T[0, 1] * u0 + T[1, 1] * u1 + T[2, 1] * 0.0
        _dh_link(t1, dh[0, 0], dh[1, 0], dh[2, 0], dh[3, 0], A)
        _inverse(A, Ai)
        _mul(Ai, T, M1)
        for i5 in range(2):
            s5 = 1.0 if i5 == 0 else -1.0
            t5 = s5 * t5a
            s5v = math.sin(t5)
            sgn = s5 if s5v == 0 else (1.0 if s5v > 0 else -1.0)
            t6 = math.atan2(-u6y * sgn, u6x * sgn)
            _dh_link(t6, dh[0, 5], dh[1, 5], dh[2, 5], dh[3, 5], A)
            _inverse(A, Ai)
            _mul(M1, Ai, M2)
            _dh_link(t5, dh[0, 4], dh[1, 4], dh[2, 4], dh[3, 4], A)
            _inverse(A, Ai)
            _mul(M2, Ai, T14)
            x, y = T14[0, 3], T14[1, 3]
            t3a = _acos_clamped((x * x + y * y - a2 * a2 - a3 * a3) / (2 * a2 * a3))
            for i3 in range(2):
                t3 = (1.0 if i3 == 0 else -1.0) * t3a
                t2 = math.atan2(y, x) - math.atan2(a3 * math.sin(t3), a2 + a3 * math.cos(t3))
                t4 = math.atan2(T14[1, 0], T14[0, 0]) - t2 - t3
                Q[b, 0] = _wrap(t1)
                Q[b, 1] = _wrap(t2)
                Q[b, 2] = t3
                Q[b, 3] = _wrap(t4)
                Q[b, 4] = t5
                Q[b, 5] = _wrap(t6)
                b += 1


@_jit
def ur_ik_clamped(T, dh):
    """All 8 clamped IK branches ``(8, 6)`` of a UR-type arm for ``T (4, 4)`` in its base frame
    (:func:`~robkinet.kinematics.ur_ik.ur_ik_clamped`; branch ``4·i1 + 2·i5 + i3``);
    ``dh (4, 6)``: rows a, d, cos α, sin α."""
    Q = np.empty((8, 6))
    _ur_ik(T, dh, Q, np.empty((SCRATCH, 4, 4)))
    return Q


@_jit
def check_base_ur(B, T, pre, rk, rk2, ra, axis, prism, index, offset, tail, arm_lo, arm_hi, dh,
                  mount, lo, hi, region, ptol, rtol, w, branch_weight):
    """The exact check of mobile bases ``B (k, 3)`` = (ψ, x, y) whose UR arm (the chain
    ``pre … tail``, in its mount frame, mounted by ``mount``) is solved in closed form:
    rows ``(ok, position error, rotation error, loss, the chosen branch (6))``.

    The branch is the one of least ``position + branch_weight · rotation`` among those
    inside ``arm_lo``/``arm_hi`` (none: branch 0), as
    :meth:`~robkinet.scenarios.AmmrScenario.best_branch`; ``ok`` also needs the base inside
    ``lo``/``hi`` and ``region``; loss as :func:`check_joints`'s (``w[1]`` unused).
    """
    out = np.empty((B.shape[0], 4 + 6))
    _check_base_ur(B, T, _pack(pre, rk, rk2, ra, axis, prism, index, offset, tail), arm_lo,
                   arm_hi, dh, mount, lo, hi, region, ptol, rtol, w, branch_weight, out,
                   np.empty((SCRATCH, 4, 4)), np.empty((8, 6)))
    return out


@_jit
def _check_base_ur(B, T, Ga, arm_lo, arm_hi, dh, mount, lo, hi, region, ptol, rtol, w,
                   branch_weight, out, S, Q):
    """:func:`check_base_ur` of the packed arm chain ``Ga`` into ``out``, with the scratch 4 x
    4s ``S`` (:data:`SCRATCH`) and ``Q (8, 6)`` (the arm's branches)."""
    P, M, Mi, Tl = S[8], S[9], S[10], S[11]
    for i in range(B.shape[0]):
        psi, x, y = B[i, 0], B[i, 1], B[i, 2]
        c, s = math.cos(psi), math.sin(psi)
        P[0, 0], P[0, 1], P[0, 2], P[0, 3] = c, -s, 0.0, x
        P[1, 0], P[1, 1], P[1, 2], P[1, 3] = s, c, 0.0, y
        P[2, 0], P[2, 1], P[2, 2], P[2, 3] = 0.0, 0.0, 1.0, 0.0
        P[3, 0], P[3, 1], P[3, 2], P[3, 3] = 0.0, 0.0, 0.0, 1.0
        _mul(P, mount, M)
        _inverse(M, Mi)
        _mul(Mi, T, Tl)  # the target in the mount frame
        _ur_ik(Tl, dh, Q, S)
        Tlp = _pose(Tl)
        best, bcost, bpos, brot, bin_ = 0, np.inf, 0.0, 0.0, False
        for b in range(8):
            Pq = _fk(Q, b, Ga)
            pos, rot = _position_error(Pq, Tlp), _rotation_error(Pq, Tlp)
            inside, _ = _limits(Q[b], arm_lo, arm_hi)
            cost = pos + branch_weight * rot if inside else np.inf
            if b == 0 or cost < bcost:  # the first least (torch's argmin)
                best, bcost, bpos, brot, bin_ = b, cost, pos, rot, inside
        base_inside, _ = _limits(B[i], lo, hi)
        ok = base_inside and bin_ and bpos <= ptol and (rtol < 0 or brot <= rtol)
        loss = bpos + w[0] * brot
        if region.shape[0]:
            ok = ok and _region_ok(x, y, region)
            loss += w[2] * _region_violation(x, y, region)
        out[i, 0] = 1.0 if ok else 0.0
        out[i, 1] = bpos
        out[i, 2] = brot
        out[i, 3] = loss
        for j in range(6):
            out[i, 4 + j] = Q[best, j]


# -- Levenberg–Marquardt (refine._lm for one pair) ----------------------------------------------
@_jit(inline=True)
def _step(J, m, n, r, lam, blocked, A, V):
    """``V[2, :n]`` = ``−(JᵀJ + λI)⁻¹ Jᵀ r`` (``J[:m]``, the residual ``r``: 6 values) with the
    ``blocked`` columns of ``J`` zeroed, by Cholesky (``JᵀJ + λI`` is symmetric positive
    definite: ``λ >= 1e-9``); ``A (n, n)``: scratch (its lower triangle), the right-hand side
    ``V[3, :n]`` too. (The torch path solves by LU: the same step to rounding.)"""
    for i in range(n):  # the lower triangle of JᵀJ + λI and −Jᵀr, every column at first
        for j in range(i + 1):
            s = 0.0
            for k in range(m):
                s += J[k, i] * J[k, j]
            A[i, j] = s
        A[i, i] += lam
        s = 0.0
        for k in range(m):
            s += J[k, i] * r[k]
        V[3, i] = -s
    for i in range(n):  # a blocked column: its row and column of the system are λ's alone
        if blocked[i]:
            for j in range(i):
                A[i, j] = 0.0
            for j in range(i + 1, n):
                A[j, i] = 0.0
            A[i, i] = lam
            V[3, i] = 0.0
    for j in range(n):  # A = L Lᵀ: L below A's diagonal, 1 / L's diagonal on it
        d = A[j, j]
        for k in range(j):
            d -= A[j, k] * A[j, k]
        inv = 1.0 / math.sqrt(d)
        A[j, j] = inv
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s * inv
    for i in range(n):  # L y = b, y in V[3]
        s = V[3, i]
        for k in range(i):
            s -= A[i, k] * V[3, k]
        V[3, i] = s * A[i, i]
    for i in range(n - 1, -1, -1):  # Lᵀ x = y, x in V[2]
        s = V[3, i]
        for k in range(i + 1, n):
            s -= A[k, i] * V[2, k]
        V[2, i] = s * A[i, i]


@_jit
def _residual(P, Tt, rotation):
    """The pose residual of the pose ``P`` towards ``Tt`` (12 values each): the position error,
    then the rotation vector of ``Ttᵀ P`` (zeros without ``rotation``); 6 values."""
    r0, r1, r2 = P[3] - Tt[3], P[7] - Tt[7], P[11] - Tt[11]
    if not rotation:
        return r0, r1, r2, 0.0, 0.0, 0.0
    E = (Tt[0] * P[0] + Tt[4] * P[4] + Tt[8] * P[8], Tt[0] * P[1] + Tt[4] * P[5] + Tt[8] * P[9],
         Tt[0] * P[2] + Tt[4] * P[6] + Tt[8] * P[10],
         Tt[1] * P[0] + Tt[5] * P[4] + Tt[9] * P[8], Tt[1] * P[1] + Tt[5] * P[5] + Tt[9] * P[9],
         Tt[1] * P[2] + Tt[5] * P[6] + Tt[9] * P[10],
         Tt[2] * P[0] + Tt[6] * P[4] + Tt[10] * P[8], Tt[2] * P[1] + Tt[6] * P[5] + Tt[10] * P[9],
         Tt[2] * P[2] + Tt[6] * P[6] + Tt[10] * P[10])
    phi = _log_so3(E)
    return r0, r1, r2, phi[0], phi[1], phi[2]


@_jit(inline=True)
def _residual_jacobian(Jg, Tt, rotation, r, J):
    """``J = ∂r/∂q`` from the geometric Jacobian ``Jg`` (:func:`robkinet.refine.residual_jacobian`;
    ``Tt``: 12 values, ``r``: :func:`_residual`'s)."""
    n = Jg.shape[1]
    for c in range(n):
        for i in range(3):
            J[i, c] = Jg[i, c]
    if rotation:
        Jl = _left_jacobian_inv(r[3], r[4], r[5])
        for c in range(n):
            w0 = Tt[0] * Jg[3, c] + Tt[4] * Jg[4, c] + Tt[8] * Jg[5, c]
            w1 = Tt[1] * Jg[3, c] + Tt[5] * Jg[4, c] + Tt[9] * Jg[5, c]
            w2 = Tt[2] * Jg[3, c] + Tt[6] * Jg[4, c] + Tt[10] * Jg[5, c]
            J[3, c] = Jl[0] * w0 + Jl[1] * w1 + Jl[2] * w2
            J[4, c] = Jl[3] * w0 + Jl[4] * w1 + Jl[5] * w2
            J[5, c] = Jl[6] * w0 + Jl[7] * w1 + Jl[8] * w2


@_jit(inline=True)
def _project(q, lo, hi, turn, region):
    """Joints clamped into their limits (a full-turn joint wrapped into them instead), then the
    base moved into ``region`` (``refine._FullSpace.project``)."""
    for j in range(q.shape[0]):
        v = q[j]
        if turn[j] and (v < lo[j] or v > hi[j]):
            q[j] = lo[j] + (v - lo[j]) % TWO_PI
        else:
            q[j] = min(max(v, lo[j]), hi[j])
    if region.shape[0]:
        _region_project(q, region)


@_jit(inline=True)
def _copy_row(a, out):
    for j in range(a.shape[0]):
        out[j] = a[j]


@_jit(inline=True)
def _sq(r, m):
    s = 0.0
    for i in range(m):
        s += r[i] * r[i]
    return s


@_jit
def _workspace(n, m):
    """The LM's and the checks' workspace for ``n`` coordinates and a chain of ``m`` joints:
    ``(S, V, Jg, J, A, ZO, blocked, Q8, F)`` (see :func:`_lm`; ``Q8 (8, 6)``: a UR arm's
    branches; ``F``: :func:`_fk_lanes`'), made once per batch."""
    return (np.empty((SCRATCH, 4, 4)), np.empty((8, max(n, 6))), np.empty((6, n)),
            np.empty((6, n)), np.empty((n, n)), np.empty((m, 6)), np.zeros(n, dtype=np.bool_),
            np.empty((8, 6)), np.empty(LANE_SCRATCH))


@_jit
def lm(q0, Tt, pre, rk, rk2, ra, axis, prism, index, offset, tail, lo, hi, turn, region,
       rotation, iterations, damping, ptol, rtol, max_step):
    """:func:`robkinet.refine` 's Levenberg–Marquardt for one pair, in the robot's whole
    configuration space: from ``q0 (dof,)``, projected first, towards ``Tt (4, 4)``, at most
    ``iterations`` steps from damping ``damping``, none longer than ``max_step``; stops once
    within ``ptol`` (and ``rtol`` where ``rotation``). ``turn``: joints wrapped instead of
    clamped; ``region``: the base's rule (empty: none). Returns the refined ``q``."""
    n = q0.shape[0]
    ws = _workspace(n, pre.shape[0])
    V = ws[1]
    for j in range(n):
        V[0, j] = q0[j]
    _lm(n, Tt, _pack(pre, rk, rk2, ra, axis, prism, index, offset, tail), lo, hi, turn, region,
        rotation, iterations, damping, ptol, rtol, max_step, ws)
    return V[0, :n].copy()


@_jit
def _lm(n, Tt, G, lo, hi, turn, region, rotation, iterations, damping, ptol, rtol, max_step,
        ws):
    """:func:`lm` of the packed chain ``G`` in place on ``q = V[0, :n]``, in the workspace
    ``ws`` (:func:`_workspace`; rows 1-3 of its ``V``: the trial point, the step, the right-hand
    side); returns the end pose at the returned ``q`` (12 values, the bits FK gives).

    A trial point's pose comes with its joints' frames (:func:`_frames`, the bits of
    :func:`_fk`), so that an accepted step's Jacobian needs no second pass over the chain."""
    V, Jg, J, A, ZO, blocked = ws[1], ws[2], ws[3], ws[4], ws[5], ws[6]
    m = 6 if rotation else 3
    q, qn = V[0, :n], V[1, :n]
    _project(q, lo, hi, turn, region)
    for j in range(n):
        V[1, j] = V[0, j]
    Tp = _pose(Tt)
    lam = damping
    P, r = _NO_POSE, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    it = 0
    # one pass per point: the start (it = 0), then each step's trial point (it = 1, 2, …); every
    # helper appears once (numba inlines each appearance: compile time)
    while True:
        Pn = _frames(V, 1, G, ZO)
        rn = _residual(Pn, Tp, rotation)
        accepted = it == 0 or _sq(rn, m) < _sq(r, m)
        if accepted:
            if it > 0:
                lam = max(lam / 10, 1e-9)
                for j in range(n):
                    V[0, j] = V[1, j]
            r = rn
            P = Pn
        else:
            lam = min(lam * 10, 1e6)
        if it == iterations or (
                math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]) <= ptol
                and (not rotation or math.sqrt(r[3] * r[3] + r[4] * r[4] + r[5] * r[5]) <= rtol)):
            break
        if accepted:  # a new point's Jacobian (none for the last point, nor one within tolerance)
            _jac_from(P, ZO, G, Jg)
            _residual_jacobian(Jg, Tp, rotation, r, J)
        for j in range(n):
            blocked[j] = False
        for attempt in range(2):
            _step(J, m, n, r, lam, blocked, A, V)
            if attempt == 1:
                for j in range(n):
                    if blocked[j]:
                        V[2, j] = 0.0
                break
            # a joint on a limit that the step pushes further out is frozen and the step
            # re-solved without it
            anyb = False
            for j in range(n):
                if not turn[j] and ((V[0, j] <= lo[j] + 1e-9 and V[2, j] < 0)
                                    or (V[0, j] >= hi[j] - 1e-9 and V[2, j] > 0)):
                    blocked[j] = True
                    anyb = True
            if not anyb:
                break
        s = 0.0  # a step longer than max_step is shortened to it (refine._capped)
        for j in range(n):
            s += V[2, j] * V[2, j]
        s = math.sqrt(s)
        if s > max_step:
            f = max_step / s
            for j in range(n):
                V[2, j] = V[2, j] * f
        for j in range(n):  # the trial point, projected (_project, written out here)
            v = V[0, j] + V[2, j]
            if turn[j] and (v < lo[j] or v > hi[j]):
                v = lo[j] + (v - lo[j]) % TWO_PI
            else:
                v = min(max(v, lo[j]), hi[j])
            V[1, j] = v
        if region.shape[0]:
            _region_project(qn, region)
        it += 1
    return P


# -- a whole batch: rank, refine, other heads, restarts (Sampler.sample for many targets) ---------
@_jit
def _scores_order(res, order, score):
    """``order`` = the heads ranked as :meth:`~robkinet.methods.Sampler.rank` ranks them: score
    = the loss (NaN last, ±inf as ±max), plus 1e6 where the check fails; stable ascending
    (``score (>= heads,)``: scratch)."""
    h = order.shape[0]
    big = np.finfo(np.float64).max
    for j in range(h):
        v = res[j, 3]
        if v != v:
            v = np.inf
        elif v > big:
            v = big
        elif v < -big:
            v = -big
        score[j] = v if res[j, 0] != 0 else v + 1e6
        order[j] = j
    for j in range(1, h):  # insertion sort: stable, h is small
        o = order[j]
        k = j - 1
        while k >= 0 and score[order[k]] > score[o]:
            order[k + 1] = order[k]
            k -= 1
        order[k + 1] = o


@_jit
def _check_rows(base_ur, Q, T, G, Ga, arm_lo, arm_hi, dh, mount, lo, hi, region, ptol, rtol, w,
                branch_weight, out, ws, known, P0):
    """:func:`check_joints` of the packed chain ``G`` or, for a base answered by the arm's
    closed form, :func:`check_base_ur` of the packed arm ``Ga`` (its rows then carry the chosen
    branch), into ``out (>= k, 4 or 10)``, in the workspace ``ws`` (:func:`_workspace`); with
    ``known`` (joints only), ``P0`` is the pose of ``Q[0]``."""
    if base_ur:
        _check_base_ur(Q, T, Ga, arm_lo, arm_hi, dh, mount, lo, hi, region, ptol, rtol, w,
                       branch_weight, out, ws[0], ws[7])
    else:
        _check_joints(Q, T, G, lo, hi, region, ptol, rtol, w, out, known, P0, ws[8])


@_jit
def _refined(c, res_row, T, base_ur, f32, in_lo, in_hi, G, Ga, arm_lo, arm_hi, dh, mount, lo,
             hi, region, ptol, rtol, w, branch_weight, c_lo, c_hi, turn, rotation, iterations,
             damping, lm_ptol, lm_rtol, max_step, out, res1, ws):
    """``out (1, d)`` = the refinement of answer ``c`` (its check row ``res_row``: the arm
    branch of a base) in the answers' dtype (``f32``: float32 values) inside
    ``in_lo``/``in_hi``; returns whether it passes the check (``refine_answers`` for one
    answer); ``res1 (1, columns)``: the re-check's row; ``ws``: :func:`_workspace`."""
    d = c.shape[0]
    n = d + 6 if base_ur else d
    V = ws[1]
    for j in range(d):
        V[0, j] = c[j]
    if base_ur:
        for j in range(6):
            V[0, d + j] = res_row[4 + j]
    P = _lm(n, T, G, c_lo, c_hi, turn, region, rotation, iterations, damping, lm_ptol, lm_rtol,
            max_step, ws)
    same = not base_ur
    for j in range(d):
        qj = V[0, j]
        v = np.float64(np.float32(qj)) if f32 else qj
        v = min(max(v, in_lo[j]), in_hi[j])
        out[0, j] = v
        same = same and v == qj and (v != 0 or math.copysign(1.0, v) == math.copysign(1.0, qj))
    # where the answer is the LM's last point, bit for bit, its pose is known (FK's bits)
    _check_rows(base_ur, out, T, G, Ga, arm_lo, arm_hi, dh, mount, lo, hi, region, ptol, rtol, w,
                branch_weight, res1, ws, same, P)
    return res1[0, 0] != 0


@_jit(nogil=True)
def answer_batch(C, T, starts, first, last, span, refine, f32, in_lo, in_hi, G, Ga, base_ur,
                 arm_lo, arm_hi, dh, mount, lo, hi, region, ptol, rtol, w, branch_weight, c_lo,
                 c_hi, turn, rotation, iterations, damping, lm_ptol, lm_rtol, max_step,
                 restart_iterations, Q, ok, which, orders):
    """``Sampler.sample(targets, refine=refine)`` for targets ``first … last - 1`` of a batch,
    each on its own: ``C (n, heads, d)`` every head's answer (float64 values of the answers'
    dtype, inside ``in_lo``/``in_hi``), ``T (n, 4, 4)`` the targets.

    A target's candidates, in order: ``k < heads`` its heads ranked best first (with
    ``refine``: refined, the best one kept as proposed where it passes and its refinement does
    not; without: only ``k = 0``, the best head as proposed), then ``k = heads + r`` the
    ``starts (r, d)`` refined with ``restart_iterations`` steps. The first candidate of
    ``span[i, 0] <= k < span[i, 1]`` that passes the check is kept: ``Q[i]``, ``ok[i]`` and
    ``which[i] = k``; where none passes, ``which[i] = -1`` and ``Q[i]`` is the best head's
    refinement (with ``refine`` and ``span[i, 0] == 0``) or the best head as proposed. (A
    caller resumes a target after candidate ``k`` with ``span[i, 0] = k + 1``.) ``G``, ``Ga``:
    the chain and the mounted arm's chain packed (:func:`pack_chain`). ``orders (n, heads)``:
    each target's heads in rank order; a resumed target (``span[i, 0] > 0``) of joints whose
    row holds its ranking from an earlier call (``orders[i, 0] >= 0``) is not checked and
    ranked again, every other target's ranking is written there. Releases the GIL: threads may
    run disjoint ranges; every scratch array is made once per call."""
    scratch = _answer_scratch(C.shape[1], C.shape[2], starts.shape[0], base_ur, G.shape[0] - 1)
    for i in range(first, last):
        _answer_target(C, T, starts, i, span[i, 0], span[i, 1], base_ur, refine, f32, in_lo,
                       in_hi, G, Ga, arm_lo, arm_hi, dh, mount, lo, hi, region, ptol, rtol, w,
                       branch_weight, c_lo, c_hi, turn, rotation, iterations, damping, lm_ptol,
                       lm_rtol, max_step, restart_iterations, Q, ok, which, orders, scratch)


@_jit
def _answer_scratch(h, d, n_starts, base_ur, m):
    """:func:`_answer_target`'s scratch arrays for ``h`` heads of ``d`` outputs, ``n_starts``
    restarts and a chain of ``m`` joints: ``(order, score, ref, res, rs, res1, ws)``."""
    cols = 4 + 6 if base_ur else 4
    return (np.empty(h, dtype=np.int64), np.empty(h), np.empty((1, d)), np.empty((h, cols)),
            np.empty((n_starts, cols)), np.empty((1, cols)), _workspace(d + 6 if base_ur else d, m))


@_jit
def _answer_target(C, T, starts, i, begin, end, base_ur, refine, f32, in_lo, in_hi, G, Ga,
                   arm_lo, arm_hi, dh, mount, lo, hi, region, ptol, rtol, w, branch_weight, c_lo,
                   c_hi, turn, rotation, iterations, damping, lm_ptol, lm_rtol, max_step,
                   restart_iterations, Q, ok, which, orders, scratch):
    """Target ``i`` of :func:`answer_batch` (candidates ``begin <= k < end``), with the packed
    chains ``G``, ``Ga`` and :func:`_answer_scratch`'s arrays."""
    order, score, ref, res, rs, res1, ws = scratch
    h = C.shape[1]
    n_cand = h + starts.shape[0] if refine else 1
    Tt = T[i]
    end = min(end, n_cand)
    if begin > 0 and not base_ur and orders[i, 0] >= 0:  # ranked before (res is not read)
        for j in range(h):
            order[j] = orders[i, j]
    else:
        _check_rows(base_ur, C[i], Tt, G, Ga, arm_lo, arm_hi, dh, mount, lo, hi, region, ptol,
                    rtol, w, branch_weight, res, ws, False, _NO_POSE)
        _scores_order(res, order, score)
        for j in range(h):
            orders[i, j] = order[j]
    b = order[0]
    passed = False
    _copy_row(C[i, b], Q[i])
    which[i] = -1
    k = begin
    while k < min(end, h) and not passed:
        j = order[k]
        if not refine:  # k == 0: the best head as proposed
            passed = res[b, 0] != 0
        elif _refined(C[i, j], res[j], Tt, base_ur, f32, in_lo, in_hi, G, Ga, arm_lo, arm_hi,
                      dh, mount, lo, hi, region, ptol, rtol, w, branch_weight, c_lo, c_hi,
                      turn, rotation, iterations, damping, lm_ptol, lm_rtol, max_step, ref,
                      res1, ws):
            _copy_row(ref[0], Q[i])  # the refinement replaces the proposal (an original
            passed = True  # that passed is kept only where its refinement fails)
        elif k == 0:
            passed = res[b, 0] != 0
            if not passed:
                _copy_row(ref[0], Q[i])
        if passed:
            which[i] = k
        k += 1
    if not passed and end > h:
        if base_ur:  # the starts' arm branches (a joints' start needs no check row)
            _check_rows(base_ur, starts, Tt, G, Ga, arm_lo, arm_hi, dh, mount, lo, hi,
                        region, ptol, rtol, w, branch_weight, rs, ws, False, _NO_POSE)
        for r in range(max(k, h) - h, end - h):
            if _refined(starts[r], rs[r], Tt, base_ur, f32, in_lo, in_hi, G, Ga, arm_lo,
                        arm_hi, dh, mount, lo, hi, region, ptol, rtol, w, branch_weight, c_lo,
                        c_hi, turn, rotation, restart_iterations, damping, lm_ptol, lm_rtol,
                        max_step, ref, res1, ws):
                _copy_row(ref[0], Q[i])
                passed = True
                which[i] = h + r
                break
    ok[i] = passed


@_jit(nogil=True)
def rank_batch(C, T, base_ur, chain, arm, arm_lo, arm_hi, dh, mount, lo, hi, region, ptol, rtol,
               w, branch_weight, order, ok):
    """:meth:`~robkinet.methods.Sampler.rank` of answers ``C (n, k, d)`` for ``T (n, 4, 4)``:
    writes ``order (n, k)`` (best first) and ``ok (n, k)`` in that order."""
    k = C.shape[1]
    res = np.empty((k, 4 + 6 if base_ur else 4))
    score = np.empty(k)
    G = _pack(chain[0], chain[1], chain[2], chain[3], chain[4], chain[5], chain[6], chain[7],
              chain[8])
    Ga = _pack(arm[0], arm[1], arm[2], arm[3], arm[4], arm[5], arm[6], arm[7], arm[8])
    ws = _workspace(C.shape[2] + 6 if base_ur else C.shape[2], chain[0].shape[0])
    for i in range(C.shape[0]):
        _check_rows(base_ur, C[i], T[i], G, Ga, arm_lo, arm_hi, dh, mount, lo, hi, region, ptol,
                    rtol, w, branch_weight, res, ws, False, _NO_POSE)
        _scores_order(res, order[i], score)
        for j in range(k):
            ok[i, j] = res[order[i, j], 0] != 0
