"""The scenario object: robot + target sampler + output space + differentiable loss + exact check.

Every method (RS, ANN, DDPG, RobKiNet) sees a scenario only through this interface,
so training, evaluation, metrics and plots never ask which scenario they hold.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..errors import InvalidInputError
from ..kinematics import Chain
from ..validation import check_count, check_device, check_float_dtype, check_poses, check_trailing

__all__ = ["CheckResult", "Scenario"]


@dataclass(frozen=True)
class CheckResult:
    """Outcome of the exact check for ``n`` (configuration, target) pairs.

    Attributes:
        ok: ``(n,)`` bool — every constraint of the scenario holds.
        position_error: ``(n,)`` metres between reached and target position.
        rotation_error: ``(n,)`` radians, geodesic angle between reached and target orientation
            (reported for every scenario; only scenarios with a rotation tolerance require it).
        in_limits: ``(n,)`` bool — the configuration is inside the output space's limits.
        position_tolerance: metres allowed for ``ok``.
        rotation_tolerance: radians allowed for ``ok``, or ``None`` when orientation is free.
    """

    ok: torch.Tensor
    position_error: torch.Tensor
    rotation_error: torch.Tensor
    in_limits: torch.Tensor
    position_tolerance: float
    rotation_tolerance: float | None

    @property
    def accuracy(self) -> float:
        """Share of pairs that pass (0 for an empty batch)."""
        return float(self.ok.float().mean()) if self.ok.numel() else 0.0

    def reasons(self) -> list[str]:
        """One line per pair: ``"ok"`` or what failed, e.g. ``"position error 3.2 mm > 1 mm"``."""
        out = []
        for i in range(self.ok.numel()):
            why = []
            pe = float(self.position_error[i])
            if not pe <= self.position_tolerance:
                why.append(f"position error {pe * 1e3:.3g} mm > {self.position_tolerance * 1e3:g} mm")
            if self.rotation_tolerance is not None:
                re = float(self.rotation_error[i])
                if not re <= self.rotation_tolerance:
                    why.append(f"rotation error {torch.rad2deg(torch.tensor(re)):.3g} deg > "
                               f"{torch.rad2deg(torch.tensor(self.rotation_tolerance)):.3g} deg")
            if not bool(self.in_limits[i]):
                why.append("outside the joint limits")
            out.append("; ".join(why) if why else "ok")
        return out


class Scenario:
    """Base class. Subclasses set the class attributes and implement the ``_`` methods.

    Shapes: ``targets (n, 4, 4)`` world-frame poses; ``configs (n, out_dim)`` in the
    network's output space, whose limits are :attr:`lower`/:attr:`upper` and whose
    :attr:`periodic` entries span a full turn.
    """

    name: str = "scenario"
    #: metres allowed between reached and target position
    position_tolerance: float = 1e-3
    #: radians allowed for orientation, ``None`` when orientation is not constrained
    rotation_tolerance: float | None = None

    def __init__(self, robot: Chain, output_names: tuple[str, ...], lower: torch.Tensor,
                 upper: torch.Tensor, periodic: tuple[bool, ...], home=None,
                 angular: tuple[bool, ...] | None = None):
        self.robot = robot
        self.output_names = tuple(output_names)
        self.lower = torch.as_tensor(lower, dtype=torch.float64)
        self.upper = torch.as_tensor(upper, dtype=torch.float64)
        self.periodic = tuple(bool(p) for p in periodic)
        angular = self.periodic if angular is None else tuple(angular)
        if len(angular) != len(self.periodic):
            raise InvalidInputError(f"angular flags: expected {len(self.periodic)}, got {len(angular)}")
        #: outputs a network answers as an angle (cos, sin) — the periodic ones and those a
        #: scenario marks (revolute joints with most of a turn; see :class:`~robkinet.nn.BoundedHead`)
        self.angular = tuple(bool(a) or p for a, p in zip(angular, self.periodic, strict=True))
        #: a generic (non-singular) configuration where learned samplers start, ``(out_dim,)``
        self.home = (torch.as_tensor(home, dtype=torch.float64) if home is not None
                     else (self.lower + self.upper) / 2)
        if not (len(self.output_names) == self.lower.numel() == self.upper.numel()
                == len(self.periodic)):
            raise InvalidInputError("output names, limits and periodic flags must match in length")

    # -- sizes -----------------------------------------------------------------
    @property
    def out_dim(self) -> int:
        """Dimension of the network's output space (a configuration)."""
        return len(self.output_names)

    @property
    def feature_dim(self) -> int:
        """Dimension of :meth:`features` (the network's input)."""
        return int(self._features(torch.eye(4, dtype=torch.float64)[None]).shape[-1])

    def homes(self, k: int) -> torch.Tensor:
        """``k`` start configurations ``(k, out_dim)`` for a ``k``-head network, spread over the
        solution branches where the scenario knows them (default: :attr:`home` repeated)."""
        return self.home.expand(int(k), -1).clone()

    # -- targets ---------------------------------------------------------------
    def sample_targets(self, n: int, seed: int = 0, dtype: torch.dtype | None = None,
                       device: torch.device | str | None = None) -> torch.Tensor:
        """``n`` targets ``(n, 4, 4)`` drawn from the task-level distribution with ``seed``.

        The draw is done in float64 on the CPU (same numbers on every machine), then cast.
        """
        return self.sample_labelled(n, seed, dtype, device)[0]

    def sample_labelled(self, n: int, seed: int = 0, dtype: torch.dtype | None = None,
                        device: torch.device | str | None = None
                        ) -> tuple[torch.Tensor, torch.Tensor]:
        """The same draw as :meth:`sample_targets` with the configuration that generated each
        target: ``(targets (n, 4, 4), configs (n, out_dim))`` — the supervised baseline's labels.
        """
        n, seed = check_count(n, "n"), check_count(seed, "seed", minimum=None)
        dtype, device = check_float_dtype(dtype), check_device(device)
        g = torch.Generator().manual_seed(seed)
        T, q = self._sample_labelled(n, g)
        dtype = dtype or torch.get_default_dtype()
        return T.to(dtype=dtype, device=device), q.to(dtype=dtype, device=device)

    def sample_configs(self, n: int, generator: torch.Generator, like: torch.Tensor
                       ) -> torch.Tensor:
        """``n`` configurations ``(n, out_dim)`` uniform in the output space (RS's proposal)."""
        u = torch.rand(n, self.out_dim, generator=generator, dtype=torch.float64)
        q = self.lower + (self.upper - self.lower) * u
        return q.to(dtype=like.dtype, device=like.device)

    def target_from_values(self, values: list[float]) -> torch.Tensor:
        """A single target ``(1, 4, 4)`` from the CLI's ``--target`` numbers."""
        raise NotImplementedError

    # -- what methods use --------------------------------------------------------
    def features(self, targets: torch.Tensor) -> torch.Tensor:
        """``targets (..., 4, 4)`` → network input ``(..., feature_dim)``, roughly unit scale."""
        return self._features(check_poses(targets))

    def limits_like(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Output-space limits ``(out_dim,)`` each, in ``x``'s dtype and device."""
        return (self.lower.to(dtype=x.dtype, device=x.device),
                self.upper.to(dtype=x.dtype, device=x.device))

    def limit_violation(self, configs: torch.Tensor) -> torch.Tensor:
        """``configs (n, out_dim)`` → ``(n,)`` summed hinge distance outside the limits (≥ 0)."""
        lo, hi = self.limits_like(configs)
        return (torch.relu(lo - configs) + torch.relu(configs - hi)).sum(-1)

    def task_error(self, configs: torch.Tensor, targets: torch.Tensor
                   ) -> tuple[torch.Tensor, torch.Tensor]:
        """Differentiable ``(position error (n,) m, rotation error (n,) rad)`` of
        ``configs (n, out_dim)`` against ``targets (n, 4, 4)`` (validated like :meth:`check`)."""
        return self._task_error(*self._pairs(configs, targets))

    def loss(self, configs: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        """Differentiable per-pair training loss ``(n,)`` in task space (no labels) of
        ``configs (n, out_dim)`` against ``targets (n, 4, 4)`` (validated like :meth:`check`)."""
        return self._loss(*self._pairs(configs, targets))

    def _pairs(self, configs, targets) -> tuple[torch.Tensor, torch.Tensor]:
        """Validated ``(configs (n, out_dim), targets (n, 4, 4))``, targets cast to configs'
        dtype and device; raises :class:`~robkinet.errors.InvalidInputError` otherwise."""
        targets = check_poses(targets)
        configs = check_trailing(configs, "configs", (self.out_dim,))
        if targets.dim() != 3 or configs.dim() != 2 or len(targets) != len(configs):
            raise InvalidInputError(
                f"expected configs (n, {self.out_dim}) and targets (n, 4, 4) with the same n, "
                f"got {tuple(configs.shape)} and {tuple(targets.shape)}")
        return configs, targets.to(dtype=configs.dtype, device=configs.device)

    # -- the exact check -----------------------------------------------------
    def check(self, configs, targets) -> CheckResult:
        """Exact check of ``configs (n, out_dim)`` against ``targets (n, 4, 4)``.

        Raises :class:`~robkinet.errors.InvalidInputError` on wrong shapes or NaN/inf;
        an unreachable target is not an error: its ``ok`` is False.
        """
        configs, targets = self._pairs(configs, targets)
        with torch.no_grad():
            return self._check(configs, targets)

    def _check(self, configs: torch.Tensor, targets: torch.Tensor) -> CheckResult:
        pos, rot = self._task_error(configs, targets)
        lo, hi = self.limits_like(configs)
        in_limits = ((configs >= lo) & (configs <= hi)).all(-1)
        ok = in_limits & (pos <= self.position_tolerance)
        if self.rotation_tolerance is not None:
            ok &= rot <= self.rotation_tolerance
        return CheckResult(ok, pos, rot, in_limits, self.position_tolerance,
                           self.rotation_tolerance)

    # -- subclass hooks (inputs already validated) -------------------------------
    def _task_error(self, configs: torch.Tensor, targets: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError

    def _loss(self, configs: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        return self._loss_from_errors(configs, *self._task_error(configs, targets))

    def _loss_from_errors(self, configs: torch.Tensor, position_error: torch.Tensor,
                          rotation_error: torch.Tensor) -> torch.Tensor:
        """The per-pair loss ``(n,)`` from the task errors of ``configs`` (the ones
        :meth:`_task_error` and the check give) plus the scenario's penalties on ``configs``;
        ranking answers reuses the check's errors through it instead of redoing kinematics, so
        :meth:`_check` must report the errors :meth:`_task_error` gives. A scenario that defines
        :meth:`_loss` instead leaves this unimplemented (ranking then calls :meth:`loss`)."""
        raise NotImplementedError

    def _sample_labelled(self, n: int, generator: torch.Generator
                         ) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError

    def _features(self, targets: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, outputs={self.output_names})"
