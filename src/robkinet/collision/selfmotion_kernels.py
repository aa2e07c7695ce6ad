"""The compiled twin of :func:`robkinet.collision.selfmotion.walk` (numba; imported only by
:func:`~robkinet.collision.selfmotion.walk_compiled`).

The same arithmetic as the torch reference, target by target, in float64: the chain's frames in
the sphere model's product form (:meth:`~robkinet.collision.SphereModel.centres`), the geometric
Jacobian of :meth:`~robkinet.kinematics.UrdfChain.jacobian`, the null vector from signed 6 x 6
minors, the minimum-norm corrections, and the sphere model's signed distances (self pairs, then
every sphere against every obstacle: box, sphere, capsule, cylinder), so the two agree to
rounding. Compiled on first use and cached on disk (numba's ``cache=True``).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["walk_batch", "min_distance", "verdict"]

_OPTIONS = {"cache": True, "error_model": "numpy"}


@numba.njit(**_OPTIONS)
def _frames(q, off, axes, rev, R, t):
    """``R (d + 1, 3, 3)``, ``t (d + 1, 3)``: the base, then the frame after each joint."""
    d = q.shape[0]
    for a in range(3):
        t[0, a] = 0.0
        for b in range(3):
            R[0, a, b] = 1.0 if a == b else 0.0
    Rm = np.empty((3, 3))
    E = np.empty((3, 3))
    for i in range(d):
        x, y, z = axes[i, 0], axes[i, 1], axes[i, 2]
        ang = q[i] * rev[i]
        s, c = math.sin(ang), 1.0 - math.cos(ang)
        # eye + sin K + (1 - cos) K K, K = [axis]x
        E[0, 0] = 1.0 + c * (-z * z - y * y)
        E[0, 1] = -s * z + c * (x * y)
        E[0, 2] = s * y + c * (x * z)
        E[1, 0] = s * z + c * (x * y)
        E[1, 1] = 1.0 + c * (-z * z - x * x)
        E[1, 2] = -s * x + c * (y * z)
        E[2, 0] = -s * y + c * (x * z)
        E[2, 1] = s * x + c * (y * z)
        E[2, 2] = 1.0 + c * (-y * y - x * x)
        for a in range(3):
            for b in range(3):
                Rm[a, b] = off[i, a, 0] * E[0, b] + off[i, a, 1] * E[1, b] + off[i, a, 2] * E[2, b]
        slide = q[i] * (1.0 - rev[i])
        m0 = off[i, 0, 3] + slide * (off[i, 0, 0] * x + off[i, 0, 1] * y + off[i, 0, 2] * z)
        m1 = off[i, 1, 3] + slide * (off[i, 1, 0] * x + off[i, 1, 1] * y + off[i, 1, 2] * z)
        m2 = off[i, 2, 3] + slide * (off[i, 2, 0] * x + off[i, 2, 1] * y + off[i, 2, 2] * z)
        for a in range(3):
            t[i + 1, a] = t[i, a] + (R[i, a, 0] * m0 + R[i, a, 1] * m1 + R[i, a, 2] * m2)
        for a in range(3):
            for b in range(3):
                R[i + 1, a, b] = R[i, a, 0] * Rm[0, b] + R[i, a, 1] * Rm[1, b] + R[i, a, 2] * Rm[2, b]


@numba.njit(**_OPTIONS)
def _jacobian(q, off, axes, rev, tail, R, t, P, J):
    """The end pose ``P (4, 4)`` and the geometric Jacobian ``J (6, d)`` at ``q``."""
    d = q.shape[0]
    _frames(q, off, axes, rev, R, t)
    for a in range(3):
        for b in range(3):
            P[a, b] = R[d, a, 0] * tail[0, b] + R[d, a, 1] * tail[1, b] + R[d, a, 2] * tail[2, b]
        P[a, 3] = R[d, a, 0] * tail[0, 3] + R[d, a, 1] * tail[1, 3] + R[d, a, 2] * tail[2, 3] + t[d, a]
    for i in range(d):
        z0 = R[i + 1, 0, 0] * axes[i, 0] + R[i + 1, 0, 1] * axes[i, 1] + R[i + 1, 0, 2] * axes[i, 2]
        z1 = R[i + 1, 1, 0] * axes[i, 0] + R[i + 1, 1, 1] * axes[i, 1] + R[i + 1, 1, 2] * axes[i, 2]
        z2 = R[i + 1, 2, 0] * axes[i, 0] + R[i + 1, 2, 1] * axes[i, 1] + R[i + 1, 2, 2] * axes[i, 2]
        r0, r1, r2 = P[0, 3] - t[i + 1, 0], P[1, 3] - t[i + 1, 1], P[2, 3] - t[i + 1, 2]
        v = rev[i]
        J[0, i] = v * (z1 * r2 - z2 * r1) + (1.0 - v) * z0
        J[1, i] = v * (z2 * r0 - z0 * r2) + (1.0 - v) * z1
        J[2, i] = v * (z0 * r1 - z1 * r0) + (1.0 - v) * z2
        J[3, i], J[4, i], J[5, i] = v * z0, v * z1, v * z2


@numba.njit(**_OPTIONS)
def _lu(A, piv):
    """``A (k, k)`` in place into its LU factors with partial pivoting (row swaps in ``piv``);
    returns the determinant. Small and LAPACK-free: a call into LAPACK costs more than the
    arithmetic of a 6 x 6."""
    k = A.shape[0]
    det = 1.0
    for c in range(k):
        p = c
        for r in range(c + 1, k):
            if abs(A[r, c]) > abs(A[p, c]):
                p = r
        piv[c] = p
        if p != c:
            det = -det
            for j in range(k):
                A[c, j], A[p, j] = A[p, j], A[c, j]
        det *= A[c, c]
        if A[c, c] != 0.0:
            for r in range(c + 1, k):
                f = A[r, c] / A[c, c]
                A[r, c] = f
                for j in range(c + 1, k):
                    A[r, j] -= f * A[c, j]
    return det


@numba.njit(**_OPTIONS)
def _solve(A, piv, b):
    """``b`` in place: the solution of ``A x = b`` from :func:`_lu`'s factors."""
    k = A.shape[0]
    for c in range(k):
        p = piv[c]
        if p != c:
            b[c], b[p] = b[p], b[c]
    for r in range(k):
        for j in range(r):
            b[r] -= A[r, j] * b[j]
    for r in range(k - 1, -1, -1):
        for j in range(r + 1, k):
            b[r] -= A[r, j] * b[j]
        b[r] /= A[r, r]


@numba.njit(**_OPTIONS)
def _null(J, M, n, piv):
    """``n (7,)``: the unit null vector of ``J (6, 7)`` from its signed minors, ``n_i = (-1)^i
    det J_{-i}`` normalised (``M``: 6 x 6 scratch). By Cramer's rule that is ``det(J_{-6}) (-x,
    1)`` with ``J_{-6} x = J[:, 6]``: one LU and one solve (~0.4 µs) instead of seven
    determinants (~1.9 µs); where ``J_{-6}`` is singular or nearly (``|x| > 1e6``), the seven."""
    for r in range(6):
        for c in range(6):
            M[r, c] = J[r, c]
    det = _lu(M, piv)
    if det != 0.0:
        for r in range(6):
            n[r] = J[r, 6]
        _solve(M, piv, n[:6])
        norm = 1.0
        for r in range(6):
            norm += n[r] * n[r]
        norm = math.sqrt(norm)
        if norm < 1e6:
            s = 1.0 if det > 0.0 else -1.0
            for r in range(6):
                n[r] = -s * n[r] / norm
            n[6] = s / norm
            return
    _null_minors(J, M, n, piv)


@numba.njit(**_OPTIONS)
def _null_minors(J, M, n, piv):
    """:func:`_null` from the seven signed 6 x 6 minors."""
    norm = 0.0
    for i in range(7):
        for r in range(6):
            c = 0
            for k in range(7):
                if k != i:
                    M[r, c] = J[r, k]
                    c += 1
        v = _lu(M, piv)
        n[i] = -v if i % 2 else v
        norm += n[i] * n[i]
    norm = max(math.sqrt(norm), 1e-300)
    for i in range(7):
        n[i] /= norm


@numba.njit(inline="always", **_OPTIONS)
def _norm3(x, y, z):
    return math.sqrt(max(x * x + y * y + z * z, 1e-30))


@numba.njit(inline="always", **_OPTIONS)
def _sdf(kind, x, y, z, s0, s1, s2):
    """The obstacle's signed distance at ``(x, y, z)`` in its frame (sizes as
    :meth:`~robkinet.collision.SphereModel.kernel_arrays` gives them)."""
    if kind == 0:  # box
        dx, dy, dz = abs(x) - s0, abs(y) - s1, abs(z) - s2
        return _norm3(max(dx, 0.0), max(dy, 0.0), max(dz, 0.0)) + min(max(max(dx, dy), dz), 0.0)
    if kind == 1:  # sphere
        return _norm3(x, y, z) - s0
    if kind == 2:  # capsule
        dz = z - max(min(z, s1), -s1)
        return _norm3(x, y, dz) - s0
    a = math.sqrt(max(x * x + y * y, 1e-30)) - s0  # cylinder
    b = abs(z) - s1
    return math.sqrt(max(max(a, 0.0) ** 2 + max(b, 0.0) ** 2, 1e-30)) + min(max(a, b), 0.0)


@numba.njit(**_OPTIONS)
def _min_distance(R, t, frame, centre, radius, pi, pj, kind, oR, ot, osize, first, lframe,
                  lcentre, lradius, lpair, lpfirst, C, B, bound, stop=False):
    """The sphere model's smallest signed distance for the frames ``R``, ``t`` (``C (S, 3)``,
    ``B (L, 3)``: scratch, the sphere centres and the links' bounding-sphere centres), or
    ``bound`` where no pair is closer than ``bound`` (``inf``: always the distance); with
    ``stop``, the first distance found below ``bound`` (only whether there is one is wanted).

    A pair's distance is computed only where a lower bound of it is below the smallest so far,
    so the minimum is the same as over every pair: a link against an obstacle is skipped where
    its bounding sphere's is no closer (signed distances are 1-Lipschitz, and the bounding
    sphere holds the link's spheres), a sphere against a box where its largest axis gap
    ``max(|x| - half) - r`` is no closer, a link pair where its bounding spheres are no closer,
    and a sphere pair where its centres are no closer."""
    S = centre.shape[0]
    for s in range(S):
        f = frame[s]
        for a in range(3):
            C[s, a] = (R[f, a, 0] * centre[s, 0] + R[f, a, 1] * centre[s, 1]
                       + R[f, a, 2] * centre[s, 2] + t[f, a])
    for li in range(lframe.shape[0]):
        f = lframe[li]
        for a in range(3):
            B[li, a] = (R[f, a, 0] * lcentre[li, 0] + R[f, a, 1] * lcentre[li, 1]
                       + R[f, a, 2] * lcentre[li, 2] + t[f, a])
    best = bound
    for o in range(kind.shape[0]):
        ko, s0, s1, s2 = kind[o], osize[o, 0], osize[o, 1], osize[o, 2]
        r00, r01, r02 = oR[o, 0, 0], oR[o, 0, 1], oR[o, 0, 2]
        r10, r11, r12 = oR[o, 1, 0], oR[o, 1, 1], oR[o, 1, 2]
        r20, r21, r22 = oR[o, 2, 0], oR[o, 2, 1], oR[o, 2, 2]
        t0, t1, t2 = ot[o, 0], ot[o, 1], ot[o, 2]
        for li in range(lframe.shape[0]):
            u0, u1, u2 = B[li, 0] - t0, B[li, 1] - t1, B[li, 2] - t2
            x = u0 * r00 + u1 * r10 + u2 * r20
            y = u0 * r01 + u1 * r11 + u2 * r21
            z = u0 * r02 + u1 * r12 + u2 * r22
            if _sdf(ko, x, y, z, s0, s1, s2) - lradius[li] >= best:
                continue
            for s in range(first[li], first[li + 1]):
                u0, u1, u2 = C[s, 0] - t0, C[s, 1] - t1, C[s, 2] - t2
                x = u0 * r00 + u1 * r10 + u2 * r20
                y = u0 * r01 + u1 * r11 + u2 * r21
                z = u0 * r02 + u1 * r12 + u2 * r22
                if ko == 0 and max(max(abs(x) - s0, abs(y) - s1), abs(z) - s2) - radius[s] >= best:
                    continue
                best = min(best, _sdf(ko, x, y, z, s0, s1, s2) - radius[s])
                if stop and best < bound:
                    return best
    for lp in range(lpair.shape[0]):
        la, lb = lpair[lp, 0], lpair[lp, 1]
        if _norm3(B[la, 0] - B[lb, 0], B[la, 1] - B[lb, 1], B[la, 2] - B[lb, 2]) - lradius[la] \
                - lradius[lb] >= best:
            continue
        for p in range(lpfirst[lp], lpfirst[lp + 1]):
            i, j = pi[p], pj[p]
            lim = best + radius[i] + radius[j]
            if lim <= 0.0:
                continue
            x, y, z = C[i, 0] - C[j, 0], C[i, 1] - C[j, 1], C[i, 2] - C[j, 2]
            if x * x + y * y + z * z >= lim * lim:
                continue
            best = min(best, _norm3(x, y, z) - radius[i] - radius[j])
            if stop and best < bound:
                return best
    return best


@numba.njit(**_OPTIONS)
def _workspace(d, spheres, links):
    """Scratch of the sphere model's distances: the frames ``R (d + 1, 3, 3)``, ``t (d + 1,
    3)``, the sphere centres ``C (spheres, 3)`` and the links' bounding-sphere centres ``B
    (links, 3)``."""
    return (np.empty((d + 1, 3, 3)), np.empty((d + 1, 3)), np.empty((spheres, 3)),
            np.empty((links, 3)))


@numba.njit(**_OPTIONS)
def min_distance(Q, off, axes, rev, frame, centre, radius, pi, pj, kind, oR, ot, osize, first,
                 lframe, lcentre, lradius, lpair, lpfirst, out):
    """``out (n,)``: the sphere model's smallest signed distance at each row of ``Q (n, d)``
    (the arrays of :func:`robkinet.collision.selfmotion.kernel_arrays`, less the tail and the
    limits)."""
    R, t, C, B = _workspace(Q.shape[1], centre.shape[0], lframe.shape[0])
    for r in range(Q.shape[0]):
        _frames(Q[r], off, axes, rev, R, t)
        out[r] = _min_distance(R, t, frame, centre, radius, pi, pj, kind, oR, ot, osize, first,
                               lframe, lcentre, lradius, lpair, lpfirst, C, B, np.inf)


@numba.njit(inline="always", **_OPTIONS)
def _in_obstacle(oR, ot, o, p0, p1, p2):
    """The point ``(p0, p1, p2)`` in obstacle ``o``'s frame."""
    u0, u1, u2 = p0 - ot[o, 0], p1 - ot[o, 1], p2 - ot[o, 2]
    return (u0 * oR[o, 0, 0] + u1 * oR[o, 1, 0] + u2 * oR[o, 2, 0],
            u0 * oR[o, 0, 1] + u1 * oR[o, 1, 1] + u2 * oR[o, 2, 1],
            u0 * oR[o, 0, 2] + u1 * oR[o, 1, 2] + u2 * oR[o, 2, 2])


@numba.njit(**_OPTIONS)
def _inner_overlaps(C, B, kind, oR, ot, osize, first, lradius, inner, depth):
    """Whether a sphere's inner ball (centres ``C``, the links' bounding centres ``B``: the
    row's, from :func:`_min_distance`) overlaps an obstacle by more than ``depth`` (a link
    whose bounding sphere is clear of it is skipped: its balls are too)."""
    for o in range(kind.shape[0]):
        ko, s0, s1, s2 = kind[o], osize[o, 0], osize[o, 1], osize[o, 2]
        for li in range(B.shape[0]):
            x, y, z = _in_obstacle(oR, ot, o, B[li, 0], B[li, 1], B[li, 2])
            if _sdf(ko, x, y, z, s0, s1, s2) >= lradius[li]:
                continue
            for s in range(first[li], first[li + 1]):
                if inner[s] <= depth:
                    continue
                x, y, z = _in_obstacle(oR, ot, o, C[s, 0], C[s, 1], C[s, 2])
                if _sdf(ko, x, y, z, s0, s1, s2) < inner[s] - depth:
                    return True
    return False


@numba.njit(nogil=True, **_OPTIONS)
def verdict(Q, off, axes, rev, frame, centre, radius, pi, pj, kind, oR, ot, osize, first,
            lframe, lcentre, lradius, lpair, lpfirst, inner, bound, depth, out):
    """``out (n,)`` int8 at each row of ``Q (n, d)`` (:func:`min_distance`'s arrays, then each
    sphere's inner radius ``inner (S,)``): 1 where no pair of the sphere model is closer than
    ``bound`` (a pair whose lower bound is ``>= bound`` is never computed), -1 where a sphere's
    inner ball overlaps an obstacle by more than ``depth`` (:func:`_inner_overlaps`), else 0."""
    R, t, C, B = _workspace(Q.shape[1], centre.shape[0], lframe.shape[0])
    for r in range(Q.shape[0]):
        _frames(Q[r], off, axes, rev, R, t)
        if _min_distance(R, t, frame, centre, radius, pi, pj, kind, oR, ot, osize, first, lframe,
                         lcentre, lradius, lpair, lpfirst, C, B, bound, True) >= bound:
            out[r] = 1
        elif _inner_overlaps(C, B, kind, oR, ot, osize, first, lradius, inner, depth):
            out[r] = -1
        else:
            out[r] = 0


@numba.njit(nogil=True, **_OPTIONS)
def walk_batch(Q0, T, off, axes, rev, tail, lo, hi, frame, centre, radius, pi, pj, kind, oR, ot,
               osize, first, lframe, lcentre, lradius, lpair, lpfirst, step, steps, corrections,
               damping, out):
    """``out (m, 7)``: :func:`~robkinet.collision.selfmotion.walk` of each row of ``Q0 (m, 7)``
    towards ``T (m, 4, 4)``."""
    d = Q0.shape[1]
    R = np.empty((d + 1, 3, 3))
    t = np.empty((d + 1, 3))
    P = np.empty((4, 4))
    J = np.empty((6, d))
    M = np.empty((6, 6))
    A = np.empty((6, 6))
    e = np.empty(6)
    piv = np.empty(6, dtype=np.int64)
    n = np.empty(d)
    C = np.empty((centre.shape[0], 3))
    B = np.empty((lframe.shape[0], 3))
    q = np.empty((2, d))
    prev = np.empty((2, d))
    for i in range(Q0.shape[0]):
        Tt = T[i]
        for j in range(d):
            out[i, j] = Q0[i, j]
            q[0, j] = q[1, j] = Q0[i, j]
        score = -np.inf
        done = False
        for s in range(steps):
            for way in range(2):
                if done:
                    break
                _jacobian(q[way], off, axes, rev, tail, R, t, P, J)
                _null(J, M, n, piv)
                flip = False
                if s == 0:
                    flip = way == 1
                else:
                    dot = 0.0
                    for j in range(d):
                        dot += n[j] * prev[way, j]
                    flip = dot < 0
                for j in range(d):
                    v = -n[j] if flip else n[j]
                    prev[way, j] = v
                    q[way, j] = min(max(q[way, j] + step * v, lo[j]), hi[j])
                for _ in range(corrections):
                    _jacobian(q[way], off, axes, rev, tail, R, t, P, J)
                    # A = R_e R*ᵀ (in M's first 3 x 3), the error e, then J Jᵀ + damping I
                    for a in range(3):
                        for b in range(3):
                            M[a, b] = P[a, 0] * Tt[b, 0] + P[a, 1] * Tt[b, 1] + P[a, 2] * Tt[b, 2]
                    e[0], e[1], e[2] = P[0, 3] - Tt[0, 3], P[1, 3] - Tt[1, 3], P[2, 3] - Tt[2, 3]
                    e[3] = 0.5 * (M[2, 1] - M[1, 2])
                    e[4] = 0.5 * (M[0, 2] - M[2, 0])
                    e[5] = 0.5 * (M[1, 0] - M[0, 1])
                    for a in range(6):
                        for b in range(6):
                            v = 0.0
                            for k in range(d):
                                v += J[a, k] * J[b, k]
                            A[a, b] = v + (damping if a == b else 0.0)
                    _lu(A, piv)
                    _solve(A, piv, e)
                    for k in range(d):
                        v = 0.0
                        for a in range(6):
                            v += J[a, k] * e[a]
                        q[way, k] = min(max(q[way, k] - v, lo[k]), hi[k])
                _frames(q[way], off, axes, rev, R, t)
                # the distance where it is negative, else 0: a point >= 0 ends the walk, so
                # only a negative one's value is compared
                dist = _min_distance(R, t, frame, centre, radius, pi, pj, kind, oR, ot, osize,
                                     first, lframe, lcentre, lradius, lpair, lpfirst, C, B, 0.0)
                if dist > score:
                    score = dist
                    for j in range(d):
                        out[i, j] = q[way, j]
                if dist >= 0:
                    done = True
            if done:
                break
