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
           "make_sampler", "method_class", "METHODS", "METHOD_NAMES", "TRAINABLE"]

#: name → class of every method: the single source of method names (the CLI's choices, the
#: comparison tables, the tuning search and the tests' parametrisation all read it). A new
#: method is its own file plus one line here.
METHODS: dict[str, type[Sampler]] = {"rs": RandomSampling, "ann": SupervisedANN,
                                     "ddpg": DDPGSampler, "robkinet": RobKiNet}
METHOD_NAMES = tuple(METHODS)
#: the methods that learn (``Sampler.trainable``), in registry order
TRAINABLE = tuple(name for name, cls in METHODS.items() if cls.trainable)


def method_class(name: str) -> type[Sampler]:
    """The class registered as method ``name`` (:class:`~robkinet.errors.UnknownNameError`
    listing the valid names otherwise)."""
    return lookup("method", METHODS, name)


def make_sampler(name: str) -> Sampler:
    """An un-built sampler of method ``name`` (call ``setup`` or :func:`robkinet.fit` next)."""
    return method_class(name)()
