"""One exception hierarchy for everything robkinet raises on purpose.

Every error a user can cause (bad tensors, unknown names, broken checkpoints) is a
subclass of :class:`RobkinetError`, and also of the matching built-in class, so
``except ValueError`` keeps working for callers that do not know robkinet.
"""

from __future__ import annotations

__all__ = [
    "RobkinetError",
    "InvalidInputError",
    "UnknownNameError",
    "CheckpointError",
    "RunDirectoryError",
    "lookup",
]


class RobkinetError(Exception):
    """Base class of every error robkinet raises deliberately."""


class InvalidInputError(RobkinetError, ValueError):
    """A tensor or value has the wrong shape, dtype, or is not finite."""


class UnknownNameError(RobkinetError, LookupError):
    """A robot, scenario, method or pretrained name that does not exist."""

    def __init__(self, kind: str, name: str, valid: list[str] | tuple[str, ...]):
        self.kind, self.name, self.valid = kind, name, tuple(valid)
        super().__init__(f"unknown {kind} {name!r}; valid: {', '.join(sorted(valid))}")

    def __str__(self) -> str:  # LookupError would otherwise quote the message
        return self.args[0]


class CheckpointError(RobkinetError, OSError):
    """A checkpoint or run directory is missing, unreadable or corrupt."""


class RunDirectoryError(RobkinetError, OSError):
    """A run directory cannot be used as asked (it exists, or it does not)."""


def lookup(kind: str, table: dict, name: str):
    """``table[name]``, or :class:`UnknownNameError` listing the valid names of ``kind``."""
    try:
        return table[name]
    except (KeyError, TypeError):
        raise UnknownNameError(kind, str(name), tuple(table)) from None
