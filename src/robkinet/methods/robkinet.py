"""RobKiNet: MLP → outputs bounded to their limits → differentiable kinematics → task-space loss."""

from __future__ import annotations

import torch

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

    def pair_errors(self, configs, batch):
        # the unchecked hook: the targets were validated once per epoch (features), and the
        # network's answers are finite by construction; validating every step cost ~10 %
        err = self.scenario.loss_unchecked(configs, batch["targets"])
        if self.config.collision_weight:
            cost = self.scenario.collision_cost_unchecked(configs)
            if cost is not None:
                err = err + self.config.collision_weight * cost
        return err

    def reduce(self, err):
        return task_loss(err, self.config.loss, self.scenario.position_tolerance)
