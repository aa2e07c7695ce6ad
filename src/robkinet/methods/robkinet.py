"""RobKiNet: MLP → outputs bounded to their limits → differentiable kinematics → task-space loss."""

from __future__ import annotations

import torch

from ..errors import InvalidInputError
from ..scenarios import Scenario
from .network import NetworkSampler

__all__ = ["RobKiNet", "task_loss"]


def task_loss(err: torch.Tensor, kind: str, tolerance: float = 1e-3) -> torch.Tensor:
    """Per-pair scenario error ``(n,)`` (metres + penalties) → scalar training loss.

    ``distance``: mean error (every pair pulls with unit strength); ``squared``: mean squared
    error; ``huber``: squared below 1 cm, linear above; ``tail``: distance plus 4× the part
    above half the tolerance, so pairs still failing the check pull five times harder.
    """
    if kind == "tail":
        return (err + 4.0 * torch.relu(err - 0.5 * tolerance)).mean()
    if kind == "squared":
        return (err * err).mean()
    if kind == "huber":  # quadratic below 1 cm, linear above
        return torch.nn.functional.huber_loss(err, torch.zeros_like(err), delta=0.01).mean() / 0.01
    return err.mean()


class RobKiNet(NetworkSampler):
    """The kinematics-informed network: trained with no labels, only the scenario's loss."""

    name = "robkinet"
    label = "RobKiNet"

    def _build(self):
        super()._build()
        at, scn = self.config.collision_at, self.scenario
        if at != "answer" and type(scn).pose_step_unchecked is Scenario.pose_step_unchecked:
            raise InvalidInputError(f"collision_at {at!r}: scenario {scn.name} has no Newton step "
                                    "towards its targets to take the collision cost after; use "
                                    "'answer'")

    def pair_errors(self, configs, batch):
        # the unchecked hook: the targets were validated once per epoch (features), and the
        # network's answers are finite by construction; validating every step cost ~10 %
        targets = batch["targets"]
        err = self.scenario.loss_unchecked(configs, targets)
        weight, at = self.config.collision_weight, self.config.collision_at
        if not weight or self.scenario.collision is None:  # (no collision model: no cost)
            return err
        at_points = [configs] if at != "step" else []
        if at != "answer":
            # where one Newton step towards the target takes the answer: a network whose
            # answers hover clear of a board a few mm short of the pose has refinements that go
            # through it
            at_points.append(self.scenario.pose_step_unchecked(configs, targets))
        for q in at_points:
            cost = self.scenario.collision_cost_unchecked(q)
            if cost is not None:  # (None: the scenario has no differentiable collision cost)
                err = err + weight * cost
        return err

    def reduce(self, err):
        return task_loss(err, self.config.loss, self.scenario.position_tolerance)
