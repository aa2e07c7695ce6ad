"""Samplers behind one interface (``fit``, ``sample``); one file per method."""

from __future__ import annotations

from ..errors import UnknownNameError
from .base import Sampler
from .robkinet import RobKiNet

__all__ = ["Sampler", "RobKiNet", "make_sampler", "METHOD_NAMES"]

_METHODS: dict[str, type[Sampler]] = {"robkinet": RobKiNet}
METHOD_NAMES = tuple(_METHODS)


def make_sampler(name: str) -> Sampler:
    """An un-built sampler of method ``name`` (call ``setup`` or ``fit`` next)."""
    try:
        return _METHODS[name]()
    except KeyError:
        raise UnknownNameError("method", name, METHOD_NAMES) from None
