"""Robots and the workstation drawn in a viser scene.

A drawing is built once and moved by :meth:`RobotDrawing.show` with the robot's whole
configuration (``robot.dof`` values, numpy float64), which it keeps as ``joint_state``:

* :class:`PlanarDrawing`: a :class:`~robkinet.kinematics.PlanarChain`, links as cylinders;
* :class:`DHArmDrawing`: a :class:`~robkinet.kinematics.DHChain` (the UR10e), each joint a short
  cylinder about its axis and each DH offset (``d`` along z, ``a`` along x) a rod, optionally on
  a planar base drawn as a box (the AMMR, :class:`~robkinet.kinematics.MobileBaseArm`);
* :class:`UrdfDrawing`: a URDF chain with its own meshes, through ``viser.extras.ViserUrdf``
  (visual meshes for the robot, the simpler collision meshes for translucent ghosts).
"""

from __future__ import annotations

import math
import warnings
from importlib import metadata
from pathlib import Path

import numpy as np
import torch
import viser
import viser.transforms as vtf

from ..kinematics import DHChain, MobileBaseArm, PlanarChain
from ..shapes import ARM_SIZES, COLORS, Cylinder, arm_frames, dh_arm_shapes, pack_shapes

__all__ = ["RobotDrawing", "PlanarDrawing", "DHArmDrawing", "UrdfDrawing", "draw_workstation",
           "load_urdf_model", "wxyz_of", "Rod"]

RGB = tuple[int, int, int]


def wxyz_of(R: np.ndarray) -> np.ndarray:
    """The unit quaternion (w, x, y, z) of a rotation matrix ``(3, 3)``."""
    return vtf.SO3.from_matrix(np.asarray(R, dtype=np.float64)).wxyz


def _z_to(u: np.ndarray) -> np.ndarray:
    """A rotation matrix whose z column is the unit vector ``u``."""
    a = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(a, u)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(u, x), u], axis=1)


class Rod:
    """A cylinder of fixed radius between two points (hidden while they coincide)."""

    def __init__(self, server: viser.ViserServer, name: str, radius: float, color: RGB,
                 opacity: float | None = None):
        self.handle = server.scene.add_cylinder(name, radius=radius, height=1.0, color=color,
                                                opacity=opacity, cast_shadow=opacity is None)
        self._length = 1.0

    def place(self, a: np.ndarray, b: np.ndarray) -> None:
        rod = Cylinder.between(a, b, 0.0)
        if rod is None:
            self.handle.visible = False
            return
        if abs(rod.length - self._length) > 1e-9:
            self.handle.height = rod.length
            self._length = rod.length
        self.handle.wxyz = wxyz_of(_z_to(rod.axis))
        self.handle.position = rod.center
        self.handle.visible = True

    def set_color(self, color: RGB) -> None:
        if tuple(self.handle.color) != tuple(color):
            self.handle.color = color


class RobotDrawing:
    """A robot in the scene; :meth:`show` moves it to a whole configuration ``(dof,)``."""

    def __init__(self):
        #: the configuration drawn last (``robot.dof`` values), ``None`` before the first
        self.joint_state: np.ndarray | None = None
        #: a point halfway along the drawn arm (its elbow), where a ghost's label goes
        self.anchor = np.zeros(3)

    def show(self, q: np.ndarray) -> None:
        q = np.asarray(q, dtype=np.float64).reshape(-1)
        self._draw(q)
        self.joint_state = q.copy()

    def _draw(self, q: np.ndarray) -> None:
        raise NotImplementedError

    def set_color(self, color: RGB) -> None:  # noqa: B027 - a drawing with its own colours keeps them
        """Recolour the drawing (ghosts: green when their answer passes, red when it fails)."""

    @property
    def visible(self) -> bool:
        return self.root.visible

    @visible.setter
    def visible(self, value: bool) -> None:
        self.root.visible = bool(value)


class PlanarDrawing(RobotDrawing):
    """A planar arm in the plane z = 0: a base post, one cylinder per link and per joint."""

    def __init__(self, server: viser.ViserServer, chain: PlanarChain, name: str,
                 color: RGB = (70, 120, 200), opacity: float | None = None):
        super().__init__()
        self.chain = chain
        self.root = server.scene.add_frame(name, show_axes=False)
        scale = float(chain.lengths.sum())
        self.link_radius = 0.03 * scale
        self.links = [Rod(server, f"{name}/link{i}", self.link_radius, color, opacity)
                      for i in range(chain.dof)]
        self.joints = [server.scene.add_cylinder(f"{name}/joint{i}", radius=1.6 * self.link_radius,
                                                 height=2.5 * self.link_radius, color=(60, 60, 70),
                                                 opacity=opacity)
                       for i in range(chain.dof)]
        if opacity is None:
            server.scene.add_box(f"{name}/base", color=(80, 80, 90), position=(0, 0, -0.05 * scale),
                                 dimensions=(0.15 * scale, 0.15 * scale, 0.1 * scale))

    def points(self, q: np.ndarray) -> np.ndarray:
        """The joints' and the tip's positions ``(dof + 1, 3)``."""
        phi = np.cumsum(q)
        steps = self.chain.lengths.numpy()[:, None] * np.stack([np.cos(phi), np.sin(phi)], -1)
        xy = np.vstack([np.zeros((1, 2)), np.cumsum(steps, axis=0)])
        return np.hstack([xy, np.zeros((len(xy), 1))])

    def _draw(self, q):
        p = self.points(q)
        self.anchor = p[len(p) // 2]
        for i, rod in enumerate(self.links):
            rod.place(p[i], p[i + 1])
            self.joints[i].position = p[i]

    def set_color(self, color):
        for rod in self.links:
            rod.set_color(color)


class DHArmDrawing(RobotDrawing):
    """A DH arm (the UR10e), on a planar base drawn as a box when the robot is a
    :class:`~robkinet.kinematics.MobileBaseArm` (the AMMR's base: ψ, x, y); the solids are
    :func:`robkinet.shapes.dh_arm_shapes`."""

    def __init__(self, server: viser.ViserServer, robot, name: str, color: RGB = COLORS["arm"],
                 opacity: float | None = None):
        super().__init__()
        self.robot = robot
        self.mobile = isinstance(robot, MobileBaseArm)
        self.arm: DHChain = robot.arm if self.mobile else robot
        self.root = server.scene.add_frame(name, show_axes=False)
        self.base = None
        s = dh_arm_shapes(robot, np.zeros(robot.dof))
        if self.mobile:
            self.base = server.scene.add_box(f"{name}/base", color=COLORS["base"] if opacity is None
                                             else color, dimensions=tuple(s.base.size),
                                             opacity=opacity)
        dark = COLORS["joint"] if opacity is None else color
        self.rods = [Rod(server, f"{name}/rod{i}", ARM_SIZES["rod_radius"], color, opacity)
                     for i in range(len(s.rods))]
        self.joints = [server.scene.add_cylinder(f"{name}/joint{i}", radius=j.radius,
                                                 height=j.length, color=dark, opacity=opacity)
                       for i, j in enumerate(s.joints)]
        self.flange = server.scene.add_cylinder(f"{name}/flange", radius=s.flange.radius,
                                                height=s.flange.length, color=COLORS["flange"],
                                                opacity=opacity)

    def frames(self, q: np.ndarray) -> np.ndarray:
        """The arm's base frame then each joint's frame, in the world: ``(dof + 1, 4, 4)``."""
        return arm_frames(self.robot, q)

    def _draw(self, q):
        s = dh_arm_shapes(self.robot, q)
        if self.mobile:
            self.base.wxyz = wxyz_of(s.base.R)
            self.base.position = s.base.center
        self.anchor = s.frames[len(s.frames) // 2 - 1, :3, 3]  # the UR10e's elbow
        for rod, (a, b) in zip(self.rods, s.rods, strict=True):
            rod.place(a, b)
        for handle, j in zip(self.joints, s.joints, strict=True):
            handle.wxyz = wxyz_of(_z_to(j.axis))
            handle.position = j.center
        self.flange.wxyz = wxyz_of(_z_to(s.flange.axis))
        self.flange.position = s.flange.center

    def set_color(self, color):
        for rod in self.rods:
            rod.set_color(color)
        for h in (*self.joints, self.flange, *([self.base] if self.base is not None else [])):
            if tuple(h.color) != tuple(color):
                h.color = color


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# -- URDF robots -------------------------------------------------------------------------------
def _example_robot_data_share() -> Path | None:
    """``.../share`` of the installed example-robot-data (where its ``package://`` URIs point)."""
    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        return None
    return Path(dist.locate_file("cmeel.prefix/share"))


def mesh_filename_handler(urdf_path: Path):
    """yourdfpy's ``filename_handler`` for ``urdf_path``: ``package://example-robot-data/...``
    into the installed package's share directory, anything else by yourdfpy's own search
    (relative to the file, ``package://`` by walking up its directories)."""
    import yourdfpy

    share = _example_robot_data_share()
    prefix = "package://example-robot-data/"

    def handler(fname: str) -> str:
        if share is not None and fname.startswith(prefix):
            return str(share / "example-robot-data" / fname[len(prefix):])
        return yourdfpy.filename_handler_magic(fname, dir=urdf_path.parent)

    return handler


def load_urdf_model(path: Path):
    """The yourdfpy model of the URDF file ``path``, visual and collision meshes loaded."""
    import yourdfpy

    with warnings.catch_warnings():  # yourdfpy still calls trimesh's deprecated Scene.dump
        warnings.simplefilter("ignore", DeprecationWarning)
        return yourdfpy.URDF.load(path, build_scene_graph=True, load_meshes=True,
                                  build_collision_scene_graph=True, load_collision_meshes=True,
                                  filename_handler=mesh_filename_handler(Path(path)))


class UrdfDrawing(RobotDrawing):
    """A URDF chain through ``viser.extras.ViserUrdf``: the robot with its visual meshes, or a
    translucent ghost with its collision meshes (its visual ones when it has none).

    A ghost is built once per colour in ``ghost_colors`` (its meshes' colour is fixed when they
    are sent) and :meth:`set_color` shows the one asked for. ``robot`` is the scenario's chain:
    a :class:`~robkinet.kinematics.urdf.UrdfChain`, or one mounted on a planar base
    (``MobileBaseArm``, base drawn as a box). The URDF's joints that are not in the chain (the
    Panda's fingers) sit at mid-range; the chain's base link is the world frame's origin (as in
    the scenario).
    """

    def __init__(self, server: viser.ViserServer, robot, model, name: str,
                 ghost_colors: tuple[RGB, ...] | None = None, opacity: float = 0.3):
        from viser.extras import ViserUrdf

        super().__init__()
        self.robot = robot
        self.mobile = isinstance(robot, MobileBaseArm)
        self.chain = robot.arm if self.mobile else robot
        self.model = model
        self.root = server.scene.add_frame(name, show_axes=False)
        ghost = ghost_colors is not None
        self.base = None
        if self.mobile:
            h = max(float(robot.T_base_mount[2, 3]) - 0.02, 0.05)
            self.base = server.scene.add_box(f"{name}/base", color=COLORS["base"],
                                             dimensions=(*ARM_SIZES["base_xy"], h),
                                             opacity=opacity if ghost else None)
            self.base_height = h
        collision = ghost and bool(model.collision_scene.geometry)
        self.colors = tuple(ghost_colors) if ghost else (None,)
        self.roots, self.urdfs = [], []
        for k, color in enumerate(self.colors):
            root = f"{name}/urdf{k}"
            self.roots.append(server.scene.add_frame(root, show_axes=False, visible=k == 0))
            rgba = None if color is None else (*(c / 255 for c in color), opacity)
            self.urdfs.append(ViserUrdf(server, model, root_node_name=root,
                                        load_meshes=not collision, load_collision_meshes=collision,
                                        mesh_color_override=None if collision else rgba,
                                        collision_mesh_color_override=rgba if collision else None))
        self.active = 0
        names = self.urdfs[0].get_actuated_joint_names()
        limits = self.urdfs[0].get_actuated_joint_limits()
        index = {n: i for i, n in enumerate(self.chain.joint_names)}
        self._take = [index.get(n) for n in names]
        self._rest = np.array([0.5 * ((lo or 0.0) + (hi or 0.0)) for lo, hi in
                               (limits[n] for n in names)])
        mid = self.chain.joint_names[self.chain.dof // 2]
        self._elbow = model.joint_map[mid].child if mid in model.joint_map else None
        #: the URDF configuration drawn last (``get_actuated_joint_names()`` order)
        self.cfg: np.ndarray | None = None

    @property
    def urdf(self):
        """The ``ViserUrdf`` shown now."""
        return self.urdfs[self.active]

    def _draw(self, q):
        q_arm = q[3:] if self.mobile else q
        cfg = np.array([q_arm[i] if i is not None else r for i, r in zip(self._take, self._rest,
                                                                          strict=True)])
        self.urdf.update_cfg(cfg)
        self.cfg = cfg
        # the chain's base link sits at the world's origin (or on the base's mount)
        T = np.eye(4)
        if self.mobile:
            qt = torch.as_tensor(q[:3], dtype=torch.float64)
            T = self.robot.mount_pose(qt).numpy()
            self.base.wxyz = wxyz_of(_rot_z(q[0]))
            self.base.position = (q[1], q[2], self.base_height / 2)
        if self.chain.base_link is not None:
            T = T @ np.linalg.inv(self.model.get_transform(self.chain.base_link,
                                                           self.model.base_link))
        root = self.roots[self.active]
        root.wxyz = wxyz_of(T[:3, :3])
        root.position = T[:3, 3]
        if self._elbow is not None:
            self.anchor = (T @ self.model.get_transform(self._elbow, self.model.base_link))[:3, 3]

    def set_color(self, color):
        if color not in self.colors or self.colors.index(color) == self.active:
            return
        self.roots[self.active].visible = False
        self.active = self.colors.index(color)
        self.roots[self.active].visible = True
        if self.joint_state is not None:
            self._draw(self.joint_state)


# -- the battery workstation -----------------------------------------------------------------
#: colour and opacity of a scene's obstacles
OBSTACLE_RGB, OBSTACLE_OPACITY = (150, 120, 90), 0.6


def draw_scene(server: viser.ViserServer, scene) -> list:
    """A :class:`~robkinet.collision.Scene`'s obstacles under ``/scene`` (boxes, spheres,
    cylinders, and capsules as a cylinder with two end spheres, along their local z); returns
    the handles."""
    handles = []
    for i, o in enumerate(scene):
        T = o.matrix().numpy()
        p, wxyz = T[:3, 3], wxyz_of(T[:3, :3])
        style = {"color": OBSTACLE_RGB, "opacity": OBSTACLE_OPACITY}
        name = f"/scene/obstacle{i}"
        if o.type == "box":
            handles.append(server.scene.add_box(name, dimensions=tuple(o.size), position=p, wxyz=wxyz,
                                                **style))
        elif o.type == "sphere":
            handles.append(server.scene.add_icosphere(name, radius=o.radius, position=p, **style))
        else:  # cylinder or capsule: along the local z axis
            handles.append(server.scene.add_cylinder(name, radius=o.radius, height=o.length,
                                                     position=p, wxyz=wxyz, **style))
            if o.type == "capsule":
                for end, sign in (("top", 1.0), ("bottom", -1.0)):
                    c = p + sign * o.length / 2 * T[:3, 2]
                    handles.append(server.scene.add_icosphere(f"{name}/{end}", radius=o.radius,
                                                              position=c, **style))
    return handles


def draw_workstation(server: viser.ViserServer, ws, bolts: np.ndarray) -> None:
    """The battery pack (a box up to the lowest bolt height), bolt markers at ``bolts``
    (``(n, 4, 4)`` poses), the keep-out outline and the workcell's edge, under ``/workstation``."""
    (lx, ly), (cx, cy) = ws.pack_size, ws.pack_center
    pack = pack_shapes(np.eye(4), ws.pack_size, ws.pack_center, ws.bolt_height[0], bolts)
    server.scene.add_box("/workstation/pack", color=COLORS["pack"], dimensions=tuple(pack.box.size),
                         position=pack.box.center, wxyz=wxyz_of(pack.box.R))
    for i, (stud, head) in enumerate(zip(pack.studs, pack.heads, strict=True)):
        for part, c in (("stud", stud), ("head", head)):
            server.scene.add_cylinder(f"/workstation/bolt{i}/{part}", radius=c.radius,
                                      height=c.length, color=COLORS[part], position=c.center)
    # keep-out: the footprint grown by the margin (rounded corners); workcell: a circle
    m, n = ws.keep_out_margin, 16
    pts = []
    for k, (sx, sy) in enumerate(((1, 1), (-1, 1), (-1, -1), (1, -1))):
        for j in range(n + 1):
            t = (k + j / n) * math.pi / 2
            pts.append((cx + sx * lx / 2 + m * math.cos(t), cy + sy * ly / 2 + m * math.sin(t)))
    _polyline(server, "/workstation/keep_out", pts, COLORS["keep_out"])
    r = ws.cell_radius
    circle = [(cx + r * math.cos(t), cy + r * math.sin(t)) for t in np.linspace(0, 2 * math.pi, 97)]
    _polyline(server, "/workstation/cell", circle, COLORS["cell"])


def _polyline(server, name: str, xy, color: RGB) -> None:
    p = np.array([(x, y, 0.002) for x, y in xy] + [(xy[0][0], xy[0][1], 0.002)])
    server.scene.add_line_segments(name, np.stack([p[:-1], p[1:]], axis=1), color, thickness=0.01)
