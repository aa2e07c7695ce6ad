"""robkinet.collision.selfmotion: the walk along a 7-joint arm's self-motion stays on the pose,
its compiled kernel is the torch reference to rounding (sphere distances to every obstacle kind
too), it gets colliding answers out of the shelf, and ``sample(refine=True)`` uses it alike on
its compiled route and its ordinary path."""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("pinocchio")
pytest.importorskip("pytorch_kinematics")

import robkinet as rk  # noqa: E402
from robkinet import refine as refinement  # noqa: E402
from robkinet.collision import CollisionChecker, Obstacle, Scene, SphereModel, selfmotion  # noqa: E402
from robkinet.methods import lean  # noqa: E402
from robkinet.scenarios import HELD_OUT_SEED  # noqa: E402


@pytest.fixture(scope="module")
def shelf():
    return rk.pretrained("panda-shelf")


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
    pytest.importorskip("numba")
    q0, T = colliding
    got = selfmotion.walk_compiled(shelf.scenario.spheres, q0.numpy(), T.numpy())
    assert float(np.abs(got - selfmotion.walk(shelf.scenario.spheres, q0, T).numpy()).max()) <= 1e-9
    assert selfmotion.walk_compiled(shelf.scenario.spheres, q0[:0].numpy(), T[:0].numpy()).shape == (0, 7)


def test_the_kernel_s_sphere_distances_are_the_model_s_for_every_obstacle_kind(shelf):
    """The kernel's smallest signed distance (self pairs and every obstacle: box, sphere,
    capsule, cylinder, its bounds skipping only pairs that cannot be the smallest) is the torch
    model's, at random configurations, colliding and free."""
    pytest.importorskip("numba")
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
    pytest.importorskip("numba")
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
