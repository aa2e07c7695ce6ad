"""The compiled route of ``sample()`` for a scenario with an exact collision checker
(:mod:`robkinet.methods.collision_route`) gives the ordinary torch path's answers."""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("pinocchio")
pytest.importorskip("numba")

import robkinet as rk  # noqa: E402
from robkinet.methods import collision_route, lean  # noqa: E402
from robkinet.scenarios import HELD_OUT_SEED  # noqa: E402


@pytest.fixture(scope="module")
def shelf():
    return rk.pretrained("panda-shelf")


@pytest.fixture(scope="module")
def targets(shelf):
    return shelf.scenario.sample_targets(160, seed=HELD_OUT_SEED + 11, dtype=torch.float64)


def test_batched_collision_test_agrees_with_the_per_row_check(shelf):
    """``collision_free`` (broad phase + narrow phase in one C++ call) says what
    ``pin.computeCollisions`` row by row says, on random configurations (a quarter collide)."""
    scn = shelf.scenario
    g = torch.Generator().manual_seed(3)
    lo, hi = scn.lower.double(), scn.upper.double()
    q = lo + (hi - lo) * torch.rand(400, scn.out_dim, generator=g, dtype=torch.float64)
    fast = scn.collision.collision_free(q)
    # with distances, check() tests each row by pin.computeCollisions, not the batched call
    slow = scn.collision.check(q, distances=True).collision_free
    assert 0.1 < float(fast.double().mean()) < 0.95  # both kinds of rows are there
    assert torch.equal(fast, slow)
    assert torch.equal(fast, scn.collision.check(q, distances=False).collision_free)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_the_route_gives_the_ordinary_answers(shelf, targets, dtype):
    T = targets.to(dtype)
    before = lean.calls["lean"]
    fast_q, fast_ok = shelf.sample(T, refine=True)
    assert lean.calls["lean"] > before  # the route answered
    with lean.disabled():
        slow_q, slow_ok = shelf.sample(T, refine=True)
    assert fast_q.dtype == dtype and fast_ok.dtype == torch.bool
    assert torch.equal(fast_ok, slow_ok)
    both = fast_ok & slow_ok
    assert float((fast_q - slow_q)[both].abs().max()) <= 1e-5
    assert torch.equal(shelf.scenario.check(fast_q, T).ok, fast_ok)  # ok means collision-free too
    assert float(fast_ok.double().mean()) >= 0.99


def test_the_route_resumes_past_colliding_candidates(shelf, targets):
    """Some best heads' refinements reach the pose but collide: the route moves on to later
    candidates for them (other heads, restarts), and every answer it calls ok is free."""
    plan = shelf._plan()
    route = collision_route.route(plan)
    with torch.no_grad():
        cand = shelf.propose_many(targets, shelf.heads)
    C = np.ascontiguousarray(cand.numpy())
    T = np.ascontiguousarray(targets.numpy())
    span = np.tile(np.array([[0, 1]], dtype=np.int64), (len(C), 1))
    Q, reach, _ = plan.answer(C, T, np.float64, True, span)
    colliding = reach & ~route.free(Q, T)
    assert colliding.sum() >= 5  # the best head alone would lose these
    Q2, ok2 = route.answer(C, T, np.float64, True)
    assert ok2[colliding].mean() >= 0.9
    assert route.free(Q2[ok2], T[ok2]).all()


def test_one_target_matches_the_batch(shelf, targets):
    batch_q, batch_ok = shelf.sample(targets[:12], refine=True)
    for i in range(12):
        q, ok = shelf.sample(targets[i:i + 1], refine=True)
        assert bool(ok[0]) == bool(batch_ok[i])
        assert float((q[0] - batch_q[i]).abs().max()) <= 1e-5  # numpy vs torch MLP sums


def test_without_refinement_ok_includes_the_collision_check(shelf, targets):
    q, ok = shelf.sample(targets, refine=False)
    with lean.disabled():
        q2, ok2 = shelf.sample(targets, refine=False)
    assert torch.equal(ok, ok2)
    assert torch.equal(shelf.scenario.check(q, targets).ok, ok)


def test_the_collision_aware_stage_is_one_call_keeping_each_targets_first_passing_head(
        shelf, monkeypatch):
    """Held-out targets that every head and restart answers colliding: the route refines every
    head that reached the pose, of every such target, in one collision-aware call, and each
    target keeps its best-ranked head that passes — what refining its heads one at a time,
    best first, gives. (The self-motion walks answer every one of these 1,000 targets before
    this stage: they are turned off here, so that some targets reach it.)"""
    from robkinet import refine as refinement

    monkeypatch.setattr(collision_route.route(shelf._plan()), "walk", False)

    T = shelf.scenario.sample_targets(1000, seed=HELD_OUT_SEED, dtype=torch.float64)
    seen, sizes = [], []
    first, clear = refinement.refine_clear_first, refinement.refine_clear

    def spy_first(*args):
        seen.append((args, first(*args)))
        return seen[-1][1]

    def spy_clear(scenario, configs, targets, **options):
        sizes.append(len(configs))
        return clear(scenario, configs, targets, **options)

    monkeypatch.setattr(refinement, "refine_clear_first", spy_first)
    monkeypatch.setattr(refinement, "refine_clear", spy_clear)
    _, ok = shelf.sample(T, refine=True)
    assert len(seen) == 1 and len(sizes) == 1  # one call for every target that gets there
    (_, starts, targets, retry), (rows, got) = seen[0]
    assert len(targets) >= 3 and sizes[0] == int(retry.sum()) > len(targets)
    expected = {}  # target -> (head, answer): its first head that passes alone
    for i, j in retry.nonzero().tolist():
        if i not in expected:
            q, passed = clear(shelf.scenario, starts[i, j][None], targets[i][None])
            if bool(passed[0]):
                expected[i] = (j, q[0])
    assert rows.tolist() == sorted(expected) and len(expected) >= 2
    assert any(j > 0 for j, _ in expected.values())  # a later head's answer was kept
    for i, q in zip(rows.tolist(), got, strict=True):
        assert float((q - expected[i][1]).abs().max()) <= 1e-9
    assert bool(ok.all())
