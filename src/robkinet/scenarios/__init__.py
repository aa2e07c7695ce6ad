"""Scenarios: a robot, target sampler, output space, differentiable loss and exact check."""

from __future__ import annotations

from ..errors import lookup
from .base import CheckResult, Scenario
from .planar2 import Planar2

__all__ = ["CheckResult", "Scenario", "Planar2", "scenario", "SCENARIO_NAMES"]

_SCENARIOS = {"planar2": Planar2}
SCENARIO_NAMES = tuple(_SCENARIOS)


def scenario(name: str) -> Scenario:
    """A named scenario (``"planar2"``; the AMMR scenarios join later). Each call builds a new one."""
    return lookup("scenario", _SCENARIOS, name)()
