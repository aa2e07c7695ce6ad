"""Shipped RobKiNet weights, one run directory per scenario (model.ckpt, config.json, metrics.json)."""

from __future__ import annotations

from ..shipped import PRETRAINED_NAMES, pretrained_dir

__all__ = ["pretrained", "PRETRAINED_NAMES", "pretrained_dir"]


def pretrained(name: str, device: str = "cpu"):
    """The shipped RobKiNet sampler for scenario ``name``, ready for ``sample(targets)``.

    ``NAME#OPTION`` (e.g. ``"ammr-dc#collide"``): the shipped ``NAME``'s weights on the
    scenario ``rk.scenario("NAME#OPTION")`` (e.g. its collision-aware variant, whose ``ok``
    also requires no contact: the weights were trained on the plain scenario)."""
    from ..training import load_run

    base, option, _ = name.partition("#")
    sampler = load_run(pretrained_dir(base), device=device)
    if not option:
        return sampler
    from ..methods import make_sampler
    from ..scenarios import scenario

    config = sampler.config.replace(scenario=name)
    variant = make_sampler(config.method).setup(scenario(name), config)
    variant.load_state_dict(sampler.model_state())
    return variant
