"""Task 2 as an animated GIF of the meshed AMMR (matplotlib 3-D, ``robkinet[plot]``).

The scene is the one the simulation ran: the first Task 2 episode of ``robkinet reproduce
tasks`` (same seed, default :class:`~.tasks.TaskConfig`, camera mode), its pack and bolts, and
the robot at each *true* (landed) base with the joints it executed at each bolt. The robot and
the pack are drawn from :mod:`robkinet.shapes`, the solids ``robkinet view`` shows. Bolt heads
turn green when their bolt succeeded, red when it failed.

Only the poses at the bolts come from the simulation. The frames in between are for the eye:
joint-space interpolation between bolts, the arm raised straight up before the base drives
(a straight line between landed bases) and lowered after; they were not planned or
collision-checked.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ...plots import _plt
from ...robots import robot as make_robot
from ...shapes import ARM_SIZES, COLORS, Box, Cylinder, dh_arm_shapes, pack_shapes
from .figures import footprint_outline

__all__ = ["Frame", "task2_frames", "write_gif", "draw_frame", "task2_gif", "episode_gif",
           "pack_corners", "GIF_NAME"]

GIF_NAME = "battery_task2.gif"
#: the arm straight up (UR10e: shoulder and wrist 1 at −90°), held while the base drives
_RAISED = np.array([0.0, -math.pi / 2, 0.0, -math.pi / 2, 0.0, 0.0])
_LIGHT = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
_DONE, _FAILED = (44, 160, 44), (214, 39, 40)


@dataclass(frozen=True)
class Frame:
    """One picture: the robot's whole configuration ``q (9,)`` (true base ψ, x, y, then the arm),
    the bolts whose outcome is shown so far (indices into the pack's bolts) and a caption."""

    q: np.ndarray
    shown: tuple[int, ...]
    caption: str


def _wrap(a):
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def task2_frames(rec: dict, bolts: np.ndarray, between: int = 3, drive: int = 5) -> list[Frame]:
    """Frames of an episode record ``rec`` (one pack; ``bolts (n, 4, 4)`` its bolt poses):
    ``between`` in-between frames from one bolt to the next, ``drive`` frames of each base
    move (after raising the arm in ``between``), and one frame at every executed bolt."""
    pos = np.asarray(bolts, dtype=np.float64)[:, :3, 3]
    shown: list[int] = []
    frames: list[Frame] = []
    stops = [s for s in rec["stops"] if s["arm"]]

    def moves(q0, q1, n, shown_now, caption):
        d = q1 - q0
        d[0], d[3:] = _wrap(d[0]), _wrap(d[3:])  # yaw and joints the short way round
        return [Frame(q0 + t * d, tuple(shown_now), caption)
                for t in np.linspace(0, 1, n + 2)[1:-1]]

    q = None
    for j, s in enumerate(stops):
        base = np.asarray(s["true"], dtype=np.float64)
        stop = f"base stop {j + 1}/{len(stops)}"
        if q is not None:  # raise the arm, drive, lower it at the first bolt below
            up = np.concatenate([q[:3], _RAISED])
            frames += moves(q, up, between, shown, f"{stop}: driving")
            there = np.concatenate([base, _RAISED])
            frames += moves(up, there, drive, shown, f"{stop}: driving") + [
                Frame(there, tuple(shown), f"{stop}: driving")]
            q = there
        for p, arm in zip(s["bolts"], s["arm"], strict=True):
            nxt = np.concatenate([base, np.asarray(arm, dtype=np.float64)])
            if q is not None:
                frames += moves(q, nxt, between, shown, stop)
            b = int(np.argmin(np.linalg.norm(pos - np.asarray(p), axis=1)))
            if b not in shown:
                shown.append(b)
            frames.append(Frame(nxt, tuple(shown), f"{stop}: bolt {len(shown)}/{len(pos)}"))
            q = nxt
    return frames


# -- solids as shaded polygons ---------------------------------------------------------------------
def _cylinder_polys(c: Cylinder, n: int) -> list[np.ndarray]:
    a = np.array([1.0, 0.0, 0.0]) if abs(c.axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(c.axis, a)
    u /= np.linalg.norm(u)
    v = np.cross(c.axis, u)
    t = np.linspace(0, 2 * math.pi, n, endpoint=False)
    ring = c.radius * (np.cos(t)[:, None] * u + np.sin(t)[:, None] * v)
    e0, e1 = c.ends
    bottom, top = e0 + ring, e1 + ring
    sides = [np.stack([bottom[i], bottom[i - 1], top[i - 1], top[i]]) for i in range(n)]
    return sides + [bottom[::-1], top]


def _box_polys(b: Box) -> list[np.ndarray]:
    h = 0.5 * b.size
    corner = lambda sx, sy, sz: b.center + b.R @ (h * [sx, sy, sz])  # noqa: E731
    faces = []
    for k in range(3):
        for s in (-1, 1):
            i, j = [m for m in range(3) if m != k]
            quad = []
            for a, c in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                x = [0, 0, 0]
                x[k], x[i], x[j] = s, a, c
                quad.append(corner(*x))
            faces.append(np.stack(quad))
    return faces


def _shade(poly: np.ndarray, rgb) -> tuple[float, float, float]:
    n = np.cross(poly[1] - poly[0], poly[2] - poly[0])
    norm = np.linalg.norm(n)
    k = 0.55 + 0.45 * abs(float(n @ _LIGHT)) / norm if norm > 0 else 0.8
    return tuple(min(1.0, k * c / 255) for c in rgb)


def _solids(items) -> tuple[list[np.ndarray], list]:
    """``items``: ``(solid, rgb, sides)`` → polygons and their shaded face colours."""
    polys, colors = [], []
    for solid, rgb, sides in items:
        if solid is None:
            continue
        ps = _box_polys(solid) if isinstance(solid, Box) else _cylinder_polys(solid, sides)
        polys += ps
        colors += [_shade(p, rgb) for p in ps]
    return polys, colors


# -- drawing and writing ---------------------------------------------------------------------------
def draw_frame(ax, frame: Frame, robot, pack, bolts: np.ndarray, ok: dict[int, bool],
               view: tuple[np.ndarray, np.ndarray]) -> None:
    """Draw ``frame`` on the 3-D axes ``ax``: the pack (a :class:`~.workcell.Pack`) and its
    ``bolts (n, 4, 4)`` (``ok``: bolt index → success, for the shown ones), its keep-out
    outline on the floor, and the AMMR ``robot`` at ``frame.q``; ``view`` is ``(lo, hi)`` of the
    box shown, ``(3,)`` each."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    ax.clear()
    lo, hi = view  # fixed limits, set first: no autoscaling to the drawn solids
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_autoscale_on(False)
    ws = pack.workstation
    ps = pack_shapes(pack.T_world_pack.numpy(), ws.pack_size, ws.pack_center, pack.top, bolts)
    state = [(_DONE if ok.get(i, True) else _FAILED) if i in frame.shown else COLORS["head"]
             for i in range(len(ps.heads))]
    arm = dh_arm_shapes(robot, frame.q)
    items = ([(ps.box, COLORS["pack"], 4)] + [(s, COLORS["stud"], 6) for s in ps.studs]
             + [(h, c, 8) for h, c in zip(ps.heads, state, strict=True)]
             + [(arm.base, COLORS["base"], 4)]
             + [(Cylinder.between(a, b, ARM_SIZES["rod_radius"]), COLORS["arm"], 12) for a, b in arm.rods]
             + [(j, COLORS["joint"], 12) for j in arm.joints] + [(arm.flange, COLORS["flange"], 12)])
    # drawn in this order (no depth sort between artists): the floor's keep-out outline, the
    # solids (depth-sorted among themselves), then bolt markers, too small to see as solids
    ax.computed_zorder = False
    ko = footprint_outline(pack, ws.keep_out_margin).numpy()
    ax.plot(ko[:, 0], ko[:, 1], 0.0, color=tuple(c / 255 for c in COLORS["keep_out"]), lw=0.8,
            ls="--", zorder=1)
    polys, colors = _solids(items)
    ax.add_collection3d(Poly3DCollection(polys, facecolors=colors, edgecolors=colors,
                                         linewidths=0.2, zorder=2), autolim=False)
    p = np.stack([h.center for h in ps.heads])
    ax.scatter(p[:, 0], p[:, 1], p[:, 2] + 0.01, c=[tuple(v / 255 for v in c) for c in state],
               s=10, depthshade=False, zorder=3)
    ax.set_box_aspect(tuple(hi - lo), zoom=1.45)
    ax.view_init(elev=30, azim=-58)
    ax.set_axis_off()
    ax.set_title(f"Task 2 (simulated), {frame.caption}", fontsize=9)


def write_gif(draw: Callable[[object, int], None], n_frames: int, path, fps: float = 6.0,
              size: tuple[float, float] = (6.4, 4.8), dpi: int = 100, colors: int = 64,
              hold_last: int = 1) -> Path:
    """Render ``draw(ax, i)`` for ``i`` in ``range(n_frames)`` on one 3-D axes and write them
    to ``path`` as a looping GIF (``fps`` frames per second; each frame reduced to ``colors``
    colours; the last shown ``hold_last`` times as long). Needs matplotlib and pillow."""
    from PIL import Image

    plt = _plt()
    if n_frames < 1:
        raise ValueError("write_gif: expected at least one frame")
    fig = plt.figure(figsize=size, dpi=dpi)
    ax = fig.add_axes((0, 0, 1, 0.94), projection="3d")
    images = []
    try:
        for i in range(n_frames):
            draw(ax, i)
            fig.canvas.draw()
            rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3]
            images.append(Image.fromarray(rgb).quantize(colors=colors, dither=Image.Dither.NONE))
    finally:
        plt.close(fig)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ms = round(1000 / fps)
    images[0].save(path, save_all=True, append_images=images[1:], loop=0, optimize=True,
                   duration=[ms] * (n_frames - 1) + [ms * max(1, hold_last)])
    return path


def task2_gif(path, episode: int = 0, between: int = 3, drive: int = 5, **gif) -> Path:
    """Run episode ``episode`` of Task 2 as ``robkinet reproduce tasks`` does (shipped DC sampler,
    default :class:`~.tasks.TaskConfig`) and write its animation to ``path``; ``gif`` goes to
    :func:`write_gif`."""
    from .report import EPISODE_SEED
    from .tasks import TASKS, TaskConfig, load_sampler, make_episode, run_episode

    cfg = TaskConfig(episodes=1)
    sampler, name = load_sampler(cfg.arm)
    g = torch.Generator().manual_seed(cfg.seed + EPISODE_SEED + 1000 * TASKS.index("task2") + episode)
    ep = make_episode("task2", g)
    rec = run_episode(ep, sampler, cfg, g, use_wbc_arm=cfg.arm != "ik" and name == "ammr-wbc")
    return episode_gif(ep, rec, path, between=between, drive=drive, **gif)


def episode_gif(ep, rec: dict, path, between: int = 3, drive: int = 5, **gif) -> Path:
    """The animation of one pack's episode ``ep`` with its record ``rec`` (see the module doc)."""
    robot = make_robot("ammr9")
    pack, bolts = ep.cell.packs[0], ep.bolts[0].numpy()
    ok = {b: c == "ok" for k, b, c in rec["outcomes"] if k == 0}
    frames = task2_frames(rec, bolts, between, drive)
    pts = [f.q[1:3] for f in frames] + [np.asarray(c) for c in pack_corners(pack)]
    lo = np.concatenate([np.min(pts, 0) - 0.6, [0.0]])
    hi = np.concatenate([np.max(pts, 0) + 0.6, [1.7]])
    return write_gif(lambda ax, i: draw_frame(ax, frames[i], robot, pack, bolts, ok, (lo, hi)),
                     len(frames), path, **{"hold_last": 8, **gif})


def pack_corners(pack) -> list[np.ndarray]:
    """The pack footprint's four corners in the world, ``(2,)`` each."""
    ws = pack.workstation
    (cx, cy), (sx, sy) = ws.pack_center, ws.pack_size
    xy = torch.tensor([[cx + a * sx / 2, cy + b * sy / 2] for a in (-1, 1) for b in (-1, 1)],
                      dtype=torch.float64)
    return list(pack.world_xy(xy).numpy())
