"""The one interface every method implements, and the retry logic they share."""

from __future__ import annotations

import torch

from ..config import TrainConfig
from ..errors import InvalidInputError
from ..scenarios import Scenario
from ..validation import check_count, check_device, check_poses

__all__ = ["Sampler"]


class Sampler:
    """A configuration sampler for one scenario.

    Lifecycle: ``setup(scenario, config)`` builds it (weights from ``config.seed``);
    ``fit(scenario, config)`` sets up if needed and trains with the shared loop
    (:func:`robkinet.training.fit`); ``sample(targets, attempts)`` answers.

    Subclasses implement :meth:`_build`, :meth:`propose` and, when trainable,
    :meth:`train_epoch`, :meth:`state_dict` and :meth:`load_state_dict`.
    """

    name: str = "sampler"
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

    def fit(self, scenario: Scenario, config: TrainConfig, **loop_options) -> list[dict]:
        """Train on ``scenario`` with ``config``; returns the per-epoch history.

        ``loop_options`` go to :func:`robkinet.training.fit` (``out_dir``, ``resume``,
        ``progress``).
        """
        from ..training import fit

        return fit(self, scenario, config, **loop_options)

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

    def load_state_dict(self, state: dict) -> None:
        """Inverse of :meth:`state_dict`."""

    def model_state(self) -> dict:
        """Only what :meth:`sample` needs (weights), for shipping."""
        return self.state_dict()

    # -- answering ---------------------------------------------------------------
    def propose(self, targets: torch.Tensor) -> torch.Tensor:
        """One configuration per target: ``targets (n, 4, 4)`` → ``(n, out_dim)`` (validated input)."""
        raise NotImplementedError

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

    def rank(self, candidates: torch.Tensor, targets: torch.Tensor
             ) -> tuple[torch.Tensor, torch.Tensor]:
        """Order ``candidates (n, k, out_dim)`` for ``targets (n, 4, 4)`` best first: those
        passing the exact check first, then by the scenario's loss. Returns
        ``(order (n, k) indices, ok (n, k) bool in that order)``."""
        n, k, d = candidates.shape
        flat_t = targets.repeat_interleave(k, dim=0)
        flat_c = candidates.reshape(n * k, d)
        res = self.scenario.check(flat_c, flat_t)
        ok = res.ok.view(n, k)
        with torch.no_grad():  # the loss from the check's errors: no second pass of kinematics
            try:
                loss = self.scenario._loss_from_errors(flat_c, res.position_error,
                                                       res.rotation_error)
            except NotImplementedError:  # a scenario that defines only _loss
                loss = self.scenario.loss(flat_c, flat_t)
        score = torch.nan_to_num(loss.view(n, k).double(), nan=float("inf"))
        order = torch.where(ok, score, score + 1e6).argsort(dim=1, stable=True)
        return order, ok.gather(1, order)

    def sample(self, targets, attempts: int = 1, n: int | None = None, refine: bool = False
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """``targets (n_targets, 4, 4)`` → ``(configs (n_targets, out_dim), ok (n_targets,) bool)``.

        A stochastic sampler re-proposes for the targets that fail the exact check, up to
        ``attempts`` proposals per target; a deterministic one answers once.

        With ``n`` = K it returns K alternatives per target, best first:
        ``(configs (n_targets, K, out_dim), ok (n_targets, K))`` — the heads of a multi-head
        network (``heads`` >= K), or K independent proposals of a stochastic sampler.

        ``refine=True`` polishes every answer with a few Levenberg–Marquardt steps
        (:func:`robkinet.refine.refine`) before the check; a multi-head network's target whose
        refined answer still fails has its other heads refined in turn, best first, until one
        passes (with ``n``: every head is refined).
        """
        from .. import refine as refinement

        if self.scenario is None:
            raise InvalidInputError(f"{self.name}: call setup() or fit() before sample()")
        attempts = check_count(attempts, "attempts", minimum=1)
        if n is not None and (check_count(n, "n") < 1 or int(attempts) != 1):
            raise InvalidInputError(f"n: expected >= 1 with attempts = 1, got n={n}, "
                                    f"attempts={attempts}")
        targets = check_poses(targets)
        if targets.dim() != 3:
            raise InvalidInputError(f"targets: expected shape (n, 4, 4), got {tuple(targets.shape)}")
        targets = targets.to(device=self.device, dtype=torch.get_default_dtype())
        if not bool(torch.isfinite(targets).all()):  # finite in float64, not in float32
            raise InvalidInputError(f"targets: values beyond the {targets.dtype} range the sampler "
                                    f"works in (|x| > {torch.finfo(targets.dtype).max:.3g})")
        with torch.no_grad():
            if n is not None:
                cand = self.propose_many(targets, int(n))  # (n_targets, >= n, out_dim)
                if refine:
                    k = cand.shape[1]
                    T_k = targets[:, None].expand(-1, k, 4, 4)
                    ok0 = self.scenario.check(cand.reshape(-1, cand.shape[-1]),
                                              T_k.reshape(-1, 4, 4)).ok.view(-1, k)
                    cand, _ = refinement.refine_answers(self.scenario, cand, T_k, ok0)
                order, ok = self.rank(cand, targets)
                best = cand.gather(1, order[..., None].expand_as(cand))
                return best[:, : int(n)], ok[:, : int(n)]
            configs, ok = self.propose_checked(targets)
            for _ in range(int(attempts) - 1 if self.stochastic else 0):
                todo = (~ok).nonzero().flatten()
                if todo.numel() == 0:
                    break
                retry, passed = self.propose_checked(targets[todo])
                configs[todo[passed]] = retry[passed]
                ok[todo[passed]] = True
            if refine:
                configs, ok = refinement.refine_answers(self.scenario, configs, targets, ok)
                if self.heads > 1:
                    self._refine_other_heads(targets, configs, ok)
        return configs, ok

    def _refine_other_heads(self, targets, configs, ok) -> None:
        """In place: for targets whose refined answer fails, refine their other heads in rank
        order (the best-ranked one was refined already) and keep the first that passes."""
        from .. import refine as refinement

        todo = (~ok).nonzero().flatten()
        if todo.numel() == 0:
            return
        cand = self.propose_many(targets[todo], self.heads)
        order, _ = self.rank(cand, targets[todo])
        cand = cand.gather(1, order[..., None].expand_as(cand))
        left = torch.ones(len(todo), dtype=torch.bool, device=ok.device)
        for j in range(1, cand.shape[1]):
            idx = left.nonzero().flatten()
            if idx.numel() == 0:
                break
            q, passed = refinement.refine_answers(self.scenario, cand[idx, j], targets[todo[idx]],
                                                  torch.zeros_like(idx, dtype=torch.bool))
            configs[todo[idx[passed]]] = q[passed]
            ok[todo[idx[passed]]] = True
            left[idx[passed]] = False
