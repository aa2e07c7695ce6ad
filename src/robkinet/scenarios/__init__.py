"""Scenarios: a robot, target sampler, output space, differentiable loss and exact check."""

from __future__ import annotations

from ..errors import InvalidInputError, lookup
from .ammr import COLLIDE, AmmrDC, AmmrWBC
from .base import HELD_OUT_SEED, ROT_WEIGHT, CheckResult, Scenario
from .planar2 import Planar2
from .reach import URDF_PREFIX, URDF_TRAIN_DEFAULTS, ReachScenario, urdf_scenario, urdf_spec
from .shelf import PandaShelf
from .workstation import Workstation

__all__ = ["CheckResult", "Scenario", "Planar2", "AmmrDC", "AmmrWBC", "Workstation", "scenario",
           "SCENARIOS", "SCENARIO_NAMES", "ReachScenario", "PandaShelf", "urdf_spec", "HELD_OUT_SEED",
           "ROT_WEIGHT", "URDF_TRAIN_DEFAULTS"]

#: name → class of every named scenario: the single source of scenario names (the CLI, the
#: tables and the tests' parametrisation read it). A new scenario is its own file plus one line
#: here; a URDF robot needs none (``"urdf:..."`` names, :func:`urdf_spec`).
SCENARIOS = {"planar2": Planar2, "ammr-dc": AmmrDC, "ammr-wbc": AmmrWBC, "panda-shelf": PandaShelf}
SCENARIO_NAMES = tuple(SCENARIOS)
#: the spec options of a named scenario (``"NAME#OPTION"``), each a keyword its class takes as
#: ``True``: the AMMR's collision-aware variants, ``"ammr-dc#collide"`` and ``"ammr-wbc#collide"``
SCENARIO_OPTIONS = {"ammr-dc": (COLLIDE,), "ammr-wbc": (COLLIDE,)}


def scenario(name: str, base_dir=None) -> Scenario:
    """A named scenario (:data:`SCENARIOS`: ``"planar2"``, ``"ammr-dc"``, ``"ammr-wbc"``, ...) with
    its options (:data:`SCENARIO_OPTIONS`: ``"ammr-dc#collide"``, the scenario with the exact
    collision check), or a URDF robot's
    ``"urdf:PATH#END_LINK[#base=LINK][#mobile][#collide][#scene=FILE]"`` (:func:`urdf_spec`; a
    relative scene file is looked up in ``base_dir``). Each call builds a new one."""
    if isinstance(name, str) and name.startswith(URDF_PREFIX):
        return urdf_scenario(name, base_dir)
    if not (isinstance(name, str) and "#" in name):
        return lookup("scenario", SCENARIOS, name)()
    base, *options = name.split("#")
    cls = lookup("scenario", SCENARIOS, base)
    valid = SCENARIO_OPTIONS.get(base, ())
    for option in options:
        if option not in valid:
            raise InvalidInputError(f"scenario {name!r}: unknown option {option!r} (valid for "
                                    f"{base}: {', '.join(valid) or 'none'})")
    return cls(**dict.fromkeys(options, True))
