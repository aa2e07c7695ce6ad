"""Refinement: batched damped least squares (Levenberg–Marquardt) from the network's answers.

The residual is the end effector's pose error ``r(q) = (p(q) − p*, log(R*ᵀ R(q)))`` (metres,
and the rotation vector of the error in radians); scenarios that leave orientation free
(``rotation_tolerance is None``, e.g. ``planar2``) use the position rows only. Each iteration
solves ``(JᵀJ + λI) δ = −Jᵀr`` for every pair at once (``J`` from the chain's closed-form
geometric Jacobian, :func:`residual_jacobian`), shortens a step longer than ``max_step``
(1.0 in norm, rad and m: far from the answer the linearised step overshoots, and ×10 steps of
a small ``λ`` barely shorten it), projects ``q + δ`` back into the
constraints — joints clamped to their limits (a joint held on a limit that the step pushes further
out is frozen and the step re-solved without it), a joint whose range spans a full turn wrapped
into it instead, then the scenario's own :meth:`~robkinet.scenarios.Scenario.project` (the
AMMR moves its base out of the keep-out zone and into the workcell) — and keeps the step only if it
lowers ``‖r‖²`` (then ``λ`` shrinks ×10 down to 1e-9, else it grows ×10 up to 1e6, per
pair). Everything runs in float64; the result comes back in the input's dtype.

``λ``'s floor keeps the solve well posed for a redundant arm, whose ``JᵀJ`` is singular along
the self-motion: that direction's component of a step is rounding error over ``λ``. At a
floor of 1e-12 this code and the fast path's kernel (:func:`robkinet.kinematics.kernels.lm`,
the same steps in another order of sums) ended 1e-5–1e-4 rad apart after 50 capped steps
from random starts on the Panda; at 1e-9, within 4e-7 for 47 of 48 starts, and the shipped
arms' answers take as many FK evaluations as before.

The refinement works in the robot's full configuration space. For ``ammr-dc``, whose network
answers only the base, that is the whole-body sense: the 9-DOF start is the base with the best
closed-form IK branch (:meth:`~robkinet.scenarios.AmmrDC.full_configuration`), LM moves base and
arm together, and the refined base is returned — the check then recomputes the arm from it by
the closed-form IK, which is exact wherever the refined whole-body configuration reaches.

**Collisions.** With ``clearance`` (a scenario whose exact checker gives distances,
:attr:`~robkinet.scenarios.Scenario.collision`), the residual gains one row, the collision
residual ``c(q) = Σ max(0, clearance − d)`` over every pair the checker checks (coal's signed
distances ``d``, self and scene), with its analytic gradient (:func:`clearance_residual`): the
steps then trade pose error against penetration, so a redundant arm (the Panda) can slide
along its self-motion out of a board while it keeps the pose. A pair is done only
when its pose is within tolerance and ``c = 0``. :func:`refine_answers` (what
``sample(refine=True)`` runs) uses it as a second refinement, for the answers whose pose-only
refinement reaches the target but collides; without a collision checker nothing changes.
"""

from __future__ import annotations

import math

import torch

from .collision import selfmotion
from .errors import InvalidInputError
from .kinematics.transforms import left_jacobian_inv_so3, log_so3
from .validation import check_count, check_poses, check_trailing

__all__ = ["refine", "refine_answers", "refine_clear", "refine_clear_first", "reached",
           "pose_residual", "log_so3", "residual_jacobian", "clearance_residual", "collision_aware",
           "walks_self_motion",
           "CLEARANCE", "CLEARANCE_ITERATIONS"]

TWO_PI = 2 * math.pi
#: the clearance (m) the collision-aware refinement keeps between every pair the scenario's exact
#: collision check checks (the check itself asks only for no contact; 1 mm keeps the linearised
#: steps from ending in a graze, and 94.5 % of panda-shelf's held-out labels keep it)
CLEARANCE = 1e-3
#: LM steps of the collision-aware second refinement (:func:`refine_answers`)
CLEARANCE_ITERATIONS = 20


def pose_residual(T: torch.Tensor, T_target: torch.Tensor, rotation: bool = True) -> torch.Tensor:
    """``T, T_target (..., 4, 4)`` → ``(..., 6)`` (position error m, rotation vector rad) or
    ``(..., 3)`` without ``rotation``."""
    dp = T[..., :3, 3] - T_target[..., :3, 3]
    if not rotation:
        return dp
    R_err = T_target[..., :3, :3].transpose(-1, -2) @ T[..., :3, :3]
    return torch.cat([dp, log_so3(R_err)], dim=-1)


def residual_jacobian(chain, q: torch.Tensor, targets: torch.Tensor, rotation: bool = True
                      ) -> tuple[torch.Tensor, torch.Tensor]:
    """``q (n, dof)``, ``targets (n, 4, 4)`` → ``(r (n, m), J (n, m, dof))`` with ``J = ∂r/∂q``
    (``m`` = 6, or 3 without ``rotation``).

    From the chain's geometric Jacobian (:meth:`~robkinet.kinematics.Chain.jacobian`, in closed
    form for the built-in and URDF chains; ``chain`` is a robkinet ``Chain``): the position rows
    are its linear rows; the rotation rows map its angular velocity ``ω`` into the error's
    rotation vector ``φ = log(R*ᵀ R)``, ``∂φ = J_l⁻¹(φ) R*ᵀ ω`` (a world-frame turn ``ω``
    left-multiplies ``R*ᵀ R`` by ``exp([R*ᵀ ω]×)``). Both come back detached (no gradient).
    """
    with torch.no_grad():
        T, Jg = chain.jacobian_unchecked(q.detach())
        r = pose_residual(T, targets, rotation)
        if not rotation:
            return r, Jg[:, :3]
        Jw = targets[:, :3, :3].transpose(-1, -2) @ Jg[:, 3:]
        return r, torch.cat([Jg[:, :3], left_jacobian_inv_so3(r[:, 3:]) @ Jw], dim=1)


def clearance_residual(scenario, q: torch.Tensor, margin: float = CLEARANCE, gradient: bool = True
                       ) -> tuple[torch.Tensor, torch.Tensor | None]:
    """``q (n, robot.dof)`` (the robot's full configuration) → ``(c (n,), ∂c/∂q (n, dof))`` in
    ``q``'s dtype and device: the collision residual ``c = Σ max(0, margin − d)`` (m) over every
    pair of the scenario's exact checker (:meth:`~robkinet.collision.CollisionChecker.clearance`:
    coal's signed distances ``d``, the gradient analytic from their witness points), 0 exactly
    when every pair keeps ``margin``; the gradient is ``None`` without ``gradient``."""
    c, g = scenario.collision.clearance(q, margin, gradient)
    return c.to(q), None if g is None else g.to(q)


def collision_aware(scenario) -> bool:
    """Whether the scenario's exact collision checker gives the clearance residual."""
    return callable(getattr(scenario.collision, "clearance", None))


def walks_self_motion(scenario) -> bool:
    """Whether ``sample(refine=True)`` walks colliding answers along the robot's self-motion
    (:func:`robkinet.collision.selfmotion.walk`): a scenario with an exact collision checker
    and a sphere model of a 7-joint robot whose outputs are its joints."""
    model = getattr(scenario, "spheres", None)
    return (scenario.collision is not None and selfmotion.applies(model)
            and model.robot is scenario.robot and scenario.out_dim == scenario.robot.dof
            and scenario.rotation_tolerance is not None)


class _FullSpace:
    """The scenario's output space ↔ the robot's configuration space, and the projection
    (the scenario's optional capabilities :meth:`~robkinet.scenarios.Scenario.full_configuration`,
    ``from_full_configuration`` and ``project``)."""

    def __init__(self, scenario):
        self.scenario, self.chain = scenario, scenario.robot
        self.rotation = scenario.rotation_tolerance is not None
        self._turns: dict[torch.device, torch.Tensor] = {}

    def to_full(self, configs, targets):
        return self.scenario.full_configuration(configs, targets)

    def from_full(self, q):
        return self.scenario.from_full_configuration(q)

    def turns(self, q):
        """``(dof,)`` bool: revolute joints whose range spans a full turn (wrapped, never
        blocked), on ``q``'s device (made once per device)."""
        if q.device not in self._turns:
            lo, hi = self.chain.joint_limits
            turn = torch.tensor(self.chain.revolute) & ((hi - lo) >= TWO_PI - 1e-9)
            self._turns[q.device] = turn.to(q.device)
        return self._turns[q.device]

    def blocked(self, q, step, eps: float = 1e-9):
        """``(n, dof)`` bool: bounded joints on a limit that ``step`` pushes beyond it."""
        lo, hi = self.chain.limits_like(q)
        return ~self.turns(q) & (((q <= lo + eps) & (step < 0)) | ((q >= hi - eps) & (step > 0)))

    def project(self, q):
        lo, hi = self.chain.limits_like(q)
        turn = self.turns(q)
        wrapped = lo + torch.remainder(q - lo, TWO_PI)
        q = torch.where(turn & ((q < lo) | (q > hi)), wrapped, torch.minimum(torch.maximum(q, lo), hi))
        return self.scenario.project(q)


def refine(scenario, configs, targets, iterations: int = 10, damping: float = 1e-6,
           position_tol: float = 1e-9, rotation_tol: float = 1e-9,
           clearance: float | None = None, max_step: float = 1.0) -> torch.Tensor:
    """Refine ``configs (..., out_dim)`` (the scenario's output space) towards ``targets
    (..., 4, 4)`` with at most ``iterations`` LM steps; returns refined configs of the same shape
    and dtype, inside the constraints (see the module docstring).

    ``damping`` is the initial λ (per pair, adapted). Stops early once every pair is within
    ``position_tol`` metres and ``rotation_tol`` radians (rotation only where the scenario
    constrains it). ``max_step``: the longest step (its norm over every coordinate, rad and m);
    a longer one is shortened to it (``math.inf``: never).

    ``clearance`` (m; a scenario with an exact collision checker only): the residual gains the
    row :func:`clearance_residual` at that margin, so the steps also push every checked pair
    apart to ``clearance``, and a pair is done only once it keeps it too. ``None`` (default):
    the pose alone.
    """
    configs = check_trailing(configs, "configs", (scenario.out_dim,))
    targets = check_poses(targets)
    if targets.shape[:-2] != configs.shape[:-1]:
        raise InvalidInputError(f"configs {tuple(configs.shape)} and targets {tuple(targets.shape)} "
                                "need the same leading (batch) shape")
    iterations = check_count(iterations, "iterations")
    if not (isinstance(damping, int | float) and math.isfinite(damping) and damping > 0):
        raise InvalidInputError(f"damping: expected a finite number > 0, got {damping!r}")
    if isinstance(max_step, bool) or not (isinstance(max_step, int | float) and max_step > 0):
        raise InvalidInputError(f"max_step: expected a number > 0 (math.inf: no cap), got {max_step!r}")
    if clearance is not None:
        if not collision_aware(scenario):
            raise InvalidInputError(f"clearance: {scenario.name} has no exact collision checker "
                                    "with distances (Scenario.collision)")
        if isinstance(clearance, bool) or not (isinstance(clearance, int | float)
                                               and math.isfinite(clearance)):
            raise InvalidInputError(f"clearance: expected a finite number (m) or None, got {clearance!r}")
    batch, dtype = configs.shape[:-1], configs.dtype
    if configs.numel() == 0 or int(iterations) == 0:
        return configs.clone()
    space = _FullSpace(scenario)
    T = targets.reshape(-1, 4, 4).to(dtype=torch.float64, device=configs.device)
    with torch.no_grad():
        q = space.project(space.to_full(configs.reshape(-1, scenario.out_dim).double(), T))
        q = _lm(space, q, T, int(iterations), float(damping), position_tol, rotation_tol, clearance,
                float(max_step))
    return scenario.inside_limits(space.from_full(q).to(dtype)).reshape(*batch, scenario.out_dim)


def _step(J, r, lam, eye):
    """Damped least-squares step ``−(JᵀJ + λI)⁻¹ Jᵀ r`` for every pair: ``(n, dof)``."""
    Jt = J.transpose(-1, -2)
    return torch.linalg.solve(Jt @ J + lam[:, None, None] * eye, -(Jt @ r[..., None]))[..., 0]


def _residual(space, q, T, clearance):
    """The residual ``(n, m)``: the pose rows, then the collision row with a ``clearance``."""
    r = pose_residual(space.chain.forward_unchecked(q), T, space.rotation)
    if clearance is None:
        return r
    return torch.cat([r, clearance_residual(space.scenario, q, clearance, gradient=False)[0][:, None]], 1)


def _residual_jacobian(space, q, T, clearance):
    """``(r (n, m), J (n, m, dof))``: :func:`residual_jacobian`, plus the collision row."""
    r, J = residual_jacobian(space.chain, q, T, space.rotation)
    if clearance is None:
        return r, J
    c, g = clearance_residual(space.scenario, q, clearance)
    return torch.cat([r, c[:, None]], 1), torch.cat([J, g[:, None]], 1)


def _capped(step: torch.Tensor, max_step: float) -> torch.Tensor:
    """``step (n, dof)`` with every row longer than ``max_step`` shortened to it."""
    norm = torch.sqrt((step * step).sum(-1, keepdim=True))
    return torch.where(norm > max_step, step * (max_step / norm), step)


def _lm(space, q, T, iterations, damping, position_tol, rotation_tol, clearance, max_step):
    """LM on the pairs not yet within tolerance (the active set shrinks as pairs converge):
    per iteration one FK of the trial step, and one Jacobian where the step was accepted.
    With a ``clearance``, the residual's last row is the collision residual and a pair is done
    only once it is 0; the trial step's residual then comes with its Jacobian, one
    evaluation an iteration instead of two (most steps are accepted, and the distance queries
    are the same with the gradient; the same values to rounding)."""
    rot = space.rotation
    q = q.clone()
    eye = torch.eye(q.shape[-1], dtype=q.dtype, device=q.device)
    lam = torch.full(q.shape[:1], damping, dtype=q.dtype, device=q.device)
    r, J = _residual_jacobian(space, q, T, clearance)
    pose = 6 if rot else 3
    for it in range(iterations):
        done = r[:, :3].norm(dim=-1) <= position_tol
        if rot:
            done &= r[:, 3:pose].norm(dim=-1) <= rotation_tol
        if clearance is not None:
            done &= r[:, pose] <= 0
        act = (~done).nonzero().flatten()
        if act.numel() == 0:
            break
        qa, ra, Ja, la = q[act], r[act], J[act], lam[act]
        step = _step(Ja, ra, la, eye)
        # a joint on a limit that the step pushes further out is frozen and the step re-solved
        # without it, so the other joints take over (else the clamp stalls the whole step)
        blocked = space.blocked(qa, step)
        if bool(blocked.any()):
            step = torch.where(blocked, 0.0, _step(Ja * (~blocked)[:, None, :], ra, la, eye))
        q_new = space.project(qa + _capped(step, max_step))
        last = it == iterations - 1  # the last step needs no Jacobian
        if clearance is not None and not last:
            r_new, J_new = _residual_jacobian(space, q_new, T[act], clearance)
        else:
            r_new, J_new = _residual(space, q_new, T[act], clearance), None
        accept = (r_new * r_new).sum(-1) < (ra * ra).sum(-1)
        lam[act] = torch.where(accept, (la / 10).clamp_min(1e-9), (la * 10).clamp_max(1e6))
        idx = act[accept]
        q[idx], r[idx] = q_new[accept], r_new[accept]
        if J_new is not None:
            J[idx] = J_new[accept]
        elif not last and idx.numel():
            J[idx] = _residual_jacobian(space, q[idx], T[idx], clearance)[1]
    return q


def refine_answers(scenario, configs: torch.Tensor, targets: torch.Tensor, ok: torch.Tensor,
                   clear: bool = True, **options) -> tuple[torch.Tensor, torch.Tensor]:
    """Refine ``configs (..., out_dim)``, re-check them against ``targets (..., 4, 4)``, and keep
    an original answer that passed where its refined version does not (a projection can,
    rarely, cost accuracy). Returns ``(configs, ok)``.

    With an exact collision checker (:attr:`~robkinet.scenarios.Scenario.collision`) and
    ``clear`` (default), a pair whose refinement reaches the pose within the limits but collides
    is refined a second time from its original answer, collision-aware
    (:func:`refine_clear`), and keeps that answer if it passes. The first refinement is the
    pose alone: its steps cost no distance queries, and its answers already pass for most
    pairs. ``sample(refine=True)`` passes ``clear=False`` and runs the collision-aware stage
    itself, after the other heads (see :meth:`~robkinet.methods.Sampler.sample`)."""
    refined = refine(scenario, configs, targets, **options)
    flat = refined.reshape(-1, scenario.out_dim)
    T = targets.reshape(-1, 4, 4).to(flat)
    res = scenario.check(flat, T)
    new_ok = res.ok.view(ok.shape)
    if clear and collision_aware(scenario):
        retry = _reached_but_colliding(scenario, res) & ~ok.reshape(-1)
        if bool(retry.any()):
            idx = retry.nonzero().flatten()
            second, passed = refine_clear(scenario, configs.reshape(-1, scenario.out_dim)[idx],
                                          T[idx], **options)
            flat, new_ok = flat.clone(), new_ok.clone()
            flat[idx[passed]] = second[passed]
            new_ok.view(-1)[idx[passed]] = True
            refined = flat.view(refined.shape)
    keep_old = ok & ~new_ok
    return torch.where(keep_old[..., None], configs, refined), new_ok | ok


def refine_clear(scenario, configs: torch.Tensor, targets: torch.Tensor, **options
                 ) -> tuple[torch.Tensor, torch.Tensor]:
    """The collision-aware refinement of ``configs (n, out_dim)`` towards ``targets (n, 4, 4)``
    and its exact check: :func:`refine` with ``clearance`` :data:`CLEARANCE`, for
    :data:`CLEARANCE_ITERATIONS` steps whatever ``options`` says (on panda-shelf the random
    restarts' 50 found no more answers than 20, in more time); ``(configs, ok)``."""
    options["iterations"] = CLEARANCE_ITERATIONS
    second = refine(scenario, configs, targets, clearance=CLEARANCE, **options)
    return second, scenario.check(second, targets).ok


def refine_clear_first(scenario, starts: torch.Tensor, targets: torch.Tensor, retry: torch.Tensor
                       ) -> tuple[torch.Tensor, torch.Tensor]:
    """The collision-aware stage of ``sample(refine=True)`` for ``n`` targets at once:
    ``starts (n, k, out_dim)`` are each target's ``k`` candidates, best-ranked first (its
    heads' pose-only refinements), ``targets (n, 4, 4)`` the targets, and ``retry (n, k)``
    bool the candidates to refine again (those that reach the pose within the limits and
    collide). One :func:`refine_clear` call over every such candidate of every target (its
    pairs are independent: converged pairs are frozen, the damping is per pair and a row's
    distances do not depend on the other rows, so a pair's answer is what it would be alone, to
    the last bits of torch's vectorised elementwise functions), then each target keeps its
    first in rank order that passes: what refining its candidates one at a time, best first,
    until one passes gives, in one call's per-iteration cost instead of one per rank.
    Returns ``(rows (r,), configs (r, out_dim))``: the targets that got a passing answer
    (ascending) and that answer."""
    i, j = retry.nonzero(as_tuple=True)  # target-major: each target's heads in rank order
    if i.numel() == 0:
        return i, starts.new_empty((0, starts.shape[-1]))
    second, passed = refine_clear(scenario, starts[i, j], targets[i])
    i, second = i[passed], second[passed]
    first = torch.ones_like(i, dtype=torch.bool)
    first[1:] = i[1:] != i[:-1]
    return i[first], second[first]


def reached(scenario, configs: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """``(n,)`` bool: ``configs (n, out_dim)`` reach ``targets`` within the limits (the check
    without its collision part)."""
    return scenario.check(configs, targets, collisions=False).ok


def _reached_but_colliding(scenario, res) -> torch.Tensor:
    """``(n,)`` bool: the check ``res`` found the pose within tolerance, the joints within limits,
    and a collision."""
    reached = res.in_limits & (res.position_error <= scenario.position_tolerance) & ~res.collision_free
    if scenario.rotation_tolerance is not None:
        reached &= res.rotation_error <= scenario.rotation_tolerance
    return reached
