"""The compiled route of ``sample()`` for a scenario with an exact collision checker
(:mod:`robkinet.methods.collision_route`) gives the ordinary torch path's answers; its
self-motion walk (:mod:`robkinet.collision.selfmotion`) stays on the pose, its compiled kernel
is the torch reference to rounding (sphere distances to every obstacle kind too), it gets
colliding answers out of the shelf, and both paths use it alike."""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("pinocchio")
pytest.importorskip("numba")
pytest.importorskip("pytorch_kinematics")

import robkinet as rk  # noqa: E402
from robkinet import refine as refinement  # noqa: E402
from robkinet.collision import CollisionChecker, Obstacle, Scene, SphereModel, selfmotion  # noqa: E402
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


def _proposals(shelf, targets):
    """``(C, T)``: every head's answer to ``targets`` and the targets, as the kernels take
    them (numpy)."""
    with torch.no_grad():
        cand = shelf.propose_many(targets, shelf.heads)
    return np.ascontiguousarray(cand.numpy()), np.ascontiguousarray(targets.numpy())


def _best_heads_colliding(shelf, targets):
    """``(plan, route, C, T, colliding)``: :func:`_proposals` and where the best head's
    refinement reaches the pose but collides."""
    plan = shelf._plan()
    route = collision_route.route(plan)
    C, T = _proposals(shelf, targets)
    span = np.tile(np.array([[0, 1]], dtype=np.int64), (len(C), 1))
    Q, reach, _ = plan.answer(C, T, np.float64, True, span)
    return plan, route, C, T, reach & ~route.free(Q, T)


def test_the_route_resumes_past_colliding_candidates(shelf, targets):
    """Some best heads' refinements reach the pose but collide: the route moves on to later
    candidates for them (other heads, restarts), and every answer it calls ok is free."""
    plan, route, C, T, colliding = _best_heads_colliding(shelf, targets)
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
    best first, gives. (The self-motion walks answer every one of these 3,000 targets before
    this stage, and the second and third rounds of restarts all but one: they are turned off
    here, so that some targets reach it.)"""
    from robkinet.methods import base

    monkeypatch.setattr(collision_route.route(shelf._plan()), "walk", False)
    monkeypatch.setattr(base, "RESTART_ROUNDS", 1)

    T = shelf.scenario.sample_targets(3000, seed=HELD_OUT_SEED, dtype=torch.float64)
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
    assert int((~ok).sum()) == len(targets) - len(rows)  # the only misses: the stage's own


# -- the self-motion walk ---------------------------------------------------------------------

@pytest.fixture(scope="module")
def colliding(shelf):
    """Held-out targets and a refinement of one of their heads that reaches the pose within the
    limits but collides: ``(q (m, 7) float64, T (m, 4, 4))``."""
    scn = shelf.scenario
    T = scn.sample_targets(300, seed=HELD_OUT_SEED + 5, dtype=torch.float64)
    with torch.no_grad():
        cand = shelf.propose_many(T, shelf.heads)
    m, k, d = cand.shape
    Tk = T.repeat_interleave(k, 0)
    q = refinement.refine(scn, cand.reshape(m * k, d), Tk)
    res = scn.check(q, Tk)
    hit = refinement.reached(scn, q, Tk) & ~res.collision_free
    assert int(hit.sum()) >= 40
    return q[hit][:60], Tk[hit][:60]


def test_the_walk_stays_on_the_pose_and_gets_out_of_collisions(shelf, colliding):
    """The walked points are near the pose (one Newton correction a step; a joint clamped on
    its limit can leave a point off it), and refining them
    (pose alone) answers a good share of the colliding starts exactly: a wrong null vector, a
    lost sign or a broken correction leaves the pose or finds nothing."""
    scn = shelf.scenario
    q0, T = colliding
    w = selfmotion.walk(scn.spheres, q0, T)
    res = scn.check(w, T)
    assert float(res.position_error.median()) < 0.005 and float(res.rotation_error.median()) < 0.01
    assert float((w - q0).abs().max(1).values.min()) > 0.05  # it moved: never the start itself
    lo, hi = scn.robot.joint_limits
    assert bool(((w >= lo) & (w <= hi)).all())
    ok = scn.check(refinement.refine(scn, w, T), T).ok
    assert float(ok.double().mean()) >= 0.2
    # a walked point that the spheres call free (score >= 0) is free by the exact check
    free = scn.spheres.min_distance(w) >= 0
    assert bool(res.collision_free[free].all())


def test_the_kernel_is_the_torch_walk(shelf, colliding):
    q0, T = colliding
    got = selfmotion.walk_compiled(shelf.scenario.spheres, q0.numpy(), T.numpy())
    assert float(np.abs(got - selfmotion.walk(shelf.scenario.spheres, q0, T).numpy()).max()) <= 1e-9
    assert selfmotion.walk_compiled(shelf.scenario.spheres, q0[:0].numpy(), T[:0].numpy()).shape == (0, 7)


def test_the_kernel_s_null_vector_is_the_signed_minors_one():
    """``_null`` (one LU and a solve) gives the signed-minors vector ``n_i = (-1)^i det J_{-i}``
    normalised, with its sign, also where ``J``'s first six columns are singular (its
    fallback), and ``J n = 0``."""
    from robkinet.collision import selfmotion_kernels as k

    rng = np.random.default_rng(0)
    M, n, piv = np.empty((6, 6)), np.empty(7), np.empty(6, dtype=np.int64)
    for trial in range(300):
        J = rng.normal(size=(6, 7)) * rng.uniform(0.01, 1.0, 7)
        if trial % 10 == 0:
            J[:, 3] = 2.0 * J[:, 2]  # the first six columns singular, J of full rank
        minors = np.array([(-1) ** i * np.linalg.det(np.delete(J, i, 1)) for i in range(7)])
        k._null(J, M, n, piv)
        assert np.abs(n - minors / np.linalg.norm(minors)).max() < 1e-9
        assert np.abs(J @ n).max() < 1e-9


def test_the_kernel_s_sphere_distances_are_the_model_s_for_every_obstacle_kind(shelf):
    """The kernel's smallest signed distance (self pairs and every obstacle: box, sphere,
    capsule, cylinder, its bounds skipping only pairs that cannot be the smallest) is the torch
    model's, at random configurations, colliding and free."""
    from robkinet.collision import selfmotion_kernels

    scn = shelf.scenario
    pose = torch.eye(4, dtype=torch.float64)
    pose[:3, :3] = torch.linalg.matrix_exp(torch.tensor([[0.0, -0.4, 0.2], [0.4, 0.0, -0.7],
                                                         [-0.2, 0.7, 0.0]], dtype=torch.float64))
    pose[:3, 3] = torch.tensor([0.35, 0.1, 0.45], dtype=torch.float64)
    scene = Scene([Obstacle.box([0.2, 0.1, 0.3], pose), Obstacle.sphere(0.1, pose),
                   Obstacle.capsule(0.05, 0.3, pose), Obstacle.cylinder(0.08, 0.2, pose)])
    model = SphereModel(scn.robot, CollisionChecker.for_robot(scn.robot, scene),
                        spheres=scn.spheres.spheres)
    lo, hi = scn.robot.joint_limits
    g = torch.Generator().manual_seed(2)
    q = lo + (hi - lo) * torch.rand(300, 7, generator=g, dtype=torch.float64)
    for m in (model, scn.spheres):
        a = selfmotion.kernel_arrays(m)
        out = np.empty(len(q))
        selfmotion_kernels.min_distance(q.numpy(), a[0], a[1], a[2], *a[6:], out)
        want = m.min_distance(q).numpy()
        assert np.abs(out - want).max() <= 1e-12
        assert 0.1 < (want < 0).mean() < 0.9  # both colliding and free rows


def test_sample_walks_alike_on_the_route_and_the_ordinary_path(shelf, monkeypatch):
    """Held-out targets that every head's refinement answers colliding: both paths walk (the
    kernel on the route, torch on the ordinary path), and give the same answers and ok flags."""
    T = shelf.scenario.sample_targets(1000, seed=HELD_OUT_SEED, dtype=torch.float64)[:400]
    shelf.sample(T[:1], refine=True)  # the route made (it loads the kernel with one walk)
    calls = {"kernel": 0, "torch": 0}
    kernel, torch_walk = selfmotion.walk_compiled, selfmotion.walk

    def spy_kernel(*args):
        calls["kernel"] += len(args[1])
        return kernel(*args)

    def spy_torch(*args):
        calls["torch"] += len(args[1])
        return torch_walk(*args)

    monkeypatch.setattr(selfmotion, "walk_compiled", spy_kernel)
    monkeypatch.setattr(selfmotion, "walk", spy_torch)
    q, ok = shelf.sample(T, refine=True)
    with lean.disabled():
        q2, ok2 = shelf.sample(T, refine=True)
    assert calls["kernel"] >= 10 and calls["kernel"] == calls["torch"]
    assert torch.equal(ok, ok2) and bool(ok.all())
    assert float((q - q2).abs().max()) <= 1e-5


def test_applies_only_to_a_seven_joint_arm_with_a_sphere_model(shelf):
    assert refinement.walks_self_motion(shelf.scenario)
    assert selfmotion.applies(shelf.scenario.spheres)
    assert not selfmotion.applies(None)
    assert not refinement.walks_self_motion(rk.scenario("planar2"))


def test_rows_the_sphere_model_decides_are_decided_so_by_the_exact_check(shelf):
    """``verdicts`` is never wrong (random configurations and ones within a few centimetres of
    the shelf, inside it or out: every row it calls free is free by coal, every row it calls
    colliding collides), it decides a good share of both kinds, its "free" is the kernel's
    distance against ``CERTAIN``, and the route's test is coal's."""
    from robkinet.collision.spheres import near_obstacles

    scn = shelf.scenario
    lo, hi = scn.lower.double(), scn.upper.double()
    g = torch.Generator().manual_seed(5)
    q = torch.cat([lo + (hi - lo) * torch.rand(2000, 7, generator=g, dtype=torch.float64),
                   near_obstacles(scn.robot, scn.collision, 300, band=(-0.04, 0.01), seed=4)])
    Q = q.numpy()
    verdict = selfmotion.verdicts(scn.spheres, Q)
    exact = scn.collision.collision_free_unchecked(Q)
    assert not ((verdict > 0) & ~exact).any()
    assert not ((verdict < 0) & exact).any()
    near = verdict[2000:]
    assert (near > 0).any() and (near < 0).any() and (near == 0).any()  # near the shelf: all
    assert 0.4 <= (verdict[exact] > 0).mean() < 1.0
    assert 0.4 <= (verdict[~exact] < 0).mean() < 1.0
    assert np.array_equal(verdict > 0, scn.spheres.min_distance(q).numpy() >= selfmotion.CERTAIN)
    route = collision_route.route(shelf._plan())
    assert route.spheres is scn.spheres
    T = np.repeat(np.eye(4)[None], len(Q), 0)
    assert np.array_equal(route.free(Q, T), exact)


def test_a_resumed_target_keeps_the_ranking_of_its_first_pass(shelf, targets):
    """``Plan.answer``'s ``orders``: written by a first pass, read by a resumed one (a target
    resumed with its own ranking answers as one ranked afresh; with another ranking,
    differently), and not read for a target that starts at its best head."""
    plan = shelf._plan()
    C, T = _proposals(shelf, targets)
    n, h = C.shape[:2]
    orders = np.full((n, h), -1, dtype=np.int64)
    first = plan.answer(C, T, np.float64, True, None, orders)
    assert (np.sort(orders, 1) == np.arange(h)).all()
    span = np.tile(np.array([[1, h]], dtype=np.int64), (n, 1))
    fresh = plan.answer(C, T, np.float64, True, span)
    kept = plan.answer(C, T, np.float64, True, span, orders.copy())
    for a, b in zip(fresh, kept, strict=True):
        assert np.array_equal(a, b)
    other = plan.answer(C, T, np.float64, True, span, orders[:, ::-1].copy())
    assert not np.array_equal(other[0], fresh[0])
    again = plan.answer(C, T, np.float64, True, None, orders[:, ::-1].copy())  # begins at 0
    for a, b in zip(first, again, strict=True):
        assert np.array_equal(a, b)


def test_a_stage_tried_all_at_once_answers_as_one_candidate_at_a_time(shelf, targets,
                                                                      monkeypatch):
    """Targets whose best head collides, a few at a time (``AT_ONCE``: their other heads in one
    call) and all at once with one pass a candidate: the same answers and ok flags."""
    plan, route, C, T, colliding = _best_heads_colliding(shelf, targets)
    rows = np.nonzero(colliding)[0][:12]
    assert len(rows) >= 5
    passes = []
    answer = plan.answer
    monkeypatch.setattr(plan, "answer", lambda *a: passes.append(len(a[0])) or answer(*a))
    monkeypatch.setattr(collision_route, "AT_ONCE", 0)
    one_by_one = [route.answer(C[[i]], T[[i]], np.float64, True) for i in rows]
    n_one = len(passes)
    monkeypatch.setattr(collision_route, "AT_ONCE", 64)
    at_once = [route.answer(C[[i]], T[[i]], np.float64, True) for i in rows]
    assert len(passes) - n_one < n_one  # fewer calls
    for (q1, ok1), (q2, ok2) in zip(one_by_one, at_once, strict=True):
        assert np.array_equal(q1, q2) and np.array_equal(ok1, ok2)
    assert any(ok for _, ok in at_once)
