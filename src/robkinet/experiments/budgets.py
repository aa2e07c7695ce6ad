"""Experiment budgets: how long each method trains and how wide the tuning search is.

Every trainable method gets the same tuning grid and the same trial length (in epochs, and
an epoch is ``ceil(n_train / batch_size)`` gradient steps for every method), so the search
budget is equal; the training caps below are at least RobKiNet's for every baseline.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ..errors import lookup

__all__ = ["Budget", "BUDGETS", "budget"]


@dataclass(frozen=True)
class Budget:
    name: str
    #: training epochs of every trainable method (the cap for "epochs to 98 % DRP")
    epochs: int
    n_train: int
    n_eval: int
    #: held-out targets for sampling accuracy (at least 2,000 at the full budget)
    n_test: int
    hidden: tuple[int, ...]
    #: the tuning grid (learning rate × batch size), identical for every method
    lrs: tuple[float, ...]
    batch_sizes: tuple[int, ...]
    #: epochs per tuning trial
    tune_epochs: int
    attempts: int = 300
    #: methods whose cap is longer than ``epochs`` (never shorter: a baseline is not cut short)
    method_epochs: dict[str, int] = field(default_factory=dict)
    #: per-scenario caps replacing both (the same for every method of that scenario)
    scenario_epochs: dict[str, int] = field(default_factory=dict)

    def cap(self, scenario: str, method: str) -> int:
        """Training epochs of ``method`` on ``scenario`` (any registered method: one that is
        not named here gets ``epochs``)."""
        if scenario in self.scenario_epochs:
            return self.scenario_epochs[scenario]
        return self.method_epochs.get(method, self.epochs)


BUDGETS = {
    "smoke": Budget("smoke", epochs=3, n_train=2048,
                    n_eval=256, n_test=256, hidden=(32, 32), lrs=(1e-3, 3e-3),
                    batch_sizes=(128, 256), tune_epochs=1),
    "full": Budget("full", epochs=300, method_epochs={"ddpg": 500}, n_train=30_000,
                   n_eval=2000, n_test=2000, hidden=(256, 256, 256), lrs=(3e-4, 1e-3, 3e-3),
                   batch_sizes=(128, 256, 512), tune_epochs=10,
                   # the AMMR scenarios cost 3-10x more per epoch; on a 2-core machine every
                   # method is capped at 150 epochs there (paper: DDPG needed 6,005 / 29,122)
                   scenario_epochs={"ammr-dc": 150, "ammr-wbc": 150}),
}


def budget(name: str) -> Budget:
    return lookup("budget", BUDGETS, name)
