"""Task figures: top-down view of an episode and the arm at a bolt (3-D and side view); the
animated GIF of Task 2 is :mod:`.animation`. Matplotlib is imported lazily (``robkinet[plot]``)."""

from __future__ import annotations

import math
from pathlib import Path

import torch

from ...plots import _plt, _save
from .workcell import Pack

__all__ = ["task_figures", "plot_topdown", "plot_arm", "footprint_outline"]

_F64 = torch.float64


def footprint_outline(pack: Pack, grow: float = 0.0, n: int = 12) -> torch.Tensor:
    """World ``(k, 2)`` closed outline of the footprint grown by ``grow`` (rounded corners)."""
    ws = pack.workstation
    cx, cy = ws.pack_center
    hx, hy = ws.pack_size[0] / 2, ws.pack_size[1] / 2
    pts = []
    for sx, sy, a0 in ((1, 1, 0.0), (-1, 1, 90.0), (-1, -1, 180.0), (1, -1, 270.0)):
        for k in range(n + 1):
            a = math.radians(a0 + 90.0 * k / n)
            pts.append([cx + sx * hx + grow * math.cos(a), cy + sy * hy + grow * math.sin(a)])
    pts.append(pts[0])
    return pack.world_xy(torch.tensor(pts, dtype=_F64))


def _draw_cell(ax, ep):
    for p in ep.cell.packs:
        fp = footprint_outline(p).numpy()
        ax.fill(fp[:, 0], fp[:, 1], color="0.8", zorder=1)
        ko = footprint_outline(p, p.workstation.keep_out_margin).numpy()
        ax.plot(ko[:, 0], ko[:, 1], color="tab:red", lw=0.8, ls="--", zorder=2)
        c = p.center_xy
        circ = torch.linspace(0, 2 * math.pi, 121, dtype=_F64)
        r = p.workstation.cell_radius
        ax.plot(float(c[0]) + r * torch.cos(circ), float(c[1]) + r * torch.sin(circ),
                color="0.6", lw=0.6, ls=":", zorder=1)


def _draw_base(ax, base, color, label=None, size=0.25):
    psi, x, y = (float(v) for v in base)
    ax.plot([x], [y], marker="o", color=color, ms=5, zorder=5, label=label)
    ax.annotate("", xy=(x + size * math.cos(psi), y + size * math.sin(psi)), xytext=(x, y),
                arrowprops={"arrowstyle": "->", "color": color, "lw": 1.2}, zorder=5)


def plot_topdown(ep, rec, path, title: str = "") -> Path:
    """Packs (grey), keep-out zones (red dashes), workcell radius (dots), bolts (green done,
    red failed), commanded bases (blue arrows: yaw), true landed bases (orange) and the path."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 6.5) if ep.task == "task3" else (6.5, 5.5))
    _draw_cell(ax, ep)
    outcome = {(k, b): c for k, b, c in rec["outcomes"]}
    for k, T in enumerate(ep.bolts):
        for b in range(len(T)):
            ok = outcome.get((k, b)) == "ok"
            ax.plot(float(T[b, 0, 3]), float(T[b, 1, 3]), marker="." if ok else "x",
                    color="tab:green" if ok else "tab:red", ms=7 if ok else 9, zorder=4)
    path_pts = [ep.start[1:3].tolist()] + [s["true"][1:3] for s in rec["stops"]]
    px, py = zip(*path_pts, strict=True)
    ax.plot(px, py, color="tab:blue", lw=0.9, alpha=0.7, zorder=3)
    _draw_base(ax, ep.start, "k", "start")
    for i, s in enumerate(rec["stops"]):
        _draw_base(ax, s["commanded"], "tab:blue", "commanded base" if i == 0 else None)
        ax.plot([s["true"][1]], [s["true"][2]], marker="o", color="tab:orange", ms=3, zorder=6,
                label="landed (true) base" if i == 0 else None)
    if ep.task == "task3":
        for rank, k in enumerate(rec["order"]):
            c = ep.cell.packs[k].center_xy
            ax.text(float(c[0]), float(c[1]), str(rank + 1), ha="center", va="center",
                    fontsize=12, weight="bold", zorder=7)
    done = rec["ok"]
    ax.set_title(title or f"{ep.task}: {done}/{rec['bolts']} bolts, {rec['base_moves']} base moves, "
                 f"{rec['travel_m']:.1f} m")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="best", fontsize=7)
    return _save(fig, path)


def _box_edges(pack: Pack, clearance: float):
    box = pack.obstacle(clearance)
    T, h = box.matrix(), torch.tensor(box.size, dtype=_F64) / 2
    corners = torch.tensor([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
                           dtype=_F64) * h
    w = corners @ T[:3, :3].T + T[:3, 3]
    edges = [(i, j) for i in range(8) for j in range(i + 1, 8)
             if int((corners[i] != corners[j]).sum()) == 1]
    return w.numpy(), edges


def plot_arm(ep, stop, bolt_index: int, arm_model, path) -> Path:
    """The arm at one bolt of ``stop`` (true base, executed joints): 3-D view and a side view in
    the vertical plane through the base and the bolt, with the pack's collision box and the
    arm's collision primitives (:class:`~robkinet.collision.AmmrChecker`)."""
    plt = _plt()
    base = torch.tensor(stop["true"], dtype=_F64)
    q = torch.tensor(stop["arm"][bolt_index], dtype=_F64)
    full = torch.cat([base, q])[None]
    # the arm's chain: the mount, the link bodies' origins, the flange
    links = arm_model.checker.link_poses(full)[0, 1:, :3, 3]
    flange = arm_model.checker.flange_pose(full)[0, :3, 3]
    mount = arm_model.robot.mount_pose(base)[:3, 3]
    pts = torch.cat([mount[None], links, flange[None]]).numpy()
    prims = arm_model.primitives(base, q)
    bolt = stop["bolts"][bolt_index]
    pack = ep.cell.packs[stop["pack"]]
    fig = plt.figure(figsize=(11, 4.8))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    w, edges = _box_edges(pack, arm_model.box_clearance)
    for i, j in edges:
        ax.plot(*zip(w[i], w[j], strict=True), color="0.5", lw=0.8)
    T = ep.bolts[stop["pack"]]
    ax.scatter(T[:, 0, 3], T[:, 1, 3], T[:, 2, 3], color="tab:green", s=8)
    ax.plot([pts[0, 0]] * 2, [pts[0, 1]] * 2, [0, pts[0, 2]], color="k", lw=4)
    ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], color="tab:blue", lw=1, marker="o", ms=3)
    for a, b, _, _ in prims:
        ax.plot(*zip(a.tolist(), b.tolist(), strict=True), color="tab:blue", lw=5, alpha=0.5)
    ax.scatter([bolt[0]], [bolt[1]], [bolt[2]], color="tab:red", s=30)
    lo = torch.minimum(torch.tensor(w).amin(0), torch.tensor(pts).amin(0))
    hi = torch.maximum(torch.tensor(w).amax(0), torch.tensor(pts).amax(0))
    lo[2] = 0.0
    ax.set_xlim(float(lo[0]), float(hi[0]))
    ax.set_ylim(float(lo[1]), float(hi[1]))
    ax.set_zlim(0.0, float(hi[2]))
    ax.set_box_aspect([float(v) for v in (hi - lo)])
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title("UR10e link chain and collision primitives' axes at a bolt (true base)",
                 fontsize=9)
    # side view: horizontal axis along base → bolt
    ax2 = fig.add_subplot(1, 2, 2)
    o = pts[0, :2]
    u = torch.tensor([bolt[0] - o[0], bolt[1] - o[1]], dtype=_F64)
    u = (u / torch.linalg.vector_norm(u)).numpy()
    s = (pts[:, :2] - o) @ u
    # a capsule's orthogonal projection is a stadium of the same radius (a cylinder's lies
    # inside its capsule's: drawn as that)
    for a, b, radius, _ in prims:
        a, b = a.numpy(), b.numpy()
        st = _stadium(((a[:2] - o) @ u, a[2]), ((b[:2] - o) @ u, b[2]), radius)
        ax2.fill(st[:, 0], st[:, 1], color="tab:blue", alpha=0.25, lw=0)
    ax2.plot(s, pts[:, 2], color="tab:blue", lw=1, marker="o", ms=3)
    ax2.plot([0, 0], [0, pts[0, 2]], color="k", lw=4)
    s_in, s_out = _section(pack, o, u)
    if s_in < s_out:
        ax2.fill_between([s_in, s_out], 0, w[:, 2].max(), color="0.85",
                         label="pack box (section)")
    ax2.plot([(torch.tensor(bolt[:2]) - torch.tensor(o)).numpy() @ u], [bolt[2]], "rx", ms=9,
             label="bolt")
    ax2.set_aspect("equal")
    ax2.set_xlabel("along base → bolt (m)")
    ax2.set_ylabel("z (m)")
    ax2.set_title("side view; collision primitives shaded (AmmrChecker)", fontsize=9)
    ax2.legend(fontsize=7, loc="upper right")
    return _save(fig, path)


def _section(pack: Pack, origin, u) -> tuple[float, float]:
    """Where the line ``origin + s·u`` (world xy, ``u`` unit) crosses the pack's footprint:
    ``(s_in, s_out)``, empty when ``s_in >= s_out`` (slab clipping in the pack frame)."""
    ws = pack.workstation
    o = pack.local_xy(torch.tensor(origin, dtype=_F64))
    d = pack.local_xy(torch.tensor(origin, dtype=_F64) + torch.tensor(u, dtype=_F64)) - o
    lo, hi = -math.inf, math.inf
    for k in range(2):
        c, h = ws.pack_center[k], ws.pack_size[k] / 2
        if abs(float(d[k])) < 1e-12:
            if not c - h <= float(o[k]) <= c + h:
                return 0.0, 0.0
            continue
        t1, t2 = sorted(((c - h - float(o[k])) / float(d[k]), (c + h - float(o[k])) / float(d[k])))
        lo, hi = max(lo, t1), min(hi, t2)
    return lo, hi


def _stadium(a, b, r, n: int = 16):
    """``(k, 2)`` outline of the 2-D capsule of radius ``r`` around segment ``a → b``."""
    ax, ay = a
    bx, by = b
    ang = math.atan2(by - ay, bx - ax)
    pts = [(bx + r * math.cos(ang + t), by + r * math.sin(ang + t))
           for t in torch.linspace(-math.pi / 2, math.pi / 2, n).tolist()]
    pts += [(ax + r * math.cos(ang + t), ay + r * math.sin(ang + t))
            for t in torch.linspace(math.pi / 2, 3 * math.pi / 2, n).tolist()]
    return torch.tensor(pts + pts[:1]).numpy()


def task_figures(task: str, runs, out_dir: Path, cfg) -> list[Path]:
    """Figures for ``task`` from its ``[(episode, record), ...]`` (the first episode) run with
    :class:`TaskConfig` ``cfg``: top-down view; for task 2 also the arm at its first bolt (its
    animation: :func:`.animation.task2_gif`)."""
    from .arm import ArmModel

    out_dir = Path(out_dir)
    ep, rec = runs[0]
    written = [plot_topdown(ep, rec, out_dir / f"tasks_{task}_topdown.png")]
    stops = [s for s in rec["stops"] if s["arm"]]
    if task == "task2" and stops:
        arm = ArmModel(ep.cell, clearance=cfg.box_clearance)
        written.append(plot_arm(ep, stops[0], 0, arm, out_dir / "tasks_arm_at_bolt.png"))
    return written
