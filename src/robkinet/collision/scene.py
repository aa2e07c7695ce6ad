"""Obstacle scenes: primitives (box, sphere, capsule, cylinder), each with a rigid pose in the
robot's base frame, read from and written to JSON.

The JSON form (:meth:`Scene.to_dict`, :meth:`Scene.to_json`) is exactly::

    {"obstacles": [
        {"type": "box", "size": [sx, sy, sz], "pose": [[...], [...], [...], [...]]},
        {"type": "sphere", "radius": r, "pose": ...},
        {"type": "capsule", "radius": r, "length": l, "pose": ...},
        {"type": "cylinder", "radius": r, "length": l, "pose": ...}]}

in metres: a box's full side lengths along its local x, y, z; a capsule's and a cylinder's axis is
their local z, ``length`` the full length of that axis (a capsule's segment, without its two
hemispherical caps; a cylinder's height). Each shape is centred at its pose's origin. Anything
else (an unknown type or field, a missing field, a size that is not positive, NaN, a pose that
is not a rigid transform) raises :class:`~robkinet.errors.InvalidInputError` naming the
obstacle's index and the field.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..checkpoint import atomic_write_json
from ..errors import InvalidInputError

__all__ = ["Obstacle", "Scene", "OBSTACLE_FIELDS", "POSE_TOLERANCE"]

#: obstacle type → its size fields (besides ``type`` and ``pose``)
OBSTACLE_FIELDS = {
    "box": ("size",),
    "sphere": ("radius",),
    "capsule": ("radius", "length"),
    "cylinder": ("radius", "length"),
}
#: largest |RᵀR − I| and |det R − 1| accepted in a pose's rotation block (JSON written by hand
#: with 4-digit rotations, e.g. 0.7071, passes)
POSE_TOLERANCE = 1e-4

_IDENTITY = tuple(tuple(float(i == j) for j in range(4)) for i in range(4))


@dataclass(frozen=True)
class Obstacle:
    """One primitive obstacle, fixed in the robot's base frame.

    Build it with :meth:`box`, :meth:`sphere`, :meth:`capsule`, :meth:`cylinder` or
    :meth:`from_dict` (all validate); the fields are plain floats, so obstacles compare and hash
    by value.

    Attributes:
        type: ``"box"``, ``"sphere"``, ``"capsule"`` or ``"cylinder"``.
        pose: the shape's frame in the base frame, a 4×4 rigid transform as nested tuples.
        size: a box's full side lengths ``(sx, sy, sz)`` (m), else ``None``.
        radius: a sphere's, capsule's or cylinder's radius (m), else ``None``.
        length: a capsule's or cylinder's full length along its local z (m), else ``None``.
    """

    type: str
    pose: tuple[tuple[float, ...], ...] = _IDENTITY
    size: tuple[float, float, float] | None = None
    radius: float | None = None
    length: float | None = None

    def __post_init__(self):
        # validated and normalised (floats, tuples) however the obstacle was made
        d = {"type": self.type, "pose": self.pose}
        d.update({k: _listed(getattr(self, k)) for k in ("size", "radius", "length")
                  if getattr(self, k) is not None})
        for k, v in _validate(d, "obstacle").items():
            object.__setattr__(self, k, v)

    # -- constructors ----------------------------------------------------------
    @classmethod
    def box(cls, size, pose=None) -> Obstacle:
        """A box of full side lengths ``size = [sx, sy, sz]`` (m) centred at ``pose`` (4×4;
        default identity)."""
        return cls.from_dict({"type": "box", "size": _listed(size), "pose": _pose_in(pose)})

    @classmethod
    def sphere(cls, radius, pose=None) -> Obstacle:
        """A sphere of ``radius`` (m) centred at ``pose``'s origin."""
        return cls.from_dict({"type": "sphere", "radius": radius, "pose": _pose_in(pose)})

    @classmethod
    def capsule(cls, radius, length, pose=None) -> Obstacle:
        """A capsule: the points within ``radius`` of the segment of full ``length`` along
        ``pose``'s z axis, centred at its origin (total extent ``length + 2 radius``)."""
        return cls.from_dict({"type": "capsule", "radius": radius, "length": length,
                              "pose": _pose_in(pose)})

    @classmethod
    def cylinder(cls, radius, length, pose=None) -> Obstacle:
        """A solid cylinder of ``radius`` and full ``length`` (height) along ``pose``'s z axis,
        centred at its origin."""
        return cls.from_dict({"type": "cylinder", "radius": radius, "length": length,
                              "pose": _pose_in(pose)})

    @classmethod
    def from_dict(cls, d, where: str = "obstacle") -> Obstacle:
        """An obstacle from its JSON form (see the module's docstring); errors name ``where``
        (e.g. ``"obstacle 3"``) and the field."""
        fields = _validate(d, where)
        return cls(**fields)

    # -- views -----------------------------------------------------------------
    def to_dict(self) -> dict:
        """The JSON form: ``{"type", <its size fields>, "pose": 4×4 nested list}``."""
        out: dict = {"type": self.type}
        for name in OBSTACLE_FIELDS.get(self.type, ()):
            value = getattr(self, name)
            out[name] = list(value) if isinstance(value, tuple) else value
        out["pose"] = [list(row) for row in self.pose]
        return out

    def matrix(self, dtype: torch.dtype = torch.float64) -> torch.Tensor:
        """The pose as a tensor ``(4, 4)``: the one given where its rotation block is rigid to
        1e-12, else with the nearest rotation to it (a pose is accepted rigid to
        :data:`POSE_TOLERANCE`). Every model of the obstacle takes this pose (coal's, the sphere
        model's, the drawings), so that they agree to rounding."""
        T = np.array(self.pose, dtype=np.float64)
        R = T[:3, :3]
        if np.abs(R.T @ R - np.eye(3)).max() > 1e-12:
            U, _, Vt = np.linalg.svd(R)
            T[:3, :3] = U @ Vt
        return torch.tensor(T, dtype=dtype)

    def label(self, index: int) -> str:
        """``"obstacle INDEX (TYPE)"``, the name collision results use."""
        return f"obstacle {index} ({self.type})"


def _listed(x):
    if isinstance(x, torch.Tensor | np.ndarray):
        return x.tolist()
    return list(x) if isinstance(x, tuple) else x


def _pose_in(pose):
    return [list(r) for r in _IDENTITY] if pose is None else _listed(pose)


def _number(value, where: str, field: str, *, minimum: float, strict: bool) -> float:
    """``value`` as a finite float above ``minimum`` (at or above when not ``strict``)."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise InvalidInputError(f"{where}: field {field!r}: expected a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise InvalidInputError(f"{where}: field {field!r}: expected a finite number, got {v}")
    if v < minimum or (strict and v == minimum):
        bound = "> 0" if strict else ">= 0"
        raise InvalidInputError(f"{where}: field {field!r}: expected a number {bound}, got {v}")
    return v


def _rigid(value, where: str) -> tuple[tuple[float, ...], ...]:
    """``value`` as a 4×4 rigid transform (nested tuples), or raise naming ``where``."""
    field = f"{where}: field 'pose'"
    rows = value.tolist() if isinstance(value, torch.Tensor | np.ndarray) else value
    if not isinstance(rows, list | tuple) or len(rows) != 4 or not all(
            isinstance(r, list | tuple) and len(r) == 4 for r in rows):
        raise InvalidInputError(f"{field}: expected a 4x4 nested list of numbers, got {value!r}")
    out = tuple(tuple(_number(x, where, "pose", minimum=-math.inf, strict=False) for x in r)
                for r in rows)
    T = np.array(out)
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], rtol=0.0, atol=1e-9):
        raise InvalidInputError(f"{field}: not a rigid transform: the last row must be "
                                f"[0, 0, 0, 1], got {list(out[3])}")
    R = T[:3, :3]
    dev = float(np.abs(R.T @ R - np.eye(3)).max())
    if dev > POSE_TOLERANCE:
        raise InvalidInputError(f"{field}: not a rigid transform: the rotation block is not "
                                f"orthonormal (max |R^T R - I| = {dev:.2e})")
    if float(np.linalg.det(R)) < 0:
        raise InvalidInputError(f"{field}: not a rigid transform: the rotation block is a "
                                "reflection (det < 0)")
    return out


def _validate(d, where: str) -> dict:
    """The fields of an :class:`Obstacle` from its JSON form, validated."""
    if not isinstance(d, dict):
        raise InvalidInputError(f"{where}: expected an object with 'type' and 'pose', got "
                                f"{type(d).__name__}")
    kind = d.get("type")
    if kind not in OBSTACLE_FIELDS:
        raise InvalidInputError(f"{where}: field 'type': unknown obstacle type {kind!r}; valid: "
                                f"{', '.join(OBSTACLE_FIELDS)}")
    wanted = ("type", *OBSTACLE_FIELDS[kind], "pose")
    extra = sorted(set(d) - set(wanted), key=str)
    if extra:
        raise InvalidInputError(f"{where}: unexpected field {extra[0]!r} for a {kind} (its fields: "
                                f"{', '.join(wanted)})")
    missing = [k for k in wanted if k not in d]
    if missing:
        raise InvalidInputError(f"{where}: a {kind} needs field {missing[0]!r}")
    out: dict = {"type": kind, "pose": _rigid(d["pose"], where)}
    if kind == "box":
        size = _listed(d["size"])
        if not isinstance(size, list) or len(size) != 3:
            raise InvalidInputError(f"{where}: field 'size': expected [sx, sy, sz], got {size!r}")
        out["size"] = tuple(_number(s, where, "size", minimum=0.0, strict=True) for s in size)
    else:
        out["radius"] = _number(d["radius"], where, "radius", minimum=0.0, strict=True)
    if "length" in OBSTACLE_FIELDS[kind]:
        # a capsule of length 0 is a sphere; a cylinder of height 0 is nothing
        out["length"] = _number(d["length"], where, "length", minimum=0.0,
                                strict=kind == "cylinder")
    return out


@dataclass(frozen=True)
class Scene:
    """Obstacles fixed in the robot's base frame (the URDF's root link), ``Scene([obstacle, ...])``.

    ``len(scene)``, iteration and indexing go over :attr:`obstacles`; obstacle ``i`` is named
    ``"obstacle i (type)"`` in collision results.
    """

    obstacles: tuple[Obstacle, ...] = ()

    def __post_init__(self):
        if not isinstance(self.obstacles, Iterable):
            raise InvalidInputError(f"obstacles: expected a list of Obstacle, got "
                                    f"{type(self.obstacles).__name__}")
        obstacles = tuple(self.obstacles)
        for i, o in enumerate(obstacles):
            if not isinstance(o, Obstacle):
                raise InvalidInputError(f"obstacle {i}: expected an Obstacle, got {type(o).__name__}")
        object.__setattr__(self, "obstacles", obstacles)

    def __len__(self) -> int:
        return len(self.obstacles)

    def __iter__(self) -> Iterator[Obstacle]:
        return iter(self.obstacles)

    def __getitem__(self, i: int) -> Obstacle:
        return self.obstacles[i]

    def labels(self) -> list[str]:
        """``"obstacle i (type)"`` for each obstacle."""
        return [o.label(i) for i, o in enumerate(self.obstacles)]

    # -- dict / JSON -------------------------------------------------------------
    def to_dict(self) -> dict:
        """``{"obstacles": [obstacle.to_dict(), ...]}`` (see the module's docstring)."""
        return {"obstacles": [o.to_dict() for o in self.obstacles]}

    @classmethod
    def from_dict(cls, d) -> Scene:
        """A scene from :meth:`to_dict`'s form; raises
        :class:`~robkinet.errors.InvalidInputError` naming the obstacle's index and field."""
        return cls._parse(d, "scene")

    @classmethod
    def _parse(cls, d, label: str) -> Scene:
        """:meth:`from_dict`, errors prefixed by ``label`` (``"scene"`` or ``"scene file PATH"``;
        an obstacle's by ``"obstacle i"`` or ``"scene file PATH: obstacle i"``)."""
        if not isinstance(d, dict):
            raise InvalidInputError(f"{label}: expected an object {{'obstacles': [...]}}, got "
                                    f"{type(d).__name__}")
        extra = sorted(set(d) - {"obstacles"}, key=str)
        if extra:
            raise InvalidInputError(f"{label}: unexpected field {extra[0]!r} (its one field: "
                                    "'obstacles')")
        if "obstacles" not in d:
            raise InvalidInputError(f"{label}: needs field 'obstacles' (a list, possibly empty)")
        items = d["obstacles"]
        if not isinstance(items, list):
            raise InvalidInputError(f"{label}: field 'obstacles': expected a list, got "
                                    f"{type(items).__name__}")
        prefix = "" if label == "scene" else f"{label}: "
        return cls(tuple(Obstacle.from_dict(o, f"{prefix}obstacle {i}") for i, o in enumerate(items)))

    def to_json(self, path: str | Path) -> None:
        """Write :meth:`to_dict` to ``path`` as JSON, atomically (a reader sees the old file or
        the new one)."""
        atomic_write_json(path, self.to_dict())

    @classmethod
    def from_json(cls, path: str | Path) -> Scene:
        """A scene from a JSON file written by :meth:`to_json` (or by hand in that form)."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise InvalidInputError(f"scene file {path} cannot be read ({exc.strerror or exc})"
                                    ) from None
        except UnicodeDecodeError as exc:
            raise InvalidInputError(f"scene file {path} is not UTF-8 text ({exc.reason})") from None
        try:
            d = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InvalidInputError(f"scene file {path} is not valid JSON ({exc.msg} at line "
                                    f"{exc.lineno}, column {exc.colno})") from None
        return cls._parse(d, f"scene file {path}")
