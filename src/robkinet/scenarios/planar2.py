"""Scenario ``planar2``: the 2-link planar arm (l1 = 0.30 m, l2 = 0.25 m) reaching a point in its plane."""

from __future__ import annotations

import math

import torch

from ..errors import InvalidInputError
from ..kinematics import make_transform, rot_z
from ..robots import robot
from .base import Scenario, ScenarioKernelSpec

__all__ = ["Planar2"]


class Planar2(Scenario):
    """Outputs (θ1, θ2); success = position within 1 mm and joints within limits.

    Targets are FK of θ drawn uniformly inside the limits, so every target is reachable
    and most have two solutions (elbow left/right). The target's orientation is
    reported in :class:`CheckResult` but not required: two joints cannot fix both.
    """

    name = "planar2"

    #: network input encodings of a target: ``polar`` (default) or ``xy``
    FEATURES = ("polar", "xy")
    #: positions beyond this many reaches (per coordinate) are encoded as if at it
    FAR = 4.0

    def __init__(self, features: str = "polar"):
        if features not in self.FEATURES:
            raise InvalidInputError(
                f"unknown planar2 features {features!r}; valid: {', '.join(self.FEATURES)}")
        self.feature_kind = features
        arm = robot("planar2")
        lo, hi = arm.joint_limits
        # θ1 spans exactly one turn, so it is periodic (no seam); θ2 is an interval.
        # home: elbow bent 90°, away from the stretched-out singularity at θ2 = 0
        super().__init__(arm, ("theta1", "theta2"), lo, hi, periodic=(True, False),
                         home=(0.0, math.pi / 2))
        self.reach = arm.reach

    def homes(self, k):
        """Heads alternate between the two elbows (θ2 = ±90°); θ1 is left to the network."""
        return torch.tensor([[0.0, math.pi / 2 * (1 if i % 2 == 0 else -1)] for i in range(int(k))],
                            dtype=torch.float64)

    def _sample_labelled(self, n, generator):
        u = torch.rand(n, 2, generator=generator, dtype=torch.float64)
        q = self.lower + (self.upper - self.lower) * u
        return self.robot.forward_unchecked(q), q

    def features_unchecked(self, targets):
        """``xy``: the position over the reach. ``polar``: that, plus the bearing (cos, sin),
        the distance over the reach and ``sqrt(1 − r/reach)`` — the outer workspace boundary is
        a singularity where the joint angles vary as that square root, so giving it to the
        network turns the hardest part of the map into a near-linear one.

        A position more than ``FAR`` reaches out (unreachable anyway) is pulled in along its
        bearing to ``FAR``, so that far-away targets (1e20 m in float32) give finite features
        and an answer that fails the check, not a NaN."""
        xy = targets[..., :2, 3]
        pull = (self.FAR * self.reach / xy.abs().amax(-1, keepdim=True)).clamp(max=1.0)
        p = xy * pull / self.reach  # pull is exactly 1 within FAR reaches
        if self.feature_kind == "xy":
            return p
        r = torch.linalg.vector_norm(p, dim=-1, keepdim=True)
        bearing = p / r.clamp_min(1e-9)
        edge = torch.sqrt(torch.relu(1.0 - r) + 1e-12)
        return torch.cat([p, bearing, r, edge], dim=-1)

    def loss_from_errors(self, configs, position_error, rotation_error):
        return position_error + self.limit_violation(configs)

    def kernel_spec(self):
        chain = self.robot.kernel_spec()
        if chain is None or not self._hooks_of(Planar2):
            return None
        return ScenarioKernelSpec("joints", chain, f"planar-{self.feature_kind}",
                                  (self.reach, self.FAR), self.position_tolerance, None,
                                  loss_weights=(0.0, 1.0, 0.0))

    def solutions(self, targets: torch.Tensor) -> torch.Tensor:
        """Closed-form IK: ``targets (n, 4, 4)`` → ``(n, 2, 2)``, both elbows (θ2 ≥ 0 first).

        Positions out of reach give the nearest stretched or folded configuration; a solution
        may lie outside the θ2 limits (check it with :meth:`check`).
        """
        l1, l2 = (float(v) for v in self.robot.lengths)
        p = targets[..., :2, 3]
        c2 = (((p * p).sum(-1) - l1**2 - l2**2) / (2 * l1 * l2)).clamp(-1, 1)
        sols = []
        for sign in (1.0, -1.0):
            t2 = sign * torch.acos(c2)
            t1 = torch.atan2(p[..., 1], p[..., 0]) - torch.atan2(l2 * torch.sin(t2),
                                                                 l1 + l2 * torch.cos(t2))
            sols.append(torch.stack([torch.atan2(torch.sin(t1), torch.cos(t1)), t2], -1))
        return torch.stack(sols, dim=-2)

    def target_from_values(self, values):
        if len(values) not in (2, 3):
            raise InvalidInputError(
                f"planar2 target: expected X Y [YAW] (metres, radians), got {len(values)} numbers")
        x, y = float(values[0]), float(values[1])
        yaw = float(values[2]) if len(values) == 3 else math.atan2(y, x)
        if not all(math.isfinite(v) for v in (x, y, yaw)):
            raise InvalidInputError("planar2 target: values must be finite")
        R = rot_z(torch.tensor(yaw, dtype=torch.float64))
        return make_transform(R, torch.tensor([x, y, 0.0], dtype=torch.float64))[None]
