"""The one interface every method implements, and the answering logic they share."""

from __future__ import annotations

import warnings
from abc import ABC, abstractmethod

import torch

from .. import refine as refinement
from ..collision import selfmotion
from ..config import TrainConfig
from ..errors import InvalidInputError
from ..scenarios import Scenario
from ..validation import check_count, check_device, check_poses

__all__ = ["Sampler", "RESTARTS", "RESTART_ITERATIONS", "RESTART_SEED", "RESTART_ROUNDS", "restart_starts"]

#: ``sample(refine=True)``: targets still failing after every head was refined get this many
#: refinements from uniformly random starts, all at once (a numerical IK's restarts, only for
#: the rare targets the network's answers miss), each of up to :data:`RESTART_ITERATIONS`
#: LM steps (from a random start 10 steps rarely suffice: 1 of 64 tries on the Panda's
#: hardest held-out targets, 14 of 64 with 100)
RESTARTS = 16
RESTART_ITERATIONS = 50
#: seed of those random starts (fixed: the same call gives the same answers)
RESTART_SEED = 7_777
#: rounds of :data:`RESTARTS` restarts, each from new random starts, for the targets every
#: earlier round missed (on panda-shelf a restart that reaches the pose may collide: 16 starts
#: miss targets that another 16 answer; Baxter's hardest held-out targets likewise)
RESTART_ROUNDS = 3


def restart_starts(scenario: Scenario, round_: int, like: torch.Tensor) -> torch.Tensor:
    """The :data:`RESTARTS` starts of restart round ``round_``, ``(RESTARTS, out_dim)``: uniform
    in ``scenario``'s output space, seeded by ``RESTART_SEED + round_``, in ``like``'s dtype and
    device."""
    g = torch.Generator().manual_seed(RESTART_SEED + round_)
    return scenario.sample_configs(RESTARTS, g, like=like)


def every_restart_start(scenario: Scenario, like: torch.Tensor) -> torch.Tensor:
    """Every restart round's starts, round after round (:func:`restart_starts`), ``(RESTART_ROUNDS
    * RESTARTS, out_dim)`` in ``like``'s dtype and device."""
    return torch.cat([restart_starts(scenario, r, like) for r in range(RESTART_ROUNDS)])


class Sampler(ABC):
    """A configuration sampler for one scenario.

    Lifecycle: ``setup(scenario, config)`` builds it (weights from ``config.seed``); the shared
    loop :func:`robkinet.fit` trains it (``training_data``, ``train_epoch``, ``state_dict``);
    ``sample(targets)`` answers one configuration per target, ``sample_many(targets, k)`` ``k``.

    Subclasses implement the abstract :meth:`_build` and :meth:`propose` and, when trainable,
    override :meth:`train_epoch`, :meth:`state_dict` and :meth:`load_state_dict`; registering
    the class in :data:`robkinet.methods.METHODS` makes it a method of every table, tuning
    search, CLI verb and property test.
    """

    name: str = "sampler"
    #: how tables, figures and reports name the method
    label: str = "sampler"
    #: whether :meth:`train_epoch` does anything
    trainable: bool = True
    #: whether repeated :meth:`propose` calls give different answers (so retries help)
    stochastic: bool = False

    def __init__(self):
        self.scenario: Scenario | None = None
        self.config: TrainConfig | None = None

    @property
    def heads(self) -> int:
        """Distinct answers per target from one call (a multi-head network's heads; else 1)."""
        return 1

    # -- lifecycle ---------------------------------------------------------------
    def setup(self, scenario: Scenario, config: TrainConfig) -> Sampler:
        """Build the method for ``scenario`` with ``config`` (seeded by ``config.seed``)."""
        if not isinstance(scenario, Scenario):
            raise InvalidInputError(f"scenario: expected a Scenario (e.g. rk.scenario('planar2')), "
                                    f"got {type(scenario).__name__}")
        if not isinstance(config, TrainConfig):
            raise InvalidInputError(f"config: expected a TrainConfig, got {type(config).__name__}")
        self.device = check_device(config.device)
        self.scenario, self.config = scenario, config
        torch.manual_seed(config.seed)
        self._build()
        return self

    @abstractmethod
    def _build(self) -> None:
        """Create networks and optimisers from ``self.scenario`` and ``self.config``."""

    # -- training ----------------------------------------------------------------
    def training_data(self, seed: int) -> dict[str, torch.Tensor]:
        """The training set drawn with ``seed``: ``{"targets": (n_train, 4, 4), ...}``
        (label-free by default; the supervised baseline adds its labels)."""
        return {"targets": self.scenario.sample_targets(self.config.n_train, seed=seed)}

    def train_epoch(self, data: dict[str, torch.Tensor], generator: torch.Generator,
                    on_step=None) -> dict:
        """One epoch over ``data`` (from :meth:`training_data`); returns
        ``{"loss", "steps", "samples"}``.

        ``on_step(module)`` is called after each backward pass (for gradient statistics).
        """
        return {"loss": float("nan"), "steps": 0, "samples": 0}

    def state_dict(self) -> dict:
        """Everything needed to resume training (weights, optimiser, schedule)."""
        return {}

    def load_state_dict(self, state: dict) -> None:  # noqa: B027 - optional: nothing to load
        """Inverse of :meth:`state_dict`."""

    def model_state(self) -> dict:
        """Only what :meth:`sample` needs (weights), for shipping."""
        return self.state_dict()

    # -- answering ---------------------------------------------------------------
    @abstractmethod
    def propose(self, targets: torch.Tensor) -> torch.Tensor:
        """One configuration per target: ``targets (n, 4, 4)`` → ``(n, out_dim)`` (validated input)."""

    def propose_checked(self, targets: torch.Tensor, configs: torch.Tensor | None = None
                        ) -> tuple[torch.Tensor, torch.Tensor]:
        """One proposal per target with its exact check: ``(configs (n, out_dim), ok (n,))``
        (``configs`` given: only check them). A multi-head network checks its heads once."""
        configs = self.propose(targets) if configs is None else configs
        return configs, self.scenario.check(configs, targets).ok

    def propose_many(self, targets: torch.Tensor, n: int) -> torch.Tensor:
        """At least ``n`` configurations per target: ``(n_targets, k >= n, out_dim)`` (validated
        input); :meth:`sample` keeps the ``n`` best. A stochastic sampler proposes ``n`` times, a
        multi-head network answers with every head, a deterministic one has a single answer."""
        if not self.stochastic and n != 1:
            raise InvalidInputError(f"{self.name}: this sampler gives one answer per target; "
                                    f"n must be 1, got {n}")
        return torch.stack([self.propose(targets) for _ in range(n)], dim=1)

    def rank(self, candidates: torch.Tensor, targets: torch.Tensor, collisions: bool = True
             ) -> tuple[torch.Tensor, torch.Tensor]:
        """Order ``candidates (n, k, out_dim)`` for ``targets (n, 4, 4)`` best first: those
        passing the exact check first, then by the scenario's loss. Returns
        ``(order (n, k) indices, ok (n, k) bool in that order)``. ``collisions=False`` ranks by
        the check without its collision part (:meth:`Scenario.check
        <robkinet.scenarios.Scenario.check>`): what ``sample()`` refines in, collision-checking
        each answer it would keep."""
        n, k, d = candidates.shape
        flat_t = targets.repeat_interleave(k, dim=0)
        flat_c = candidates.reshape(n * k, d)
        res = self.scenario.check(flat_c, flat_t, collisions)
        ok = res.ok.view(n, k)
        with torch.no_grad():  # the loss from the check's errors: no second pass of kinematics
            loss = self.scenario.loss_from_errors(flat_c, res.position_error, res.rotation_error)
        score = torch.nan_to_num(loss.view(n, k).double(), nan=float("inf"))
        order = torch.where(ok, score, score + 1e6).argsort(dim=1, stable=True)
        return order, ok.gather(1, order)

    def sample(self, targets, attempts: int = 1, n: int | None = None, refine: bool = False
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """``targets (n_targets, 4, 4)`` → ``(configs (n_targets, out_dim), ok (n_targets,) bool)``.

        Answers come in the targets' dtype (float64 in, float64 out) and inside the limits as
        that dtype holds them; ``ok`` is the exact check in float64 of the returned values.

        A stochastic sampler re-proposes for the targets that fail the exact check, up to
        ``attempts`` proposals per target; a deterministic one answers once.

        ``refine=True`` polishes every answer with a few Levenberg–Marquardt steps
        (:func:`robkinet.refine.refine`) before the check; a multi-head network's target whose
        refined answer still fails has its other heads refined in turn, best first, until one
        passes; with a sphere model of a 7-joint arm
        (:func:`robkinet.refine.walks_self_motion`), a target that still fails has its heads'
        refinements that reached the pose (and collide), best first, each walked along the
        arm's self-motion (:func:`robkinet.collision.selfmotion.walk`), refined and checked,
        until one passes (:meth:`_walk_first`); a target that still fails then gets up to
        :data:`RESTART_ROUNDS` rounds of :data:`RESTARTS` refinements from random starts (then,
        with the sphere model, the walks of those that reached the pose, in the restarts'
        order); and, with an exact collision checker that gives distances, a target that
        every restart missed has the refinements of its heads that reached the pose (and
        collide) refined again, collision-aware, all in one call, and keeps the best-ranked
        head's that passes (:func:`robkinet.refine.refine_clear_first`, the costliest step:
        last). The heads are
        ranked by the check without its collision part (each answer kept is checked whole), and
        every refinement but the collision-aware one is the pose alone.

        With ``attempts=1`` a faster route may answer instead (:meth:`_sample_fast`; a network
        sampler's is :mod:`robkinet.methods.lean`), with the same answers to rounding.

        ``n`` is deprecated: ``sample(targets, n=K)`` is :meth:`sample_many` ``(targets, K)``.
        """
        if n is not None:
            warnings.warn("sample(targets, n=K) is deprecated and will be removed in the next "
                          "release; use sample_many(targets, K)", DeprecationWarning, stacklevel=2)
            if int(attempts) != 1:
                raise InvalidInputError(f"n: expected attempts = 1 with n, got attempts={attempts}")
            return self.sample_many(targets, n, refine=refine)
        if type(attempts) is int and attempts == 1:
            fast = self._sample_fast(targets, bool(refine))
            if fast is not None:
                return fast
        attempts = check_count(attempts, "attempts", minimum=1)
        targets = self._targets(targets)
        with torch.no_grad():
            configs, ok = self.propose_checked(targets)
            for _ in range(int(attempts) - 1 if self.stochastic else 0):
                todo = (~ok).nonzero().flatten()
                if todo.numel() == 0:
                    break
                retry, passed = self.propose_checked(targets[todo])
                configs[todo[passed]] = retry[passed]
                ok[todo[passed]] = True
            if refine:
                configs, ok = refinement.refine_answers(self.scenario, configs, targets, ok,
                                                        clear=False)
                if self.heads > 1:
                    self._refine_other_heads(targets, configs, ok)
                walk = refinement.walks_self_motion(self.scenario)
                if walk:
                    self._walk_first(targets, configs, ok, self._head_refinements)
                self._refine_from_restarts(targets, configs, ok)
                if walk:
                    self._walk_first(targets, configs, ok, self._restart_refinements)
                self._refine_clear(targets, configs, ok)
        return configs, ok

    def sample_many(self, targets, k: int, refine: bool = False
                    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``k`` alternatives per target, best first: ``targets (n_targets, 4, 4)`` →
        ``(configs (n_targets, k, out_dim), ok (n_targets, k) bool)`` — the heads of a multi-head
        network (``heads`` >= ``k``), or ``k`` independent proposals of a stochastic sampler.
        Passing answers come first, then by the scenario's loss. ``refine=True`` refines every
        alternative before ranking."""
        if check_count(k, "k") < 1:
            raise InvalidInputError(f"k: expected >= 1, got {k}")
        targets = self._targets(targets)
        with torch.no_grad():
            cand = self.propose_many(targets, int(k))  # (n_targets, >= k, out_dim)
            if refine:
                m = cand.shape[1]
                T_k = targets[:, None].expand(-1, m, 4, 4)
                ok0 = self.scenario.check(cand.reshape(-1, cand.shape[-1]),
                                          T_k.reshape(-1, 4, 4)).ok.view(-1, m)
                cand, _ = refinement.refine_answers(self.scenario, cand, T_k, ok0)
            order, ok = self.rank(cand, targets)
            best = cand.gather(1, order[..., None].expand_as(cand))
        return best[:, : int(k)], ok[:, : int(k)]

    def _sample_fast(self, targets, refine: bool) -> tuple[torch.Tensor, torch.Tensor] | None:
        """``sample(targets, refine=refine)`` by a faster route where one exists for these
        targets, or ``None`` (default): :meth:`sample` then runs its general path. An
        override must answer exactly what that path would (to rounding) and raise what it
        raises (or leave the input to it)."""
        return None

    def _targets(self, targets) -> torch.Tensor:
        """Validated ``targets (n, 4, 4)`` on the sampler's device, in their own float dtype
        (float32 or float64; any other in the default dtype): answers come back in it."""
        if self.scenario is None:
            raise InvalidInputError(f"{self.name}: call setup() or rk.fit() before sampling")
        targets = check_poses(targets)
        if targets.dim() != 3:
            raise InvalidInputError(f"targets: expected shape (n, 4, 4), got {tuple(targets.shape)}")
        dtype = targets.dtype if targets.dtype in (torch.float32, torch.float64) else None
        targets = targets.to(device=self.device, dtype=dtype or torch.get_default_dtype())
        work = torch.get_default_dtype()  # what the networks compute in
        if not bool(torch.isfinite(targets.to(work)).all()):  # finite in float64, not in float32
            raise InvalidInputError(f"targets: values beyond the {work} range the sampler "
                                    f"works in (|x| > {torch.finfo(work).max:.3g})")
        return targets

    def _refine_from_restarts(self, targets, configs, ok) -> None:
        """In place: targets whose answer still fails get :data:`RESTARTS` refinements from
        random starts (uniform in the output space) in one batch, the first that passes kept;
        those still failing get up to :data:`RESTART_ROUNDS` such rounds. The starts of round
        ``k`` are :func:`restart_starts` ``(scenario, k, …)``, the same for every target, so a target's
        answer does not depend on the rest of its batch."""
        for round_ in range(RESTART_ROUNDS):
            idx = (~ok).nonzero().flatten()
            if idx.numel() == 0:
                return
            m = len(idx)
            # restart r of target i at row r * m + i
            start = restart_starts(self.scenario, round_, configs).repeat_interleave(m, dim=0)
            T = targets[idx].repeat(RESTARTS, 1, 1)
            q, passed = refinement.refine_answers(self.scenario, start, T,
                                                  torch.zeros(len(T), dtype=torch.bool, device=ok.device),
                                                  clear=False, iterations=RESTART_ITERATIONS)
            passed = passed.view(RESTARTS, m)
            first = passed.double().argmax(0)  # the first restart that passed (0 when none did)
            found = passed.any(0)
            best = q.view(RESTARTS, m, -1)[first, torch.arange(m)]
            configs[idx[found]] = best[found]
            ok[idx[found]] = True

    def _refine_other_heads(self, targets, configs, ok) -> None:
        """In place: for targets whose refined answer fails, refine their other heads in rank
        order (the best-ranked one was refined already) and keep the first that passes."""

        def attempt(cand, T):
            return refinement.refine_answers(self.scenario, cand, T,
                                             torch.zeros(len(T), dtype=torch.bool, device=T.device),
                                             clear=False)

        self._try_heads(targets, configs, ok, 1, attempt)

    def _walk_first(self, targets, configs, ok, candidates) -> None:
        """In place, for targets whose answer still fails: ``candidates(targets (m, 4, 4)) ->
        (q (m, k, out_dim), reach (m, k))`` (:meth:`_head_refinements` or
        :meth:`_restart_refinements`); each target's candidates that reach the pose (and so
        collide), in order, walked along the arm's self-motion
        (:func:`robkinet.collision.selfmotion.walk`), then refined (pose alone; the walked point
        kept where it reaches the pose and its refinement does not) and checked, until one
        passes: that one is kept."""
        todo = (~ok).nonzero().flatten()
        if todo.numel() == 0:
            return
        q, reach = candidates(targets[todo])
        scn = self.scenario
        for j in range(q.shape[1]):
            idx = (~ok[todo] & reach[:, j]).nonzero().flatten()
            if idx.numel() == 0:
                continue
            rows, T = todo[idx], targets[todo[idx]]
            walked = scn.inside_limits(selfmotion.walk(scn.spheres, q[idx, j], T).to(configs.dtype))
            best = refinement.refine(scn, walked, T)
            keep = ~refinement.reached(scn, best, T) & refinement.reached(scn, walked, T)
            best = torch.where(keep[:, None], walked, best)
            passed = scn.check(best, T).ok
            configs[rows[passed]] = best[passed]
            ok[rows[passed]] = True

    def _head_refinements(self, targets) -> tuple[torch.Tensor, torch.Tensor]:
        """Every head's refinement (pose alone) for ``targets (m, 4, 4)``, ranked best first
        (:meth:`_ranked_heads`): ``(q (m, heads, out_dim), reach (m, heads))``, ``reach`` where
        it reaches the pose within the limits (the check without collisions)."""
        cand = self._ranked_heads(targets)
        m, k, d = cand.shape
        T = targets.repeat_interleave(k, dim=0)  # head j of target i at row i * k + j
        q = refinement.refine(self.scenario, cand.reshape(m * k, d), T)
        return q.view(m, k, d), refinement.reached(self.scenario, q, T).view(m, k)

    def _restart_refinements(self, targets) -> tuple[torch.Tensor, torch.Tensor]:
        """Every restart's refinement (:meth:`_refine_from_restarts`' starts, round after round)
        for ``targets (m, 4, 4)``: ``(q (m, RESTART_ROUNDS * RESTARTS, out_dim), reach)``."""
        like = targets.new_empty((0, self.scenario.out_dim))
        starts = every_restart_start(self.scenario, like)
        m, (r, d) = len(targets), starts.shape
        T = targets.repeat_interleave(r, dim=0)  # restart j of target i at row i * r + j
        q = refinement.refine(self.scenario, starts.repeat(m, 1), T, iterations=RESTART_ITERATIONS)
        return q.view(m, r, d), refinement.reached(self.scenario, q, T).view(m, r)

    def _refine_clear(self, targets, configs, ok) -> None:
        """In place, with an exact collision checker that gives distances: for targets whose
        answer still fails, every head's refinement (pose alone) that reaches the pose within
        the limits (and so collides) is refined again from there, collision-aware, all of them
        in one call (:func:`robkinet.refine.refine_clear_first`), and each target keeps its first
        in rank order that passes."""
        if not refinement.collision_aware(self.scenario):
            return
        todo = (~ok).nonzero().flatten()
        if todo.numel() == 0:
            return
        start, reach = self._head_refinements(targets[todo])
        rows, q = refinement.refine_clear_first(self.scenario, start, targets[todo], reach)
        configs[todo[rows]] = q
        ok[todo[rows]] = True

    def _ranked_heads(self, targets) -> torch.Tensor:
        """Every head's answer to ``targets (m, 4, 4)``, ranked best first by the check without
        collisions: ``(m, heads, out_dim)``."""
        cand = self.propose_many(targets, self.heads)
        order, _ = self.rank(cand, targets, collisions=False)
        return cand.gather(1, order[..., None].expand_as(cand))

    def _try_heads(self, targets, configs, ok, first: int, attempt) -> None:
        """In place: for targets whose answer fails, ``attempt(answers (m, out_dim), targets (m,
        4, 4)) -> (configs, passed)`` on their heads in rank order (:meth:`_ranked_heads`) from
        the ``first``-ranked on, keeping each target's first that passes."""
        todo = (~ok).nonzero().flatten()
        if todo.numel() == 0:
            return
        cand = self._ranked_heads(targets[todo])
        left = torch.ones(len(todo), dtype=torch.bool, device=ok.device)
        for j in range(first, cand.shape[1]):
            idx = left.nonzero().flatten()
            if idx.numel() == 0:
                break
            q, passed = attempt(cand[idx, j], targets[todo[idx]])
            configs[todo[idx[passed]]] = q[passed]
            ok[todo[idx[passed]]] = True
            left[idx[passed]] = False
