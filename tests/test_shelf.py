"""The panda-shelf scenario: its shelf, its targets and its collision-aware check."""

import math

import pytest
import torch

pytest.importorskip("pinocchio")
pytest.importorskip("pytorch_kinematics")

import robkinet as rk  # noqa: E402
from robkinet.scenarios import shelf  # noqa: E402


@pytest.fixture(scope="module")
def scn():
    return rk.scenario("panda-shelf")


def test_the_shelf_is_3_by_2_boxes_thick_enough_and_away_from_the_base():
    scene = shelf.shelf_scene()
    assert all(o.type == "box" for o in scene)
    assert len(scene) == (shelf.ROWS + 1) + (shelf.COLUMNS + 1) + 1  # boards + back wall
    assert min(min(o.size) for o in scene) >= 0.01
    near = min(o.matrix()[0, 3] - o.size[0] / 2 for o in scene)
    assert near >= 0.3 - 1e-12


def test_targets_are_inside_cells_pointing_in_and_their_labels_pass(scn):
    T, q = scn.sample_labelled(300, seed=5, dtype=torch.float64)
    assert bool(shelf.in_a_cell(T[:, :3, 3]).all())
    assert bool((T[:, 0, 2] >= math.cos(shelf.APPROACH_CONE) - 1e-12).all())  # hand z towards +x
    res = scn.check(q, T)
    assert bool(res.ok.all()) and bool(res.collision_free.all())
    # the same draw is the same targets
    assert torch.equal(T, scn.sample_targets(300, seed=5, dtype=torch.float64))


def test_a_configuration_through_a_board_fails_with_the_board_named(scn):
    T, q = scn.sample_labelled(50, seed=6, dtype=torch.float64)
    # push each arm out towards the back wall until it collides: the check names an obstacle
    moved = q.clone()
    moved[:, 1] += 0.6  # shoulder forward and down
    res = scn.check(moved, scn.robot.forward(moved))
    hit = ~res.collision_free
    assert bool(hit.any())
    assert all("obstacle" in r or "panda_" in r for r in [res.reasons()[i] for i in hit.nonzero().flatten()])
    assert not bool(res.ok[hit].any())


def test_the_training_loss_adds_the_sphere_cost_by_its_weight(scn):
    T, q = scn.sample_labelled(20, seed=7, dtype=torch.float64)
    through = q.clone()
    through[:, 1] += 0.6  # into the shelf: a positive sphere cost
    cost = scn.collision_cost_unchecked(through)
    assert cost.shape == (20,) and bool((cost > 0).any())
    cfg = rk.TrainConfig(scenario="panda-shelf", hidden=(8,), n_train=64, n_eval=8)
    with_term = rk.make_sampler("robkinet").setup(scn, cfg)
    without = rk.make_sampler("robkinet").setup(scn, cfg.replace(collision_weight=0.0))
    batch = {"targets": T}
    gap = with_term.pair_errors(through, batch) - without.pair_errors(through, batch)
    assert torch.allclose(gap, cost)
    assert rk.scenario("planar2").collision_cost_unchecked(torch.zeros(3, 2)) is None


def test_the_newton_step_closes_most_of_a_small_pose_error(scn):
    T, q = scn.sample_labelled(40, seed=8, dtype=torch.float64)
    off = (q + 0.01 * torch.randn(q.shape, generator=torch.Generator().manual_seed(0),
                                  dtype=torch.float64)).clamp(scn.lower, scn.upper)
    before = scn.check(off, T).position_error
    after = scn.check(scn.pose_step_unchecked(off, T), T)
    assert bool((after.position_error < 0.1 * before).all())
    assert bool(after.in_limits.all())


def test_collision_at_step_takes_the_cost_where_the_step_takes_the_answer(scn):
    T, q = scn.sample_labelled(20, seed=9, dtype=torch.float64)
    through = q.clone()
    through[:, 1] += 0.6
    at_answer = scn.collision_cost_unchecked(through)
    at_step = scn.collision_cost_unchecked(scn.pose_step_unchecked(through, T))
    assert not torch.allclose(at_answer, at_step)
    cfg = rk.TrainConfig(scenario="panda-shelf", hidden=(8,), n_train=64, n_eval=8)
    batch = {"targets": T}
    base = rk.make_sampler("robkinet").setup(scn, cfg.replace(collision_weight=0.0))
    for at, want in (("answer", at_answer), ("step", at_step), ("both", at_answer + at_step)):
        s = rk.make_sampler("robkinet").setup(scn, cfg.replace(collision_weight=2.0, collision_at=at))
        gap = s.pair_errors(through, batch) - base.pair_errors(through, batch)
        assert torch.allclose(gap, 2.0 * want)
    with pytest.raises(rk.InvalidInputError, match="collision_at 'step': scenario ammr-wbc has no"):
        rk.make_sampler("robkinet").setup(rk.scenario("ammr-wbc"),
                                          rk.TrainConfig(scenario="ammr-wbc", collision_at="step"))


def test_the_cost_after_the_step_has_the_finite_difference_gradient(scn):
    T, q = scn.sample_labelled(6, seed=10, dtype=torch.float64)
    through = q.clone()
    through[:, 1] += 0.3
    through = through.clamp(scn.lower + 0.05, scn.upper - 0.05)  # off the clamps' kinks
    cost = scn.collision_cost_unchecked(scn.pose_step_unchecked(through, T))
    keep = cost > 1e-3  # inside the hinge, away from its kink at the margin
    assert int(keep.sum()) >= 2
    x, Tk = through[keep].clone().requires_grad_(True), T[keep]
    assert torch.autograd.gradcheck(
        lambda v: scn.collision_cost_unchecked(scn.pose_step_unchecked(v, Tk)), (x,),
        eps=1e-7, atol=1e-6, rtol=1e-4)


def test_training_with_the_cost_after_the_step_lowers_the_loss(scn):
    cfg = rk.TrainConfig(scenario="panda-shelf", hidden=(32,), heads=2, n_train=256, n_eval=32,
                         batch_size=64, epochs=3, lr=3e-3, grad_pca=0, collision_at="step")
    h = rk.fit(rk.make_sampler("robkinet"), scn, cfg, progress=False)
    assert h[3]["loss"] < 0.8 * h[1]["loss"]
