"""The 9-DOF AMMR at the battery workstation: decoupled (``ammr-dc``) and whole-body
(``ammr-wbc``) control.

The AMMR is a planar mobile base (yaw ψ, position x, y) carrying a UR10e 0.5 m above the floor
(:func:`robkinet.robot` ``"ammr9"``); its targets are bolts on a battery pack
(:class:`~robkinet.scenarios.Workstation`: 1.6 m × 1.0 m at the origin, bolts at 0.70–0.90 m,
tool pointing down), and its base must stay outside the pack's footprint grown by 0.35 m and
within 2.5 m of the pack's centre.

Both share the bolt targets, the base rules and a target encoding; they differ in what the
network outputs and how a configuration is checked:

* ``ammr-dc`` outputs the base (ψ, x, y). From that base the UR10e's closed-form IK gives
  8 branches; the target is met when one of them, within the joint limits, reaches it within
  1 mm and 1°. The differentiable loss is the pose error of the best *clamped* branch (which
  measures how far the target is out of reach from that base) plus the base hinges.
* ``ammr-wbc`` outputs all nine values; FK is checked directly.

Loss weights: position in metres plus ``ROT_WEIGHT`` · rotation in radians, with
``ROT_WEIGHT = 1 mm / 1°`` so that the tolerance box is square (1° costs what 1 mm costs),
plus the base's hinge distance (keep-out, workcell) in metres at weight 1, so a base 1 cm
inside the keep-out zone costs what 1 cm of position error costs. The loss's hinges start
``BASE_SLACK`` = 1 cm inside the allowed region: without it trained bases settle exactly on
the keep-out line, half of them a hair inside (measured: 1.35 % of held-out bolts failed that
way for ammr-dc); the exact check uses the true rule.

**Collision-aware variants** (``rk.scenario("ammr-dc#collide")``, ``"ammr-wbc#collide"``, or
``AmmrDC(collide=True)``): the same targets, outputs, loss and kernels, and an exact collision
check (:attr:`Scenario.collision <robkinet.scenarios.Scenario.collision>`, an
:class:`~robkinet.collision.AmmrChecker`) that ``ok`` requires: the arm against itself and the
mobile base, the arm and the base against the pack (its footprint as a box whose top is
:data:`LID_CLEARANCE` below the flange: :class:`~robkinet.collision.ur10e.PackUnderTool`, the
battery simulation's tool-end exemption; each target's bolt is on its own lid height). ammr-dc's
arm is then the first branch, by pose error, that reaches the bolt within the limits *and* is
collision-free (the best branch where none is); the labelled samples' answers are
collision-free. The plain scenarios, their tables and their shipped samplers are unchanged;
``rk.pretrained("ammr-dc#collide")`` is the shipped ammr-dc's weights on the collision-aware
scenario (trained without collisions; ``benchmarks/ammr_collisions.py`` measures them there).
"""

from __future__ import annotations

import math
from abc import abstractmethod

import numpy as np
import torch

from ..errors import InvalidInputError, RobkinetError
from ..kinematics import invert, make_transform, pose_error, rot_x, rot_z
from ..kinematics.ur_ik import ur_ik_clamped
from ..robots import AMMR_BASE_LIMITS, robot
from .base import ROT_WEIGHT, CheckResult, Scenario, ScenarioKernelSpec, UrArmKernelSpec
from .workstation import Workstation

__all__ = ["AmmrScenario", "AmmrDC", "AmmrWBC", "COLLIDE", "LID_CLEARANCE"]

BASE_SLACK = 0.01  # metres: the loss keeps the base this far inside the allowed region
#: the spec option of the collision-aware variants: ``"ammr-dc#collide"``
COLLIDE = "collide"
#: the collision-aware variants' pack box ends this far (m) below the flange, i.e. the lid (the
#: battery simulation's ``box_clearance``: the tool end reaches ~0.5 mm past the flange)
LID_CLEARANCE = 0.01
#: rounds of base draws after which a collision-aware variant gives up labelling its bolts
_LABEL_ROUNDS = 2000
#: a base position straight out from the pack's long side: where learned samplers start
HOME_BASE = (-math.pi / 2, 0.0, -1.3)


class AmmrScenario(Scenario):
    """Shared parts of the AMMR scenarios (targets, encoding, base rules, labels)."""

    position_tolerance = 1e-3
    rotation_tolerance = math.radians(1.0)

    def __init__(self, output_names, lower, upper, periodic, home,
                 workstation: Workstation | None = None, collide: bool = False):
        self.ws = workstation or Workstation()
        ammr = robot("ammr9")
        super().__init__(ammr, output_names, lower, upper, periodic, home=home)
        self.arm = ammr.arm
        if not isinstance(collide, bool):
            raise InvalidInputError(f"collide: expected True or False, got {collide!r}")
        if collide:
            from ..collision import AmmrChecker

            #: the exact collision check (module docstring): self, base, the pack under the tool
            self.collision = AmmrChecker(pack_under_tool=self.ws.pack_under_tool(LID_CLEARANCE))
            self.name = f"{type(self).name}#{COLLIDE}"

    def homes(self, k):
        """Heads start with their bases spread around the pack, every ``360°/k`` along an ellipse
        0.8 m outside the footprint starting at the bearing of :data:`HOME_BASE`'s yaw (with the
        default pack, head 0 *is* the home base), each facing the pack the way the home base
        does; every head keeps the home's arm joints."""
        ws, h = self.ws, self.home.expand(int(k), -1).clone()
        a, b = ws.pack_size[0] / 2 + 0.8, ws.pack_size[1] / 2 + 0.8
        for i in range(int(k)):
            t = HOME_BASE[0] + 2 * math.pi * i / int(k)
            h[i, :3] = torch.tensor([math.remainder(t, 2 * math.pi),
                                     ws.pack_center[0] + a * math.cos(t),
                                     ws.pack_center[1] + b * math.sin(t)])
        return h

    # targets ------------------------------------------------------------------
    def features_unchecked(self, targets):
        ws = self.ws
        c = torch.tensor([*ws.pack_center, sum(ws.bolt_height) / 2], dtype=targets.dtype,
                         device=targets.device)
        scale = torch.tensor([ws.pack_size[0] / 2, ws.pack_size[1] / 2, 0.5],
                             dtype=targets.dtype, device=targets.device)
        p = (targets[..., :3, 3] - c) / scale
        R = targets[..., :3, :3]
        return torch.cat([p, R[..., :, 0], R[..., :, 2]], dim=-1)

    def target_from_values(self, values):
        if len(values) not in (3, 4):
            raise InvalidInputError(f"{self.name} target: expected X Y Z [YAW] (metres, radians; "
                                    f"tool pointing down), got {len(values)} numbers")
        if not all(math.isfinite(v) for v in values):
            raise InvalidInputError(f"{self.name} target: values must be finite")
        x, y, z = (float(v) for v in values[:3])
        yaw = torch.tensor(float(values[3]) if len(values) == 4 else 0.0, dtype=torch.float64)
        R = rot_z(yaw) @ rot_x(torch.tensor(math.pi, dtype=torch.float64))
        return make_transform(R, torch.tensor([x, y, z], dtype=torch.float64))[None]

    # the arm from a base ------------------------------------------------------
    def best_branch(self, base: torch.Tensor, targets: torch.Tensor):
        """From bases ``(n, 3)``: the best clamped IK branch for each target.

        Returns ``(q_arm (n, 6), position error (n,), rotation error (n,), in_limits (n,) bool)``:
        the branch with the least pose error (position + ``ROT_WEIGHT`` · rotation) among those
        inside the arm's joint limits, its errors measured by FK — so a clamped branch that still
        lands within tolerance is a real answer, and one that does not is out of reach.
        """
        T_local = invert(self.robot.mount_pose(base)) @ targets
        Q, _ = ur_ik_clamped(self.arm, T_local)
        pos, rot = pose_error(self.arm.forward_unchecked(Q), T_local.unsqueeze(-3))
        lo, hi = self.arm.limits_like(Q)
        inside = ((Q >= lo) & (Q <= hi)).all(-1)
        cost = pos + ROT_WEIGHT * rot
        k = torch.where(inside, cost.detach(), torch.full_like(cost, float("inf"))).argmin(
            -1, keepdim=True)
        take = lambda x: x.gather(-1, k).squeeze(-1)  # noqa: E731
        q = Q.gather(-2, k.unsqueeze(-1).expand(*k.shape, 6)).squeeze(-2)
        return q, take(pos), take(rot), take(inside)

    def clear_branch(self, base: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        """From bases ``(n, 3)``: the arm ``(n, 6)`` of each target's first IK branch, by pose
        cost, that reaches the target within the limits and is collision-free
        (:attr:`collision`, :meth:`_first_free_branch`), else :meth:`best_branch`'s; without a
        collision check, the best branch."""
        q, _, _, _ = self.best_branch(base, targets)
        if self.collision is None or not len(base):
            return q
        T_local = invert(self.robot.mount_pose(base)) @ targets
        Q, _ = ur_ik_clamped(self.arm, T_local)
        pos, rot = pose_error(self.arm.forward_unchecked(Q), T_local.unsqueeze(-3))
        lo, hi = self.arm.limits_like(Q)
        passes = (((Q >= lo) & (Q <= hi)).all(-1) & (pos <= self.position_tolerance)
                  & (rot <= self.rotation_tolerance))
        cost = torch.where(passes, pos + ROT_WEIGHT * rot, torch.full_like(pos, math.inf))
        chosen = self._first_free_branch(base.detach().double().numpy(), Q.detach().double().numpy(),
                                         cost.detach().argsort(dim=-1, stable=True).numpy(),
                                         passes.sum(-1).numpy())
        rows = np.nonzero(chosen >= 0)[0]
        q[rows] = Q[rows, chosen[rows]].to(q)
        return q

    def _first_free_branch(self, base: np.ndarray, Q: np.ndarray, order: np.ndarray,
                           count: np.ndarray) -> np.ndarray:
        """``(n,)``: for each base ``(n, 3)`` the index of the first of its branches ``Q (n, 8,
        6)`` taken in ``order (n, 8)`` among the first ``count (n,)`` (those that pass) that is
        collision-free, or -1 where none is (float64 numpy in)."""
        chosen = np.full(len(Q), -1, dtype=np.int64)
        todo = np.nonzero(count > 0)[0]
        for j in range(Q.shape[1]):
            if not len(todo):
                break
            k = order[todo, j]
            free = self.collision.collision_free_unchecked(np.concatenate([base[todo], Q[todo, k]], 1))
            chosen[todo[free]] = k[free]
            todo = todo[~free]
            todo = todo[count[todo] > j + 1]
        return chosen

    def _sample_labelled(self, n, generator):
        """Bolts, each with a base (and arm branch) that reaches it, found by rejection: bases
        drawn at 0.3–1.2 m from the bolt with any yaw, kept when at least ``BASE_SLACK`` clear of
        the keep-out zone and the workcell's edge and with an IK branch that reaches the bolt."""
        T = self.ws.sample_bolts(n, generator)
        base = torch.zeros(n, 3, dtype=torch.float64)
        arm = torch.zeros(n, 6, dtype=torch.float64)
        todo = torch.arange(n)
        rounds = 0
        while len(todo):
            m = len(todo)
            u = torch.rand(m, 3, generator=generator, dtype=torch.float64)
            rho, bearing = 0.3 + 0.9 * u[:, 0], 2 * math.pi * u[:, 1]
            xy = T[todo, :2, 3] + rho[:, None] * torch.stack([bearing.cos(), bearing.sin()], -1)
            cand = torch.cat([(2 * u[:, 2:] - 1) * math.pi, xy], -1)
            q, pos, rot, inside = self.best_branch(cand, T[todo])
            good = (inside & (self.ws.base_violation(xy, BASE_SLACK) == 0)
                    & (pos <= self.position_tolerance)
                    & (rot <= self.rotation_tolerance))
            if self.collision is not None:  # the first branch that passes, collision-free
                idx = good.nonzero().flatten()
                q[idx] = self.clear_branch(cand[idx], T[todo[idx]])
                good[idx] = torch.from_numpy(self.collision.collision_free_unchecked(
                    torch.cat([cand[idx], q[idx]], -1).numpy()))
                rounds += 1
                if rounds > _LABEL_ROUNDS:
                    raise RobkinetError(f"{self.name}: no collision-free answer found for "
                                        f"{len(todo)} bolt(s) in {_LABEL_ROUNDS} rounds of base draws")
            base[todo[good]], arm[todo[good]] = cand[good], q[good]
            todo = todo[~good]
        return T, self._label(base, arm)

    @abstractmethod
    def _label(self, base: torch.Tensor, arm: torch.Tensor) -> torch.Tensor:
        """The label ``(n, out_dim)`` of bases ``(n, 3)`` with arm branches ``(n, 6)``."""

    def project(self, q):
        """The base of ``q (n, 9)`` moved out of the keep-out zone and into the workcell
        (:meth:`~robkinet.scenarios.Workstation.project_base`); yaw and arm unchanged."""
        return torch.cat([q[..., :1], self.ws.project_base(q[..., 1:3]), q[..., 3:]], dim=-1)

    def _kernel_spec(self, cls, kind, loss_weights, arm=None):
        """The spec both AMMR scenarios share: pose features about the pack, the base rules."""
        chain = self.robot.kernel_spec()
        ws = self.ws
        if chain is None or not self._hooks_of(cls) or not all(
                getattr(type(ws), n) is getattr(Workstation, n)
                for n in ("footprint_distance", "base_ok", "base_violation", "project_base")):
            return None
        centre = (*ws.pack_center, sum(ws.bolt_height) / 2)
        scale = (ws.pack_size[0] / 2, ws.pack_size[1] / 2, 0.5)
        region = (*ws.pack_center, ws.pack_size[0] / 2, ws.pack_size[1] / 2, ws.keep_out_margin,
                  ws.cell_radius, BASE_SLACK, 1e-6)
        return ScenarioKernelSpec(kind, chain, "pose", (*centre, *scale), self.position_tolerance,
                                  self.rotation_tolerance, loss_weights, region, arm)


class AmmrDC(AmmrScenario):
    """Decoupled control: the network picks the base; the closed-form IK does the arm."""

    name = "ammr-dc"
    _branch_kernel = None  # _kernel_branch_args's, made on first use

    def __init__(self, workstation: Workstation | None = None, collide: bool = False):
        lo, hi = AMMR_BASE_LIMITS
        super().__init__(("psi", "x", "y"), lo, hi, (True, False, False), HOME_BASE, workstation,
                         collide)

    def _label(self, base, arm):
        return base

    def task_error_unchecked(self, configs, targets):
        _, pos, rot, _ = self.best_branch(configs, targets)
        return pos, rot

    def loss_from_errors(self, configs, position_error, rotation_error):
        return (position_error + ROT_WEIGHT * rotation_error
                + self.ws.base_violation(configs[..., 1:3], BASE_SLACK))

    def check_unchecked(self, configs, targets):
        _, pos, rot, arm_inside = self.best_branch(configs, targets)
        lo, hi = self.limits_like(configs)
        in_limits = (((configs >= lo) & (configs <= hi)).all(-1) & arm_inside
                     & self.ws.base_ok(configs[..., 1:3]))
        ok = in_limits & (pos <= self.position_tolerance) & (rot <= self.rotation_tolerance)
        return CheckResult(ok, pos, rot, in_limits, self.position_tolerance,
                           self.rotation_tolerance)

    def full_configuration(self, configs: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        """The full 9-DOF configuration ``(n, 9)`` for bases ``(n, 3)``: base + best branch
        (with the collision check: the first collision-free branch that passes,
        :meth:`clear_branch`)."""
        base = configs
        if self.collision is not None:
            return torch.cat([base, self._clear_branch(base, targets)], -1)
        q, _, _, _ = self.best_branch(base, targets)
        return torch.cat([base, q], -1)

    def _clear_branch(self, base: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        """:meth:`clear_branch`'s rule, in the compiled kernels where numba is installed
        (:func:`~robkinet.kinematics.kernels.ur_ik_clamped` and
        :func:`~robkinet.kinematics.kernels.check_joints` per target, ~10 µs, against the torch
        IK's ~40 µs a target at batch 1,000 and ~8 ms at batch 1): of the branches that pass
        (limits, 1 mm, 1°), by cost, the first that is collision-free, else the first that
        passes, else the kernels' best branch (:func:`~robkinet.kinematics.kernels.check_base_ur`'s).
        Either way the arm is a passing collision-free branch wherever one exists; which one
        may differ between the two (the exact IK solutions' costs differ by rounding alone)."""
        fast = self._kernel_branch_args()
        if fast is None or base.requires_grad or not len(base):
            return self.clear_branch(base, targets)
        k, best_args, ik_args, check_args, mount_inverse, w = fast
        B = np.ascontiguousarray(base.detach().cpu().numpy(), dtype=np.float64)
        T = np.ascontiguousarray(targets.detach().cpu().numpy(), dtype=np.float64)
        n = len(B)
        # the targets in the arm's mount frame: mount⁻¹ · P(ψ, x, y)⁻¹ · T
        c, s = np.cos(B[:, 0, None]), np.sin(B[:, 0, None])
        X = T.copy()
        X[:, 0, 3] -= B[:, 1]
        X[:, 1, 3] -= B[:, 2]
        r0, r1 = X[:, 0].copy(), X[:, 1].copy()
        X[:, 0], X[:, 1] = c * r0 + s * r1, c * r1 - s * r0
        Tl = mount_inverse @ X
        Tl = np.ascontiguousarray(Tl)
        Q = np.empty((n, 8, 6))
        out = np.empty((n, 8, 4))
        for i in range(n):  # every branch and its check (limits, 1 mm, 1°), in the mount frame
            Q[i] = k.ur_ik_clamped(Tl[i], *ik_args)
            out[i] = k.check_joints(Q[i], Tl[i], *check_args)
        passing = out[..., 0] > 0
        cost = np.where(passing, out[..., 1] + w * out[..., 2], np.inf)
        order = np.argsort(cost, axis=1, kind="stable")  # the passing branches first, by cost
        count = passing.sum(1)
        arm = Q[np.arange(n), order[:, 0]]
        for i in np.nonzero(count == 0)[0]:  # none passes: the kernels' best branch
            arm[i] = k.check_base_ur(B[i:i + 1], T[i], *best_args)[0, 4:]
        chosen = self._first_free_branch(B, Q, order, count)
        rows = np.nonzero(chosen >= 0)[0]
        arm[rows] = Q[rows, chosen[rows]]
        return torch.from_numpy(arm).to(dtype=base.dtype, device=base.device)

    def _kernel_branch_args(self):
        """The kernels and their constant arguments for :meth:`_clear_branch`, made once, or
        ``None`` (no numba, or no kernel form)."""
        if self._branch_kernel is None:
            self._branch_kernel = False
            spec = self.kernel_spec()
            try:
                from ..kinematics import kernels
            except Exception:  # noqa: BLE001 - numba is an optional extra (or a broken install)
                spec = None
            if spec is not None:
                arm = spec.arm
                as64 = lambda x: np.ascontiguousarray(np.array(x, dtype=np.float64))  # noqa: E731
                chain, a_lo, a_hi, dh, mount = kernels.ur_arm_arrays(arm)
                ptol, rtol = float(spec.position_tolerance), float(spec.rotation_tolerance)
                best = (*chain, a_lo, a_hi, dh, mount, as64(self.lower.numpy()),
                        as64(self.upper.numpy()), as64(spec.region), ptol, rtol,
                        as64(spec.loss_weights), float(arm.rotation_weight))
                check = (*chain, a_lo, a_hi, np.zeros(0), ptol, rtol, as64([1.0, 0.0, 0.0]))
                self._branch_kernel = (kernels, best, (dh,), check, np.linalg.inv(mount),
                                       float(arm.rotation_weight))
        return self._branch_kernel or None

    def kernel_spec(self):
        arm, robot = self.arm, self.robot
        spec = arm.kernel_spec()
        if (spec is None or type(self).best_branch is not AmmrScenario.best_branch
                or arm.modified or bool((arm.offset != 0).any())):
            return None
        ur = UrArmKernelSpec(spec, tuple(torch.cat([arm.a, arm.d, arm.alpha]).tolist()),
                             tuple(robot.T_base_mount.flatten().tolist()), ROT_WEIGHT)
        return self._kernel_spec(AmmrDC, "base-ur", (ROT_WEIGHT, 0.0, 1.0), ur)


class AmmrWBC(AmmrScenario):
    """Whole-body control: the network outputs base and arm; FK checks them."""

    name = "ammr-wbc"

    def __init__(self, workstation: Workstation | None = None, collide: bool = False):
        ammr = robot("ammr9")
        lo, hi = ammr.joint_limits
        # every arm joint spans at least one full turn: answered as (cos, sin), so no seams
        super().__init__(ammr.joint_names, lo, hi, (True, False, False, *[True] * 6),
                         (*HOME_BASE, 0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2,
                          0.0), workstation, collide)

    def _label(self, base, arm):
        return torch.cat([base, arm], -1)

    def loss_from_errors(self, configs, position_error, rotation_error):
        return (position_error + ROT_WEIGHT * rotation_error
                + self.ws.base_violation(configs[..., 1:3], BASE_SLACK) + self.limit_violation(configs))

    def kernel_spec(self):
        return self._kernel_spec(AmmrWBC, "joints", (ROT_WEIGHT, 1.0, 1.0))

    def check_unchecked(self, configs, targets):
        res = super().check_unchecked(configs, targets)
        base_ok = self.ws.base_ok(configs[..., 1:3])
        return CheckResult(res.ok & base_ok, res.position_error, res.rotation_error,
                           res.in_limits & base_ok, res.position_tolerance,
                           res.rotation_tolerance)
