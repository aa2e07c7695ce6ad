"""Behaviour preserved: every shipped sampler gives bit-identical answers on fixed targets.

The digests in ``data/answer_digests.json`` (``python tests/test_digests.py --write``) pin every
shipped sampler's answers and ok flags; a change that alters any of them by one bit — in
``sample(T)``, ``sample(T, refine=True)`` or the best-first alternatives — fails here and must
be justified in the commit that rewrites the file. History: written before the contracts
refactor, which left them unchanged; rewritten when the check moved to float64 (ammr-dc ranks
its two passing heads by float64 errors: 28 of the 48 answers are the other passing head) and
answers were clamped into the limits rounded inward (panda: 4 answers moved by <= 2.4e-7 rad,
and their refinements converged elsewhere); every ok flag stayed the same. planar2's entry was
rewritten when the shipped planar2 became an 8-head network trained for coverage (``--heads 8
--wta-share 0.7``): new weights, so new answers, and an ``alternatives`` digest; its ``sample``
and ``refine`` ok flags are unchanged (all 48 pass), and every other sampler's entry is the same.
panda-shelf's ``refine`` entry was rewritten (``--write panda-shelf``) when ``sample(refine=True)``
on a collision scenario began to rank heads by the check without collisions and to try the other
heads and the restarts before the collision-aware refinement (the order the compiled collision
route answers in): its ok flags are unchanged, the answers of targets whose best head collides
moved to another head's or a restart's.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import pytest
import torch

import robkinet as rk
from robkinet.methods import lean
from robkinet.pretrained import PRETRAINED_NAMES

DIGESTS = Path(__file__).parent / "data" / "answer_digests.json"
N_TARGETS = 48
TARGET_SEED = 4242


def _digest(configs: torch.Tensor, ok: torch.Tensor) -> dict[str, str]:
    """SHA-256 of the answers and, apart, of their ok flags (so a failure says which moved)."""
    out = {}
    for key, t in (("configs", configs), ("ok", ok)):
        h = hashlib.sha256(str(t.dtype).encode())
        h.update(t.detach().contiguous().cpu().numpy().tobytes())
        out[key] = h.hexdigest()
    return out


def answers(name: str) -> dict[str, dict[str, str]]:
    """Digests of the shipped sampler ``name``'s answers (float32 targets, 1 thread) by the
    reference (torch) path; the fast route is pinned to it by tests/test_lean.py."""
    torch.set_num_threads(1)
    s = rk.pretrained(name)
    T = s.scenario.sample_targets(N_TARGETS, seed=TARGET_SEED, dtype=torch.float32)
    with lean.disabled():
        out = {"sample": _digest(*s.sample(T)), "refine": _digest(*s.sample(T, refine=True))}
        if s.heads > 1:
            out["alternatives"] = _digest(*s.sample_many(T, s.heads))
    return out


@pytest.mark.parametrize("name", PRETRAINED_NAMES)
def test_shipped_answers_are_bit_identical(name):
    stored = json.loads(DIGESTS.read_text())
    assert name in stored, f"no stored digests for {name}: run python {__file__} --write"
    threads = torch.get_num_threads()
    try:
        assert answers(name) == stored[name]
    finally:
        torch.set_num_threads(threads)


if __name__ == "__main__" and "--write" in sys.argv:
    # ``--write``: every entry; ``--write NAME ...``: only those, the others kept as stored
    names = sys.argv[sys.argv.index("--write") + 1:] or list(PRETRAINED_NAMES)
    stored = json.loads(DIGESTS.read_text()) if DIGESTS.exists() else {}
    fresh = {n: answers(n) if n in names else stored[n] for n in PRETRAINED_NAMES}
    DIGESTS.write_text(json.dumps(fresh, indent=1) + "\n")
    print(DIGESTS.read_text())
