"""Network building blocks shared by the learned samplers: an MLP and a bounded output head."""

from __future__ import annotations

import math

import torch
from torch import nn

from .errors import InvalidInputError

__all__ = ["ACTIVATIONS", "BOUNDS", "BoundedHead", "mlp", "ConfigNet"]

BOUNDS = ("sin", "tanh", "clamp")
ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "silu": nn.SiLU, "gelu": nn.GELU}


def mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int, activation: str = "silu"
        ) -> nn.Sequential:
    """A plain MLP ``(…, in_dim) → (…, out_dim)`` with ``activation`` between linear layers."""
    if activation not in ACTIVATIONS:
        raise InvalidInputError(
            f"unknown activation {activation!r}; valid: {', '.join(sorted(ACTIVATIONS))}")
    layers: list[nn.Module] = []
    dims = (in_dim, *hidden)
    for a, b in zip(dims[:-1], dims[1:], strict=True):
        layers += [nn.Linear(a, b), ACTIVATIONS[activation]()]
    layers.append(nn.Linear(dims[-1], out_dim))
    return nn.Sequential(*layers)


class BoundedHead(nn.Module):
    """Maps raw network outputs to configurations that lie inside the limits by construction.

    * A periodic coordinate (a joint whose limits span at least [−π, π]) takes two raw
      outputs ``(c, s)`` and becomes ``atan2(s, c)`` in (−π, π]: no seam anywhere, and every
      orientation of the joint is reachable.
    * An ``angular`` coordinate that is not periodic (a revolute joint with most of a turn,
      e.g. the Panda's ±166°) also takes ``(c, s)``: it becomes ``mid + atan2(s, c)``, clamped
      into its limits with a straight-through gradient, so the answer can follow a target
      round the circle (a hand's roll) and only the gap between the limits is cut out.
    * A bounded coordinate takes one raw output ``u`` and becomes
      ``mid + half · sin(u)`` (``bound="sin"``, reaches both limits at finite ``u``) or
      ``mid + half · tanh(u)`` (``bound="tanh"``, the limits are asymptotes), or
      ``clamp(mid + half · u)`` with a straight-through gradient (``bound="clamp"``: full
      gradient up to and at the limits, where ``sin`` and ``tanh`` flatten out).

    Shapes: raw ``(..., raw_dim)`` → configs ``(..., out_dim)``.
    """

    def __init__(self, lower: torch.Tensor, upper: torch.Tensor, periodic: tuple[bool, ...],
                 bound: str = "sin", angular: tuple[bool, ...] | None = None):
        super().__init__()
        if bound not in BOUNDS:
            raise InvalidInputError(f"unknown bound {bound!r}; valid: {', '.join(BOUNDS)}")
        self.bound = bound
        lower = torch.as_tensor(lower, dtype=torch.float32)
        upper = torch.as_tensor(upper, dtype=torch.float32)
        self.register_buffer("mid", (lower + upper) / 2)
        self.register_buffer("half_range", (upper - lower) / 2)
        self.register_buffer("lower", lower)
        self.register_buffer("upper", upper)
        self.periodic = tuple(periodic)
        for i, p in enumerate(self.periodic):
            if p and not (lower[i] <= -math.pi + 1e-6 and upper[i] >= math.pi - 1e-6):
                raise InvalidInputError(f"output {i} is periodic but its limits "
                                        f"[{float(lower[i]):.4f}, {float(upper[i]):.4f}] do not "
                                        "span [-pi, pi]")
        self.angular = tuple(bool(a) or p for a, p in
                             zip(angular if angular is not None else self.periodic, self.periodic,
                                 strict=True))
        self.raw_dim = sum(2 if a else 1 for a in self.angular)
        # angular, non-periodic outputs: clamped with a straight-through gradient whatever the bound
        self.register_buffer("through", torch.tensor(
            [a and not p for p, a in zip(self.periodic, self.angular, strict=True)]), persistent=False)
        self.out_dim = len(self.periodic)

    def forward(self, raw: torch.Tensor) -> torch.Tensor:
        squash = {"sin": torch.sin, "tanh": torch.tanh, "clamp": _identity}[self.bound]
        outs, j = [], 0
        for i, (p, a) in enumerate(zip(self.periodic, self.angular, strict=True)):
            if a:
                angle = torch.atan2(raw[..., j + 1], raw[..., j])
                outs.append(angle if p else self.mid[i] + angle)
                j += 2
            else:
                outs.append(self.mid[i] + self.half_range[i] * squash(raw[..., j]))
                j += 1
        q = torch.stack(outs, dim=-1)
        # the clamp keeps the guarantee exact (sin/tanh: against rounding; clamp and angular
        # outputs: the bound itself, with the gradient passing straight through it)
        clamped = torch.clamp(q, self.lower, self.upper)
        if self.bound == "clamp":
            return q + (clamped - q).detach()
        if self.angular == self.periodic:
            return clamped
        return torch.where(self.through, q + (clamped - q).detach(), clamped)

    def embed(self, q: torch.Tensor) -> torch.Tensor:
        """Configurations ``(..., out_dim)`` → ``(..., raw_dim)`` without seams: a periodic
        coordinate becomes (cos, sin) (an angular one: of its offset from mid-range), a bounded
        one its offset from mid-range over half-range."""
        parts = []
        for i, (p, a) in enumerate(zip(self.periodic, self.angular, strict=True)):
            if a:
                x = q[..., i] if p else q[..., i] - self.mid[i]
                parts += [torch.cos(x), torch.sin(x)]
            else:
                parts.append((q[..., i] - self.mid[i]) / self.half_range[i])
        return torch.stack(parts, dim=-1)

    def raw_of(self, q: torch.Tensor) -> torch.Tensor:
        """A raw vector ``(raw_dim,)`` that the head maps to configuration ``q (out_dim,)``."""
        q = torch.as_tensor(q, dtype=self.mid.dtype)
        raw = []
        for i, (p, a) in enumerate(zip(self.periodic, self.angular, strict=True)):
            if a:
                x = q[i] if p else q[i] - self.mid[i]
                raw += [torch.cos(x), torch.sin(x)]
                continue
            x = ((q[i] - self.mid[i]) / self.half_range[i]).clamp(-0.999, 0.999)
            raw.append({"sin": torch.asin, "tanh": torch.atanh, "clamp": _identity}[self.bound](x))
        return torch.stack(raw)


def _identity(x: torch.Tensor) -> torch.Tensor:
    return x


class ConfigNet(nn.Module):
    """features ``(n, feature_dim)`` → configurations ``(n, heads, out_dim)`` inside the limits.

    ``heads`` > 1 gives several answers per target from one shared body (the last layer holds
    ``heads`` blocks of raw outputs), each head starting at its own home, so heads can settle
    in different solution branches.
    """

    def __init__(self, feature_dim: int, lower, upper, periodic, hidden: tuple[int, ...],
                 activation: str = "silu", bound: str = "clamp", home=None,
                 home_scale: float = 0.1, heads: int = 1, angular=None):
        super().__init__()
        if int(heads) < 1:
            raise InvalidInputError(f"heads: expected >= 1, got {heads}")
        self.heads = int(heads)
        self.head = BoundedHead(lower, upper, periodic, bound, angular)
        self.body = mlp(feature_dim, hidden, self.heads * self.head.raw_dim, activation)
        if home is not None:
            self.start_at(home, home_scale)

    @torch.no_grad()
    def start_at(self, home, scale: float = 0.1) -> None:
        """Make the untrained network answer ≈ ``home`` for every input: ``(out_dim,)`` for
        every head, or ``(heads, out_dim)``, one per head.

        For the bounded (non-angular) outputs the last layer's bias becomes ``home``'s raw
        vector and its weights shrink by ``scale``; angular outputs keep their random start
        (pinning them too would leave a winding defect — a point where the angle is undefined
        — inside the workspace). Training then moves every target's answer away from one common,
        non-singular configuration, so all of them descend into the same solution branch
        (e.g. one elbow of a planar arm) instead of splitting along a seam, which a random
        start — answers scattered around a singular configuration — tends to do.
        """
        home = torch.as_tensor(home, dtype=torch.float64)
        home = home.expand(self.heads, -1) if home.dim() == 1 else home
        if home.shape != (self.heads, self.head.out_dim):
            raise InvalidInputError(f"home: expected ({self.heads}, {self.head.out_dim}) or "
                                    f"({self.head.out_dim},), got {tuple(home.shape)}")
        last, r = self.body[-1], self.head.raw_dim
        rows = [j for j, a in enumerate(self._raw_angular()) if not a]
        for k in range(self.heads):
            idx = [k * r + j for j in rows]
            last.weight[idx] *= scale
            last.bias[idx] = self.head.raw_of(home[k]).to(last.bias)[rows]

    def _raw_angular(self) -> list[bool]:
        return [a for a in self.head.angular for _ in range(2 if a else 1)]

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        raw = self.body(features)
        return self.head(raw.unflatten(-1, (self.heads, self.head.raw_dim)))
