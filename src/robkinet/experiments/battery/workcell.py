"""The battery workcell: packs placed at poses on the floor, their bolt layouts and base rules.

A :class:`Pack` wraps a :class:`~robkinet.scenarios.Workstation` (the geometry the samplers were
trained on, in the *pack frame*) and places it in the world at ``(x, y, yaw)``; the bolts of one
pack lie in one plane at height ``top`` (a real lid is flat). A :class:`Workcell` is a tuple of
packs: the base must stay outside *every* pack's keep-out zone and within the workcell radius of
the pack it works on; the robot must not touch any pack (:meth:`Workcell.scene`, checked by
:class:`~robkinet.collision.AmmrChecker`).

Bolt layouts (pack frame, inside ``bolt_edge_margin`` of the lid's edge; every bolt's tool yaw is
uniform in [−π, π) — a hex head sits at any angle):

* ``perimeter:P`` — lid bolts around the rim, about ``P`` metres apart (``perimeter:0.25`` gives
  20 on the default 1.6 m × 1.0 m pack);
* ``grid:AxB`` — an A × B grid of module bolts over the lid;
* ``rows:AxB`` — A rows of B busbar bolts along the long side, inset 0.15 m from the edge;
* ``random:N`` — N bolts uniform on the lid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

from ...collision import Obstacle, Scene, pack_obstacle
from ...errors import InvalidInputError
from ...kinematics import invert, make_transform, rot_x, rot_z
from ...scenarios import Workstation

__all__ = ["Pack", "Workcell", "layout_points", "LAYOUT_KINDS"]

LAYOUT_KINDS = ("perimeter", "grid", "rows", "random")
_F64 = torch.float64


def _wrap(a: torch.Tensor) -> torch.Tensor:
    return torch.atan2(torch.sin(a), torch.cos(a))


@dataclass(frozen=True)
class Pack:
    """A battery pack: ``workstation`` geometry (pack frame) placed at ``(x, y, yaw)`` in the world.

    The pack frame is the frame the samplers were trained in, so a bolt is handed to a sampler as
    ``local_pose(T_world_bolt)`` and the base it answers comes back through ``world_base``.
    """

    #: pack-frame origin in the world (m)
    x: float = 0.0
    y: float = 0.0
    #: pack-frame yaw about world z (rad)
    yaw: float = 0.0
    #: height of the lid, where the bolts are (m); the samplers were trained for 0.70–0.90
    top: float = 0.80
    #: footprint, keep-out margin and workcell radius, in the pack frame
    workstation: Workstation = field(default_factory=Workstation)

    def __post_init__(self):
        if not all(math.isfinite(v) for v in (self.x, self.y, self.yaw, self.top)) or self.top <= 0:
            raise InvalidInputError("pack pose must be finite and its top above the floor")

    # frames ----------------------------------------------------------------------------------
    @property
    def T_world_pack(self) -> torch.Tensor:
        """``(4, 4)`` float64: the pack frame in the world."""
        return make_transform(rot_z(torch.tensor(self.yaw, dtype=_F64)),
                              torch.tensor([self.x, self.y, 0.0], dtype=_F64))

    @property
    def center_xy(self) -> torch.Tensor:
        """``(2,)`` world position of the footprint's centre."""
        return self.world_xy(torch.tensor(self.workstation.pack_center, dtype=_F64))

    def world_xy(self, xy: torch.Tensor) -> torch.Tensor:
        """Pack-frame points ``(..., 2)`` → world ``(..., 2)``."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        R = torch.tensor([[c, -s], [s, c]], dtype=xy.dtype, device=xy.device)
        return xy @ R.T + torch.tensor([self.x, self.y], dtype=xy.dtype, device=xy.device)

    def local_xy(self, xy: torch.Tensor) -> torch.Tensor:
        """World points ``(..., 2)`` → pack frame ``(..., 2)``."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        R = torch.tensor([[c, -s], [s, c]], dtype=xy.dtype, device=xy.device)
        return (xy - torch.tensor([self.x, self.y], dtype=xy.dtype, device=xy.device)) @ R

    def world_base(self, base: torch.Tensor) -> torch.Tensor:
        """Pack-frame bases ``(..., 3)`` = (ψ, x, y) → world bases ``(..., 3)``."""
        return torch.cat([_wrap(base[..., :1] + self.yaw), self.world_xy(base[..., 1:3])], -1)

    def local_base(self, base: torch.Tensor) -> torch.Tensor:
        """World bases ``(..., 3)`` → pack frame ``(..., 3)``."""
        return torch.cat([_wrap(base[..., :1] - self.yaw), self.local_xy(base[..., 1:3])], -1)

    def local_pose(self, T_world: torch.Tensor) -> torch.Tensor:
        """World poses ``(..., 4, 4)`` → pack frame."""
        return invert(self.T_world_pack.to(T_world)) @ T_world

    # rules -------------------------------------------------------------------------------------
    def keep_out_clearance(self, xy: torch.Tensor) -> torch.Tensor:
        """``(...,)`` metres the world points ``xy (..., 2)`` are outside the keep-out zone
        (negative inside)."""
        ws = self.workstation
        return ws.footprint_distance(self.local_xy(xy)) - ws.keep_out_margin

    def cell_clearance(self, xy: torch.Tensor) -> torch.Tensor:
        """``(...,)`` metres the world points are inside the workcell radius (negative outside)."""
        return self.workstation.cell_radius - torch.linalg.vector_norm(
            xy - self.center_xy.to(xy), dim=-1)

    def obstacle(self, clearance: float) -> Obstacle:
        """The pack as a solid box from the floor to ``top − clearance``, in the world
        (:func:`~robkinet.collision.pack_obstacle`; its pose is the box's centre)."""
        h = self.top - clearance
        if h <= 0:
            raise InvalidInputError("collision clearance must stay below the pack's top")
        return pack_obstacle(self.workstation.pack_size, self.center_xy.tolist(), h, self.yaw)

    # bolts ---------------------------------------------------------------------------------------
    def bolts(self, layout: str, generator: torch.Generator) -> torch.Tensor:
        """World bolt poses ``T_world_bolt (n, 4, 4)`` of ``layout`` (see the module doc): on the
        lid at ``top``, tool z axis straight down, yaw uniform."""
        xy = layout_points(self.workstation, layout, generator)
        yaw = (2 * torch.rand(len(xy), generator=generator, dtype=_F64) - 1) * math.pi
        R = rot_z(yaw + self.yaw) @ rot_x(torch.tensor(math.pi, dtype=_F64))
        p = torch.cat([self.world_xy(xy), torch.full((len(xy), 1), self.top, dtype=_F64)], -1)
        return make_transform(R, p)


def layout_points(ws: Workstation, layout: str, generator: torch.Generator) -> torch.Tensor:
    """Pack-frame bolt positions ``(n, 2)`` of ``layout`` (``kind:args``, see the module doc)."""
    kind, _, arg = layout.partition(":")
    half = torch.tensor(ws.pack_size, dtype=_F64) / 2 - ws.bolt_edge_margin
    c = torch.tensor(ws.pack_center, dtype=_F64)
    try:
        if kind == "perimeter":
            pitch = float(arg or 0.25)
            if pitch <= 0:
                raise ValueError
            pts = []
            nx = max(1, round(2 * float(half[0]) / pitch))
            ny = max(1, round(2 * float(half[1]) / pitch))
            for i in range(nx):  # each side from one corner to (not including) the next
                pts.append([-half[0] + 2 * half[0] * i / nx, -half[1]])
                pts.append([half[0] - 2 * half[0] * i / nx, half[1]])
            for j in range(ny):
                pts.append([half[0], -half[1] + 2 * half[1] * j / ny])
                pts.append([-half[0], half[1] - 2 * half[1] * j / ny])
            return c + torch.tensor(pts, dtype=_F64)
        if kind in ("grid", "rows"):
            a, b = (int(v) for v in arg.lower().split("x"))
            if a < 1 or b < 1:
                raise ValueError
            if kind == "grid":  # b columns along x, a rows along y, evenly over the lid
                gx = torch.linspace(-1, 1, b + 2, dtype=_F64)[1:-1] * half[0]
                gy = torch.linspace(-1, 1, a + 2, dtype=_F64)[1:-1] * half[1]
            else:  # a rows of b along x, rows 0.15 m in from the long edges
                inset = min(0.15, float(half[1]))
                gx = torch.linspace(-1, 1, b, dtype=_F64) * half[0] if b > 1 else torch.zeros(1, dtype=_F64)
                gy = (torch.linspace(-1, 1, a, dtype=_F64) * (half[1] + ws.bolt_edge_margin - inset)
                      if a > 1 else torch.zeros(1, dtype=_F64))
            X, Y = torch.meshgrid(gx, gy, indexing="ij")
            return c + torch.stack([X.flatten(), Y.flatten()], -1)
        if kind == "random":
            n = int(arg)
            if n < 1:
                raise ValueError
            return c + (2 * torch.rand(n, 2, generator=generator, dtype=_F64) - 1) * half
    except ValueError:
        pass
    raise InvalidInputError(f"bolt layout {layout!r}: expected perimeter[:PITCH], grid:AxB, "
                            f"rows:AxB or random:N")


@dataclass(frozen=True)
class Workcell:
    """Packs on one floor (world frame, z up)."""

    packs: tuple[Pack, ...]

    def __post_init__(self):
        if not self.packs:
            raise InvalidInputError("a workcell needs at least one pack")

    def base_clearances(self, xy: torch.Tensor, pack: int) -> tuple[torch.Tensor, torch.Tensor]:
        """For base positions ``xy (..., 2)`` working on pack ``pack``: ``(keep-out clearance,
        workcell clearance)``, each ``(...,)`` metres, negative where the rule is broken (the
        keep-out clearance is the smallest over every pack)."""
        keep = torch.stack([p.keep_out_clearance(xy) for p in self.packs], -1).amin(-1)
        return keep, self.packs[pack].cell_clearance(xy)

    def scene(self, clearance: float) -> Scene:
        """Every pack as a box (:meth:`Pack.obstacle`), obstacle ``k`` being pack ``k``."""
        return Scene([p.obstacle(clearance) for p in self.packs])
