import math

import pytest
import torch

import robkinet as rk
from robkinet.methods import lean
from robkinet.scenarios import Planar2

TINY = rk.TrainConfig(epochs=3, n_train=2048, n_eval=256, batch_size=128, hidden=(32, 32))


class WidePlanar2(Planar2):
    position_tolerance = 0.02  # 2 cm, so RS hits often enough to count


def test_rs_hit_rate_matches_the_analytic_expectation():
    # target at θ = (0.3, π/2): two solutions (θ2 = ±π/2), |det J| = l1·l2·|sin θ2| = 0.075,
    # so P(hit) ≈ 2 · π r² / (|det J| · area of the joint box)
    scn = WidePlanar2()
    q = torch.tensor([[0.3, math.pi / 2]], dtype=torch.float64)
    n = 400_000
    T = scn.robot.forward(q).expand(n, 4, 4).to(torch.get_default_dtype())
    rs = rk.make_sampler("rs").setup(scn, TINY)
    hits = float(scn.check(rs.propose(T), T).ok.float().mean())
    box = (2 * math.pi) * (5 * math.pi / 3)
    expected = 2 * math.pi * 0.02**2 / (0.075 * box)
    assert abs(hits - expected) / expected < 0.15, (hits, expected)


def test_rs_retries_raise_accuracy_and_keep_passing_answers():
    scn = WidePlanar2()
    T = scn.sample_targets(300, seed=1)
    rs = rk.make_sampler("rs").setup(scn, TINY)
    _, ok1 = rs.sample(T, attempts=1)
    configs, ok300 = rs.sample(T, attempts=300)
    assert float(ok300.float().mean()) > float(ok1.float().mean()) + 0.1
    assert torch.equal(scn.check(configs, T).ok, ok300)  # every reported success is real


def test_ann_loss_falls_and_labels_are_the_generating_configs():
    scn = rk.scenario("planar2")
    ann = rk.make_sampler("ann").setup(scn, TINY)
    data = ann.training_data(seed=3)
    assert torch.allclose(scn.robot.forward(data["configs"].double()),
                          data["targets"].double(), atol=1e-6)
    h = rk.fit(rk.make_sampler("ann"), scn, TINY, progress=False)
    assert h[-1]["loss"] < 0.7 * h[1]["loss"] and h[-1]["drp"] > 0.3


def test_robkinet_deterministic_sampler_does_not_retry():
    scn = rk.scenario("planar2")
    s = rk.make_sampler("robkinet").setup(scn, TINY)
    T = scn.sample_targets(16, seed=2)
    with lean.disabled():  # the same (torch) route for both: 16 targets fit the fast one
        a, _ = s.sample(T, attempts=1)
        b, _ = s.sample(T, attempts=300)
    assert torch.equal(a, b)


@pytest.mark.parametrize("name", ["rs", "ann", "robkinet"])
def test_every_method_answers_inside_the_limits(name):
    scn = rk.scenario("planar2")
    s = rk.make_sampler(name).setup(scn, TINY)
    configs, ok = s.sample(scn.sample_targets(64, seed=4))
    lo, hi = scn.limits_like(configs)
    assert configs.shape == (64, 2) and ok.shape == (64,) and ok.dtype == torch.bool
    assert bool(((configs >= lo) & (configs <= hi)).all())


def test_ddpg_learns_on_a_tiny_budget_and_counts_its_work():
    pytest.importorskip("stable_baselines3")
    scn = rk.scenario("planar2")
    cfg = TINY.replace(method="ddpg", epochs=4, hidden=(64, 64))
    s = rk.make_sampler("ddpg")
    h = rk.fit(s, scn, cfg, progress=False)
    assert h[-1]["drp"] > 0.2 and h[-1]["loss"] < h[1]["loss"]  # critic loss falls too
    assert s.model.replay_buffer.size() == 20_000 + 4 * 512
    assert h[-1]["steps"] == 4 * 16 and h[-1]["transitions"] == 4 * 512
    assert h[-1]["samples"] == 4 * 16 * 128 and len(h[-1]["grad_pca"]) == 3
    T = scn.sample_targets(8, seed=3)
    a, _ = s.sample(T)
    b, _ = s.sample(T)
    assert torch.equal(a, b)  # the actor answers without exploration noise
    q = s.q_values(T, a)
    assert q.shape == (8,) and torch.isfinite(q).all()


def test_non_finite_steps_are_skipped_not_applied():
    scn = rk.scenario("planar2")
    s = rk.make_sampler("robkinet").setup(scn, TINY)
    calls = {"n": 0}
    real = s.batch_loss

    def poisoned(configs, batch):
        calls["n"] += 1
        loss = real(configs, batch)
        return loss * float("nan") if calls["n"] % 2 else loss

    s.batch_loss = poisoned
    stats = s.train_epoch(s.training_data(0), torch.Generator().manual_seed(0))
    assert stats["skipped_steps"] == 8 and stats["steps"] == 8
    assert all(torch.isfinite(p).all() for p in s.net.parameters())


def test_two_heads_learn_both_elbows_and_sample_returns_them_best_first():
    scn = rk.scenario("planar2")
    cfg = TINY.replace(heads=2, epochs=4)
    s = rk.make_sampler("robkinet")
    h = rk.fit(s, scn, cfg, progress=False)
    assert h[-1]["loss"] < 0.5 * h[1]["loss"]
    T = scn.sample_targets(400, seed=5)
    both, ok = s.sample_many(T, 2)
    assert both.shape == (400, 2, 2) and ok.shape == (400, 2)
    # best first: a passing answer never follows a failing one, and n=1's answer is the first
    assert not (ok[:, 1] & ~ok[:, 0]).any()
    single, ok1 = s.sample(T)
    assert torch.equal(single, both[:, 0]) and torch.equal(ok1, ok[:, 0])
    assert torch.equal(scn.check(both[:, 1], T).ok, ok[:, 1])
    # the heads start on opposite elbows and stay there: opposite signs of θ2
    opposite = (both[:, 0, 1] * both[:, 1, 1] < 0).float().mean()
    assert opposite > 0.9, float(opposite)


def test_alternatives_beyond_what_a_sampler_has_are_a_clear_error():
    scn = rk.scenario("planar2")
    T = scn.sample_targets(8, seed=2)
    with pytest.raises(rk.InvalidInputError, match="head"):
        rk.make_sampler("robkinet").setup(scn, TINY.replace(heads=2)).sample_many(T, 3)
    four = rk.make_sampler("robkinet").setup(scn, TINY.replace(heads=4))
    all4, ok4 = four.sample_many(T, 4)
    best2, ok2 = four.sample_many(T, 2)
    assert best2.shape == (8, 2, 2) and ok2.shape == (8, 2)  # the n best of the 4 heads
    assert torch.equal(best2, all4[:, :2]) and torch.equal(ok2, ok4[:, :2])
    ref, ref_ok = four.sample_many(T, 3, refine=True)
    assert ref.shape == (8, 3, 2) and torch.equal(scn.check(ref[:, 2], T).ok, ref_ok[:, 2])
    rs = rk.make_sampler("rs").setup(scn, TINY)
    configs, ok = rs.sample_many(T, 5)
    assert configs.shape == (8, 5, 2) and ok.shape == (8, 5)
    assert (configs[:, 0] != configs[:, 1]).any()  # independent proposals
    with pytest.raises(rk.InvalidInputError, match="k: expected"):
        rs.sample_many(T, 0)


def test_the_old_spelling_sample_n_warns_and_answers_as_sample_many():
    scn = rk.scenario("planar2")
    T = scn.sample_targets(8, seed=2)
    four = rk.make_sampler("robkinet").setup(scn, TINY.replace(heads=4))
    with pytest.warns(DeprecationWarning, match="sample_many"):
        old, old_ok = four.sample(T, n=3)
    new, new_ok = four.sample_many(T, 3)
    assert torch.equal(old, new) and torch.equal(old_ok, new_ok)
    rs = rk.make_sampler("rs").setup(scn, TINY)
    with pytest.warns(DeprecationWarning), pytest.raises(rk.InvalidInputError, match="attempts"):
        rs.sample(T, n=2, attempts=3)
    with pytest.raises(rk.InvalidInputError, match="heads"):
        rk.make_sampler("ddpg").setup(scn, TINY.replace(heads=2))


@pytest.mark.parametrize("share", [0.0, 0.3, 1.0])
def test_multi_head_loss_is_winner_takes_all_with_a_share_for_every_head(share):
    scn = rk.scenario("planar2")
    s = rk.make_sampler("robkinet").setup(scn, TINY.replace(heads=2, wta_share=share, loss="distance"))
    T = scn.sample_targets(64, seed=4).double()
    exact = scn.solutions(T)[:, 0]
    off = exact + torch.tensor([0.2, 0.0], dtype=torch.float64)
    configs = torch.stack([off, exact], dim=1)  # head 1 exact, head 0 off
    e_off = scn.loss(off, T)
    got = s.batch_loss(configs, {"targets": T})
    assert float(got) == pytest.approx(float((share * e_off / 2).mean()), abs=1e-9)
    with pytest.raises(rk.InvalidInputError, match="wta_share"):
        TINY.replace(wta_share=1.5)


def test_refine_falls_back_to_the_other_heads_where_the_best_ranked_one_stays_stuck(monkeypatch):
    import robkinet.refine as refinement

    scn = rk.scenario("planar2")
    s = rk.make_sampler("robkinet").setup(scn, TINY.replace(heads=3))
    T = scn.sample_targets(64, seed=7)
    exact = scn.solutions(T)[:, 0]
    # head 0 ranks first (closest) but is made unrefinable below; head 1 is refinable
    stuck, good, far = exact + torch.tensor([0.01, 0.0]), exact + torch.tensor([0.2, 0.0]), exact + 1.0
    heads = {64: torch.stack([stuck, good, far], dim=1)}
    monkeypatch.setattr(s, "propose_many", lambda targets, n: heads[len(targets)])
    real, calls = refinement.refine_answers, []

    def refine_all_but_stuck(scenario, configs, targets, ok, **kw):
        calls.append(len(configs))
        q, passed = real(scenario, configs, targets, ok, **kw)
        is_stuck = (configs - stuck[: len(configs)]).abs().amax(-1) < 1e-6 if len(configs) == 64 \
            else torch.zeros(len(configs), dtype=torch.bool)
        return torch.where(is_stuck[:, None], configs, q), passed & ~is_stuck

    monkeypatch.setattr(refinement, "refine_answers", refine_all_but_stuck)
    configs, ok = s.sample(T, refine=True)
    assert bool(ok.all()) and torch.equal(scn.check(configs, T).ok, ok)
    # head 0 for all 64, then head 1 for the 64 still failing; head 2 never needed
    assert calls == [64, 64]
    assert torch.allclose(configs, exact, atol=1e-4)
