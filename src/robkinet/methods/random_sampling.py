"""RS: uniform draws in the output space, each passed through the scenario's exact check."""

from __future__ import annotations

import torch

from .base import Sampler

__all__ = ["RandomSampling"]


class RandomSampling(Sampler):
    """Not trainable; ``sample(targets, attempts=300)`` redraws for every target that fails."""

    name = "rs"
    label = "RS"
    trainable = False
    stochastic = True

    def _build(self):
        self.generator = torch.Generator().manual_seed(self.config.seed)

    def propose(self, targets):
        return self.scenario.sample_configs(len(targets), self.generator, like=targets)

    def state_dict(self):
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, state):
        self.generator.set_state(state["generator"])
