"""Battery workstation geometry: a 1.6 m × 1.0 m pack at the origin, bolts on its top at
0.70–0.90 m (tool pointing down), the keep-out footprint grown by 0.35 m, the 2.5 m workcell."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..errors import InvalidInputError
from ..kinematics import make_transform, rot_x, rot_z

__all__ = ["Workstation"]


@dataclass(frozen=True)
class Workstation:
    """A rectangular battery pack on the floor and the rules for the mobile base around it.

    All lengths in metres, in the world frame (z up). Bolts lie on the pack's top surface;
    the tool axis points straight down and its yaw about that axis is part of the target.
    """

    #: pack footprint (length along x, width along y)
    pack_size: tuple[float, float] = (1.6, 1.0)
    #: pack centre (x, y)
    pack_center: tuple[float, float] = (0.0, 0.0)
    #: bolt heights above the floor (min, max)
    bolt_height: tuple[float, float] = (0.70, 0.90)
    #: bolts keep this distance from the pack's edge
    bolt_edge_margin: float = 0.05
    #: the base must stay outside the footprint grown by this much
    keep_out_margin: float = 0.35
    #: and within this distance of the pack's centre
    cell_radius: float = 2.5

    def __post_init__(self):
        if min(self.pack_size) <= 2 * self.bolt_edge_margin:
            raise InvalidInputError("pack_size must exceed twice bolt_edge_margin")
        if not self.bolt_height[0] <= self.bolt_height[1]:
            raise InvalidInputError("bolt_height must be (min, max)")
        if self.cell_radius <= max(self.pack_size) / 2 + self.keep_out_margin:
            raise InvalidInputError("cell_radius leaves no room outside the keep-out zone")

    def sample_bolts(self, n: int, generator: torch.Generator) -> torch.Tensor:
        """``n`` bolt targets ``T_world_tool (n, 4, 4)`` (float64): uniform on the pack top,
        heights uniform, tool z axis straight down, yaw uniform in [−π, π)."""
        u = torch.rand(n, 4, generator=generator, dtype=torch.float64)
        half = torch.tensor(self.pack_size, dtype=torch.float64) / 2 - self.bolt_edge_margin
        c = torch.tensor(self.pack_center, dtype=torch.float64)
        xy = c + (2 * u[:, :2] - 1) * half
        z = self.bolt_height[0] + (self.bolt_height[1] - self.bolt_height[0]) * u[:, 2]
        yaw = (2 * u[:, 3] - 1) * math.pi
        R = rot_z(yaw) @ rot_x(torch.tensor(math.pi, dtype=torch.float64))
        return make_transform(R, torch.cat([xy, z[:, None]], -1))

    def footprint_distance(self, xy: torch.Tensor) -> torch.Tensor:
        """Signed distance ``(...,)`` from points ``xy (..., 2)`` to the pack's footprint
        rectangle: positive outside, negative inside. Differentiable almost everywhere."""
        c = torch.tensor(self.pack_center, dtype=xy.dtype, device=xy.device)
        half = torch.tensor(self.pack_size, dtype=xy.dtype, device=xy.device) / 2
        d = (xy - c).abs() - half
        outside = torch.linalg.vector_norm(torch.clamp(d, min=0) + 1e-12, dim=-1)
        inside = torch.clamp(d.max(-1).values, max=0)
        return outside + inside

    def base_violation(self, xy: torch.Tensor, slack: float = 0.0) -> torch.Tensor:
        """Hinge penalty ``(...,)`` in metres: how far the base is inside the keep-out zone plus
        how far it is outside the workcell, each rule tightened by ``slack``. With
        ``slack = 0`` it is zero exactly when both rules hold."""
        c = torch.tensor(self.pack_center, dtype=xy.dtype, device=xy.device)
        keep = torch.relu(self.keep_out_margin + slack - self.footprint_distance(xy))
        cell = torch.relu(torch.linalg.vector_norm(xy - c, dim=-1) - self.cell_radius + slack)
        return keep + cell

    def project_base(self, xy: torch.Tensor, slack: float = 1e-6) -> torch.Tensor:
        """Base positions ``xy (..., 2)`` moved the least distance that puts them ``slack``
        metres inside the allowed region (outside the keep-out zone, inside the workcell);
        those already there are returned unchanged. Not differentiable (a projection)."""
        c = torch.tensor(self.pack_center, dtype=xy.dtype, device=xy.device)
        half = torch.tensor(self.pack_size, dtype=xy.dtype, device=xy.device) / 2
        d = (xy - c).abs() - half
        sign = torch.where(xy >= c, 1.0, -1.0).to(xy)
        need = self.keep_out_margin + slack - self.footprint_distance(xy)
        # outside the footprint its distance grows along the clamped offset (unit after norm);
        # inside it along the axis of the nearest side
        out_dir = torch.clamp(d, min=0)
        out_dir = out_dir / torch.linalg.vector_norm(out_dir, dim=-1, keepdim=True).clamp_min(1e-300)
        axis = torch.nn.functional.one_hot(d.argmax(-1), 2).to(xy)
        direction = sign * torch.where((d > 0).any(-1, keepdim=True), out_dir, axis)
        moved = torch.where((need > 0)[..., None], xy + need.clamp_min(0)[..., None] * direction, xy)
        r = torch.linalg.vector_norm(moved - c, dim=-1, keepdim=True)
        limit = self.cell_radius - slack
        return torch.where(r > limit, c + (moved - c) * (limit / r), moved)

    def pack_under_tool(self, clearance: float = 0.01):
        """The pack as the collision checker sees it under a tool on its lid
        (:class:`~robkinet.collision.ur10e.PackUnderTool`): its footprint, its top ``clearance``
        below the flange (the lid: every bolt height is one pack's)."""
        from ..collision.ur10e import PackUnderTool

        return PackUnderTool(self.pack_size, self.pack_center, 0.0, clearance)

    def base_ok(self, xy: torch.Tensor) -> torch.Tensor:
        """``(...,)`` bool: outside the keep-out zone and inside the workcell."""
        c = torch.tensor(self.pack_center, dtype=xy.dtype, device=xy.device)
        return ((self.footprint_distance(xy) >= self.keep_out_margin)
                & (torch.linalg.vector_norm(xy - c, dim=-1) <= self.cell_radius))
