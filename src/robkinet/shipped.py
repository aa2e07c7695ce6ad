"""Where the shipped runs lie: one run directory per name under ``robkinet/pretrained/``
(``model.ckpt``, ``config.json``, ``metrics.json``). Lookups only; loading one is
:func:`robkinet.pretrained.pretrained` (and ``TrainConfig.init`` starts a run from one)."""

from __future__ import annotations

from pathlib import Path

from .errors import UnknownNameError

__all__ = ["PRETRAINED_NAMES", "pretrained_dir"]

_HERE = Path(__file__).resolve().parent / "pretrained"
PRETRAINED_NAMES = tuple(sorted(p.name for p in _HERE.iterdir() if (p / "model.ckpt").exists()))


def pretrained_dir(name: str) -> Path:
    """The directory holding the shipped run for scenario ``name``."""
    if name not in PRETRAINED_NAMES:
        raise UnknownNameError("pretrained sampler", name, PRETRAINED_NAMES)
    return _HERE / name
