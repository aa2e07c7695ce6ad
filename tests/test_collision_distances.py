"""The exact checker's distances behind its broad phase: the same closest pair and distance as
Pinocchio's every-pair ``computeDistances``."""

import pytest
import torch

pytest.importorskip("pinocchio")
pytest.importorskip("pytorch_kinematics")

import robkinet as rk  # noqa: E402


def test_the_closest_pair_is_every_pairs_closest_on_free_near_and_colliding_arms():
    scn = rk.scenario("panda-shelf")
    _, q = scn.sample_labelled(60, seed=11, dtype=torch.float64)  # free, some a few mm from a board
    g = torch.Generator().manual_seed(11)
    pushed = q + 0.3 * torch.randn(q.shape, generator=g, dtype=torch.float64)  # into the boards
    uniform = scn.lower + (scn.upper - scn.lower) * torch.rand(60, 7, generator=g, dtype=torch.float64)
    qs = torch.cat([q, pushed, uniform])
    fast, every = scn.collision.check(qs), scn.collision.check(qs, all_pairs=True)
    assert bool((~fast.collision_free).any()) and bool(fast.collision_free.any())
    assert torch.equal(fast.collision_free, every.collision_free)
    assert fast.pair == every.pair
    assert torch.allclose(fast.min_distance, every.min_distance, rtol=0, atol=1e-12)
    assert torch.allclose(fast.min_distance, every.distances.min(1).values, rtol=0, atol=1e-12)


def test_a_robot_alone_has_self_pairs_only_and_the_same_distances():
    robot = rk.robot_from_urdf("example-robot-data:panda_description/urdf/panda.urdf", "panda_hand")
    checker = rk.collision.CollisionChecker.for_robot(robot)
    g = torch.Generator().manual_seed(12)
    lo, hi = robot.joint_limits
    q = lo + (hi - lo) * torch.rand(200, 7, generator=g, dtype=torch.float64)
    fast, every = checker.check(q), checker.check(q, all_pairs=True)
    assert fast.pair == every.pair
    assert torch.allclose(fast.min_distance, every.min_distance, rtol=0, atol=1e-12)
