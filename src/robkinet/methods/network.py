"""What the learned samplers share: MLP + bounded head, AdamW, LR schedule, the minibatch loop."""

from __future__ import annotations

import math
from abc import abstractmethod

import torch

from ..errors import InvalidInputError
from ..nn import ConfigNet
from . import collision_route, lean
from .base import Sampler

__all__ = ["NetworkSampler", "lr_schedule"]


class NetworkSampler(Sampler):
    """A :class:`~robkinet.nn.ConfigNet` trained by minibatch gradient descent.

    Subclasses define :meth:`pair_errors` and :meth:`reduce` (and :meth:`training_data` when
    they need labels); the network, heads, optimiser, schedule, epoch loop, checkpoint state and
    answering are here.
    """

    #: the batch-1 fast path's plan (:mod:`robkinet.methods.lean`): None until first needed,
    #: False where it does not apply; dropped whenever the network changes
    _lean_plan = None
    #: the hooks the fast path computes itself: an instance or subclass overriding any of them
    #: (a test's monkeypatch too) takes the ordinary path
    _LEAN_HOOKS = ("propose_many", "propose_checked", "propose", "rank", "_refine_other_heads",
                   "_refine_clear", "_try_heads", "_ranked_heads", "_refine_from_restarts",
                   "_targets")

    def _build(self):
        self._lean_plan = None
        scn, cfg = self.scenario, self.config
        self.net = ConfigNet(scn.feature_dim, scn.lower, scn.upper, scn.periodic, cfg.hidden,
                             cfg.activation, cfg.bound,
                             home=scn.homes(cfg.heads) if cfg.start_at_home else None,
                             heads=cfg.heads,
                             angular=scn.angular if cfg.angular else None).to(self.device)
        self.optimizer = torch.optim.AdamW(self.net.parameters(), lr=cfg.lr,
                                           weight_decay=cfg.weight_decay)
        steps_per_epoch = math.ceil(cfg.n_train / cfg.batch_size)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, lr_lambda=lr_schedule(cfg, steps_per_epoch))

    @property
    def heads(self):
        return self.net.heads

    def _sample_fast(self, targets, refine):
        """The fast path (:mod:`robkinet.methods.lean`) where it applies: one CPU target
        in one kernel call; a batch validated by a kernel where it plainly
        passes, else by the torch path (the same errors), its features and the network's body
        in torch, the head, the ranking, the refinement and the checks in the kernels (split
        over torch's thread count, each part on one thread);
        with a collision model, through :mod:`~robkinet.methods.collision_route`."""
        plan = self._plan()
        if plan is None:
            return None
        route = plan if self.scenario.collision is None else collision_route.route(plan)
        if route is None:
            return None
        if type(targets) is torch.Tensor and targets.shape[:1] == (1,):
            one = route.sample(targets, refine)
            if one is not None:
                return one
        if plan.plain_poses(targets) is None:
            targets = self._targets(targets)  # the documented errors, or the converted batch
        if not targets.is_cpu or len(targets) == 0:
            return None
        with torch.no_grad():
            return route.sample_batch(targets, refine)

    def _plan(self):
        """This sampler's fast-path plan, or ``None`` where the fast path does not apply (it is
        off, a hook it reproduces is overridden, or the network or scenario has no kernel
        form)."""
        if not lean.enabled() or self.scenario is None:
            return None
        plan = self._lean_plan
        if plan is None or (plan and not plan.current(self.net)):
            cls = type(self)
            hooks_ok = all(getattr(cls, h) is getattr(NetworkSampler, h) for h in self._LEAN_HOOKS)
            plan = self._lean_plan = (hooks_ok and lean.plan(self)) or False
        if not plan or self.__dict__.keys() & self._LEAN_HOOKS:
            return None
        if self.net.training:
            self.net.eval()  # as propose_many does
        return plan

    def propose_many(self, targets, n):
        if n > self.net.heads:
            raise InvalidInputError(f"{self.name}: n={n} answers asked of a network with "
                                    f"{self.net.heads} head(s); train with --heads >= {n}")
        self.net.eval()
        # CPU answers without gradients: the fast path's proposal (the head in its kernel), so
        # that every route proposes alike (sample's answer is sample_many's first, bit for bit)
        plan = (self._plan() if targets.is_cpu and len(targets) and not torch.is_grad_enabled()
                and targets.dtype in (torch.float32, torch.float64) else None)
        if plan is not None:
            return plan.propose_batch(targets)
        work = next(self.net.parameters()).dtype
        # validated input: the features' own check_poses would repeat sample()'s
        out = self.net(self.scenario.features_unchecked(targets).to(work))
        return self.scenario.inside_limits(out.to(targets.dtype))

    def rank(self, candidates, targets, collisions=True):
        """:meth:`Sampler.rank`, in the fast path's kernels where it applies (CPU answers, and
        no collision check asked for), so that every route ranks alike (``sample``'s answer is
        ``sample_many``'s first)."""
        kernel = candidates.is_cpu and targets.is_cpu and not (
            collisions and self.scenario.collision is not None)
        plan = self._plan() if kernel else None
        if plan is None:
            return super().rank(candidates, targets, collisions)
        return plan.rank(candidates, targets)

    def propose(self, targets):
        return self.propose_checked(targets)[0]

    def propose_checked(self, targets):
        cand = self.propose_many(targets, 1)
        if cand.shape[1] == 1:
            return super().propose_checked(targets, cand[:, 0])
        order, ok = self.rank(cand, targets, collisions=False)  # the best head, checked once
        best = cand.gather(1, order[:, :1, None].expand(-1, 1, cand.shape[-1]))[:, 0]
        if self.scenario.collision is not None:  # and collision-checked
            return best, self.scenario.check(best, targets).ok
        return best, ok[:, 0]

    def batch_loss(self, configs: torch.Tensor, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Scalar loss of the network's ``configs (b, heads, out_dim)`` on one minibatch: the
        per-pair errors of every head, combined winner-takes-all (``config.wta_share`` of each
        target's loss spread evenly over all heads, the rest on its best head), reduced."""
        b, k = configs.shape[:2]
        flat = {key: v.repeat_interleave(k, dim=0) for key, v in batch.items()}
        err = self.pair_errors(configs.flatten(0, 1), flat).view(b, k)
        share = self.config.wta_share
        err = err[:, 0] if k == 1 else ((1 - share) * err.min(dim=1).values
                                        + share * err.mean(dim=1))
        return self.reduce(err)

    @abstractmethod
    def pair_errors(self, configs: torch.Tensor, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """Per-pair errors ``(b,)`` of ``configs (b, out_dim)`` on a minibatch ``batch``."""

    def reduce(self, err: torch.Tensor) -> torch.Tensor:
        """Per-target errors ``(b,)`` → the scalar training loss (default: the mean)."""
        return err.mean()

    def train_epoch(self, data, generator, on_step=None):
        self._lean_plan = None
        cfg = self.config
        self.net.train()
        data = {k: v.to(self.device) for k, v in data.items()}
        feats = self.scenario.features(data["targets"])
        n = len(feats)
        perm = torch.randperm(n, generator=generator).to(self.device)
        total, steps, skipped, seen = torch.zeros((), device=self.device), 0, 0, 0
        params = list(self.net.parameters())
        for i in range(0, n, cfg.batch_size):
            idx = perm[i : i + cfg.batch_size]
            loss = self.batch_loss(self.net(feats[idx]), {k: v[idx] for k, v in data.items()})
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            # a non-finite loss or gradient (a kinematic singularity hit exactly) would poison
            # the weights: such a step is skipped and counted, never applied
            norm = torch.nn.utils.clip_grad_norm_(params, float("inf"))
            if not bool(torch.isfinite(norm) & torch.isfinite(loss)):
                skipped += 1
                self.scheduler.step()
                continue
            if on_step is not None:
                on_step(self.net)
            self.optimizer.step()
            self.scheduler.step()
            total += loss.detach() * len(idx)
            seen += len(idx)
            steps += 1
        return {"loss": float(total) / max(1, seen), "steps": steps, "samples": seen,
                "skipped_steps": skipped}

    def state_dict(self):
        return {"net": self.net.state_dict(), "optimizer": self.optimizer.state_dict(),
                "scheduler": self.scheduler.state_dict()}

    def load_state_dict(self, state):
        self._lean_plan = None
        self.net.load_state_dict(state["net"])
        if "optimizer" in state:
            self.optimizer.load_state_dict(state["optimizer"])
            self.scheduler.load_state_dict(state["scheduler"])

    def model_state(self):
        return {"net": self.net.state_dict()}


def lr_schedule(cfg, steps_per_epoch: int):
    """Learning-rate multiplier per optimiser step: linear warm-up, then constant or cosine."""
    total = max(1, cfg.epochs * steps_per_epoch)
    warm = cfg.warmup_epochs * steps_per_epoch
    floor = cfg.lr_min / cfg.lr

    def factor(step: int) -> float:
        if step < warm:
            return (step + 1) / warm
        if cfg.lr_schedule == "constant":
            return 1.0
        t = min(1.0, (step - warm) / max(1, total - warm))
        return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * t))

    return factor
