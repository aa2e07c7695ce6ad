"""Behaviour preserved: every shipped sampler gives the stored answers on fixed targets.

``data/answers.json`` (``python tests/test_digests.py --write``) holds every shipped sampler's
answers and ok flags on 48 fixed float32 targets — ``sample(T)``, ``sample(T, refine=True)``
and the best-first alternatives — by the reference (torch) path; a change that moves an answer
by more than :data:`ATOL` or flips an ok flag fails here and must be justified in the commit
that rewrites the file. Not their bits: the network's float32 GEMMs round differently on
different CPUs (MKL's kernels differ by processor), so bit digests written on one machine failed
on another for all eleven samplers with every ok flag the same. Measured: the body's GEMMs
done by numpy's OpenBLAS instead of torch's MKL moved the stored answers by at most 3.4e-5
(panda's alternatives; ≤ 2.3e-6 for every sampler's ``sample`` and ``refine``), every ok flag
the same; a change of behaviour (another head chosen, another solution, other weights) moves
them by far more than :data:`ATOL`.

History (of the bit digests this file replaced): written before the contracts refactor, which
left them unchanged; rewritten when the check moved to float64 (ammr-dc ranks its two passing
heads by float64 errors: 28 of the 48 answers are the other passing head) and answers were
clamped into the limits rounded inward (panda: 4 answers moved by <= 2.4e-7 rad, and their
refinements converged elsewhere); every ok flag stayed the same. planar2's entry was rewritten
when the shipped planar2 became an 8-head network trained for coverage (``--heads 8
--wta-share 0.7``): new weights, so new answers; its ``sample`` and ``refine`` ok flags are
unchanged (all 48 pass). panda-shelf's ``refine`` entry was rewritten when ``sample(refine=True)``
on a collision scenario began to rank heads by the check without collisions and to try the other
heads and the restarts before the collision-aware refinement: its ok flags are unchanged, the
answers of targets whose best head collides moved to another head's or a restart's. Its whole
entry was rewritten when the shipped panda-shelf became the earlier one fine-tuned with the
collision cost taken after a Newton step (``collision_at`` ``step``): new weights, so new answers.
The ``refine`` entries of baxter, kinova and panda-shelf were rewritten when the refinement began
to shorten steps longer than ``max_step`` (1.0) and stopped shrinking λ at 1e-9 instead of 1e-12:
some refinements now take another path to another solution (baxter's target 16 by 3.4 rad on its
last joint, kinova's by <= 0.005, panda-shelf's by <= 0.44); every ok flag stayed the same.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import robkinet as rk
from robkinet.methods import lean
from robkinet.pretrained import PRETRAINED_NAMES

ANSWERS = Path(__file__).parent / "data" / "answers.json"
N_TARGETS = 48
TARGET_SEED = 4242
#: how far (rad or m) an answer may move from the stored one (another GEMM's rounding: <= 3.4e-5)
ATOL = 1e-4
#: decimals the stored answers keep (well below ATOL)
DECIMALS = 8


def _stored_form(configs: torch.Tensor, ok: torch.Tensor) -> dict[str, list]:
    return {"configs": np.round(configs.double().numpy(), DECIMALS).tolist(), "ok": ok.tolist()}


def answers(name: str) -> dict[str, dict[str, list]]:
    """The shipped sampler ``name``'s answers (float32 targets, 1 thread) by the reference
    (torch) path; the fast route is pinned to it by tests/test_lean.py."""
    torch.set_num_threads(1)
    s = rk.pretrained(name)
    T = s.scenario.sample_targets(N_TARGETS, seed=TARGET_SEED, dtype=torch.float32)
    with lean.disabled():
        out = {"sample": _stored_form(*s.sample(T)),
               "refine": _stored_form(*s.sample(T, refine=True))}
        if s.heads > 1:
            out["alternatives"] = _stored_form(*s.sample_many(T, s.heads))
    return out


@pytest.mark.parametrize("name", PRETRAINED_NAMES)
def test_shipped_answers_are_the_stored_ones(name):
    stored = json.loads(ANSWERS.read_text())
    assert name in stored, f"no stored answers for {name}: run python {__file__} --write {name}"
    threads = torch.get_num_threads()
    try:
        got = answers(name)
    finally:
        torch.set_num_threads(threads)
    assert got.keys() == stored[name].keys()
    for part, want in stored[name].items():
        assert got[part]["ok"] == want["ok"], f"{name} {part}: ok flags differ"
        q, q_want = np.array(got[part]["configs"]), np.array(want["configs"])
        assert q.shape == q_want.shape, f"{name} {part}: shape {q.shape} != {q_want.shape}"
        dev = np.abs(q - q_want)
        where = tuple(int(i) for i in np.unravel_index(int(dev.argmax()), dev.shape))
        assert dev.max() <= ATOL, (f"{name} {part}: answer {where} moved by {dev.max():.3g} "
                                   f"(> {ATOL:g})")


if __name__ == "__main__" and "--write" in sys.argv:
    # ``--write``: every entry; ``--write NAME ...``: only those, the others kept as stored
    names = sys.argv[sys.argv.index("--write") + 1:] or list(PRETRAINED_NAMES)
    stored = json.loads(ANSWERS.read_text()) if ANSWERS.exists() else {}
    fresh = {n: answers(n) if n in names else stored[n] for n in PRETRAINED_NAMES}
    ANSWERS.write_text(json.dumps(fresh, separators=(",", ":")) + "\n")
    print(f"wrote {ANSWERS} ({ANSWERS.stat().st_size} bytes): {', '.join(names)}")
