"""The scenario object: robot + target sampler + output space + differentiable loss + exact check.

Every method (RS, ANN, DDPG, RobKiNet) sees a scenario only through this interface,
so training, evaluation, metrics and plots never ask which scenario they hold.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, replace
from types import MappingProxyType
from typing import final

import torch

from ..errors import InvalidInputError
from ..kinematics import Chain, pose_error
from ..kinematics.chains import ChainKernelSpec
from ..validation import check_count, check_device, check_float_dtype, check_poses, check_trailing

__all__ = ["CheckResult", "Scenario", "ROT_WEIGHT", "HELD_OUT_SEED", "ScenarioKernelSpec",
           "UrArmKernelSpec"]

#: metres per radian in a pose loss: 1° of rotation error costs what 1 mm of position error costs,
#: so the tolerance box of a 1 mm / 1° check is square
ROT_WEIGHT = 1e-3 / math.radians(1.0)
#: seed of the held-out test targets (``robkinet evaluate``, the tables' sampling accuracy, the
#: benchmarks): never the seed of training or per-epoch evaluation targets
HELD_OUT_SEED = 20_260_001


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
        collision_free: ``(n,)`` bool — no self-collision and no contact with the scene's
            obstacles (exact check), or ``None`` for a scenario without a collision model;
            ``ok`` requires it where it is given.
        collision_pair: per pair, the closest (or colliding) pair of bodies, ``"A / B"``.
        collision_depth: ``(n,)`` metres of penetration of that pair (0 when free).
    """

    ok: torch.Tensor
    position_error: torch.Tensor
    rotation_error: torch.Tensor
    in_limits: torch.Tensor
    position_tolerance: float
    rotation_tolerance: float | None
    collision_free: torch.Tensor | None = None
    collision_pair: tuple[str, ...] | None = None
    collision_depth: torch.Tensor | None = None

    def with_collisions(self, collision) -> CheckResult:
        """This result with an exact collision check's (``collision_free``, ``pair``,
        ``depth`` of a :class:`~robkinet.collision.CollisionResult`) folded into ``ok``."""
        free = collision.collision_free.to(self.ok.device)
        return replace(self, ok=self.ok & free, collision_free=free,
                       collision_pair=tuple(collision.pair),
                       collision_depth=collision.depth.to(self.position_error))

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
            if self.collision_free is not None and not bool(self.collision_free[i]):
                why.append(f"collision {self.collision_pair[i]} "
                           f"({float(self.collision_depth[i]) * 1e3:.3g} mm deep)")
            out.append("; ".join(why) if why else "ok")
        return out


@dataclass(frozen=True, eq=False)
class UrArmKernelSpec:
    """A UR-type arm on a mobile base, answered by its closed-form IK (``kind="base-ur"``):
    from a base ``(ψ, x, y)`` and a target, the 8 clamped branches of
    :func:`~robkinet.kinematics.ur_ik.ur_ik_clamped` in the mount frame, and the branch with
    the least ``position + rotation_weight · rotation`` error among those inside the arm's
    limits (all of them out: branch 0)."""

    chain: ChainKernelSpec  # the arm in its mount frame (its limits: the branches')
    dh: tuple[float, ...]  # the arm's standard DH table, flat: a (6), d (6), alpha (6)
    mount: tuple[float, ...]  # T_base_mount, 16 numbers row by row
    rotation_weight: float


@dataclass(frozen=True, eq=False)
class ScenarioKernelSpec:
    """What the compiled batch-1 path (:mod:`robkinet.methods.lean`) needs of a scenario, as
    plain numbers; it must describe exactly what the scenario's torch hooks compute.

    * ``kind``: ``"joints"`` (the outputs are the robot's joints; FK checks them) or
      ``"base-ur"`` (the outputs are a mobile base, the arm comes from ``arm``, a
      :class:`UrArmKernelSpec`).
    * ``chain``: the robot (the refinement's configuration space).
    * ``features``: ``"pose"`` — ``((p − c) / s, R[:, 0], R[:, 2])`` with
      ``feature_params = (c (3), s (3))``; ``"planar-polar"`` / ``"planar-xy"`` —
      :meth:`~robkinet.scenarios.Planar2.features_unchecked` with ``(reach, far)``.
    * the check's tolerances (``rotation_tolerance`` ``None``: orientation free, and the
      refinement's residual has position rows only); the per-pair loss
      ``position + w_rot · rotation + w_lim · limit violation + w_region · region violation``
      with ``loss_weights = (w_rot, w_lim, w_region)``.
    * ``region``: ``None`` or ``(cx, cy, hx, hy, keep, radius, loss_slack, project_slack)``:
      outputs 1 and 2 (a planar base's x, y) must stay ``keep`` outside the rectangle of
      centre ``(cx, cy)`` and half sizes ``(hx, hy)`` and within ``radius`` of its centre
      (:class:`~robkinet.scenarios.Workstation`: the loss's hinges start ``loss_slack``
      inside, :meth:`project` moves a base ``project_slack`` inside).
    """

    kind: str
    chain: ChainKernelSpec
    features: str
    feature_params: tuple[float, ...]
    position_tolerance: float
    rotation_tolerance: float | None
    loss_weights: tuple[float, float, float]
    region: tuple[float, ...] | None = None
    arm: UrArmKernelSpec | None = None


class Scenario(ABC):
    """Base class of every scenario: robot, target sampler, output space, loss and exact check.

    Shapes: ``targets (n, 4, 4)`` world-frame poses; ``configs (n, out_dim)`` in the
    network's output space, whose limits are :attr:`lower`/:attr:`upper` and whose
    :attr:`periodic` entries span a full turn.

    A subclass implements the abstract hooks — :meth:`_sample_labelled` (the task-level
    distribution), :meth:`features_unchecked` (the network's input), :meth:`loss_from_errors`
    (the one loss hook) and :meth:`target_from_values` (the CLI's target) — and may override
    :meth:`task_error_unchecked` (default: the pose error of the robot's FK of ``configs``) and
    :meth:`check_unchecked` (default: task errors within tolerance and ``configs`` in limits).
    Optional capabilities, with defaults for a scenario whose outputs are the robot's joints:
    :meth:`full_configuration` / :meth:`from_full_configuration` (a scenario answering part of
    the configuration, e.g. the AMMR's base) and :meth:`project` (feasibility beyond the joint
    limits, e.g. a keep-out zone), which refinement uses.

    The ``*_unchecked`` methods are the fast path for callers that validated their input once
    (the training loop, ranking, refinement); the plain names validate at the boundary.
    """

    name: str = "scenario"
    #: metres allowed between reached and target position
    position_tolerance: float = 1e-3
    #: radians allowed for orientation, ``None`` when orientation is not constrained
    rotation_tolerance: float | None = None
    #: the exact collision check of the robot's whole configuration (``check(q) ->``
    #: :class:`~robkinet.collision.CollisionResult`), or ``None``: no collision model
    collision = None
    #: training settings (``TrainConfig`` field -> value) this scenario trains well with, used
    #: by ``robkinet train`` for the fields the user did not set (``TrainConfig.with_defaults``);
    #: empty: the ``TrainConfig`` defaults
    train_defaults: Mapping[str, object] = MappingProxyType({})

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
        self._inward: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}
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
        return int(self.features_unchecked(torch.eye(4, dtype=torch.float64)[None]).shape[-1])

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
        return self.inside_limits(q.to(dtype=like.dtype, device=like.device))

    @abstractmethod
    def target_from_values(self, values: list[float]) -> torch.Tensor:
        """A single float64 target ``(1, 4, 4)`` from the CLI's ``--target`` numbers; raises
        :class:`~robkinet.errors.InvalidInputError` for the wrong count or non-finite values."""

    # -- what methods use --------------------------------------------------------
    def features(self, targets: torch.Tensor) -> torch.Tensor:
        """``targets (..., 4, 4)`` → network input ``(..., feature_dim)``, roughly unit scale."""
        return self.features_unchecked(check_poses(targets))

    def limits_like(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Output-space limits ``(out_dim,)`` each, in ``x``'s dtype and device."""
        return (self.lower.to(dtype=x.dtype, device=x.device),
                self.upper.to(dtype=x.dtype, device=x.device))

    def inside_limits(self, configs: torch.Tensor) -> torch.Tensor:
        """``configs (..., out_dim)`` clamped into the output limits as ``configs``' dtype holds
        them, each limit rounded inward: a value inside in its own dtype is then inside in float64
        too (float32's nearest value to 2.8973 is 2.8973000050, outside a float64 limit of
        2.8973). Values already strictly inside are unchanged."""
        key = (configs.dtype, configs.device)
        if key not in self._inward:
            lo, hi = self.lower.to(configs.dtype), self.upper.to(configs.dtype)
            up, down = torch.full_like(lo, math.inf), torch.full_like(hi, -math.inf)
            lo = torch.where(lo.double() < self.lower, torch.nextafter(lo, up), lo)
            hi = torch.where(hi.double() > self.upper, torch.nextafter(hi, down), hi)
            self._inward[key] = (lo.to(configs.device), hi.to(configs.device))
        lo, hi = self._inward[key]
        return torch.minimum(torch.maximum(configs, lo), hi)

    def limit_violation(self, configs: torch.Tensor) -> torch.Tensor:
        """``configs (n, out_dim)`` → ``(n,)`` summed hinge distance outside the limits (≥ 0)."""
        lo, hi = self.limits_like(configs)
        return (torch.relu(lo - configs) + torch.relu(configs - hi)).sum(-1)

    @final
    def task_error(self, configs: torch.Tensor, targets: torch.Tensor
                   ) -> tuple[torch.Tensor, torch.Tensor]:
        """Differentiable ``(position error (n,) m, rotation error (n,) rad)`` of
        ``configs (n, out_dim)`` against ``targets (n, 4, 4)`` (validated like :meth:`check`)."""
        return self.task_error_unchecked(*self._pairs(configs, targets))

    @final
    def loss(self, configs: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        """Differentiable per-pair training loss ``(n,)`` in task space (no labels) of
        ``configs (n, out_dim)`` against ``targets (n, 4, 4)`` (validated like :meth:`check`)."""
        return self.loss_unchecked(*self._pairs(configs, targets))

    @final
    def loss_unchecked(self, configs: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        """:meth:`loss` without validation (``configs (n, out_dim)`` finite, ``targets
        (n, 4, 4)`` in their dtype and device): :meth:`loss_from_errors` of the task errors."""
        return self.loss_from_errors(configs, *self.task_error_unchecked(configs, targets))

    def _pairs(self, configs, targets, dtype: torch.dtype | None = None
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """Validated ``(configs (n, out_dim), targets (n, 4, 4))``, both cast to ``dtype``
        (default: configs') on configs' device; raises
        :class:`~robkinet.errors.InvalidInputError` otherwise."""
        targets = check_poses(targets)
        configs = check_trailing(configs, "configs", (self.out_dim,))
        if targets.dim() != 3 or configs.dim() != 2 or len(targets) != len(configs):
            raise InvalidInputError(
                f"expected configs (n, {self.out_dim}) and targets (n, 4, 4) with the same n, "
                f"got {tuple(configs.shape)} and {tuple(targets.shape)}")
        dtype = dtype or configs.dtype
        return configs.to(dtype), targets.to(dtype=dtype, device=configs.device)

    # -- the exact check -----------------------------------------------------
    @final
    def check(self, configs, targets, collisions: bool = True) -> CheckResult:
        """Exact check of ``configs (n, out_dim)`` against ``targets (n, 4, 4)``, computed in
        float64 whatever their dtypes (what a float64 controller would see of these values);
        the errors come back in float64. ``collisions=False`` leaves out the exact collision
        check (where :attr:`collision` is set): ``ok`` then means pose and limits only, and
        ``collision_free`` is ``None``.

        Raises :class:`~robkinet.errors.InvalidInputError` on wrong shapes or NaN/inf;
        an unreachable target is not an error: its ``ok`` is False.
        """
        configs, targets = self._pairs(configs, targets, torch.float64)
        with torch.no_grad():
            res = self.check_unchecked(configs, targets)
            if self.collision is not None and collisions:
                res = res.with_collisions(self.collision.check(
                    self.full_configuration(configs, targets)))
            return res

    def check_unchecked(self, configs: torch.Tensor, targets: torch.Tensor) -> CheckResult:
        """:meth:`check` without validation, ``no_grad`` or the collision check (which
        :meth:`check` adds where :attr:`collision` is set). It must report the errors
        :meth:`task_error_unchecked` gives: ranking scores answers by :meth:`loss_from_errors`
        of the check's errors instead of redoing the kinematics."""
        pos, rot = self.task_error_unchecked(configs, targets)
        lo, hi = self.limits_like(configs)
        in_limits = ((configs >= lo) & (configs <= hi)).all(-1)
        ok = in_limits & (pos <= self.position_tolerance)
        if self.rotation_tolerance is not None:
            ok &= rot <= self.rotation_tolerance
        return CheckResult(ok, pos, rot, in_limits, self.position_tolerance,
                           self.rotation_tolerance)

    # -- subclass hooks (inputs already validated) -------------------------------
    def task_error_unchecked(self, configs: torch.Tensor, targets: torch.Tensor
                             ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`task_error` without validation; default: the pose error of the robot's FK of
        ``configs`` (a scenario whose outputs are the robot's joints)."""
        return pose_error(self.robot.forward_unchecked(configs), targets)

    @abstractmethod
    def loss_from_errors(self, configs: torch.Tensor, position_error: torch.Tensor,
                         rotation_error: torch.Tensor) -> torch.Tensor:
        """The per-pair loss ``(n,)`` from the task errors ``(n,)`` of ``configs (n, out_dim)``
        (those :meth:`task_error_unchecked` and the check give) plus the scenario's penalties
        on ``configs``: the one loss hook, differentiable."""

    @abstractmethod
    def _sample_labelled(self, n: int, generator: torch.Generator
                         ) -> tuple[torch.Tensor, torch.Tensor]:
        """``n`` float64 CPU ``(targets (n, 4, 4), configs (n, out_dim))`` drawn with
        ``generator``, each config reaching its target (called by :meth:`sample_labelled`)."""

    @abstractmethod
    def features_unchecked(self, targets: torch.Tensor) -> torch.Tensor:
        """:meth:`features` without validation."""

    # -- optional capabilities -----------------------------------------------------
    def full_configuration(self, configs: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        """``configs (n, out_dim)`` → the robot's whole configuration ``(n, robot.dof)`` that
        answers ``targets (n, 4, 4)`` (unchecked). Default: ``configs`` themselves; a scenario
        that answers part of the configuration (the AMMR's base) completes it here."""
        if self.out_dim != self.robot.dof:
            raise InvalidInputError(f"{self.name}: its outputs ({self.out_dim}) are not the robot's "
                                    f"configuration ({self.robot.dof}) and it defines no "
                                    "full_configuration()")
        return configs

    def from_full_configuration(self, q: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`full_configuration`: ``q (..., robot.dof)`` → ``(..., out_dim)``.
        Default: the first ``out_dim`` values (a partial answer is a prefix of the robot's
        joints, as the AMMR's base is)."""
        return q[..., : self.out_dim]

    def collision_cost_unchecked(self, configs: torch.Tensor) -> torch.Tensor | None:
        """A differentiable collision cost ``(n,)`` (m) of ``configs (n, out_dim)`` that training
        may add to the loss (``TrainConfig.collision_weight``), or ``None``: the scenario has no
        differentiable collision model (default)."""
        return None

    def pose_step_unchecked(self, configs: torch.Tensor, targets: torch.Tensor
                            ) -> torch.Tensor | None:
        """``configs (n, out_dim)`` after one damped Newton step towards ``targets`` (the way a
        refinement moves them), clamped into the limits and differentiable, where training
        takes the collision cost there (``TrainConfig.collision_at``); ``None``: the scenario
        has no such step (default)."""
        return None

    def project(self, q: torch.Tensor) -> torch.Tensor:
        """``q (n, robot.dof)`` moved into the scenario's constraints beyond the joint limits
        (refinement clamps those itself), unchecked. Default: unchanged."""
        return q

    def kernel_spec(self) -> ScenarioKernelSpec | None:
        """This scenario as the compiled fast path takes it (:class:`ScenarioKernelSpec`),
        or ``None`` (default): ``sample()`` then always runs the torch path. The spec covers
        the pose and the limits; a scenario with a collision model has its exact collision
        check run after the kernels (:mod:`robkinet.methods.collision_route`)."""
        return None

    def _hooks_of(self, cls: type) -> bool:
        """Whether this scenario answers with ``cls``'s own hooks (what ``cls.kernel_spec``
        describes), not a subclass's overrides."""
        t = type(self)
        return all(getattr(t, n) is getattr(cls, n) for n in (
            "features_unchecked", "task_error_unchecked", "check_unchecked", "loss_from_errors",
            "full_configuration", "from_full_configuration", "project", "inside_limits"))

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, outputs={self.output_names})"
