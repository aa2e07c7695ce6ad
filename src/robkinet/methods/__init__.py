"""Samplers behind one interface (``fit``, ``sample``); one file per method."""

from __future__ import annotations

from ..errors import lookup
from .base import Sampler
from .ddpg import DDPGSampler
from .network import NetworkSampler
from .random_sampling import RandomSampling
from .robkinet import RobKiNet
from .supervised import SupervisedANN

__all__ = ["Sampler", "DDPGSampler", "NetworkSampler", "RandomSampling", "SupervisedANN", "RobKiNet",
           "make_sampler", "METHOD_NAMES"]

_METHODS: dict[str, type[Sampler]] = {"rs": RandomSampling, "ann": SupervisedANN,
                                      "ddpg": DDPGSampler, "robkinet": RobKiNet}
METHOD_NAMES = tuple(_METHODS)


def make_sampler(name: str) -> Sampler:
    """An un-built sampler of method ``name`` (call ``setup`` or ``fit`` next)."""
    return lookup("method", _METHODS, name)()
