"""Serial chains from URDF files, through pytorch-kinematics (``pip install 'robkinet[urdf]'``).

:func:`robot_from_urdf` returns a :class:`~robkinet.kinematics.Chain` like the built-in robots
(``forward``, ``forward_unchecked``, ``jacobian``, ``joint_limits``, ``limits_like``,
``joint_names``), so scenarios, training, refinement and export use it unchanged;
``mobile=True`` mounts the arm on the planar base (ψ, x, y) of :class:`~robkinet.kinematics.MobileBaseArm`.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch

from ..errors import InvalidInputError, RobkinetError, UnknownNameError
from .chains import DEFAULT_BASE_LIMITS, Chain, ChainKernelSpec, MobileBaseArm, mount_offset
from .transforms import hat_so3

__all__ = ["UrdfChain", "robot_from_urdf", "example_urdf", "resolve_urdf", "EXAMPLE_PREFIX"]


def _pk():
    try:
        import pytorch_kinematics as pk
    except ImportError:
        raise RobkinetError("URDF robots need the urdf extra: pip install 'robkinet[urdf]'") from None
    return pk


class UrdfChain(Chain):
    """The serial chain ``base_link → end_link`` of a URDF: ``q (..., dof) → T_base_ee (..., 4, 4)``.

    Joints are the chain's movable (revolute, prismatic) joints in order from the base; a
    continuous joint or one without limits gets [−π, π]. pytorch-kinematics parses the file
    and finds the serial chain (joints, limits, axes, fixed offsets); forward kinematics and
    the geometric Jacobian are computed here from those constants in product form (per
    movable joint: its fixed offset, then its rotation about / translation along its axis)
    with plain batched tensor ops. The numbers are pytorch-kinematics' own (1e-12 in float64,
    tested) at a fraction of the cost (Panda, float64, batch 2,000, 1 thread: ≈ 2 µs against
    ≈ 6–10 µs per configuration): no per-frame bookkeeping of a general kinematic tree.
    """

    def __init__(self, path: str | Path, end_link: str, base_link: str | None = None):
        pk = _pk()
        path = resolve_urdf(path)
        try:
            text = path.read_bytes()
        except OSError as exc:
            raise InvalidInputError(f"URDF file {path} cannot be read ({exc.strerror or exc})") from None
        try:
            robot = _parse(text)
            full = pk.Chain(_frame_tree(pk, robot, robot.get_root()), dtype=torch.float64)
        except Exception as exc:  # noqa: BLE001 - any parser failure means a bad file
            raise InvalidInputError(f"{path} is not a readable URDF ({type(exc).__name__}: {exc})"
                                    ) from None
        links = full.get_link_names()
        for name in (end_link, base_link):
            if name is not None and name not in links:
                raise UnknownNameError("URDF link", name, links)
        try:
            serial = pk.SerialChain(full, end_link, base_link or "", dtype=torch.float64)
        except (ValueError, KeyError, IndexError) as exc:
            raise InvalidInputError(f"{path}: no serial chain from {base_link or 'the root'} to "
                                    f"{end_link} ({exc})") from None
        if serial.n_joints == 0:
            raise InvalidInputError(f"{path}: the chain to {end_link} has no movable joint")
        lo, hi = serial.get_joint_limits()
        lo = [v if v is not None and math.isfinite(v) else -math.pi for v in lo]
        hi = [v if v is not None and math.isfinite(v) else math.pi for v in hi]
        super().__init__(lo, hi, serial.get_joint_parameter_names())
        #: the serial chain as pytorch-kinematics parsed it (its own FK and IK solvers run on it)
        self.pk_chain = serial
        self._offsets, self._axes, self._tail = _product_form(serial)
        self._revolute = tuple(j.joint_type == "revolute" for j in serial.get_joints())
        self.path, self.end_link, self.base_link = str(path), end_link, base_link
        self.name = f"{path.stem}:{end_link}"

    @property
    def revolute(self):
        return self._revolute

    def _buffers(self):
        a = self._axes
        K = hat_so3(a)
        R = self._offsets[:, :3, :3]
        # Rodrigues pre-multiplied by each offset: R·exp(θK) = R + sin θ·RK + (1 − cos θ)·RK²
        return {**super()._buffers(), "offsets": self._offsets, "axes": a, "tail": self._tail,
                "revolute": torch.tensor(self.revolute, dtype=torch.float64),
                "RK": R @ K, "RK2": R @ K @ K, "Ra": (R @ a[..., None])[..., 0]}

    def _local(self, q):
        """``q (n, dof)`` → each movable joint's transform from the previous one, ``(n, dof, 4, 4)``."""
        c = self.constants_like(q)
        rev = c["revolute"]
        angle = (q * rev)[..., None, None]  # 0 for prismatic joints
        L = c["offsets"].expand(q.shape[0], -1, -1, -1).clone()
        L[..., :3, :3] = (c["offsets"][:, :3, :3] + torch.sin(angle) * c["RK"]
                          + (1 - torch.cos(angle)) * c["RK2"])
        # a prismatic joint slides its child along its axis, in the joint's (offset) frame
        L[..., :3, 3] = c["offsets"][:, :3, 3] + (q * (1 - rev))[..., None] * c["Ra"]
        return L

    def _frames(self, q):
        """``q (n, dof)`` → the frame after each movable joint in the base frame, a list of
        ``dof`` tensors ``(n, 4, 4)``."""
        L = self._local(q)
        frames = [L[:, 0]]
        for i in range(1, self.dof):
            frames.append(frames[-1] @ L[:, i])
        return frames

    def forward_unchecked(self, q):
        batch = q.shape[:-1]
        T = self._frames(q.reshape(-1, self.dof))[-1] @ self.constants_like(q)["tail"]
        return T.reshape(*batch, 4, 4)

    def jacobian_unchecked(self, q):
        c = self.constants_like(q)
        frames = self._frames(q)
        F = torch.stack(frames, dim=1)  # (n, dof, 4, 4): the frame after each joint
        T = frames[-1] @ c["tail"]
        # the joint's motion leaves its axis fixed, so the axis in the base frame is R_i a_i,
        # through the frame's origin p_i (a rotation leaves the origin in place)
        z = (F[..., :3, :3] @ c["axes"][..., None])[..., 0]
        rev = c["revolute"][:, None]
        Jv = rev * torch.linalg.cross(z, T[:, None, :3, 3] - F[..., :3, 3], dim=-1) + (1 - rev) * z
        return T, torch.cat([Jv, rev * z], dim=-1).transpose(1, 2)

    def kernel_spec(self):
        """The product form itself: each movable joint's fixed offset, then its motion."""
        if not self._kinematics_of(UrdfChain, "_local", "_frames"):
            return None
        return ChainKernelSpec.of(self._offsets, self._axes, [not r for r in self.revolute],
                                  self._tail, self._lo, self._hi, self.revolute)


def _product_form(serial) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A pytorch-kinematics serial chain as ``(offsets (dof, 4, 4), axes (dof, 3), tail (4, 4))``:
    ``T = Π_i offsets[i] · motion_i(q_i)`` then ``tail``, where each movable joint's offset
    gathers the fixed transforms since the previous one (its joint origin, fixed joints, link
    offsets) and ``tail`` those after the last (float64)."""
    names = serial.get_frame_names(exclude_fixed=False)
    acc = torch.eye(4, dtype=torch.float64)
    offsets, axes = [], []
    for k, name in enumerate(names):
        f = serial.find_frame(name)
        if k > 0:  # the root frame is the chain's base: its own joint is not part of the chain
            acc = acc @ f.joint.offset.get_matrix()[0].to(torch.float64)
            if f.joint.joint_type != "fixed":
                offsets.append(acc)
                axes.append(f.joint.axis.to(torch.float64))
                acc = torch.eye(4, dtype=torch.float64)
        if f.link.offset is not None:
            acc = acc @ f.link.offset.get_matrix()[0].to(torch.float64)
    return torch.stack(offsets), torch.stack(axes), acc


def _parse(text: bytes):
    """pytorch-kinematics' URDF parser, without its stderr notes on attributes it skips
    (e.g. the Panda's ``dynamics`` extras)."""
    from pytorch_kinematics.urdf_parser_py import xml_reflection
    from pytorch_kinematics.urdf_parser_py.urdf import URDF

    core = xml_reflection.core
    saved, core.on_error = core.on_error, lambda message: None
    try:
        return URDF.from_xml_string(text)
    finally:
        core.on_error = saved


def _transform64(pk, origin):
    if origin is None:
        return pk.Transform3d(dtype=torch.float64)
    rpy = torch.tensor(origin.rpy, dtype=torch.float64)
    return pk.Transform3d(rot=pk.quaternion_from_euler(rpy, "sxyz"),
                          pos=torch.tensor(origin.xyz, dtype=torch.float64), dtype=torch.float64)


def _frame_tree(pk, robot, link_name: str, joint=None):
    """pytorch-kinematics' frame tree of ``robot`` below ``link_name``, built in float64
    (``pk.build_chain_from_urdf`` parses origins and axes in float32, which would cap FK at
    ~1e-7 m)."""
    f = pk.frame.Frame(link_name)
    if joint is None:
        f.joint = pk.frame.Joint(dtype=torch.float64)
    else:
        kind = {"continuous": "revolute"}.get(joint.type, joint.type)
        if kind not in ("revolute", "prismatic", "fixed"):
            raise InvalidInputError(f"URDF joint {joint.name!r}: type {joint.type!r} is not supported")
        limits = None
        if joint.type != "continuous" and joint.limit is not None:
            limits = (joint.limit.lower, joint.limit.upper)
        axis = torch.tensor(joint.axis if joint.axis is not None else (0.0, 0.0, 1.0),
                            dtype=torch.float64)
        f.joint = pk.frame.Joint(joint.name, offset=_transform64(pk, joint.origin), joint_type=kind,
                                 axis=axis, dtype=torch.float64, limits=limits)
    link = robot.link_map[link_name]
    f.link = pk.frame.Link(link.name, offset=_transform64(pk, getattr(link, "origin", None)))
    f.children = [_frame_tree(pk, robot, j.child, j) for j in robot.joints if j.parent == link_name]
    return f


def robot_from_urdf(path: str | Path, end_link: str, base_link: str | None = None,
                    mobile: bool = False, mount_height: float = 0.0, base_limits=None) -> Chain:
    """A robot from a URDF file: the serial chain from ``base_link`` (default: the URDF's root)
    to ``end_link``.

    ``mobile=True`` mounts it ``mount_height`` metres above a planar base
    (``q = (ψ, x, y, q_arm...)``, :class:`~robkinet.kinematics.MobileBaseArm`), whose limits
    ``base_limits = (lower, upper)`` default to :data:`~robkinet.kinematics.chains.DEFAULT_BASE_LIMITS`
    (ψ a full turn, x, y in ±2.5 m, as the AMMR's).
    """
    import os

    if not isinstance(path, str | os.PathLike):
        raise InvalidInputError(f"path: expected a URDF file path, got {type(path).__name__}")
    for name, value in (("end_link", end_link), ("base_link", base_link)):
        if value is not None and not isinstance(value, str):
            raise InvalidInputError(f"{name}: expected a link name, got {type(value).__name__}")
    arm = UrdfChain(path, end_link, base_link)
    if not mobile:
        return arm
    lo, hi = base_limits if base_limits is not None else DEFAULT_BASE_LIMITS
    return MobileBaseArm(arm, mount_offset(mount_height), lo, hi, name=f"mobile-{arm.name}")


#: a URDF path beginning with this names a file of the installed example-robot-data package,
#: e.g. ``"example-robot-data:panda_description/urdf/panda.urdf"`` (the same on every machine)
EXAMPLE_PREFIX = "example-robot-data:"


def resolve_urdf(path: str | Path) -> Path:
    """The file a URDF path names: ``EXAMPLE_PREFIX + relative`` → :func:`example_urdf`, else
    the path itself."""
    text = str(path)
    return example_urdf(text[len(EXAMPLE_PREFIX):]) if text.startswith(EXAMPLE_PREFIX) else Path(path)


def example_urdf(relative: str) -> Path:
    """A URDF shipped by the installed ``example-robot-data`` package, e.g.
    ``"panda_description/urdf/panda.urdf"`` (found through the package's data path)."""
    from importlib import metadata

    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        raise RobkinetError("example URDFs need the urdf extra: pip install 'robkinet[urdf]'") from None
    path = Path(dist.locate_file("cmeel.prefix/share/example-robot-data/robots")) / relative
    if not path.exists():
        raise InvalidInputError(f"no {relative} in example-robot-data ({path.parent} holds none)")
    return path
