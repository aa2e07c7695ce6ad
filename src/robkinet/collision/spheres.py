"""Sphere models of a URDF robot's collision geometry: a differentiable collision term for the
training loss, as cuRobo does it.

**Fit** (:func:`fit_spheres`, :func:`fit_robot_spheres`): each link's collision geometries, as
the exact :class:`~.checker.CollisionChecker` sees them (:attr:`~.checker.CollisionChecker.link_geometries`:
convex hulls of the meshes, or primitives), are covered by a few spheres that *contain* them.
Each geometry is taken as a convex polytope (a hull or a box as it is; a sphere, capsule or
cylinder by a polytope around it). ``count`` centres split the link into Voronoi cells; each
cell's piece of every polytope is a convex polytope again (clipped by the bisector planes), so
the smallest ball around its vertices contains it, and the balls contain the whole link: not
just sampled points, the solid. The centres start from slabs along the link's principal axis
and, separately, from k-means on points sampled in its volume, and move to their balls' centres
for a few rounds; the cover of least union volume is kept (on the Panda at 6 a link: the spheres'
volume is 1.4 times the hulls of links 1–5, 1.7–1.9 times links 6–7's, 2.0–2.7 times the base's,
the hand's and the fingers' boxes'; 1–2 s for the robot).

**Model** (:class:`SphereModel`): the spheres ride on a :class:`~robkinet.kinematics.UrdfChain`'s
frames (product form, plain batched torch ops, float32 or float64, differentiable; no Pinocchio
on that path). Each link's fixed offset from the frame after its last driven joint is read once
from the checker's :meth:`~.checker.CollisionChecker.link_poses` (held joints, e.g. the Panda's
fingers, included) and verified at random configurations. Signed distances: sphere against
box (the box's exact SDF), sphere, capsule and cylinder (exact SDFs) of a :class:`~.scene.Scene`,
and sphere against sphere for the self-collision link pairs the checker checks (after its SRDF).
``collision_cost(q, margin)`` sums ``max(0, margin − distance)`` over every sphere pair, in metres.

Because the spheres contain the geometry, a sphere distance is never larger than the exact one
when the exact one is positive, so "free by the spheres" implies "free by the checker" at every
margin ≥ 0 (:func:`agreement` measures it, and what the spheres cost in false alarms).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from ..errors import InvalidInputError, RobkinetError
from ..kinematics.urdf import UrdfChain
from ..validation import check_trailing
from .checker import CollisionChecker, LinkGeometry
from .scene import Scene

__all__ = ["LinkSpheres", "Polytope", "SphereModel", "fit_spheres", "fit_robot_spheres",
           "geometry_polytope", "inner_radius", "surface_points", "enclosing_ball", "agreement",
           "near_obstacles", "DEFAULT_COUNT"]

#: spheres per link by default
DEFAULT_COUNT = 6
#: a link's pose must match the checker's to this (m, and rotation entries) once re-expressed
#: on the chain's frames
POSE_AGREEMENT = 1e-9


def _coal():
    try:
        import coal
    except ImportError:
        try:
            import hppfcl as coal
        except ImportError:
            raise RobkinetError("fitting spheres to a mesh, capsule or cylinder needs coal: "
                                "pip install 'robkinet[collision]'") from None
    return coal


# -- convex polytopes ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Polytope:
    """A convex polytope in a link's frame: ``vertices (k, 3)``, outward ``triangles (t, 3)``
    (indices), ``edges (m, 2)`` (each triangle's sides: a superset of the true edges, all on
    the surface), and the face planes ``normals (t, 3) · x <= offsets (t,)`` inside."""

    vertices: np.ndarray
    triangles: np.ndarray
    edges: np.ndarray
    normals: np.ndarray
    offsets: np.ndarray

    @classmethod
    def from_triangles(cls, vertices, triangles) -> Polytope:
        V = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        T = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        centre = V.mean(0)  # inside: the polytope is convex
        a, b, c = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
        n = np.cross(b - a, c - a)
        flip = ((a - centre) * n).sum(1) < 0
        T = np.where(flip[:, None], T[:, [0, 2, 1]], T)
        n = np.where(flip[:, None], -n, n)
        norm = np.linalg.norm(n, axis=1)
        good = norm > 1e-15
        normals = n[good] / norm[good, None]
        offsets = (normals * a[good]).sum(1)
        E = np.sort(np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]]), axis=1)
        return cls(V, T, np.unique(E, axis=0), normals, offsets)

    def contains(self, points: np.ndarray, tol: float = 1e-12) -> np.ndarray:
        """``points (p, 3)`` → ``(p,)`` bool, inside or on the surface (to ``tol``)."""
        return (points @ self.normals.T <= self.offsets + tol).all(1)

    @property
    def areas(self) -> np.ndarray:
        V, T = self.vertices, self.triangles
        return 0.5 * np.linalg.norm(np.cross(V[T[:, 1]] - V[T[:, 0]], V[T[:, 2]] - V[T[:, 0]]), axis=1)

    @property
    def volume(self) -> float:
        V, T = self.vertices, self.triangles
        o = V.mean(0)
        a, b, c = V[T[:, 0]] - o, V[T[:, 1]] - o, V[T[:, 2]] - o
        return float(np.abs((a * np.cross(b, c)).sum(1)).sum() / 6.0)


def _hull(points: np.ndarray) -> Polytope:
    coal = _coal()
    vectors = (getattr(coal, "StdVec_Vec3s", None) or coal.StdVec_Vec3f)()  # hpp-fcl: Vec3f
    for p in np.asarray(points, dtype=np.float64).reshape(-1, 3):
        vectors.append(p)
    hull = coal.Convex.convexHull(vectors, True, "Qt")
    V = np.asarray(hull.points(), dtype=np.float64).reshape(-1, 3)
    return Polytope.from_triangles(V, _triangles_of(hull))


def _triangles_of(convex) -> np.ndarray:
    out = np.empty((convex.num_polygons, 3), dtype=np.int64)
    for i in range(convex.num_polygons):
        t = convex.polygons(i)
        out[i] = t[0], t[1], t[2]
    return out


_BOX_QUADS = ((0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5))


def _box(half: np.ndarray) -> Polytope:
    V = np.array([[(2 * x - 1) * half[0], (2 * y - 1) * half[1], (2 * z - 1) * half[2]]
                  for x in (0, 1) for y in (0, 1) for z in (0, 1)])
    T = [tri for a, b, c, d in _BOX_QUADS for tri in ((a, b, c), (a, c, d))]
    return Polytope.from_triangles(V, T)


def _prism(radius: float, half: float, segments: int) -> Polytope:
    """The ``segments``-gon prism around a cylinder of ``radius`` and half-length ``half`` (z)."""
    R = radius / math.cos(math.pi / segments)  # its sides touch the circle
    a = 2 * math.pi * np.arange(segments) / segments
    ring = np.stack([R * np.cos(a), R * np.sin(a)], 1)
    V = np.concatenate([np.c_[ring, np.full(segments, -half)], np.c_[ring, np.full(segments, half)]])
    n = segments
    T = [t for i in range(n) for t in ((i, (i + 1) % n, n + (i + 1) % n), (i, n + (i + 1) % n, n + i))]
    T += [(0, i, i + 1) for i in range(1, n - 1)] + [(n, n + i + 1, n + i) for i in range(1, n - 1)]
    return Polytope.from_triangles(V, T)


def _icosphere(subdivisions: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Vertices on the unit sphere and triangles of a subdivided icosahedron."""
    p = (1 + 5 ** 0.5) / 2
    V = [(-1, p, 0), (1, p, 0), (-1, -p, 0), (1, -p, 0), (0, -1, p), (0, 1, p), (0, -1, -p),
         (0, 1, -p), (p, 0, -1), (p, 0, 1), (-p, 0, -1), (-p, 0, 1)]
    V = [np.array(v, dtype=np.float64) / np.linalg.norm(v) for v in V]
    T = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4),
         (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9),
         (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    for _ in range(subdivisions):
        mid: dict = {}

        def middle(i, j, mid=mid):
            key = (min(i, j), max(i, j))
            if key not in mid:
                m = V[i] + V[j]
                V.append(m / np.linalg.norm(m))
                mid[key] = len(V) - 1
            return mid[key]

        T = [t for a, b, c in T for t in ((a, middle(a, b), middle(a, c)), (b, middle(b, c), middle(a, b)),
                                          (c, middle(a, c), middle(b, c)),
                                          (middle(a, b), middle(b, c), middle(a, c)))]
    return np.array(V), np.array(T)


def _ball(radius: float) -> Polytope:
    """A polytope around a ball of ``radius`` at the origin (its faces' planes at ≥ ``radius``)."""
    V, T = _icosphere(2)
    unit = Polytope.from_triangles(V, T)
    return Polytope.from_triangles(V * (radius / float(unit.offsets.min())), T)


def geometry_polytope(geometry: LinkGeometry, segments: int = 24) -> Polytope:
    """A convex polytope in the link's frame that contains ``geometry``: a convex hull or a box
    exactly; a mesh by its hull; a sphere, capsule or cylinder by a polytope around it
    (``segments`` sides for a cylinder)."""
    kind, g = geometry.kind, geometry.geometry
    if kind == "box":
        local = _box(0.5 * geometry.size.numpy())
    elif kind == "convex" and getattr(g, "num_polygons", 0) > 0:
        local = Polytope.from_triangles(geometry.vertices.numpy(), _triangles_of(g))
    elif geometry.vertices is not None:
        local = _hull(geometry.vertices.numpy())
    elif kind == "sphere":
        local = _ball(geometry.radius)
    elif kind == "cylinder":
        local = _prism(geometry.radius, 0.5 * geometry.length, segments)
    elif kind == "capsule":
        B = _ball(geometry.radius).vertices
        shift = np.array([0.0, 0.0, 0.5 * geometry.length])
        local = _hull(np.concatenate([B + shift, B - shift]))
    else:
        raise RobkinetError(f"{geometry.name}: no sphere fit for a {kind} geometry")
    P = geometry.placement.numpy()
    R, t = P[:3, :3], P[:3, 3]
    return Polytope.from_triangles(local.vertices @ R.T + t, local.triangles)


def _clip(V: np.ndarray, E: np.ndarray, normal: np.ndarray, offset: float):
    """The polytope ``(V, E)`` ∩ ``{x : normal · x <= offset}`` as ``(V, E)`` again, or ``None``
    when nothing is left. The cut face's edges join its new vertices in angular order."""
    s = V @ normal - offset
    inside = s <= 0.0
    if inside.all():
        return V, E
    if not inside.any():
        return None
    a, b = E[:, 0], E[:, 1]
    cut = inside[a] != inside[b]
    ca, cb = a[cut], b[cut]
    ia = np.where(inside[ca], ca, cb)
    ob = np.where(inside[ca], cb, ca)
    t = s[ia] / (s[ia] - s[ob])
    P = V[ia] + t[:, None] * (V[ob] - V[ia])
    keep = np.nonzero(inside)[0]
    remap = np.full(len(V), -1)
    remap[keep] = np.arange(len(keep))
    nk, m = len(keep), len(P)
    both = inside[a] & inside[b]
    edges = [remap[E[both]], np.stack([remap[ia], nk + np.arange(m)], 1)]
    if m >= 2:
        u = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
        w = np.cross(normal, u)
        d = P - P.mean(0)
        ring = nk + np.argsort(np.arctan2(d @ w, d @ u))
        edges.append(np.stack([ring, np.roll(ring, -1)], 1))
    return np.concatenate([V[keep], P]), np.concatenate(edges)


def _cell_vertices(polytopes: Sequence[Polytope], centres: np.ndarray, i: int) -> np.ndarray:
    """The vertices of each polytope's part in centre ``i``'s Voronoi cell, together."""
    c = centres[i]
    others = np.delete(centres, i, axis=0)
    normals = 2.0 * (others - c)  # |x − c|² <= |x − o|²  ⇔  2 (o − c)·x <= |o|² − |c|²
    offsets = (others * others).sum(1) - c @ c
    out = []
    for p in polytopes:
        piece = (p.vertices, p.edges)
        for n, o in zip(normals, offsets, strict=True):
            piece = _clip(*piece, n, o)
            if piece is None:
                break
        if piece is not None:
            out.append(piece[0])
    return np.concatenate(out) if out else np.empty((0, 3))


# -- the smallest enclosing ball -------------------------------------------------------------

def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a × b`` of two 3-vectors (np.cross costs ~10 µs a call on single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _circumball(P: np.ndarray):
    """The smallest ball with the 1–4 points ``P`` on its sphere (its centre in their affine
    hull), or ``None`` when they are degenerate (coincident, collinear, coplanar)."""
    p0 = P[0]
    if len(P) == 1:
        return p0, 0.0
    if len(P) == 2:
        c = 0.5 * (p0 + P[1])
        return c, 0.5 * math.dist(p0, P[1])
    if len(P) == 3:
        a, b = P[1] - p0, P[2] - p0
        n = _cross(a, b)
        nn, aa, bb = n @ n, a @ a, b @ b
        if nn <= 1e-18 * aa * bb or nn == 0.0:
            return None
        d = _cross(aa * b - bb * a, n) / (2.0 * nn)
        return p0 + d, math.sqrt(d @ d)
    A = P[1:] - p0
    det = np.linalg.det(A)
    if abs(det) <= 1e-9 * np.prod(np.linalg.norm(A, axis=1)) or det == 0.0:
        return None
    d = np.linalg.solve(A, 0.5 * (A * A).sum(1))
    return p0 + d, math.sqrt(d @ d)


def enclosing_ball(points: np.ndarray) -> tuple[np.ndarray, float]:
    """``points (p, 3)`` → ``(centre (3,), radius)``: the smallest ball containing them. The
    support set (at most 4 points on the ball's sphere; the ball is the smallest around them)
    takes in the farthest point outside until none is; the radius returned is the largest
    distance from the centre, so every point is inside whatever the rounding."""
    X = np.asarray(points, dtype=np.float64)
    i = int(np.argmax(((X - X[0]) ** 2).sum(1)))
    j = int(np.argmax(((X - X[i]) ** 2).sum(1)))
    support = [i] if i == j else [i, j]
    c, r = _circumball(X[support])
    for _ in range(200):
        d = np.sqrt(((X - c) ** 2).sum(1))
        k = int(np.argmax(d))
        if d[k] <= r * (1 + 1e-12) + 1e-15:
            break
        Q = [*support, k]
        XQ = X[Q]
        best = None
        for size in range(min(3, len(support)) + 1):
            for T in itertools.combinations(support, size):
                ball = _circumball(X[[*T, k]])  # the new point is on the new ball's sphere
                if ball is None or (best is not None and ball[1] >= best[1]):
                    continue
                if (((XQ - ball[0]) ** 2).sum(1) <= (ball[1] * (1 + 1e-9) + 1e-12) ** 2).all():
                    best = (ball[0], ball[1], [*T, k])
        if best is None:
            break
        c, r, support = best
    return c, float(np.sqrt(((X - c) ** 2).sum(1)).max())


# -- fitting -------------------------------------------------------------------------------

@dataclass(frozen=True)
class LinkSpheres:
    """The spheres of one link, in its frame.

    Attributes:
        link: the URDF link.
        centres: ``(k, 3)`` float64, in the link's frame.
        radii: ``(k,)`` float64 (m).
        geometry_volume: the volume of the link's geometry (its polytope's, exact; the union
            of several by Monte Carlo), m³.
        sphere_volume: the volume of the union of the spheres, m³ (Monte Carlo: 20,000 points
            in their bounding box by default, ~1 % of it).
    """

    link: str
    centres: torch.Tensor
    radii: torch.Tensor
    geometry_volume: float
    sphere_volume: float

    @property
    def count(self) -> int:
        return len(self.radii)

    @property
    def excess(self) -> float:
        """How much the spheres' volume exceeds the geometry's: ``sphere_volume / geometry_volume − 1``."""
        return self.sphere_volume / self.geometry_volume - 1.0

    def contains(self, points, tol: float = 1e-12) -> torch.Tensor:
        """``points (p, 3)`` in the link's frame → ``(p,)`` bool: inside some sphere (to ``tol``)."""
        p = torch.as_tensor(points, dtype=torch.float64)
        d = torch.cdist(p, self.centres, compute_mode="donot_use_mm_for_euclid_dist")
        return ((d - self.radii) <= tol).any(-1)


def surface_points(geometries: Sequence[LinkGeometry] | Sequence[Polytope], n: int,
                   seed: int = 0) -> np.ndarray:
    """``n`` points sampled uniformly on the surfaces of a link's geometries (their polytopes,
    see :func:`geometry_polytope`), in the link's frame, ``(n, 3)`` float64."""
    polys = [g if isinstance(g, Polytope) else geometry_polytope(g) for g in geometries]
    rng = np.random.default_rng(seed)
    areas = np.concatenate([p.areas for p in polys])
    tris = np.concatenate([p.vertices[p.triangles] for p in polys])  # (t, 3, 3)
    k = rng.choice(len(areas), size=n, p=areas / areas.sum())
    u, v = rng.random(n), rng.random(n)
    su = np.sqrt(u)
    w = np.stack([1 - su, su * (1 - v), su * v], 1)
    return np.einsum("nk,nkj->nj", w, tris[k])


def _volume_points(polys: Sequence[Polytope], n: int, rng) -> np.ndarray:
    lo = np.min([p.vertices.min(0) for p in polys], 0)
    hi = np.max([p.vertices.max(0) for p in polys], 0)
    out, have = [], 0
    for _ in range(100):
        X = lo + (hi - lo) * rng.random((4 * n, 3))
        X = X[np.any([p.contains(X) for p in polys], 0)]
        out.append(X)
        have += len(X)
        if have >= n:
            break
    return np.concatenate(out)[:n]


def _kmeans(X: np.ndarray, k: int, rng, rounds: int = 20) -> np.ndarray:
    C = [X[rng.integers(len(X))]]
    for _ in range(1, k):  # k-means++
        d = np.min(((X[:, None] - np.array(C)[None]) ** 2).sum(-1), 1)
        if not d.sum() > 0:
            break
        C.append(X[rng.choice(len(X), p=d / d.sum())])
    C = np.array(C)
    for _ in range(rounds):
        label = np.argmin(((X[:, None] - C[None]) ** 2).sum(-1), 1)
        C = np.array([X[label == j].mean(0) if (label == j).any() else C[j] for j in range(len(C))])
    return C


def _cover(polys: Sequence[Polytope], centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Balls around the Voronoi cells of ``centres`` (empty cells dropped): they contain ``polys``."""
    balls = []
    for i in range(len(centres)):
        P = _cell_vertices(polys, centres, i)
        if len(P):
            balls.append(enclosing_ball(P))
    return np.array([b[0] for b in balls]), np.array([b[1] for b in balls])


def _slabs(X: np.ndarray, k: int) -> np.ndarray:
    """The centroids of ``k`` slabs of equal count of ``X`` along its principal axis."""
    d = X - X.mean(0)
    axis = np.linalg.svd(d, full_matrices=False)[2][0]
    s = d @ axis
    label = np.clip(np.searchsorted(np.quantile(s, np.linspace(0, 1, k + 1)), s, side="right") - 1,
                    0, k - 1)
    return np.array([X[label == j].mean(0) for j in range(k) if (label == j).any()])


def _refined(polys: Sequence[Polytope], centres: np.ndarray, rounds: int):
    """:func:`_cover` of ``centres``, then of its balls' centres, ``rounds`` times: the cover
    of least total sphere volume ``Σ r³``."""
    best = None
    for _ in range(rounds + 1):
        C, r = _cover(polys, centres)
        cost = float((r ** 3).sum())
        if best is None or cost < best[0]:
            best = (cost, C, r)
        if len(C) < 2:
            break
        centres = C
    return best[1], best[2]


def _box_sample(C: np.ndarray, r: np.ndarray, samples: int, seed: int):
    """A uniform sample of the bounding box of the balls ``(C, r)``, its volume, and which
    points are in a ball."""
    lo, hi = (C - r[:, None]).min(0), (C + r[:, None]).max(0)
    Y = lo + (hi - lo) * np.random.default_rng(seed).random((samples, 3))
    inside = np.zeros(samples, dtype=bool)
    for c, radius in zip(C, r, strict=True):
        inside |= ((Y - c) ** 2).sum(1) <= radius ** 2
    return Y, float(np.prod(hi - lo)), inside


def fit_spheres(geometries: Sequence[LinkGeometry], count: int = DEFAULT_COUNT, rounds: int = 3,
                padding: float = 0.0, seed: int = 0, samples: int = 20000,
                link: str | None = None) -> LinkSpheres:
    """At most ``count`` spheres that contain a link's collision ``geometries`` (see the
    module's docstring), each then grown by ``padding`` (m).

    Two starts (slabs along the principal axis, k-means on points in the volume, seeded by
    ``seed``), each re-centred ``rounds`` times; the cover of least union volume (``samples``
    Monte Carlo points) is kept."""
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise InvalidInputError(f"count: expected an integer >= 1, got {count!r}")
    if isinstance(padding, bool) or not isinstance(padding, int | float) or not padding >= 0:
        raise InvalidInputError(f"padding: expected a number >= 0 (m), got {padding!r}")
    if not geometries:
        raise InvalidInputError("geometries: a link needs at least one geometry to fit spheres to")
    polys = [geometry_polytope(g) for g in geometries]
    rng = np.random.default_rng(seed)
    X = _volume_points(polys, 2000, rng)
    if len(X) < max(count, 100):  # (nearly) flat: the vertices too
        X = np.concatenate([X, *(p.vertices for p in polys)])
    k = min(count, len(X))
    best = None
    for start in (_slabs(X, k), _kmeans(X, k, rng)):
        C, r = _refined(polys, start, rounds)
        _, box, inside = _box_sample(C, r, samples, seed)
        if best is None or box * inside.mean() < best[0]:
            best = (box * inside.mean(), C, r)
    _, C, r = best
    r = r + padding
    Y, box, inside = _box_sample(C, r, samples, seed + 1)  # the box holds the geometry
    if len(polys) == 1:
        volume = polys[0].volume
    else:  # their union
        volume = box * float(np.any([p.contains(Y) for p in polys], 0).mean())
    name = link if link is not None else geometries[0].link
    return LinkSpheres(name, torch.from_numpy(C), torch.from_numpy(r), volume,
                       box * float(inside.mean()))


def fit_robot_spheres(checker: CollisionChecker, count: int | Mapping[str, int] = DEFAULT_COUNT,
                      **kwargs) -> dict[str, LinkSpheres]:
    """:func:`fit_spheres` for every link of ``checker.link_geometries`` (in its order);
    ``count`` is one number for all links or ``{link: count}`` (links it does not name get
    :data:`DEFAULT_COUNT`)."""
    geoms = checker.link_geometries
    if isinstance(count, Mapping):
        unknown = sorted(set(count) - set(geoms))
        if unknown:
            raise InvalidInputError(f"count: {unknown[0]!r} is not a link with collision geometry "
                                    f"(those: {', '.join(geoms)})")
        counts = {link: count.get(link, DEFAULT_COUNT) for link in geoms}
    else:
        counts = dict.fromkeys(geoms, count)
    key = (str(checker.urdf), checker.convex, tuple(counts.items()), tuple(sorted(kwargs.items())))
    if key not in _FITTED:  # deterministic (seeded) and ~1 s for the Panda: fitted once a process
        _FITTED[key] = {link: fit_spheres(gs, counts[link], link=link, **kwargs)
                        for link, gs in geoms.items()}
    return dict(_FITTED[key])


#: fits already made in this process, by (URDF, hulls, counts, options)
_FITTED: dict[tuple, dict[str, LinkSpheres]] = {}


def inner_radius(geometry: LinkGeometry, points: np.ndarray) -> np.ndarray:
    """``points (p, 3)`` in the link's frame → ``(p,)``: the radius of the largest ball about
    each point inside ``geometry``'s solid as coal tests it (its depth inside: a convex hull's
    or a box's face planes, a sphere's, capsule's or cylinder's exact shape), 0 where the point
    is outside, and 0 for a triangle mesh (coal tests its surface, not a solid). A ball inside
    the solid that overlaps an obstacle makes the two intersect: coal finds that collision."""
    kind = geometry.kind
    if kind in ("box", "convex"):
        P = geometry_polytope(geometry)
        depth = (P.offsets[None] - points @ P.normals.T).min(1)
    elif kind in ("sphere", "capsule", "cylinder"):
        T = geometry.placement.numpy()
        x = (points - T[:3, 3]) @ T[:3, :3]  # in the geometry's frame
        r = float(geometry.radius)
        h = 0.5 * float(geometry.length or 0.0)
        if kind == "sphere":
            depth = r - np.linalg.norm(x, axis=1)
        elif kind == "capsule":
            axis = np.clip(x[:, 2], -h, h)[:, None] * np.array([0.0, 0.0, 1.0])
            depth = r - np.linalg.norm(x - axis, axis=1)
        else:
            depth = np.minimum(r - np.linalg.norm(x[:, :2], axis=1), h - np.abs(x[:, 2]))
    else:
        depth = np.zeros(len(points))
    return np.maximum(depth, 0.0)


# -- the torch model --------------------------------------------------------------------------

def _norm(x: torch.Tensor) -> torch.Tensor:
    """``|x|`` over the last dim; its gradient is 0, not NaN, at 0 (the value there is 1e-15)."""
    return torch.sqrt((x * x).sum(-1).clamp(min=1e-30))


def _hat(a: torch.Tensor) -> torch.Tensor:
    z = torch.zeros_like(a[..., 0])
    return torch.stack([torch.stack([z, -a[..., 2], a[..., 1]], -1),
                        torch.stack([a[..., 2], z, -a[..., 0]], -1),
                        torch.stack([-a[..., 1], a[..., 0], z], -1)], -2)


def _sdf(kind: str, x: torch.Tensor, p: dict[str, torch.Tensor]) -> torch.Tensor:
    """The signed distance of the points ``x (..., 3)``, in an obstacle's frame, to it (exact
    for all four kinds); ``p`` holds its sizes broadcast to ``x``'s batch (``half (..., 3)`` of
    a box, else ``radius (...)``, and ``length (...)``: half the length along z)."""
    if kind == "box":
        d = x.abs() - p["half"]
        return _norm(d.clamp(min=0)) + d.amax(-1).clamp(max=0)
    if kind == "sphere":
        return _norm(x) - p["radius"]
    z = x[..., 2]
    if kind == "capsule":
        dz = z - torch.maximum(torch.minimum(z, p["length"]), -p["length"])
        return _norm(torch.stack([x[..., 0], x[..., 1], dz], -1)) - p["radius"]
    d = torch.stack([_norm(x[..., :2]) - p["radius"], z.abs() - p["length"]], -1)  # a cylinder
    return _norm(d.clamp(min=0)) + d.amax(-1).clamp(max=0)


_KINDS = ("box", "sphere", "capsule", "cylinder")


class SphereModel:
    """A URDF robot as spheres: ``q (n, dof)`` → sphere centres, signed distances and the
    collision cost (torch, float32 or float64, batched, differentiable).

    Args:
        robot: the chain (``rk.robot_from_urdf(urdf, end_link)``); ``q`` is in its joint order.
        checker: the exact checker of the same robot (``CollisionChecker.for_robot(robot, ...)``):
            its link geometries are fitted, its self-collision pairs (after the SRDF) are the
            link pairs checked here, and its link poses give each link's offset on the chain.
            Pinocchio is used here, at construction only.
        scene: the obstacles (default: the checker's).
        spheres: fitted spheres by link (default: :func:`fit_robot_spheres` with ``count``).
        count: spheres per link when fitting (a number or ``{link: number}``).

    :meth:`collision_cost` skips, per configuration, the link pairs and link–obstacle pairs
    whose bounding spheres (one around each link's spheres, one around each obstacle) are
    farther apart than the margin: their sphere pairs are too, so the sum is the same (on the
    Panda at random configurations ~8 % of the link pairs are left at a 2 cm margin).

    Attributes:
        links: ``S`` link names, one per sphere (sphere ``s`` is on ``links[s]``; a link's
            spheres are consecutive).
        radii: ``(S,)`` float64.
        link_pairs: the self-collision link pairs checked, as ``(a, b)``.
        self_pairs: ``(P, 2)`` long, the sphere pairs of those link pairs.
        inner: ``(S,)`` float64, each sphere's inner radius: a ball about its centre inside its
            link's solid geometry (:func:`inner_radius`; 0 where there is none). Where such a
            ball overlaps an obstacle, the exact check finds a collision.
    """

    def __init__(self, robot: UrdfChain, checker: CollisionChecker, scene: Scene | None = None,
                 spheres: Mapping[str, LinkSpheres] | None = None,
                 count: int | Mapping[str, int] = DEFAULT_COUNT):
        if not isinstance(robot, UrdfChain):
            raise InvalidInputError(f"robot: expected a URDF chain (rk.robot_from_urdf), got "
                                    f"{type(robot).__name__}")
        if not isinstance(checker, CollisionChecker):
            raise InvalidInputError(f"checker: expected a CollisionChecker, got {type(checker).__name__}")
        if tuple(checker.joint_names) != tuple(robot.joint_names):
            raise InvalidInputError(f"checker: its joints {list(checker.joint_names)} are not the "
                                    f"robot's {list(robot.joint_names)}")
        scene = checker.scene if scene is None else scene
        if not isinstance(scene, Scene):
            raise InvalidInputError(f"scene: expected a Scene or None, got {type(scene).__name__}")
        self.robot, self.scene = robot, scene
        self.spheres = dict(spheres) if spheres is not None else fit_robot_spheres(checker, count)
        missing = [link for link in checker.link_geometries if link not in self.spheres]
        if missing:
            raise InvalidInputError(f"spheres: no spheres for link {missing[0]!r}")
        frame, offset = self._link_offsets(checker)
        links, where, local, radii, bound_local, bound_radius, members = [], [], [], [], [], [], []
        for link, ls in self.spheres.items():
            C, r = ls.centres.to(torch.float64), ls.radii.to(torch.float64)
            Off = offset[link]
            members.append(list(range(len(links), len(links) + len(C))))
            local.append(C @ Off[:3, :3].T + Off[:3, 3])
            where += [frame[link]] * len(C)
            links += [link] * len(C)
            radii.append(r)
            b = torch.from_numpy(enclosing_ball(C.numpy())[0])
            bound_local.append(Off[:3, :3] @ b + Off[:3, 3])
            # around every sphere, with room for float32's rounding of the centres
            bound_radius.append(float(((C - b).norm(dim=1) + r).max()) + 1e-6)
        self.links = tuple(links)
        self.radii = torch.cat(radii)
        # each sphere's frame and centre there (:meth:`kernel_arrays`)
        self._frame_of = torch.tensor(where, dtype=torch.long)
        self._on_frame = torch.cat(local)
        self.link_pairs = self._pairs(checker)
        names = list(self.spheres)
        pairs = [[(i, j) for i in members[names.index(a)] for j in members[names.index(b)]]
                 for a, b in self.link_pairs]
        self.self_pairs = torch.tensor([p for block in pairs for p in block], dtype=torch.long
                                       ).reshape(-1, 2)
        # per link: its spheres' range, its bounding sphere (frame, centre there, radius); per
        # link pair: its links and its sphere pairs' range in self_pairs (:meth:`kernel_arrays`)
        self._link_bounds = (
            np.cumsum([0] + [len(m) for m in members]).astype(np.int64),
            np.array([frame[link] for link in names], dtype=np.int64),
            torch.stack(bound_local).numpy(), np.array(bound_radius, dtype=np.float64),
            np.array([[names.index(a), names.index(b)] for a, b in self.link_pairs],
                     dtype=np.int64).reshape(-1, 2),
            np.cumsum([0] + [len(b) for b in pairs]).astype(np.int64))
        K = max((len(b) for b in pairs), default=1)
        L = max(len(m) for m in members)
        # the points carried by the chain's frames: the spheres' centres, then the links'
        # bounding spheres' centres, as W[(frame, coordinate), point] (homogeneous)
        points = torch.cat([*local, torch.stack(bound_local)])
        on = torch.tensor(where + [frame[link] for link in names], dtype=torch.long)
        W = torch.zeros(robot.dof + 1, 4, len(points), dtype=torch.float64)
        W[on, :3, torch.arange(len(points))] = points
        W[on, 3, torch.arange(len(points))] = 1.0
        self._buffers = {
            "W": W.reshape(4 * (robot.dof + 1), len(points)),
            "radii": self.radii,
            "bound": torch.tensor(bound_radius, dtype=torch.float64),
            "pair_links": torch.tensor([[names.index(a), names.index(b)] for a, b in self.link_pairs],
                                       dtype=torch.long).reshape(-1, 2),
            # each link pair's sphere pairs (padded with pair (0, 0), weight 0)
            "pair_i": torch.tensor([[p[0] for p in b] + [0] * (K - len(b)) for b in pairs],
                                   dtype=torch.long).reshape(-1, K),
            "pair_j": torch.tensor([[p[1] for p in b] + [0] * (K - len(b)) for b in pairs],
                                   dtype=torch.long).reshape(-1, K),
            "pair_w": torch.tensor([[1.0] * len(b) + [0.0] * (K - len(b)) for b in pairs],
                                   dtype=torch.float64).reshape(-1, K),
            # each link's spheres (padded with sphere 0, weight 0)
            "link_s": torch.tensor([m + [0] * (L - len(m)) for m in members], dtype=torch.long),
            "link_w": torch.tensor([[1.0] * len(m) + [0.0] * (L - len(m)) for m in members],
                                   dtype=torch.float64),
            **self._obstacle_buffers(),
        }
        # each sphere's inner ball: about its centre, inside one of its link's solids
        geoms, inner = checker.link_geometries, []
        for link, ls in self.spheres.items():
            centres = ls.centres.double().numpy()
            inner.append(np.max([np.zeros(ls.count)] + [inner_radius(g, centres)
                                                        for g in geoms.get(link, ())], axis=0))
        self.inner = torch.from_numpy(np.concatenate(inner))
        self._cache: dict = {}

    # -- set-up -----------------------------------------------------------------------------
    def _link_offsets(self, checker: CollisionChecker):
        """Each link's frame index (0: the base, ``k``: after driven joint ``k``) and its fixed
        pose there, from the checker's link poses; verified at random configurations."""
        robot = self.robot
        lo, hi = robot.joint_limits
        g = torch.Generator().manual_seed(0)
        q = lo + (hi - lo) * torch.rand(9, robot.dof, generator=g, dtype=torch.float64)
        poses = checker.link_poses(q[:1])
        frame = dict.fromkeys(poses, 0)
        for k in range(robot.dof):  # a link rides on the frame after the last joint that moves it
            q2 = q[:1].clone()
            q2[0, k] += 0.5
            for link, T in checker.link_poses(q2).items():
                if float((T - poses[link]).abs().max()) > POSE_AGREEMENT:
                    frame[link] = k + 1
        R, t = self._frames(q)
        offset = {}
        for link, T in poses.items():
            F = torch.eye(4, dtype=torch.float64)
            F[:3, :3], F[:3, 3] = R[0, frame[link]], t[0, frame[link]]
            offset[link] = torch.linalg.inv(F) @ T[0]
        for link, T in checker.link_poses(q).items():  # the check, at 9 configurations
            f, Off = frame[link], offset[link]
            Rl = R[:, f] @ Off[:3, :3]
            tl = (R[:, f] @ Off[:3, 3, None])[..., 0] + t[:, f]
            err = max(float((Rl - T[:, :3, :3]).abs().max()), float((tl - T[:, :3, 3]).abs().max()))
            if err > POSE_AGREEMENT:
                raise RobkinetError(f"link {link!r}: its pose is not a fixed offset from the chain's "
                                    f"frame {f} (off by {err:.2e})")
        return frame, offset

    @staticmethod
    def _pairs(checker: CollisionChecker) -> tuple[tuple[str, str], ...]:
        out: dict = {}
        for name in checker.pair_names[:checker.n_self_pairs]:
            a, b = name.split(" / ")
            out.setdefault(frozenset((a, b)), (a, b))
        return tuple(out.values())

    def _obstacle_buffers(self) -> dict[str, torch.Tensor]:
        out: dict = {}
        for kind in _KINDS:
            items = [(i, o) for i, o in enumerate(self.scene) if o.type == kind]
            if not items:
                continue
            T = torch.stack([o.matrix() for _, o in items])
            out[f"{kind}:index"] = torch.tensor([i for i, _ in items], dtype=torch.long)
            out[f"{kind}:R"], out[f"{kind}:t"] = T[:, :3, :3], T[:, :3, 3]
            if kind == "box":
                half = 0.5 * torch.tensor([o.size for _, o in items], dtype=torch.float64)
                out["box:half"], bound = half, half.norm(dim=1)
            else:
                radius = torch.tensor([o.radius for _, o in items], dtype=torch.float64)
                out[f"{kind}:radius"], bound = radius, radius
            if kind in ("capsule", "cylinder"):
                h = 0.5 * torch.tensor([o.length for _, o in items], dtype=torch.float64)
                out[f"{kind}:length"] = h
                bound = radius + h if kind == "capsule" else torch.sqrt(radius ** 2 + h ** 2)
            out[f"{kind}:bound"] = bound + 1e-6
        M = len(self.scene)
        if M:
            T = torch.stack([o.matrix() for o in self.scene])
            # x ↦ Rᵀ (x − t) for all obstacles at once: x @ [R_0 | R_1 | ...] − [tᵀ R_0, ...]
            out["obstacle_R"] = T[:, :3, :3].permute(1, 0, 2).reshape(3, 3 * M)
            out["obstacle_Rt"] = (T[:, None, :3, 3] @ T[:, :3, :3])[:, 0]
            bound = torch.zeros(M, dtype=torch.float64)
            for kind in _KINDS:
                if f"{kind}:index" in out:
                    bound[out[f"{kind}:index"]] = out[f"{kind}:bound"]
            out["obstacle_bound"] = bound
        return out

    def constants_like(self, like: torch.Tensor) -> dict[str, torch.Tensor]:
        """The model's constant tensors in ``like``'s dtype and device (cached)."""
        key = (like.dtype, like.device)
        if key not in self._cache:
            self._cache[key] = {k: v.to(device=like.device,
                                        dtype=like.dtype if v.is_floating_point() else v.dtype)
                                for k, v in self._buffers.items()}
        return self._cache[key]

    def kernel_arrays(self) -> tuple[np.ndarray, ...]:
        """The model as plain arrays for compiled kernels (float64, int64, C-contiguous):
        ``frame (S,)`` each sphere's chain frame (0: the base, ``k``: after joint ``k``, as
        :meth:`centres` places it), ``centre (S, 3)`` its centre in that frame, ``radius (S,)``,
        ``pair_i, pair_j (P,)`` the self-collision sphere pairs, and per obstacle ``kind (M,)``
        (0 box, 1 sphere, 2 capsule, 3 cylinder), its pose ``R (M, 3, 3)``, ``t (M, 3)`` and
        ``size (M, 3)`` (a box's half sizes; else the radius, then half the length along z);
        then per link ``first (L + 1,)`` (its spheres are ``first[l] … first[l + 1] - 1``), its
        bounding sphere's ``frame (L,)``, ``centre (L, 3)`` and ``radius (L,)`` (around each of
        its spheres), and per self-collision link pair its links ``(LP, 2)`` and ``first (LP +
        1,)`` (its sphere pairs' range in ``pair_i``, ``pair_j``)."""
        M = len(self.scene)
        kind = np.zeros(M, dtype=np.int64)
        R, t, size = np.zeros((M, 3, 3)), np.zeros((M, 3)), np.zeros((M, 3))
        for i, o in enumerate(self.scene):
            T = o.matrix().to(torch.float64).numpy()
            kind[i] = _KINDS.index(o.type)
            R[i], t[i] = T[:3, :3], T[:3, 3]
            if o.type == "box":
                size[i] = 0.5 * np.asarray(o.size, dtype=np.float64)
            else:
                size[i, 0] = o.radius
                if o.type in ("capsule", "cylinder"):
                    size[i, 1] = 0.5 * o.length
        pairs = self.self_pairs.numpy()
        out = (self._frame_of.numpy(), self._on_frame.numpy(), self.radii.numpy(),
               pairs[:, 0], pairs[:, 1], kind, R, t, size, *self._link_bounds)
        return tuple(np.ascontiguousarray(a) for a in out)

    @property
    def count(self) -> int:
        """Number of spheres ``S``."""
        return len(self.links)

    def summary(self) -> dict:
        """``{"spheres", "self_pairs", "link_pairs", "mean_excess", "volume_excess", "excess":
        {link: excess}}``: ``mean_excess`` is the links' mean :attr:`LinkSpheres.excess`,
        ``volume_excess`` the whole robot's (total sphere volume / total geometry volume − 1)."""
        excess = {link: s.excess for link, s in self.spheres.items()}
        total = sum(s.sphere_volume for s in self.spheres.values())
        return {"spheres": self.count, "self_pairs": len(self.self_pairs),
                "link_pairs": len(self.link_pairs), "mean_excess": float(np.mean(list(excess.values()))),
                "volume_excess": total / sum(s.geometry_volume for s in self.spheres.values()) - 1.0,
                "excess": excess}

    def __repr__(self) -> str:
        return (f"SphereModel({self.robot.name}, {self.count} spheres on {len(self.spheres)} links, "
                f"{len(self.self_pairs)} self sphere pairs, {len(self.scene)} obstacles)")

    # -- kinematics -------------------------------------------------------------------------
    def _frames(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``q (n, dof)`` → rotations ``(n, dof + 1, 3, 3)`` and origins ``(n, dof + 1, 3)`` of
        the base (index 0) and of the frame after each driven joint, in the product form of the
        chain's constants (each joint's fixed offset, then its motion about / along its axis)."""
        c = self.robot.constants_like(q)
        Off, axes, rev = c["offsets"], c["axes"], c["revolute"]
        K = _hat(axes)
        eye = torch.eye(3, dtype=q.dtype, device=q.device)
        angle = (q * rev)[..., None, None]  # 0 for a prismatic joint
        Rm = Off[:, :3, :3] @ (eye + torch.sin(angle) * K + (1 - torch.cos(angle)) * (K @ K))
        tm = Off[:, :3, 3] + (q * (1 - rev))[..., None] * (Off[:, :3, :3] @ axes[..., None])[..., 0]
        R, t = [eye.expand(q.shape[0], 3, 3)], [q.new_zeros(q.shape[0], 3)]
        for i in range(q.shape[1]):
            t.append(t[-1] + (R[-1] @ tm[:, i, :, None])[..., 0])
            R.append(R[-1] @ Rm[:, i])
        return torch.stack(R, 1), torch.stack(t, 1)

    def _points(self, q: torch.Tensor) -> torch.Tensor:
        """``q (n, dof)`` → ``(n, S + links, 3)``: the sphere centres, then the links'
        bounding-sphere centres, in the base frame. One matrix product: ``[R_f | t_f]`` of every
        frame against the block matrix ``W`` of each point's homogeneous coordinates on its frame."""
        c = self.constants_like(q)
        R, t = self._frames(q)
        n, F = R.shape[:2]
        M = torch.cat([R, t[..., None]], -1).permute(0, 2, 1, 3).reshape(n * 3, 4 * F)
        return (M @ c["W"]).view(n, 3, -1).transpose(1, 2)

    def _validated(self, q) -> torch.Tensor:
        q = check_trailing(q, "q", (self.robot.dof,))
        if q.dim() != 2:
            raise InvalidInputError(f"q: expected shape (n, {self.robot.dof}), got {tuple(q.shape)}")
        return q

    def centres(self, q) -> torch.Tensor:
        """``q (n, dof)`` → the sphere centres in the base frame, ``(n, S, 3)``."""
        return self.centres_unchecked(self._validated(q))

    def centres_unchecked(self, q: torch.Tensor) -> torch.Tensor:
        return self._points(q)[:, :self.count]

    # -- distances (every pair) -------------------------------------------------------------
    def distances(self, q) -> tuple[torch.Tensor, torch.Tensor]:
        """``q (n, dof)`` → ``(self (n, P), obstacles (n, S, M))``: the signed distance (m) of
        every sphere pair of :attr:`self_pairs` and of every sphere to every obstacle."""
        return self.distances_unchecked(self._validated(q))

    def distances_unchecked(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        c = self.constants_like(q)
        C = self.centres_unchecked(q)
        i, j = c["pair_i"][c["pair_w"] > 0], c["pair_j"][c["pair_w"] > 0]  # = self_pairs
        d_self = _norm(C[:, i] - C[:, j]) - c["radii"][i] - c["radii"][j]
        d_obs = C.new_zeros(C.shape[0], self.count, len(self.scene))
        for kind in _KINDS:
            if f"{kind}:index" not in c:
                continue
            # each sphere centre in each obstacle's frame: Rᵀ (x − t), (n, S, m, 3)
            x = ((C[:, :, None] - c[f"{kind}:t"])[..., None, :] @ c[f"{kind}:R"])[..., 0, :]
            p = {k: c[f"{kind}:{k}"] for k in ("half", "radius", "length") if f"{kind}:{k}" in c}
            d = _sdf(kind, x, p) - c["radii"][:, None]
            d_obs = d_obs.index_copy(2, c[f"{kind}:index"], d)
        return d_self, d_obs

    def min_distance(self, q) -> torch.Tensor:
        """``q (n, dof)`` → ``(n,)`` the smallest sphere signed distance, self and obstacles
        (``inf`` without pairs)."""
        d_self, d_obs = self.distances(q)
        d = torch.cat([d_self, d_obs.flatten(1)], 1)
        if d.shape[1] == 0:
            return d.new_full((d.shape[0],), math.inf)
        return d.amin(1)

    def free(self, q, margin: float = 0.0) -> torch.Tensor:
        """``q (n, dof)`` → ``(n,)`` bool: every sphere distance is at least ``margin`` (the cost is 0)."""
        with torch.no_grad():
            return self.min_distance(q) >= margin

    # -- the cost -----------------------------------------------------------------------------
    def collision_cost(self, q, margin=0.0) -> torch.Tensor:
        """``q (n, dof)`` → ``(n,)``: ``Σ max(0, margin − distance)`` (m) over every self-collision
        sphere pair and every sphere–obstacle pair; 0 exactly when every sphere distance is at
        least ``margin`` (a number, or a tensor ``(n,)``). Differentiable in ``q``."""
        q = self._validated(q)
        m = torch.as_tensor(margin, dtype=q.dtype, device=q.device)
        if m.dim() > 1 or (m.dim() == 1 and m.shape[0] != q.shape[0]) or not bool(torch.isfinite(m).all()):
            raise InvalidInputError(f"margin: expected a finite number or a tensor ({q.shape[0]},), got "
                                    f"{margin!r}")
        return self.collision_cost_unchecked(q, m)

    def collision_cost_unchecked(self, q: torch.Tensor, margin=0.0) -> torch.Tensor:
        c = self.constants_like(q)
        n, S = q.shape[0], self.count
        m = torch.as_tensor(margin, dtype=q.dtype, device=q.device).expand(n)
        X = self._points(q)
        C, B = X[:, :S], X[:, S:]
        flat = C.reshape(n * S, 3)
        cost = q.new_zeros(n)
        if len(self.link_pairs):
            la, lb = c["pair_links"][:, 0], c["pair_links"][:, 1]
            coarse = _norm(B[:, la] - B[:, lb]) - c["bound"][la] - c["bound"][lb]  # (n, LP)
            a, p = (coarse.detach() <= m[:, None]).nonzero(as_tuple=True)
            if len(a):
                i, j = c["pair_i"][p], c["pair_j"][p]  # (k, K)
                base = (a * S)[:, None]
                diff = flat.index_select(0, (base + i).flatten()) - flat.index_select(0, (base + j).flatten())
                d = _norm(diff).view(i.shape) - c["radii"][i] - c["radii"][j]
                cost = cost.index_add(0, a, (torch.relu(m[a, None] - d) * c["pair_w"][p]).sum(1))
        if len(self.scene):
            # every point in every obstacle's frame, Rᵀ (x − t): (n, S + links, M, 3)
            local = (X.reshape(-1, 3) @ c["obstacle_R"]).view(n, X.shape[1], -1, 3) - c["obstacle_Rt"]
            M = local.shape[2]
            cover = _norm(local[:, S:]) - c["bound"][:, None] - c["obstacle_bound"]  # (n, links, M)
            spheres = local[:, :S].reshape(n * S * M, 3)
            for kind in _KINDS:
                if f"{kind}:index" not in c:
                    continue
                index = c[f"{kind}:index"]
                a, link, o = (cover[:, :, index].detach() <= m[:, None, None]).nonzero(as_tuple=True)
                if not len(a):
                    continue
                s = c["link_s"][link]  # (k, spheres per link)
                x = spheres.index_select(0, (((a * S)[:, None] + s) * M + index[o][:, None]).flatten())
                p = {k: c[f"{kind}:{k}"][o][:, None] for k in ("half", "radius", "length")
                     if f"{kind}:{k}" in c}
                d = _sdf(kind, x.view(*s.shape, 3), p) - c["radii"][s]
                cost = cost.index_add(0, a, (torch.relu(m[a, None] - d) * c["link_w"][link]).sum(1))
        return cost


# -- agreement with the exact checker ----------------------------------------------------------

def agreement(model: SphereModel, checker: CollisionChecker, q,
              margins: Sequence[float] = (0.0, 0.01, 0.02)) -> dict[float, dict[str, int]]:
    """The spheres' verdict at each margin (free: every sphere distance at least the margin)
    against the exact checker's (its collision test) on ``q (n, dof)``, as counts
    ``{margin: {"n", "both_free", "sphere_free_exact_colliding", "sphere_colliding_exact_free",
    "both_colliding", "sphere_colliding_exact_clear"}}``: the 2×2 table, and of the
    configurations the spheres reject, those whose exact distance is at least the margin too
    (what the spheres' over-size costs). ``sphere_free_exact_colliding`` is the one that must be
    0: the spheres contain the geometry."""
    if not isinstance(model, SphereModel) or not isinstance(checker, CollisionChecker):
        raise InvalidInputError("agreement: expected a SphereModel and a CollisionChecker")
    if checker.scene != model.scene:
        raise InvalidInputError("checker: its scene is not the sphere model's")
    q = check_trailing(q, "q", (checker.dof,))
    if q.dim() != 2:
        raise InvalidInputError(f"q: expected shape (n, {checker.dof}), got {tuple(q.shape)}")
    with torch.no_grad():
        d = model.min_distance(q.to(torch.float64))
    result = checker.check(q)
    exact, exact_d = result.collision_free, result.min_distance
    out = {}
    for m in margins:
        s = d >= m
        out[float(m)] = {"n": len(q), "both_free": int((s & exact).sum()),
                         "sphere_free_exact_colliding": int((s & ~exact).sum()),
                         "sphere_colliding_exact_free": int((~s & exact).sum()),
                         "both_colliding": int((~s & ~exact).sum()),
                         "sphere_colliding_exact_clear": int((~s & (exact_d >= m)).sum())}
    return out


def near_obstacles(robot: UrdfChain, checker: CollisionChecker, n: int,
                   band: tuple[float, float] = (-0.01, 0.03), seed: int = 0, batch: int = 4096,
                   tries: int = 50) -> torch.Tensor:
    """``(≤ n, dof)`` float64 configurations, uniform in ``robot``'s joint limits (in its joint
    order, the checker's), kept when the exact
    distance of the robot to the scene (its closest robot–obstacle pair) is within ``band``
    (m); at most ``tries`` batches of ``batch`` are drawn."""
    robot_pairs = slice(checker.n_self_pairs, None)
    if not len(checker.pair_names[robot_pairs]):
        raise InvalidInputError("checker: its scene has no obstacles to be near")
    if tuple(checker.joint_names) != tuple(robot.joint_names):
        raise InvalidInputError("checker: its joints are not the robot's")
    lo, hi = (x.to(torch.float64) for x in robot.joint_limits)
    g = torch.Generator().manual_seed(seed)
    out, have = [], 0
    for _ in range(tries):
        q = lo + (hi - lo) * torch.rand(batch, robot.dof, generator=g, dtype=torch.float64)
        d = checker.check(q, all_pairs=True).distances[:, robot_pairs].min(1).values
        keep = q[(d >= band[0]) & (d <= band[1])]
        out.append(keep)
        have += len(keep)
        if have >= n:
            break
    return torch.cat(out)[:n]
