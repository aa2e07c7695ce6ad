"""Collision-aware refinement: the clearance residual (exact distances, analytic gradient) and
the LM that keeps it, on panda-shelf."""

import pytest
import torch

pytest.importorskip("pinocchio")
pytest.importorskip("pytorch_kinematics")

import robkinet as rk  # noqa: E402
from robkinet.errors import InvalidInputError  # noqa: E402
from robkinet.refine import CLEARANCE, clearance_residual, refine, refine_answers  # noqa: E402

#: a held-out panda-shelf target (FK of this collision-free label) and the shipped sampler's raw
#: answer to it (rounded to 1e-4 rad): plain LM from it reaches the pose with panda_link5 ~4 cm
#: inside a board
LABEL = [1.88479028656031, -0.6871362853504206, -2.1188764487655827, -2.6535874850552226,
         -0.5638957835496416, 3.6870475598834314, -2.6517312221743263]
START = [-1.6385, -0.354, 1.5534, -2.5884, 2.8973, 2.1735, 1.2322]
#: the arm folded back so that the hand is driven into link 2 (as in tests/test_collision.py)
FOLDED = [2.471, 0.748, 1.424, -2.926, 0.024, 0.678, -0.307]


@pytest.fixture(scope="module")
def scn():
    return rk.scenario("panda-shelf")


def _near_obstacles_and_itself(scn, n=30, seed=3):
    """Labels pushed by 0.3 rad noise (most rows have board pairs within a few cm, some
    colliding), then as many folded arms pushed by 0.1 rad (the hand in or near link 2)."""
    _, q = scn.sample_labelled(n, seed=seed, dtype=torch.float64)
    g = torch.Generator().manual_seed(seed)
    pushed = q + 0.3 * torch.randn(q.shape, generator=g, dtype=torch.float64)
    folded = torch.tensor(FOLDED, dtype=torch.float64) + 0.1 * torch.randn(
        n, 7, generator=g, dtype=torch.float64)
    return torch.cat([pushed, folded])


@pytest.mark.parametrize("margin", [0.0, CLEARANCE, 0.02])
def test_clearance_is_the_hinge_sum_over_every_checked_pair(scn, margin):
    q = _near_obstacles_and_itself(scn)
    c, g = scn.collision.clearance(q, margin)
    d = scn.collision.check(q, all_pairs=True).distances  # every pair, no broad phase
    assert c.dtype == torch.float64 and c.shape == (len(q),) and g.shape == (len(q), 7)
    assert torch.allclose(c, (margin - d).clamp(min=0).sum(1), rtol=0, atol=1e-12)
    assert bool((c > 0).any()) and bool((c == 0).any())
    assert bool((g[c == 0] == 0).all())
    c_only, none = scn.collision.clearance(q, margin, gradient=False)
    assert none is None and torch.allclose(c_only, c, rtol=0, atol=1e-12)


def test_clearance_gradient_matches_finite_differences_in_float64(scn):
    q = _near_obstacles_and_itself(scn)
    margin = 0.02
    d = scn.collision.check(q, all_pairs=True).distances
    k = scn.collision.n_self_pairs
    # both kinds of pair are active somewhere: robot-obstacle and self
    assert bool((d[:, k:] < margin).any()) and bool((d[:, :k] < margin).any())
    c, g = clearance_residual(scn, q, margin)
    h = 1e-6
    eye = torch.eye(7, dtype=torch.float64)
    fd = torch.stack([(clearance_residual(scn, q + h * e, margin, gradient=False)[0]
                       - clearance_residual(scn, q - h * e, margin, gradient=False)[0]) / (2 * h)
                      for e in eye], dim=-1)
    assert float(g.abs().max()) > 0.1  # not trivially zero
    assert float((g - fd).abs().max()) < 1e-6


def test_a_rows_clearance_does_not_depend_on_what_came_before(scn):
    """Every distance query starts from coal's default guess, not from the pair's previous
    query (Pinocchio's cached guess): a row's cost and gradient are the same bits alone, in a
    batch, and in a batch in another order, so the collision-aware LM's answer to a pair does
    not depend on the rest of its batch."""
    q = _near_obstacles_and_itself(scn)
    c, g = scn.collision.clearance(q, CLEARANCE)
    assert bool((c > 0).sum() >= 10)
    back = torch.arange(len(q) - 1, -1, -1)
    c_back, g_back = scn.collision.clearance(q[back], CLEARANCE)
    assert torch.equal(c_back, c[back]) and torch.equal(g_back, g[back])
    for i in range(len(q)):
        c_i, g_i = scn.collision.clearance(q[i : i + 1], CLEARANCE)
        assert torch.equal(c_i[0], c[i]) and torch.equal(g_i[0], g[i])


def test_clearance_rejects_a_bad_margin(scn):
    q = torch.zeros(1, 7, dtype=torch.float64)
    for bad in (float("nan"), float("inf"), "1", True):
        with pytest.raises(InvalidInputError, match="margin"):
            scn.collision.clearance(q, bad)


def test_the_collision_aware_lm_frees_a_target_where_plain_lm_ends_colliding(scn):
    T = scn.robot.forward(torch.tensor([LABEL], dtype=torch.float64))
    start = torch.tensor([START], dtype=torch.float64)
    plain = scn.check(refine(scn, start, T), T)
    assert float(plain.position_error[0]) < 1e-6 and bool(plain.in_limits[0])
    assert not bool(plain.collision_free[0]) and float(plain.collision_depth[0]) > 0.02
    q = refine(scn, start, T, iterations=20, clearance=CLEARANCE)
    res = scn.check(q, T)
    assert bool(res.ok[0]) and float(res.position_error[0]) < 1e-6
    # the margin is kept, by the exact distances
    assert float(scn.collision.check(q).min_distance[0]) >= CLEARANCE - 1e-9
    # what sample(refine=True) runs does the same as its second refinement
    answer, ok = refine_answers(scn, start, T, torch.zeros(1, dtype=torch.bool))
    assert bool(ok[0]) and bool(scn.check(answer, T).ok[0])


def test_clearance_needs_a_collision_checker():
    planar = rk.scenario("planar2")
    T = planar.robot.forward(torch.zeros(1, 2, dtype=torch.float64))
    with pytest.raises(InvalidInputError, match="collision"):
        refine(planar, torch.zeros(1, 2, dtype=torch.float64), T, clearance=CLEARANCE)


@pytest.mark.parametrize("bad", [float("nan"), "0.001", True])
def test_refine_rejects_a_bad_clearance(scn, bad):
    T = scn.robot.forward(torch.tensor([LABEL], dtype=torch.float64))
    with pytest.raises(InvalidInputError, match="clearance"):
        refine(scn, torch.tensor([START], dtype=torch.float64), T, clearance=bad)


def test_targets_every_restart_misses_get_more_rounds_of_restarts(monkeypatch):
    """Held-out targets 178 and 326 (of 1,000), asked one at a time: every head and the first 16 restarts
    end colliding; the next round of restarts answers them (the collision-aware refinement,
    which comes after the restarts, and the self-motion walks, which answer both before the
    restarts, are switched off here to show it)."""
    from robkinet import refine as refinement
    from robkinet.methods import base
    from robkinet.scenarios import HELD_OUT_SEED

    monkeypatch.setattr(refinement, "collision_aware", lambda scenario: False)
    monkeypatch.setattr(refinement, "walks_self_motion", lambda scenario: False)
    sampler = rk.pretrained("panda-shelf")  # a new sampler: its fast route reads the switch
    T = sampler.scenario.sample_targets(1000, seed=HELD_OUT_SEED, dtype=torch.float64)[[178, 326]]
    answers = [sampler.sample(T[i : i + 1], refine=True) for i in range(2)]
    assert all(bool(ok[0]) and bool(sampler.scenario.check(q, T[i : i + 1]).ok[0])
               for i, (q, ok) in enumerate(answers))
    monkeypatch.setattr(base, "RESTART_ROUNDS", 1)
    assert not any(bool(sampler.sample(T[i : i + 1], refine=True)[1][0]) for i in range(2))
