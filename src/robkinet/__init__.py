"""robkinet: kinematics-informed neural networks that sample configurations in a robot's
continuous feasible set.

The public contract: :func:`robot` (chains with ``forward``, ``jacobian``, ``joint_limits``),
:func:`scenario` (``sample_targets``, ``check``, ``loss``), samplers (:func:`make_sampler`,
:func:`pretrained`; ``sample``, ``sample_many``), the shared training loop :func:`fit`,
:func:`evaluate` and :func:`load_run`. docs/architecture.md describes the layers.
"""

from __future__ import annotations

from ._version import __version__
from .collision import Obstacle, Scene
from .config import TrainConfig
from .errors import (
    CheckpointError,
    InvalidInputError,
    RobkinetError,
    RunDirectoryError,
    UnknownNameError,
)
from .kinematics.urdf import robot_from_urdf
from .methods import Sampler, make_sampler
from .pretrained import pretrained
from .robots import robot
from .scenarios import CheckResult, ReachScenario, Scenario, scenario
from .training import evaluate, fit, load_run

__all__ = [
    "__version__",
    "TrainConfig",
    "RobkinetError",
    "InvalidInputError",
    "UnknownNameError",
    "CheckpointError",
    "RunDirectoryError",
    "Sampler",
    "make_sampler",
    "pretrained",
    "robot",
    "robot_from_urdf",
    "CheckResult",
    "ReachScenario",
    "Scenario",
    "Obstacle",
    "Scene",
    "scenario",
    "evaluate",
    "fit",
    "load_run",
]
