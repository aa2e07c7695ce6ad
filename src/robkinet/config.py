"""One frozen dataclass per run. Each field's ``help`` becomes its ``--help`` line in the CLI."""

from __future__ import annotations

import dataclasses
import json
import math
import numbers
import operator
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from .errors import InvalidInputError, RunDirectoryError

__all__ = ["TrainConfig", "load_config", "load_config_fields"]


def _f(default, help: str, **kw):
    return field(default=default, metadata={"help": help, **kw})


@dataclass(frozen=True)
class TrainConfig:
    """Everything that decides a training run; saved as ``config.json`` in its run directory."""

    scenario: str = _f("planar2", "scenario name")
    method: str = _f("robkinet", "method name")
    seed: int = _f(0, "seed of weights, training targets and batch order")
    epochs: int = _f(60, "training epochs (one epoch = one pass over the training targets)")
    batch_size: int = _f(256, "targets per gradient step")
    lr: float = _f(3e-3, "peak learning rate (Adam)")
    lr_schedule: str = _f("cosine", "learning-rate schedule: constant | cosine (to lr_min at the end)")
    lr_min: float = _f(1e-5, "final learning rate of the cosine schedule")
    warmup_epochs: int = _f(0, "epochs of linear warm-up before the schedule")
    weight_decay: float = _f(0.0, "AdamW weight decay")
    hidden: tuple[int, ...] = _f((256, 256, 256), "hidden layer widths of the MLP")
    activation: str = _f("silu", "hidden activation: relu | tanh | silu | gelu")
    bound: str = _f("clamp", "how bounded outputs reach their limits: sin | tanh | clamp")
    start_at_home: bool = _f(True, "untrained network answers the scenario's home configuration")
    angular: bool = _f(True, "answer revolute joints with most of a turn (>= 270 deg, where the "
                       "scenario marks them, e.g. the Panda's) as angles (cos, sin) about mid-range "
                       "instead of a bounded value (runs saved before this field: off)")
    heads: int = _f(1, "network output heads per target (robkinet, ann): trained winner-takes-all, "
                    "each starting at its own home; sample() answers with the best, sample_many(T, K) "
                    "with K of them")
    wta_share: float = _f(0.05, "with several heads: share of each target's loss spread evenly "
                          "over all heads (the rest goes to its best head)")
    collision_weight: float = _f(1.0, "robkinet: weight of the sphere model's collision cost "
                                 "(m of penetration below the margin per m of position error) "
                                 "where the scenario has a collision model; 0 turns it off")
    collision_at: str = _f("answer", "robkinet: where the collision cost is taken: answer | step "
                           "(after one damped Newton step towards the target, about where "
                           "refinement takes the answer: trains answers whose refinement stays "
                           "clear) | both")
    init: str = _f("", "start from the network weights of this run directory or shipped sampler "
                   "(same network shape) instead of a fresh initialisation; '' = fresh")
    loss: str = _f("tail", "task loss: distance | squared | huber | tail (see methods.robkinet.task_loss)")
    n_train: int = _f(30_000, "training targets")
    redraw_targets: bool = _f(False, "draw new training targets every epoch instead of a fixed set")
    n_eval: int = _f(2_000, "fixed evaluation targets used for per-epoch DRP and accuracy")
    eval_seed: int = _f(10_001, "seed of the evaluation targets (the same for every method)")
    ddpg_tau: float = _f(0.005, "DDPG: soft-update rate of the target networks")
    ddpg_noise: float = _f(0.1, "DDPG: std of the Gaussian exploration noise on actions in [-1, 1]")
    grad_pca: int = _f(3, "principal components of the per-step gradients recorded per epoch (0 = off)")
    device: str = _f("cpu", "torch device: cpu | cuda | cuda:N")
    threads: int = _f(0, "torch CPU threads (0 = torch's default)")

    def __post_init__(self):
        self._check_types()
        for name in ("seed", "eval_seed"):  # numpy (DDPG's stable-baselines3) takes 32-bit seeds
            if not 0 <= getattr(self, name) < 2**32:
                raise InvalidInputError(f"{name}: expected an integer in [0, 2**32), got "
                                        f"{getattr(self, name)}")
        for name in ("warmup_epochs", "grad_pca", "threads", "lr_min", "weight_decay", "ddpg_noise"):
            if getattr(self, name) < 0:
                raise InvalidInputError(f"{name}: expected >= 0, got {getattr(self, name)}")
        if not (math.isfinite(self.collision_weight) and self.collision_weight >= 0):
            raise InvalidInputError(f"collision_weight: expected a finite number >= 0, got "
                                    f"{self.collision_weight}")
        if not 0 <= self.wta_share <= 1:
            raise InvalidInputError(f"wta_share: expected in [0, 1], got {self.wta_share}")
        if not 0 < self.ddpg_tau <= 1:
            raise InvalidInputError(f"ddpg_tau: expected in (0, 1], got {self.ddpg_tau}")
        if any(h <= 0 for h in self.hidden):
            raise InvalidInputError(f"hidden: expected positive layer widths, got {self.hidden}")
        from .nn import ACTIVATIONS

        if self.activation not in ACTIVATIONS:
            raise InvalidInputError(f"activation: unknown value {self.activation!r}; valid: "
                                    f"{', '.join(sorted(ACTIVATIONS))}")
        for name in ("epochs", "batch_size", "n_train", "n_eval", "heads"):
            if getattr(self, name) <= 0:
                raise InvalidInputError(f"{name}: expected a positive integer, got {getattr(self, name)}")
        if not self.lr > 0:
            raise InvalidInputError(f"lr: expected > 0, got {self.lr}")
        for name, valid in (("lr_schedule", ("constant", "cosine")),
                            ("loss", ("distance", "squared", "huber", "tail")),
                            ("bound", ("sin", "tanh", "clamp")),
                            ("collision_at", ("answer", "step", "both"))):
            if getattr(self, name) not in valid:
                raise InvalidInputError(
                    f"{name}: unknown value {getattr(self, name)!r}; valid: {', '.join(valid)}")

    def _check_types(self) -> None:
        """Each field holds its declared type (a config file is user input): int (not bool),
        float (finite; ints accepted), str, bool, tuple of ints; normalised in place."""
        for f in dataclasses.fields(self):
            v, t = getattr(self, f.name), str(f.type)
            want = {"int": "an integer", "float": "a finite number", "str": "a string",
                    "bool": "true or false"}.get(t, "a list of integers")
            try:
                if t in ("int", "float") and isinstance(v, bool):
                    raise TypeError
                if t == "int":
                    v = operator.index(v)
                elif t == "float":
                    v = float(v) if isinstance(v, numbers.Real) and math.isfinite(v) else None
                elif t == "str":
                    v = v if isinstance(v, str) else None
                elif t == "bool":
                    v = v if isinstance(v, bool) else None
                elif t.startswith("tuple"):
                    if isinstance(v, str | bytes) or any(isinstance(h, bool) for h in v):
                        raise TypeError
                    v = tuple(operator.index(h) for h in v)
                else:
                    continue
            except TypeError:
                v = None
            if v is None:
                raise InvalidInputError(f"{f.name}: expected {want}, got {getattr(self, f.name)!r}")
            object.__setattr__(self, f.name, v)

    def replace(self, **changes) -> TrainConfig:
        """A copy with ``changes`` applied (validated)."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise InvalidInputError(f"unknown config fields: {', '.join(sorted(unknown))}")
        return dataclasses.replace(self, **changes)

    def with_defaults(self, defaults: Mapping[str, object], given: Iterable[str]) -> TrainConfig:
        """A copy taking ``defaults`` (a scenario's ``train_defaults``, e.g. the URDF recipe)
        for every field that is not in ``given`` (the fields the user set)."""
        given = set(given)
        return self.replace(**{k: v for k, v in defaults.items() if k not in given})

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> TrainConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise InvalidInputError(f"unknown config fields: {', '.join(sorted(unknown))}")
        data = dict(data)
        if "hidden" in data:
            data["hidden"] = tuple(data["hidden"])
        return cls(**data)

    @classmethod
    def from_saved(cls, data: dict) -> TrainConfig:
        """A config a run saved (complete by construction): fields added since it was written
        take the value that reproduces it (``angular`` off), not today's default."""
        return cls.from_dict({"angular": False, **data})


def load_config(path: str | Path) -> TrainConfig:
    """Read a ``config.json``: a run's (its ``"config"`` entry, read with
    :meth:`TrainConfig.from_saved`), or any JSON object of config fields (missing ones take
    their defaults)."""
    return load_config_fields(path)[0]


def load_config_fields(path: str | Path) -> tuple[TrainConfig, frozenset[str]]:
    """:func:`load_config`, plus the fields the file sets: all of them for a run's config, the
    object's keys for a partial one (the others may take a scenario's ``train_defaults``)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise RunDirectoryError(f"config file not found: {path}") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise RunDirectoryError(f"config file {path} is not readable JSON ({exc})") from None
    if isinstance(data, dict) and "config" in data and isinstance(data["config"], dict):
        every = frozenset(f.name for f in dataclasses.fields(TrainConfig))
        return TrainConfig.from_saved(data["config"]), every
    if not isinstance(data, dict):
        raise InvalidInputError(f"config file {path}: expected a JSON object")
    return TrainConfig.from_dict(data), frozenset(data)
