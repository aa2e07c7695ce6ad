"""Exact collision checking of a URDF robot against itself and a :class:`~.scene.Scene`, with
Pinocchio and its collision library coal (``pip install 'robkinet[collision]'``).

:class:`CollisionChecker` loads the robot's kinematic model (``pin.Model``) and its collision
geometries (``pin.GeometryModel``) from the URDF, adds each obstacle as a geometry fixed to the
universe (the URDF's root link: robkinet's base frame), and checks

* **self-collision pairs**: every two robot geometries on different links, less the pairs
  on the same moving body (links joined by fixed joints never move relative to each other),
  less the pairs of links adjacent in the URDF (one joint apart), less the pairs the robot's
  SRDF disables (``pin.removeCollisionPairs``);
* **robot–obstacle pairs**: every robot geometry against every obstacle (obstacles are not
  checked against each other).

Meshes are replaced by their convex hulls (``convex=True``, the default): coal treats a mesh
as a triangle surface, which has no inside, so its signed distance is 0 (not minus the depth)
when it penetrates, and a shape wholly inside it is not seen. A hull is a solid, with an exact
signed distance (GJK; EPA for the penetration depth). It is also conservative: it contains the
mesh. :attr:`LinkGeometry.hull_excess` says by how much: the Panda's collision meshes are
convex already (their hulls are < 0.04 % larger), the UR5's are not (its upper arm's and
forearm's hulls are ~50 % larger, its other links' 6–18 %). ``convex=False`` keeps the triangle
surfaces.

Configurations come in robkinet's joint order (``joint_names``, e.g. a
:class:`~robkinet.kinematics.UrdfChain`'s); Pinocchio's model may hold more joints (the Panda's
two finger joints): they are matched by name, and the joints robkinet does not drive are held at
``held[name]``, by default at Pinocchio's neutral value clamped into the joint's limits (0 for
the Panda's fingers: closed).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..errors import InvalidInputError, RobkinetError, UnknownNameError
from ..kinematics.urdf import UrdfChain, resolve_urdf, robot_from_urdf
from ..validation import check_trailing
from .scene import Obstacle, Scene

__all__ = ["CollisionChecker", "CollisionResult", "LinkGeometry", "default_srdf", "obstacle_shape",
           "coal_module", "GJK_TOLERANCE"]

#: coal's GJK and EPA tolerance (m) for every pair. Its default, 1e-6, leaves distances that
#: depend on the call history at that level where each call warm-starts from the previous one's
#: support points (Pinocchio's cached guess, which the checker's distance queries no longer
#: use: :class:`CollisionChecker`); at 1e-9 they agree to ~1e-12 m whatever came before, for
#: no measurable cost
GJK_TOLERANCE = 1e-9


def _pin():
    try:
        import pinocchio as pin
    except ImportError:
        raise RobkinetError("collision checking needs Pinocchio: "
                            "pip install 'robkinet[collision]'") from None
    return pin


def coal_module():
    """coal (Pinocchio ≥ 3.4), else its older name hpp-fcl: the same shapes either way."""
    try:
        import coal
    except ImportError:
        try:
            import hppfcl as coal
        except ImportError:
            raise RobkinetError("collision checking needs Pinocchio with coal (pin >= 4): "
                                "pip install 'robkinet[collision]'") from None
    return coal


def obstacle_shape(obstacle: Obstacle):
    """The coal shape of ``obstacle``, in its own frame: ``coal.Box`` takes full side lengths,
    ``coal.Capsule`` / ``coal.Cylinder`` a radius and the full length along z."""
    coal = coal_module()
    if obstacle.type == "box":
        return coal.Box(*obstacle.size)
    if obstacle.type == "sphere":
        return coal.Sphere(obstacle.radius)
    if obstacle.type == "capsule":
        return coal.Capsule(obstacle.radius, obstacle.length)
    return coal.Cylinder(obstacle.radius, obstacle.length)


def default_srdf(urdf: str | Path) -> Path | None:
    """The SRDF that sits beside a URDF as in ROS description packages and example-robot-data:
    ``PKG/urdf/NAME.urdf`` → ``PKG/srdf/NAME.srdf``, or ``None`` when there is none (e.g. the
    Panda's ``panda.srdf``; the UR5's ``ur5_robot.urdf`` has none by that name, its SRDF is
    ``ur_description/srdf/ur5.srdf``)."""
    path = resolve_urdf(urdf)
    candidate = path.parent.parent / "srdf" / f"{path.stem}.srdf"
    return candidate if candidate.is_file() else None


def _package_dirs(extra: Sequence[str | Path]) -> list[str]:
    """Where ``package://`` mesh URIs are looked up: ``extra``, then the installed
    example-robot-data's share folder (its URDFs say ``package://example-robot-data/robots/...``)."""
    from importlib import metadata

    dirs = [str(Path(d)) for d in extra]
    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        return dirs
    share = Path(dist.locate_file("cmeel.prefix/share"))
    return [*dirs, str(share)] if share.is_dir() else dirs


@dataclass(frozen=True)
class LinkGeometry:
    """One collision geometry of a robot link, as the checker uses it.

    Attributes:
        link: the URDF link it belongs to.
        name: Pinocchio's name for it (``LINK_k``).
        kind: ``"convex"`` (a mesh's hull), ``"mesh"`` (triangles), ``"box"``, ``"sphere"``,
            ``"capsule"``, ``"cylinder"``, or coal's class name for another shape.
        placement: ``(4, 4)`` float64, the geometry's frame in the link's frame.
        vertices: ``(k, 3)`` float64 in the geometry's frame, for ``convex`` and ``mesh``
            (the hull's vertices for ``convex``); ``None`` for primitives.
        size: a box's full side lengths ``(3,)``, else ``None``.
        radius: a sphere's, capsule's or cylinder's radius, else ``None``.
        length: a capsule's or cylinder's full length along its z, else ``None``.
        hull_excess: ``hull volume / mesh volume − 1`` for ``convex`` (0 for a convex mesh),
            else 0.
        geometry: the coal object itself.
    """

    link: str
    name: str
    kind: str
    placement: torch.Tensor
    vertices: torch.Tensor | None
    size: torch.Tensor | None
    radius: float | None
    length: float | None
    hull_excess: float
    geometry: object


@dataclass(frozen=True)
class CollisionResult:
    """Outcome of :meth:`CollisionChecker.check` for ``n`` configurations.

    Attributes:
        collision_free: ``(n,)`` bool — no checked pair intersects (coal's collision test).
        min_distance: ``(n,)`` float64 metres, the smallest signed distance over the checked
            pairs: the gap when positive, minus the penetration depth when negative; ``inf``
            when there are no pairs, ``NaN`` when distances were not asked for.
        pair: ``n`` names of each row's worst pair, the closest one (``"LINK / LINK"`` or
            ``"LINK / obstacle i (type)"``); without distances, the first colliding pair or
            ``""``.
        depth: ``(n,)`` float64 metres, that pair's penetration depth ``max(0, −min_distance)``
            (``NaN`` without distances).
        distances: ``(n, len(pair_names))`` float64 signed distance of every pair, or ``None``
            unless asked for (``all_pairs=True``).
        pair_names: the checked pairs' names, in the columns' order.
    """

    collision_free: torch.Tensor
    min_distance: torch.Tensor
    pair: list[str]
    depth: torch.Tensor
    distances: torch.Tensor | None
    pair_names: tuple[str, ...]

    def reasons(self) -> list[str]:
        """One line per row: ``"free (closest: PAIR at 12.3 mm)"`` or
        ``"collision: PAIR (depth 4.5 mm)"``."""
        out = []
        for i, free in enumerate(self.collision_free.tolist()):
            d = float(self.min_distance[i])
            if free:
                out.append(f"free (closest: {self.pair[i]} at {d * 1e3:.3g} mm)"
                           if self.pair[i] and math.isfinite(d) else "free")
            else:
                depth = float(self.depth[i])
                out.append(f"collision: {self.pair[i]}" + (f" (depth {depth * 1e3:.3g} mm)"
                                                           if math.isfinite(depth) else ""))
        return out


class CollisionChecker:
    """Exact self- and obstacle-collision checks of a URDF robot: ``q (n, dof) → CollisionResult``.

    Args:
        urdf: the URDF file (``"example-robot-data:..."`` names a file of that package).
        scene: the obstacles (a :class:`~.scene.Scene`, or ``None`` for none).
        srdf: the SRDF whose ``disable_collisions`` are dropped from the self-collision pairs;
            ``"auto"`` (default) takes :func:`default_srdf`'s file if there is one, ``None``
            takes none.
        joint_names: robkinet's joint order, the columns of ``q``; or ``end_link``: the joints of
            ``rk.robot_from_urdf(urdf, end_link)``; neither: every one-degree-of-freedom joint of
            Pinocchio's model, in its order.
        held: values for joints of the model that ``q`` does not hold (default: neutral).
        convex: replace meshes by their convex hulls (see the module's docstring).
        package_dirs: extra folders in which to resolve ``package://`` mesh URIs.

    Raises :class:`~robkinet.errors.InvalidInputError` for an unreadable URDF or SRDF and
    :class:`~robkinet.errors.UnknownNameError` for a joint name the model does not have.
    """

    def __init__(self, urdf: str | Path, scene: Scene | None = None, srdf: str | Path | None = "auto",
                 joint_names: Sequence[str] | None = None, end_link: str | None = None,
                 held: Mapping[str, float] | None = None, convex: bool = True,
                 package_dirs: Sequence[str | Path] = ()):
        pin = _pin()
        scene = Scene() if scene is None else scene
        if not isinstance(scene, Scene):
            raise InvalidInputError(f"scene: expected a Scene or None, got {type(scene).__name__}")
        path = resolve_urdf(urdf)
        if not path.is_file():
            raise InvalidInputError(f"URDF file {path} does not exist")
        try:
            model = pin.buildModelFromUrdf(str(path))
            geom = pin.buildGeomFromUrdf(model, str(path), pin.GeometryType.COLLISION,
                                         package_dirs=_package_dirs(package_dirs))
        except Exception as exc:  # noqa: BLE001 - any loader failure means a bad file or mesh
            raise InvalidInputError(f"{path}: Pinocchio cannot load it ({type(exc).__name__}: "
                                    f"{exc})") from None
        self.model, self.geometry_model, self.scene, self.urdf = model, geom, scene, path
        self.convex = bool(convex)
        self.joint_names = self._joint_order(joint_names, end_link)
        self._columns, self._base_q = self._joint_map(held or {})
        #: each column of ``q``'s index in Pinocchio's velocity (and Jacobian columns)
        self._velocity_columns = [model.joints[self._joint_id(n)].idx_v for n in self.joint_names]
        self._bounding: dict[str, np.ndarray] | None = None  # the broad phase's, made on first use
        self._managers = None  # collision_free's pool of broad-phase managers, made on first use
        self._scatter = None  # _pinocchio_q's index arrays, made on first use
        self._link_geometries = self._robot_geometries()
        n_robot = geom.ngeoms
        self.srdf = self._self_pairs(srdf)
        #: self-collision pairs checked (after the SRDF), then robot–obstacle pairs
        self.n_self_pairs = len(geom.collisionPairs)
        self._add_obstacles(n_robot)
        labels = [self._link_of(k) for k in range(n_robot)] + scene.labels()
        #: the checked pairs' names, ``"A / B"``, in :attr:`CollisionResult.pair_names`' order
        self.pair_names = tuple(f"{labels[p.first]} / {labels[p.second]}" for p in geom.collisionPairs)
        self.data = model.createData()
        self.geometry_data = geom.createData()
        for request in [*self.geometry_data.collisionRequests, *self.geometry_data.distanceRequests]:
            request.gjk_tolerance = request.epa_tolerance = GJK_TOLERANCE
        # Pinocchio's distance requests start each GJK from the pair's previous call's guess,
        # which leaves a distance (and so the collision-aware refinement) depending at ~1e-17 m
        # on what was computed before; from coal's default guess a row's distances are the same
        # bits whatever came before, for no measurable cost (``enable_cached_gjk_guess`` is
        # deprecated in coal 3, but Pinocchio 4 sets it, and it overrides ``gjk_initial_guess``)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            for request in self.geometry_data.distanceRequests:
                if getattr(request, "enable_cached_gjk_guess", False):
                    request.enable_cached_gjk_guess = False

    @classmethod
    def for_robot(cls, robot: UrdfChain, scene: Scene | None = None, **kwargs) -> CollisionChecker:
        """The checker of a URDF robot (``rk.robot_from_urdf``), in its joint order."""
        if not isinstance(robot, UrdfChain):
            raise InvalidInputError(f"robot: expected a URDF chain (rk.robot_from_urdf without "
                                    f"mobile=True), got {type(robot).__name__}")
        if robot.base_link is not None:
            raise InvalidInputError(f"robot: its base is {robot.base_link!r}, not the URDF's root; "
                                    "scenes are given in the root's frame")
        return cls(robot.path, scene, joint_names=robot.joint_names, **kwargs)

    # -- set-up ---------------------------------------------------------------------
    def _joint_order(self, joint_names, end_link) -> tuple[str, ...]:
        model = self.model
        if joint_names is not None and end_link is not None:
            raise InvalidInputError("give joint_names or end_link, not both")
        if end_link is not None:
            return tuple(robot_from_urdf(self.urdf, end_link).joint_names)
        if joint_names is None:
            return tuple(model.names[j] for j in range(1, model.njoints) if model.joints[j].nv == 1)
        if isinstance(joint_names, str) or not all(isinstance(n, str) for n in joint_names):
            raise InvalidInputError(f"joint_names: expected a list of joint names, got {joint_names!r}")
        names = tuple(joint_names)
        if len(set(names)) != len(names):
            raise InvalidInputError(f"joint_names: a name appears twice in {list(names)}")
        return names

    def _joint_id(self, name: str) -> int:
        model = self.model
        valid = [model.names[j] for j in range(1, model.njoints) if model.joints[j].nv == 1]
        if name not in valid:
            raise UnknownNameError("one-degree-of-freedom joint", name, valid)
        return model.getJointId(name)

    def _joint_map(self, held: Mapping[str, float]) -> tuple[list[tuple[int, int, bool]], np.ndarray]:
        """``([(column of q, index in Pinocchio's q, is (cos, sin)), ...], the full q's other
        values)``."""
        pin, model = _pin(), self.model
        base = pin.neutral(model).copy()
        lo, hi = model.lowerPositionLimit, model.upperPositionLimit
        for j in range(1, model.njoints):  # neutral, clamped into finite limits
            jm = model.joints[j]
            if jm.nq == 1 and math.isfinite(lo[jm.idx_q]) and math.isfinite(hi[jm.idx_q]):
                base[jm.idx_q] = min(max(base[jm.idx_q], lo[jm.idx_q]), hi[jm.idx_q])
        columns = []
        for k, name in enumerate(self.joint_names):
            jm = model.joints[self._joint_id(name)]
            columns.append((k, jm.idx_q, jm.nq == 2))  # nq 2: a continuous joint as (cos, sin)
        if not isinstance(held, Mapping):
            raise InvalidInputError(f"held: expected a mapping joint name → value, got {held!r}")
        for name, value in held.items():
            if name in self.joint_names:
                raise InvalidInputError(f"held: {name!r} is one of q's joints, not a held one")
            jm = model.joints[self._joint_id(name)]
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise InvalidInputError(f"held: {name!r}: expected a finite number, got {value!r}")
            if jm.nq == 2:
                base[jm.idx_q:jm.idx_q + 2] = math.cos(value), math.sin(value)
            else:
                base[jm.idx_q] = float(value)
        return columns, base

    def _link_of(self, k: int) -> str:
        go = self.geometry_model.geometryObjects[k]
        return self.model.frames[go.parentFrame].name

    def _robot_geometries(self) -> dict[str, tuple[LinkGeometry, ...]]:
        """Describe (and, with ``convex``, replace by hulls) the robot's collision geometries."""
        coal, model, out = coal_module(), self.model, {}
        for go in self.geometry_model.geometryObjects:
            frame = model.frames[go.parentFrame]
            # go.placement is in its joint's frame; the link's frame sits at frame.placement there
            in_link = torch.from_numpy((frame.placement.inverse() * go.placement).homogeneous.copy())
            g, kind, vertices, excess = go.geometry, type(go.geometry).__name__, None, 0.0
            size = radius = length = None
            if isinstance(g, coal.BVHModelBase):
                if self.convex:
                    g.buildConvexHull(True, "Qt")  # keep the hull's triangles: its volume
                    hull = g.convex
                    excess = float(hull.computeVolume() / g.computeVolume() - 1.0)
                    go.geometry, g, kind = hull, hull, "convex"
                    vertices = np.asarray(hull.points())
                else:
                    kind, vertices = "mesh", np.asarray(g.vertices())
            elif isinstance(g, coal.ConvexBase):
                kind, vertices = "convex", np.asarray(g.points())
            elif isinstance(g, coal.Box):
                kind, size = "box", torch.from_numpy(2.0 * np.asarray(g.halfSide))
            elif isinstance(g, coal.Sphere):
                kind, radius = "sphere", float(g.radius)
            elif isinstance(g, coal.Capsule | coal.Cylinder):
                kind = "capsule" if isinstance(g, coal.Capsule) else "cylinder"
                radius, length = float(g.radius), 2.0 * float(g.halfLength)
            if vertices is not None:
                vertices = torch.from_numpy(np.array(vertices, dtype=np.float64).reshape(-1, 3))
            out.setdefault(frame.name, []).append(LinkGeometry(
                frame.name, go.name, kind, in_link, vertices, size, radius, length, excess, g))
        return {link: tuple(gs) for link, gs in out.items()}

    def _adjacent_links(self) -> set[frozenset[str]]:
        """Pairs of links one URDF joint apart, from Pinocchio's frames (each link's frame hangs
        from its joint's frame, which hangs from the parent link's frame)."""
        pin, frames = _pin(), self.model.frames
        body, joints = pin.FrameType.BODY, (pin.FrameType.JOINT, pin.FrameType.FIXED_JOINT)
        out = set()
        for i, f in enumerate(frames):
            if f.type != body or f.parentFrame == i:
                continue
            j = frames[f.parentFrame]
            parent = frames[j.parentFrame]
            if j.type in joints and parent.type == body and parent.name != f.name:
                out.add(frozenset((parent.name, f.name)))
        return out

    def _self_pairs(self, srdf) -> Path | None:
        """Add the self-collision pairs, then drop the SRDF's; returns the SRDF used."""
        pin, geom = _pin(), self.geometry_model
        adjacent = self._adjacent_links()
        objs = geom.geometryObjects
        for a in range(geom.ngeoms):
            for b in range(a + 1, geom.ngeoms):
                if objs[a].parentJoint == objs[b].parentJoint:
                    continue  # the same moving body: their relative pose never changes
                if frozenset((self._link_of(a), self._link_of(b))) in adjacent:
                    continue
                geom.addCollisionPair(pin.CollisionPair(a, b))
        if isinstance(srdf, str) and srdf == "auto":
            srdf = default_srdf(self.urdf)
        if srdf is None:
            return None
        path = resolve_urdf(srdf)
        if not path.is_file():
            raise InvalidInputError(f"SRDF file {path} does not exist")
        if path.suffix.lower() != ".srdf":
            raise InvalidInputError(f"SRDF file {path}: expected a .srdf file")
        try:
            pin.removeCollisionPairs(self.model, geom, str(path), False)
        except Exception as exc:  # noqa: BLE001 - a parser failure means a bad file
            raise InvalidInputError(f"{path} is not a readable SRDF ({type(exc).__name__}: {exc})"
                                    ) from None
        return path

    def _add_obstacles(self, n_robot: int) -> None:
        pin, geom = _pin(), self.geometry_model
        for i, obstacle in enumerate(self.scene):
            T = obstacle.matrix().numpy()  # (its rotation block made exactly rigid)
            placement = pin.SE3(T[:3, :3].copy(), T[:3, 3].copy())
            k = geom.addGeometryObject(pin.GeometryObject(obstacle.label(i), 0, 0, placement,
                                                          obstacle_shape(obstacle)))
            for a in range(n_robot):
                geom.addCollisionPair(pin.CollisionPair(a, k))

    # -- what the next steps use -----------------------------------------------------
    @property
    def dof(self) -> int:
        """Number of columns of ``q``."""
        return len(self.joint_names)

    @property
    def link_geometries(self) -> dict[str, tuple[LinkGeometry, ...]]:
        """The robot's collision geometries by link (in the model's order), each with its
        placement in the link's frame (:class:`LinkGeometry`)."""
        return dict(self._link_geometries)

    def full_configuration(self, q) -> np.ndarray:
        """``q (n, dof)`` in robkinet's order → Pinocchio's configurations ``(n, model.nq)``
        (float64), the other joints held (see the class's docstring)."""
        return self._pinocchio_q(self._validated(q))

    def _pinocchio_q(self, q: np.ndarray) -> np.ndarray:
        """:meth:`full_configuration` of validated float64 ``q (n, dof)``."""
        if self._scatter is None:  # q's plain columns and continuous joints' (cos, sin) places
            plain = [(k, i) for k, i, cs in self._columns if not cs]
            turns = [(k, i) for k, i, cs in self._columns if cs]
            (pk, pi), (tk, ti) = (np.array(v, dtype=np.int64).reshape(-1, 2).T for v in (plain, turns))
            # every column plain, in q's order and side by side in Pinocchio's: one slice
            run = (not turns and len(pk) == self.dof and len(pk) > 0
                   and (pk == np.arange(len(pk))).all() and (np.diff(pi) == 1).all())
            self._scatter = ((pk, pi), (tk, ti), slice(int(pi[0]), int(pi[0]) + len(pi)) if run else None)
        (pk, pi), (tk, ti), run = self._scatter
        Q = np.empty((len(q), len(self._base_q)))
        Q[:] = self._base_q
        if run is not None:
            Q[:, run] = q
            return Q
        Q[:, pi] = q[:, pk]
        if len(tk):
            Q[:, ti], Q[:, ti + 1] = np.cos(q[:, tk]), np.sin(q[:, tk])
        return Q

    def link_poses(self, q) -> dict[str, torch.Tensor]:
        """The base-frame pose ``(n, 4, 4)`` float64 of each link that has collision geometry,
        at ``q (n, dof)`` (Pinocchio's forward kinematics; not differentiable)."""
        pin, model, data = _pin(), self.model, self.data
        Q = self.full_configuration(q)
        ids = {link: model.getFrameId(link) for link in self._link_geometries}
        out = {link: np.empty((len(Q), 4, 4)) for link in ids}
        for r, row in enumerate(Q):
            pin.framesForwardKinematics(model, data, row)
            for link, fid in ids.items():
                out[link][r] = data.oMf[fid].homogeneous
        return {link: torch.from_numpy(T) for link, T in out.items()}

    # -- the check ------------------------------------------------------------------
    def _validated(self, q) -> np.ndarray:
        t = check_trailing(q, "q", (self.dof,))
        if t.dim() != 2:
            raise InvalidInputError(f"q: expected shape (n, {self.dof}), got {tuple(t.shape)}")
        return t.detach().to(device="cpu", dtype=torch.float64).numpy()

    def collision_free(self, q) -> torch.Tensor:
        """``q (n, dof)`` → ``(n,)`` bool: whether each row is free of contact, the exact test
        alone (:meth:`check`'s ``collision_free`` without distances or pair names), the whole
        batch in one call into C++: Pinocchio's broad-phase manager (coal's dynamic AABB tree over
        the robot's and the scene's bodies, refitted per row) narrows the checked pairs to those
        whose bounding boxes overlap, and coal's narrow phase tests only those, with the same
        pairs and GJK tolerance as :meth:`check`. ~6x faster than :meth:`check` without
        distances on panda-shelf (10.5 against 69 µs a row, on the same answers).
        """
        return torch.from_numpy(self.collision_free_unchecked(self._validated(q)))

    def collision_free_unchecked(self, q: np.ndarray) -> np.ndarray:
        """:meth:`collision_free` of validated float64 ``q (n, dof)`` (numpy in and out)."""
        pin = _pin()
        Q = self._pinocchio_q(q)
        if not len(Q) or not len(self.pair_names):
            return np.ones(len(Q), dtype=bool)
        if self._managers is None:
            for go in self.geometry_model.geometryObjects:  # the tree needs every local AABB
                go.geometry.computeLocalAABB()
            self._managers = pin.BroadPhaseManagerPool_DynamicAABBTreeCollisionManager(
                self.model, self.geometry_model, 1)
            # its requests (GJK_TOLERANCE), from placements that exist (those of the neutral q)
            pin.updateGeometryPlacements(self.model, self.data, self.geometry_model,
                                         self.geometry_data, self._base_q)
            self._managers.update(self.geometry_data)
        collided = pin.computeCollisionsInParallel(1, self._managers, np.asfortranarray(Q.T), True)
        return ~np.asarray(collided, dtype=bool)

    def check(self, q, distances: bool = True, all_pairs: bool = False) -> CollisionResult:
        """Check ``q (n, dof)`` (robkinet's joint order; any float dtype or device, computed in
        float64) for collisions: ``pin.computeCollisions`` per row (without ``distances``:
        :meth:`collision_free` for the batch, then the colliding rows' first pair) and, with ``distances``
        (default), the closest pair's signed distance (coal's, for the pairs whose bounding
        volumes could be closer than the closest found so far: the same pair and distance as
        ``pin.computeDistances``, in a fraction of its time); ``all_pairs`` also returns every
        pair's distance (``pin.computeDistances``). Joint limits are not checked.

        Raises :class:`~robkinet.errors.InvalidInputError` on a wrong shape or NaN/inf.
        """
        pin = _pin()
        q = self._validated(q)
        Q = self._pinocchio_q(q)
        n, P = len(Q), len(self.pair_names)
        model, data, geom, gdata = self.model, self.data, self.geometry_model, self.geometry_data
        free = np.ones(n, dtype=bool)
        mind = np.full(n, math.inf if distances else math.nan)
        worst = [""] * n
        table = np.full((n, P), math.nan) if all_pairs else None
        results = gdata.collisionResults
        bound = self._lower_bounds(Q) if distances and not all_pairs else None
        rows = range(n)
        if not distances and not all_pairs:  # the batched test; the colliding rows' pairs below
            free = self.collision_free_unchecked(q)
            rows = np.nonzero(~free)[0]
        for r in rows:
            row = Q[r]
            # stop at the first colliding pair: only whether there is one is used
            collided = pin.computeCollisions(model, data, geom, gdata, row, True)
            free[r] = not collided
            if all_pairs:
                k = pin.computeDistances(model, data, geom, gdata, row)
                table[r] = [d.min_distance for d in gdata.distanceResults]
                if P:
                    mind[r], worst[r] = gdata.distanceResults[k].min_distance, self.pair_names[k]
            elif distances and P:  # the closest pair only, behind the broad phase
                mind[r], k = self._closest_pair(bound[r])
                worst[r] = self.pair_names[k]
            elif collided:  # stopped at the first colliding pair: find it
                worst[r] = next(self.pair_names[p] for p in range(P) if results[p].isCollision())
        mind_t = torch.from_numpy(mind)
        return CollisionResult(torch.from_numpy(free), mind_t, worst, (-mind_t).clamp(min=0.0),
                               None if table is None else torch.from_numpy(table), self.pair_names)

    def _bounds(self) -> dict[str, np.ndarray]:
        """The broad phase's constants (made once): each geometry's bounding sphere (centre in
        its joint's frame, homogeneous; radius: coal's local AABB's), and per pair the indices
        and radii it needs — a pair whose second body is fixed in the world (an obstacle) is
        bounded by that body's world AABB instead (``box:*``; its corners ``box:lo``, ``box:hi``
        coordinate first, ``(3, 1, pairs)``), any other by both spheres (``spheres:*``);
        ``order`` puts the pairs back in the checker's order; and, for the clearance's
        gradient, each pair's two joints (``pair:joints``, 0: fixed in the world) and each
        joint's support (``support``: the velocity columns that move it)."""
        if self._bounding is None:
            objs = self.geometry_model.geometryObjects
            centre, radius, lo, hi = [], [], [], []
            for go in objs:
                go.geometry.computeLocalAABB()
                centre.append([*go.placement.act(np.asarray(go.geometry.aabb_center)), 1.0])
                radius.append(float(go.geometry.aabb_radius))
                # a body fixed in the world: its AABB there, from the local box's corners
                box = go.geometry.aabb_local
                corners = np.array([[(box.max_ if k >> i & 1 else box.min_)[i] for i in range(3)]
                                    for k in range(8)])
                world = corners @ go.placement.rotation.T + go.placement.translation
                lo.append(world.min(0))
                hi.append(world.max(0))
            joint = np.array([go.parentJoint for go in objs], dtype=np.int64)
            radius, lo, hi = np.array(radius), np.array(lo).reshape(-1, 3), np.array(hi).reshape(-1, 3)
            pairs = np.array([[p.first, p.second] for p in self.geometry_model.collisionPairs],
                             dtype=np.int64).reshape(-1, 2)
            fixed = joint[pairs[:, 1]] == 0
            a_box, o_box = pairs[fixed, 0], pairs[fixed, 1]
            a_sph, o_sph = pairs[~fixed, 0], pairs[~fixed, 1]
            # per joint, the velocity columns that move it (its support's): a point fixed on
            # its body moves with exactly those
            support = np.zeros((self.model.njoints, self.model.nv), dtype=bool)
            for j in range(1, self.model.njoints):
                for k in self.model.supports[j]:
                    if k > 0:
                        jm = self.model.joints[k]
                        support[j, jm.idx_v:jm.idx_v + jm.nv] = True
            self._bounding = {
                "centre": np.array(centre).reshape(-1, 4), "joint": joint,
                "pair:joints": joint[pairs], "support": support,
                "box:a": a_box, "box:lo": np.ascontiguousarray(lo[o_box].T[:, None]),
                "box:hi": np.ascontiguousarray(hi[o_box].T[:, None]), "box:r": radius[a_box],
                "spheres:a": a_sph, "spheres:o": o_sph, "spheres:r": radius[a_sph] + radius[o_sph],
                "order": np.argsort(np.concatenate([np.nonzero(fixed)[0], np.nonzero(~fixed)[0]]))}
        return self._bounding

    def _lower_bounds(self, Q: np.ndarray) -> np.ndarray:
        """Pinocchio configurations ``Q (n, nq)`` → ``(n, pairs)``: a lower bound on each
        pair's signed distance — that of the first body's bounding sphere to the second's (a
        robot body) or to its world AABB (a body fixed in the world). Signed distance only
        grows when a set shrinks (a penetration depth too), so the bound holds whether the pair
        is apart or not. One forward kinematics a row, then every row at once."""
        pin, b = _pin(), self._bounds()
        model, data, nj = self.model, self.data, self.model.njoints
        oMi = data.oMi  # bound once: each ``data.oMi`` is a new view, and iterating it is slow
        M = np.empty((len(Q), nj, 4, 4))
        for r, row in enumerate(Q):
            pin.forwardKinematics(model, data, row)
            M[r] = [oMi[j].homogeneous for j in range(nj)]
        # the sphere centres in the world, coordinate first (3, n, geometries): the steps below
        # then run on contiguous (n, pairs) planes
        c = np.einsum("ngij,gj->ing", M[:, b["joint"], :3], b["centre"])
        ca = c[:, :, b["box:a"]]
        x, y, z = np.maximum(b["box:lo"] - ca, ca - b["box:hi"])  # the box's SDF at the centre
        px, py, pz = np.maximum(x, 0.0), np.maximum(y, 0.0), np.maximum(z, 0.0)
        box = (np.sqrt(px * px + py * py + pz * pz) + np.minimum(np.maximum(np.maximum(x, y), z), 0.0)
               - b["box:r"])
        x, y, z = c[:, :, b["spheres:a"]] - c[:, :, b["spheres:o"]]
        spheres = np.sqrt(x * x + y * y + z * z) - b["spheres:r"]
        return np.concatenate([box, spheres], 1)[:, b["order"]]

    def _closest_pair(self, bound: np.ndarray) -> tuple[float, int]:
        """After the geometry placements of a row whose pairs' lower bounds are ``bound
        (pairs,)``: ``(signed distance, pair)`` of the closest pair, exactly as
        ``pin.computeDistances`` finds it, computing the pairs in the order of their bounds
        until the next bound is no closer (``(inf, -1)`` without pairs)."""
        pin, geom, gdata = _pin(), self.geometry_model, self.geometry_data
        best, k = math.inf, -1
        for p in np.argsort(bound, kind="stable"):
            if bound[p] >= best:
                break
            d = pin.computeDistance(geom, gdata, int(p)).min_distance
            if d < best:
                best, k = d, int(p)
        return best, k

    def clearance(self, q, margin: float, gradient: bool = True
                  ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``q (n, dof)`` → ``(cost (n,), gradient (n, dof))``, float64 (the gradient ``None``
        without ``gradient``): the clearance cost ``Σ max(0, margin − d)`` (m) over every checked
        pair's signed distance ``d`` (coal's, as :meth:`check` computes it: the gap, or minus the
        penetration depth), 0 exactly when every pair keeps ``margin``, and its gradient in
        ``q``. A broad phase (bounding spheres of the robot's geometries, the obstacles' AABBs)
        skips the pairs that cannot be closer than ``margin``.

        The gradient is analytic: coal's witness points ``p₁, p₂`` (on the pair's first and
        second body, ``p₂ − p₁ = d n`` with its unit normal ``n``) move with their bodies, so
        ``∂d/∂q = nᵀ (J(p₂) − J(p₁))`` with ``J(p)`` the linear Jacobian of a point fixed on its
        body (from Pinocchio's joint Jacobians; 0 for an obstacle). ``d`` is piecewise
        smooth (its witness features change at edges and faces), so the gradient is that of the
        smooth piece ``q`` is on.
        """
        pin = _pin()
        if isinstance(margin, bool) or not isinstance(margin, int | float) or not math.isfinite(margin):
            raise InvalidInputError(f"margin: expected a finite number (m), got {margin!r}")
        Q = self.full_configuration(q)
        model, data, geom, gdata = self.model, self.data, self.geometry_model, self.geometry_data
        b = self._bounds()
        cost, grad = np.zeros(len(Q)), np.zeros((len(Q), self.dof))
        maybe = self._lower_bounds(Q) < margin
        # the near pairs' witness points and normals, row after row, for the gradient below
        slots, pairs, normals, first, second, jacobians, rows = [], [], [], [], [], [], []
        for r, row in enumerate(Q):
            if gradient:
                pin.computeJointJacobians(model, data, row)  # and the forward kinematics
            else:
                pin.forwardKinematics(model, data, row)
            pin.updateGeometryPlacements(model, data, geom, gdata)
            total, slot, near = 0.0, len(jacobians), False
            for p in np.flatnonzero(maybe[r]).tolist():
                res = pin.computeDistance(geom, gdata, p)
                d = res.min_distance
                if d < margin:
                    total += margin - d
                    near = True
                    if gradient:  # copies: the pair's next query overwrites res.normal
                        slots.append(slot)
                        pairs.append(p)
                        normals.append(res.normal.copy())
                        first.append(res.getNearestPoint1())
                        second.append(res.getNearestPoint2())
            cost[r] = total
            if near and gradient:
                jacobians.append(data.J.copy())
                rows.append(r)
        if rows:
            # a point p fixed on its joint's body moves at v₀ + ω × p, with (v₀, ω) = J q̇ the
            # body's spatial velocity at the world's origin (data.J, computeJointJacobians',
            # over the columns that move that joint; none for an obstacle's, 0), so
            # nᵀ J(p) = [n, p × n]ᵀ J; the cost's gradient is that at p₁ less that at p₂, with
            # every near pair of every row at once (first bodies, then second bodies)
            n = np.array(normals)
            nx, ny, nz = np.concatenate([n, -n]).T
            px, py, pz = np.array(first + second).T
            w = np.stack([nx, ny, nz, py * nz - pz * ny, pz * nx - px * nz, px * ny - py * nx], 1)
            slot = np.array(slots * 2)
            joints = b["pair:joints"][pairs].T.reshape(-1)
            each = np.einsum("ks,ksv->kv", w, np.array(jacobians)[slot]) * b["support"][joints]
            g = np.zeros((len(rows), model.nv))
            np.add.at(g, slot, each)
            grad[rows] = g[:, self._velocity_columns]
        return torch.from_numpy(cost), torch.from_numpy(grad) if gradient else None

    def __repr__(self) -> str:
        return (f"CollisionChecker({self.urdf.name}, dof={self.dof}, {len(self.scene)} obstacles, "
                f"{self.n_self_pairs} self pairs + {len(self.pair_names) - self.n_self_pairs} "
                f"obstacle pairs, srdf={self.srdf.name if self.srdf else None})")
