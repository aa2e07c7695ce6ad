"""robkinet: kinematics-informed neural networks that sample configurations in a robot's
continuous feasible set. See DESIGN §5 for the public contract."""

from __future__ import annotations

__version__ = "0.1.0"

from .config import TrainConfig  # noqa: E402
from .errors import (  # noqa: E402
    CheckpointError,
    InvalidInputError,
    RobkinetError,
    RunDirectoryError,
    UnknownNameError,
)
from .kinematics.urdf import robot_from_urdf  # noqa: E402
from .methods import Sampler, make_sampler  # noqa: E402
from .pretrained import pretrained  # noqa: E402
from .robots import robot  # noqa: E402
from .scenarios import CheckResult, Scenario, scenario  # noqa: E402
from .training import evaluate, fit, load_run  # noqa: E402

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
    "Scenario",
    "scenario",
    "evaluate",
    "fit",
    "load_run",
]
