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
    #: training epochs per method (the cap for "epochs to 98 % DRP")
    epochs: dict[str, int]
    n_train: int
    n_eval: int
    #: held-out targets for sampling accuracy (DESIGN: >= 2,000 at full budget)
    n_test: int
    hidden: tuple[int, ...]
    #: the tuning grid (learning rate × batch size), identical for every method
    lrs: tuple[float, ...]
    batch_sizes: tuple[int, ...]
    #: epochs per tuning trial
    tune_epochs: int
    attempts: int = 300
    #: per-scenario caps replacing ``epochs`` (the same for every method of that scenario)
    scenario_epochs: dict[str, dict[str, int]] = field(default_factory=dict)

    def caps(self, scenario: str) -> dict[str, int]:
        """Training epochs per method for ``scenario``."""
        return self.scenario_epochs.get(scenario, self.epochs)


BUDGETS = {
    "smoke": Budget("smoke", epochs={"ann": 3, "ddpg": 3, "robkinet": 3}, n_train=2048,
                    n_eval=256, n_test=256, hidden=(32, 32), lrs=(1e-3, 3e-3),
                    batch_sizes=(128, 256), tune_epochs=1),
    "full": Budget("full", epochs={"ann": 300, "ddpg": 500, "robkinet": 300}, n_train=30_000,
                   n_eval=2000, n_test=2000, hidden=(256, 256, 256), lrs=(3e-4, 1e-3, 3e-3),
                   batch_sizes=(128, 256, 512), tune_epochs=10,
                   # the AMMR scenarios cost 3-10x more per epoch; on a 2-core machine every
                   # method is capped at 150 epochs there (paper: DDPG needed 6,005 / 29,122)
                   scenario_epochs={s: {"ann": 150, "ddpg": 150, "robkinet": 150}
                                    for s in ("ammr-dc", "ammr-wbc")}),
}


def budget(name: str) -> Budget:
    return lookup("budget", BUDGETS, name)
