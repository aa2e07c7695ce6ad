"""RobKiNet: MLP → outputs bounded to their limits → differentiable kinematics → task-space loss."""

from __future__ import annotations

import math

import torch

from ..nn import ConfigNet
from .base import Sampler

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


class RobKiNet(Sampler):
    """The kinematics-informed network: trained with no labels, only the scenario's loss."""

    name = "robkinet"

    def _build(self):
        scn, cfg = self.scenario, self.config
        self.net = ConfigNet(scn.feature_dim, scn.lower, scn.upper, scn.periodic, cfg.hidden,
                             cfg.activation, cfg.bound,
                             home=scn.home if cfg.start_at_home else None).to(self.device)
        self.optimizer = torch.optim.AdamW(self.net.parameters(), lr=cfg.lr,
                                           weight_decay=cfg.weight_decay)
        steps_per_epoch = math.ceil(cfg.n_train / cfg.batch_size)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, lr_lambda=_schedule(cfg, steps_per_epoch))

    def propose(self, targets):
        self.net.eval()
        return self.net(self.scenario.features(targets))

    def train_epoch(self, targets, generator, on_step=None):
        scn, cfg = self.scenario, self.config
        self.net.train()
        targets = targets.to(self.device)
        feats = scn.features(targets)
        perm = torch.randperm(len(targets), generator=generator).to(self.device)
        total, steps = 0.0, 0
        for i in range(0, len(targets), cfg.batch_size):
            idx = perm[i : i + cfg.batch_size]
            loss = task_loss(scn.loss(self.net(feats[idx]), targets[idx]), cfg.loss,
                             scn.position_tolerance)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if on_step is not None:
                on_step(self.net)
            self.optimizer.step()
            self.scheduler.step()
            total += loss.detach() * len(idx)
            steps += 1
        return {"loss": float(total) / len(targets), "steps": steps, "samples": len(targets)}

    def state_dict(self):
        return {"net": self.net.state_dict(), "optimizer": self.optimizer.state_dict(),
                "scheduler": self.scheduler.state_dict()}

    def load_state_dict(self, state):
        self.net.load_state_dict(state["net"])
        if "optimizer" in state:
            self.optimizer.load_state_dict(state["optimizer"])
            self.scheduler.load_state_dict(state["scheduler"])

    def model_state(self):
        return {"net": self.net.state_dict()}


def _schedule(cfg, steps_per_epoch: int):
    """Learning-rate multiplier per optimiser step: linear warm-up, then constant or cosine."""
    total = max(1, cfg.epochs * steps_per_epoch)
    warm = cfg.warmup_epochs * steps_per_epoch
    floor = cfg.lr_min / cfg.lr

    def factor(step: int) -> float:
        if step < warm:
            return (step + 1) / warm
        if cfg.lr_schedule == "constant":
            return 1.0
        t = min(1.0, (step - warm) / max(1, total - warm))
        return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * t))

    return factor
