"""Scenarios: a robot, target sampler, output space, differentiable loss and exact check."""

from __future__ import annotations

from ..errors import lookup
from .ammr import AmmrDC, AmmrWBC
from .base import CheckResult, Scenario
from .planar2 import Planar2
from .workstation import Workstation

__all__ = ["CheckResult", "Scenario", "Planar2", "AmmrDC", "AmmrWBC", "Workstation", "scenario",
           "SCENARIO_NAMES"]

_SCENARIOS = {"planar2": Planar2, "ammr-dc": AmmrDC, "ammr-wbc": AmmrWBC}
SCENARIO_NAMES = tuple(_SCENARIOS)


def scenario(name: str) -> Scenario:
    """A named scenario: ``"planar2"``, ``"ammr-dc"`` or ``"ammr-wbc"``. Each call builds a new one."""
    return lookup("scenario", _SCENARIOS, name)()
