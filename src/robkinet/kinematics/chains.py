"""Kinematic chains: batched, differentiable forward kinematics ``q (..., dof) → T (..., 4, 4)``.

A chain holds its constants in float64 and casts them to the input's dtype and
device on use (cached), so the same object serves float32 training on a GPU and
float64 gradient checks on the CPU.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from ..errors import InvalidInputError
from ..validation import check_trailing
from .transforms import compose, make_transform, rot_z, translation, vee_so3

__all__ = ["Chain", "PlanarChain", "DHChain", "MobileBaseArm", "mount_offset", "DEFAULT_BASE_LIMITS",
           "ChainKernelSpec", "newton_step"]

#: ``(lower, upper)`` of a planar base's ``(ψ, x, y)`` when none are given: yaw a full turn,
#: position within a 5 m × 5 m square about the world origin (radians, metres)
DEFAULT_BASE_LIMITS = ([-math.pi, -2.5, -2.5], [math.pi, 2.5, 2.5])


@dataclass(frozen=True, eq=False)
class ChainKernelSpec:
    """A chain as the compiled kernels (:mod:`robkinet.kinematics.kernels`) take it: float64
    numpy arrays (read-only), in the product form

    ``T(q) = Π_j pre[j] · motion_j(q[index[j]] + offset[j]) · tail``, ``j = 0 … dof − 1``,

    where joint ``j``'s motion turns about the unit ``axis[j]`` of its frame or, where
    ``prismatic[j]``, slides along it. ``index`` maps the product's joints to coordinates of
    ``q`` (a permutation: a mobile base's ``(ψ, x, y)`` is applied as x, y, then ψ).
    ``lower``, ``upper`` and ``revolute`` are per coordinate of ``q``, as the chain's own.
    ``kind`` names the form (``"product"``, the only one so far).
    """

    pre: np.ndarray  # (dof, 4, 4)
    axis: np.ndarray  # (dof, 3)
    prismatic: np.ndarray  # (dof,) bool
    index: np.ndarray  # (dof,) int64
    offset: np.ndarray  # (dof,)
    tail: np.ndarray  # (4, 4)
    lower: np.ndarray  # (dof,)
    upper: np.ndarray  # (dof,)
    revolute: np.ndarray  # (dof,) bool
    kind: str = "product"

    @classmethod
    def of(cls, pre, axis, prismatic, tail, lower, upper, revolute, index=None, offset=None
           ) -> ChainKernelSpec:
        """The spec from array-likes (``index`` defaults to the identity, ``offset`` to 0),
        copied into read-only float64 (bool, int64) arrays."""
        def arr(x, dtype=np.float64):
            a = np.array(x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else x, dtype=dtype)
            a.flags.writeable = False
            return a

        n = len(pre)
        return cls(arr(pre), arr(axis), arr(prismatic, np.bool_),
                   arr(np.arange(n) if index is None else index, np.int64),
                   arr(np.zeros(n) if offset is None else offset), arr(tail), arr(lower),
                   arr(upper), arr(revolute, np.bool_))


class Chain(ABC):
    """Base class: a serial chain with ``dof`` joints, limits and forward kinematics.

    Subclasses implement :meth:`forward_unchecked` (and, for speed, :meth:`jacobian_unchecked`)
    on already-validated tensors; the public :meth:`forward` and :meth:`jacobian` check shape
    and finiteness at the boundary and then call them. The ``*_unchecked`` names are the fast
    path for callers that validated their input once (a training loop, the refinement): a
    malformed tensor there gives torch's error or a wrong answer, never robkinet's message.
    """

    name: str = "chain"

    def __init__(self, lower: Sequence[float], upper: Sequence[float], joint_names: Sequence[str]):
        lo = torch.as_tensor(lower, dtype=torch.float64)
        hi = torch.as_tensor(upper, dtype=torch.float64)
        if lo.shape != hi.shape or lo.dim() != 1 or len(joint_names) != lo.numel():
            raise InvalidInputError("joint limits and names must be 1-D and of equal length")
        if not bool((lo < hi).all()):
            raise InvalidInputError("every lower joint limit must be below its upper limit")
        self._lo, self._hi = lo, hi
        self.joint_names = tuple(joint_names)
        self._cache: dict[tuple, dict[str, torch.Tensor]] = {}

    @property
    def dof(self) -> int:
        """Number of joints (the last dimension of ``q``)."""
        return self._lo.numel()

    @property
    def revolute(self) -> tuple[bool, ...]:
        """Per joint: True for a revolute joint (an angle, radians), False for a prismatic one."""
        return (True,) * self.dof

    @property
    def joint_limits(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(lower, upper)``, each ``(dof,)`` float64 tensors (copies; radians or metres)."""
        return self._lo.clone(), self._hi.clone()

    def limits_like(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Joint limits in ``q``'s dtype and device, ``(dof,)`` each."""
        c = self.constants_like(q)
        return c["lo"], c["hi"]

    def constants_like(self, like: torch.Tensor) -> dict[str, torch.Tensor]:
        """The chain's constant tensors (``"lo"``, ``"hi"`` and the subclass's own, e.g. a DH
        table) in ``like``'s dtype and device; cast once per (dtype, device) and cached."""
        key = (like.dtype, like.device)
        if key not in self._cache:
            self._cache[key] = {
                k: v.to(dtype=like.dtype, device=like.device) for k, v in self._buffers().items()
            }
        return self._cache[key]

    def _buffers(self) -> dict[str, torch.Tensor]:
        return {"lo": self._lo, "hi": self._hi}

    def forward(self, q) -> torch.Tensor:
        """``q (..., dof)`` → ``T_base_ee (..., 4, 4)``, the end-effector pose in the base frame."""
        q = check_trailing(q, "q", (self.dof,))
        return self.forward_unchecked(q)

    __call__ = forward

    @abstractmethod
    def forward_unchecked(self, q: torch.Tensor) -> torch.Tensor:
        """:meth:`forward` without validation: ``q (..., dof)`` finite, of a float dtype."""

    def jacobian(self, q) -> tuple[torch.Tensor, torch.Tensor]:
        """``q (..., dof)`` → ``(T_base_ee (..., 4, 4), J (..., 6, dof))``: the end-effector pose
        and its geometric Jacobian in the base frame, rows = linear velocity of the end-effector
        origin, then angular velocity (``ṗ = J[..., :3, :] q̇``, ``Ṙ Rᵀ = [J[..., 3:, :] q̇]×``).

        The built-in and URDF chains compute it in closed form (:meth:`jacobian_unchecked`); the
        default differentiates :meth:`forward_unchecked` by reverse-mode autodiff (12 passes over the batch).
        """
        q = check_trailing(q, "q", (self.dof,))
        batch = q.shape[:-1]
        T, J = self.jacobian_unchecked(q.reshape(-1, self.dof))
        return T.reshape(*batch, 4, 4), J.reshape(*batch, 6, self.dof)

    def jacobian_unchecked(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`jacobian` without validation, on a flat ``q (n, dof)``."""
        with torch.enable_grad():
            qq = q.detach().requires_grad_(True)
            T = self.forward_unchecked(qq)
            flat = torch.cat([T[:, :3, 3], T[:, :3, :3].flatten(1)], dim=-1)
            rows = [torch.autograd.grad(flat[:, i].sum(), qq, retain_graph=i < 11,
                                        allow_unused=True)[0] for i in range(12)]
        rows = torch.stack([torch.zeros_like(q) if g is None else g for g in rows], dim=1)
        T = T.detach()
        dR = rows[:, 3:].unflatten(1, (3, 3))  # (n, 3, 3, dof): ∂R/∂q_j
        W = torch.einsum("nikj,nlk->njil", dR, T[:, :3, :3])  # ∂R/∂q_j Rᵀ = [ω_j]×
        return T, torch.cat([rows[:, :3], vee_so3(W).transpose(1, 2)], dim=1)

    def kernel_spec(self) -> ChainKernelSpec | None:
        """This chain's constants for the compiled kernels (:class:`ChainKernelSpec`), or
        ``None`` (default): no kernel computes it, and the batch-1 fast path
        (:mod:`robkinet.methods.lean`) is not used for it."""
        return None

    def _kinematics_of(self, cls: type, *names: str) -> bool:
        """Whether this chain computes its kinematics (and ``names``) with ``cls``'s own
        methods: a subclass overriding them is not what ``cls.kernel_spec`` describes."""
        t = type(self)
        return all(getattr(t, n) is getattr(cls, n)
                   for n in ("forward_unchecked", "jacobian_unchecked", *names))

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, dof={self.dof})"


class PlanarChain(Chain):
    """An n-link planar arm rotating about z; links along each link's x axis.

    ``T_base_ee`` has the tip at ``(Σ lᵢ cos φᵢ, Σ lᵢ sin φᵢ, 0)`` with ``φᵢ = θ₁+…+θᵢ``
    and rotation ``Rz(φₙ)``.
    """

    def __init__(self, lengths, lower, upper, name: str = "planar"):
        super().__init__(lower, upper, [f"theta{i + 1}" for i in range(len(lengths))])
        self.lengths = torch.as_tensor(lengths, dtype=torch.float64)
        if self.lengths.numel() != self.dof or not bool((self.lengths > 0).all()):
            raise InvalidInputError("planar chain needs one positive length per joint")
        self.name = name

    def _buffers(self):
        return {**super()._buffers(), "lengths": self.lengths}

    @property
    def reach(self) -> float:
        """Maximum distance of the tip from the base (m)."""
        return float(self.lengths.sum())

    def forward_unchecked(self, q):
        lengths = self.constants_like(q)["lengths"]
        phi = torch.cumsum(q, dim=-1)
        x = (lengths * torch.cos(phi)).sum(-1)
        y = (lengths * torch.sin(phi)).sum(-1)
        p = torch.stack([x, y, torch.zeros_like(x)], dim=-1)
        return make_transform(rot_z(phi[..., -1]), p)

    def jacobian_unchecked(self, q):
        lengths = self.constants_like(q)["lengths"]
        phi = torch.cumsum(q, dim=-1)
        # joint j moves every link i >= j: ∂p/∂q_j = Σ_{i≥j} l_i (−sin φ_i, cos φ_i)
        dx = (-lengths * torch.sin(phi)).flip(-1).cumsum(-1).flip(-1)
        dy = (lengths * torch.cos(phi)).flip(-1).cumsum(-1).flip(-1)
        z = torch.zeros_like(dx)
        J = torch.stack([dx, dy, z, z, z, torch.ones_like(dx)], dim=-2)
        return self.forward_unchecked(q), J

    def kernel_spec(self):
        """Joint ``i`` turns about z after ``Tx(l_{i-1})``; the tip is ``Tx(l_n)`` on."""
        if not self._kinematics_of(PlanarChain):
            return None
        n, lengths = self.dof, self.lengths.tolist()
        pre = np.tile(np.eye(4), (n, 1, 1))
        pre[1:, 0, 3] = lengths[:-1]
        tail = np.eye(4)
        tail[0, 3] = lengths[-1]
        return ChainKernelSpec.of(pre, np.tile([0.0, 0.0, 1.0], (n, 1)), np.zeros(n, dtype=bool),
                                  tail, self._lo, self._hi, self.revolute)


class DHChain(Chain):
    """A revolute chain from a Denavit–Hartenberg table, standard or modified (Craig).

    Standard: ``A_i = Rz(θᵢ+offsetᵢ) Tz(dᵢ) Tx(aᵢ) Rx(αᵢ)``.
    Modified: ``A_i = Rx(αᵢ₋₁) Tx(aᵢ₋₁) Rz(θᵢ+offsetᵢ) Tz(dᵢ)`` (row i holds aᵢ₋₁, αᵢ₋₁).
    ``T_base_ee = A_1 ⋯ A_n``.
    """

    def __init__(self, a, d, alpha, lower, upper, offset=None, modified: bool = False,
                 name: str = "dh"):
        n = len(a)
        super().__init__(lower, upper, [f"q{i + 1}" for i in range(n)])
        self.a = torch.as_tensor(a, dtype=torch.float64)
        self.d = torch.as_tensor(d, dtype=torch.float64)
        self.alpha = torch.as_tensor(alpha, dtype=torch.float64)
        self.offset = torch.as_tensor(offset if offset is not None else [0.0] * n,
                                      dtype=torch.float64)
        if not all(v.shape == (n,) for v in (self.d, self.alpha, self.offset)) or n != self.dof:
            raise InvalidInputError("DH table columns and limits must all have one entry per joint")
        self.modified = modified
        self.name = name

    def _buffers(self):
        return {**super()._buffers(), "a": self.a, "d": self.d, "alpha": self.alpha,
                "offset": self.offset}

    def link_transforms(self, q: torch.Tensor) -> torch.Tensor:
        """``q (..., dof)`` → ``A (..., dof, 4, 4)``, each joint's frame in its parent's."""
        c = self.constants_like(q)
        th = q + c["offset"]
        ct, st = torch.cos(th), torch.sin(th)
        ca, sa = torch.cos(c["alpha"]).expand_as(th), torch.sin(c["alpha"]).expand_as(th)
        a, d = c["a"].expand_as(th), c["d"].expand_as(th)
        z, o = torch.zeros_like(th), torch.ones_like(th)
        if self.modified:
            rows = [[ct, -st, z, a], [st * ca, ct * ca, -sa, -sa * d],
                    [st * sa, ct * sa, ca, ca * d], [z, z, z, o]]
        else:
            rows = [[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st],
                    [z, sa, ca, d], [z, z, z, o]]
        return torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)

    def forward_unchecked(self, q):
        A = self.link_transforms(q)
        T = A[..., 0, :, :]
        for i in range(1, self.dof):
            T = T @ A[..., i, :, :]
        return T

    def jacobian_unchecked(self, q):
        A = self.link_transforms(q)
        frames, T = [], None
        for i in range(self.dof):
            T = A[..., 0, :, :] if T is None else T @ A[..., i, :, :]
            frames.append(T)
        # joint i turns about z of the frame before A_i (standard) or of the frame A_i ends
        # in (modified, whose Rz comes last but for Tz along the same axis)
        if self.modified:
            axes = frames
        else:
            eye = torch.eye(4, dtype=q.dtype, device=q.device).expand_as(T)
            axes = [eye, *frames[:-1]]
        z = torch.stack([F[..., :3, 2] for F in axes], dim=-1)  # (n, 3, dof)
        o = torch.stack([F[..., :3, 3] for F in axes], dim=-1)
        Jv = torch.linalg.cross(z, T[..., :3, 3, None] - o, dim=-2)
        return T, torch.cat([Jv, z], dim=-2)

    def kernel_spec(self):
        """Joint ``i`` turns about z; standard: ``A_i = Rz(θ) · [Rx(α) | (a, 0, d)]``, so the
        fixed part of link ``i - 1`` comes before joint ``i`` (and the last one is the tail);
        modified: ``A_i = [Rx(α) | (a, 0, 0)] · Rz(θ) · Tz(d)``, ``Tz(d_{i-1})`` before."""
        if not self._kinematics_of(DHChain, "link_transforms"):
            return None
        n = self.dof
        a, d, al = self.a.tolist(), self.d.tolist(), self.alpha.tolist()

        def fixed(i, with_d):  # [Rx(α_i) | (a_i, 0, d_i or 0)]
            ca, sa = math.cos(al[i]), math.sin(al[i])
            return np.array([[1.0, 0.0, 0.0, a[i]], [0.0, ca, -sa, 0.0],
                             [0.0, sa, ca, d[i] if with_d else 0.0], [0.0, 0.0, 0.0, 1.0]])

        def tz(z):
            m = np.eye(4)
            m[2, 3] = z
            return m

        if self.modified:
            pre = [fixed(0, False)] + [tz(d[i - 1]) @ fixed(i, False) for i in range(1, n)]
            tail = tz(d[-1])
        else:
            pre = [np.eye(4)] + [fixed(i - 1, True) for i in range(1, n)]
            tail = fixed(n - 1, True)
        return ChainKernelSpec.of(np.stack(pre), np.tile([0.0, 0.0, 1.0], (n, 1)),
                                  np.zeros(n, dtype=bool), tail, self._lo, self._hi, self.revolute,
                                  offset=self.offset)


class MobileBaseArm(Chain):
    """A planar mobile base (yaw ψ about world z, position x, y) carrying an arm.

    ``q = (ψ, x, y, q_arm...)``; ``T_world_ee = T_world_base(ψ, x, y) · T_base_mount · T_mount_ee(q_arm)``.
    """

    def __init__(self, arm: Chain, T_base_mount: torch.Tensor, base_lower, base_upper,
                 name: str = "mobile"):
        arm_lo, arm_hi = arm.joint_limits
        super().__init__(
            list(base_lower) + arm_lo.tolist(),
            list(base_upper) + arm_hi.tolist(),
            ["psi", "x", "y", *arm.joint_names],
        )
        if len(base_lower) != 3:
            raise InvalidInputError("base limits are (psi, x, y)")
        self.arm = arm
        self.T_base_mount = torch.as_tensor(T_base_mount, dtype=torch.float64)
        self.name = name

    def _buffers(self):
        return {**super()._buffers(), "T_base_mount": self.T_base_mount}

    @property
    def revolute(self):
        return (True, False, False, *self.arm.revolute)

    def base_pose(self, base: torch.Tensor) -> torch.Tensor:
        """``base (..., 3)`` = (ψ, x, y) → ``T_world_base (..., 4, 4)``."""
        p = torch.stack([base[..., 1], base[..., 2], torch.zeros_like(base[..., 0])], dim=-1)
        return make_transform(rot_z(base[..., 0]), p)

    def mount_pose(self, base: torch.Tensor) -> torch.Tensor:
        """``base (..., 3)`` → ``T_world_mount (..., 4, 4)``, the arm's base frame in the world."""
        return self.base_pose(base) @ self.constants_like(base)["T_base_mount"]

    def forward_unchecked(self, q):
        return compose(self.mount_pose(q[..., :3]), self.arm.forward_unchecked(q[..., 3:]))

    def jacobian_unchecked(self, q):
        M = self.mount_pose(q[..., :3])
        T_arm, J_arm = self.arm.jacobian_unchecked(q[..., 3:])
        T = compose(M, T_arm)
        R = M[..., :3, :3]
        n = q.shape[0]
        Jb = torch.zeros(n, 6, 3, dtype=q.dtype, device=q.device)
        # ψ turns everything about world z through the base origin; x, y translate
        Jb[:, 0, 0] = -(T[:, 1, 3] - q[:, 2])
        Jb[:, 1, 0] = T[:, 0, 3] - q[:, 1]
        Jb[:, 5, 0] = 1.0
        Jb[:, 0, 1] = 1.0
        Jb[:, 1, 2] = 1.0
        Ja = torch.cat([R @ J_arm[:, :3], R @ J_arm[:, 3:]], dim=1)
        return T, torch.cat([Jb, Ja], dim=-1)

    def kernel_spec(self):
        """The base as three joints, ``Tx(x) · Ty(y) · Rz(ψ)``, then ``T_base_mount`` and the
        arm's own spec (``None`` where the arm has none)."""
        arm = self.arm.kernel_spec()
        if arm is None or arm.kind != "product" or not self._kinematics_of(
                MobileBaseArm, "base_pose", "mount_pose"):
            return None
        first = self.T_base_mount.numpy() @ arm.pre[0]
        return ChainKernelSpec.of(
            np.concatenate([np.tile(np.eye(4), (3, 1, 1)), first[None], arm.pre[1:]]),
            np.concatenate([np.eye(3), arm.axis]),  # x, y, then z for ψ
            np.concatenate([[True, True, False], arm.prismatic]), arm.tail, self._lo, self._hi,
            self.revolute, index=np.concatenate([[1, 2, 0], arm.index + 3]),
            offset=np.concatenate([np.zeros(3), arm.offset]))


def mount_offset(z: float) -> torch.Tensor:
    """``T_base_mount`` for an arm mounted ``z`` metres straight above the base origin."""
    return translation(torch.tensor([0.0, 0.0, float(z)], dtype=torch.float64))


def newton_step(chain: Chain, q: torch.Tensor, targets: torch.Tensor, damping: float
                ) -> torch.Tensor:
    """``q (n, dof)`` after one minimum-norm damped Newton step towards the poses ``targets
    (n, 4, 4)``: ``q − Jᵀ (J Jᵀ + damping I)⁻¹ e``, with ``J`` the geometric Jacobian
    (:meth:`Chain.jacobian_unchecked`) and ``e`` the position error and ``vee(½ (R R*ᵀ −
    R* Rᵀ))`` (the small-angle rotation error). Differentiable in ``q``; unchecked and
    unclamped (callers clamp into the limits)."""
    P, J = chain.jacobian_unchecked(q)
    A = P[:, :3, :3] @ targets[:, :3, :3].transpose(1, 2)
    w = 0.5 * torch.stack([A[:, 2, 1] - A[:, 1, 2], A[:, 0, 2] - A[:, 2, 0],
                           A[:, 1, 0] - A[:, 0, 1]], 1)
    e = torch.cat([P[:, :3, 3] - targets[:, :3, 3], w], 1)
    eye = torch.eye(6, dtype=q.dtype, device=q.device)
    y = torch.linalg.solve(J @ J.transpose(1, 2) + damping * eye, e[..., None])
    return q - (J.transpose(1, 2) @ y)[..., 0]
