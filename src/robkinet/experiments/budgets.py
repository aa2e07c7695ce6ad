"""Experiment budgets: how long each method trains and how wide the tuning search is.

Every trainable method gets the same tuning budget: the same number of trials and the same
trial length (in epochs, and an epoch is ``ceil(n_train / batch_size)`` gradient steps for
every method); the training caps below are at least RobKiNet's for every baseline. A method
with hyperparameters of its own (:data:`METHOD_KNOBS`: DDPG's exploration noise and
soft-update rate) searches them within that budget: each trial's shared point (structure,
learning rate, batch size) also carries one combination of its knobs (:func:`with_knobs`).
"""

from __future__ import annotations

import itertools
import random
from dataclasses import dataclass, field

from ..config import TrainConfig
from ..errors import lookup

__all__ = ["Budget", "BUDGETS", "budget", "base_config", "METHOD_KNOBS", "knob_combinations",
           "with_knobs"]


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
    #: epochs a Ray Tune trial trains at most (ASHA's ``max_t``), the first ones of the cap's
    #: learning-rate schedule (the same for every method); None: the whole schedule
    trial_epochs: int | None = None
    #: Table 1: seed 0 stops this many epochs past its first epoch at 98 % DRP (its final DRP is
    #: read there; a seed that never reaches 98 % trains to the cap); None: seed 0 trains to the cap
    past_98_epochs: int | None = None

    def cap(self, scenario: str, method: str) -> int:
        """Training epochs of ``method`` on ``scenario`` (any registered method: one that is
        not named here gets ``epochs``)."""
        if scenario in self.scenario_epochs:
            return self.scenario_epochs[scenario]
        return self.method_epochs.get(method, self.epochs)

    def search_schedule(self, scenario: str) -> int:
        """The ``epochs`` of every Ray Tune trial's config on ``scenario`` (the length of its
        learning-rate schedule): the longest cap of any trainable method, the same for all of
        them (at ``full`` every method's cap: planar2 1,000, AMMR 150)."""
        from ..methods import TRAINABLE

        return max(self.cap(scenario, m) for m in TRAINABLE)

    def search_epochs(self, scenario: str) -> int:
        """Epochs every Ray Tune trial on ``scenario`` trains at most (ASHA's ``max_t``): the
        first :attr:`trial_epochs` of :meth:`search_schedule`, the same for every method
        (planar2 at ``full``: 100 of 1,000), so a trial's epochs are those of a Table 1 run."""
        return self.trial_length(self.search_schedule(scenario))

    def trial_length(self, schedule: int) -> int:
        """Epochs a trial of a ``schedule``-epoch config trains: its first :attr:`trial_epochs`
        (all of them when that is None)."""
        return schedule if self.trial_epochs is None else min(self.trial_epochs, schedule)


BUDGETS = {
    "smoke": Budget("smoke", epochs=3, n_train=2048,
                    n_eval=256, n_test=256, hidden=(32, 32), lrs=(1e-3, 3e-3),
                    batch_sizes=(128, 256), tune_epochs=1),
    "full": Budget("full", epochs=300, method_epochs={"ddpg": 500}, n_train=30_000,
                   n_eval=2000, n_test=2000, hidden=(256, 256, 256), lrs=(3e-4, 1e-3, 3e-3),
                   batch_sizes=(128, 256, 512), tune_epochs=10,
                   # planar2: 1,000 epochs for every method, like the paper's "over 1000 epochs",
                   # so "not reached" is measured, not capped. The AMMR scenarios cost 3-10x more
                   # per epoch; on a 2-core machine every method is capped at 150 epochs there
                   # (paper: DDPG needed 6,005 / 29,122)
                   scenario_epochs={"planar2": 1000, "ammr-dc": 150, "ammr-wbc": 150},
                   # a Ray Tune trial: the first 100 epochs of the 1,000-epoch schedule (one core
                   # runs a 144-trial search of full-length trials in days, not hours)
                   trial_epochs=100,
                   # Table 1: seed 0 stops 10 epochs past 98 % DRP, not at the 1,000-epoch cap
                   past_98_epochs=10),
}


def budget(name: str) -> Budget:
    return lookup("budget", BUDGETS, name)


def base_config(scn_name: str, method: str, b: Budget) -> TrainConfig:
    """The comparison's config of ``method`` on ``scn_name`` before tuning: the budget's cap,
    sizes and network; every other field at its default."""
    return TrainConfig(scenario=scn_name, method=method, epochs=b.cap(scn_name, method),
                       n_train=b.n_train, n_eval=b.n_eval, hidden=b.hidden)


#: Each method's own hyperparameters (TrainConfig field → the values searched), beside the
#: structure × learning rate × batch size every method shares. They widen the grid a trial's
#: point is drawn from, not the number of trials. DDPG: the std of its Gaussian exploration
#: noise on actions in [-1, 1] (shipped 0.1) and the soft-update rate of its target networks
#: per gradient step (shipped 0.005, stable-baselines3's default).
METHOD_KNOBS: dict[str, dict[str, tuple[float, ...]]] = {
    "ddpg": {"ddpg_noise": (0.02, 0.05, 0.1, 0.2, 0.3), "ddpg_tau": (0.001, 0.005, 0.02)},
}


def knob_combinations(method: str) -> list[dict]:
    """Every combination of ``method``'s knobs in declaration order (DDPG: 5 × 3 = 15), e.g.
    ``{"ddpg_noise": 0.02, "ddpg_tau": 0.001}``; ``[{}]`` for a method without knobs."""
    knobs = METHOD_KNOBS.get(method, {})
    return [dict(zip(knobs, values, strict=True)) for values in itertools.product(*knobs.values())]


def with_knobs(points: list[dict], method: str, seed: int = 0) -> list[dict]:
    """``points`` (shared fields, e.g. ``{"lr": ..., "batch_size": ...}``), in their order, each
    with one combination of ``method``'s knobs added: as many trials as ``points`` for every
    method (the equal budget), drawn from the larger grid points × combinations.

    The combinations are dealt evenly (n points use each of c combinations ⌊n/c⌋ or ⌈n/c⌉
    times) in an order shuffled with ``seed``; a method without knobs gets copies of ``points``.
    """
    combos = knob_combinations(method)
    rng = random.Random(seed)
    rng.shuffle(combos)
    deck = [combos[i % len(combos)] for i in range(len(points))]
    rng.shuffle(deck)
    return [{**p, **c} for p, c in zip(points, deck, strict=True)]
