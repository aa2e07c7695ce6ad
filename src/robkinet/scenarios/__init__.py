"""Scenarios: a robot, target sampler, output space, differentiable loss and exact check."""

from __future__ import annotations

from ..errors import lookup
from .ammr import AmmrDC, AmmrWBC
from .base import CheckResult, Scenario
from .planar2 import Planar2
from .reach import URDF_PREFIX, ReachScenario, urdf_scenario, urdf_spec
from .workstation import Workstation

__all__ = ["CheckResult", "Scenario", "Planar2", "AmmrDC", "AmmrWBC", "Workstation", "scenario",
           "SCENARIO_NAMES", "ReachScenario", "urdf_spec"]

_SCENARIOS = {"planar2": Planar2, "ammr-dc": AmmrDC, "ammr-wbc": AmmrWBC}
SCENARIO_NAMES = tuple(_SCENARIOS)


def scenario(name: str) -> Scenario:
    """A named scenario: ``"planar2"``, ``"ammr-dc"`` or ``"ammr-wbc"``, or a URDF robot's
    ``"urdf:PATH#END_LINK[#base=LINK][#mobile]"`` (:func:`urdf_spec`). Each call builds a new one."""
    if isinstance(name, str) and name.startswith(URDF_PREFIX):
        return urdf_scenario(name)
    return lookup("scenario", _SCENARIOS, name)()
