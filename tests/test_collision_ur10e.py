"""The AMMR's collision primitives (UR10e capsules on its DH chain, the base and packs as boxes)."""


import numpy as np
import pytest
import torch

pytest.importorskip("coal")

import robkinet as rk  # noqa: E402
from robkinet.collision import AmmrChecker, Scene, pack_obstacle  # noqa: E402
from robkinet.collision.ur10e import LINKS, PRIMITIVES  # noqa: E402
from robkinet.errors import InvalidInputError  # noqa: E402

#: base 2 m out along x, the arm in Menagerie's home pose: clear of itself and of the pack
HOME = torch.tensor([[0.0, 2.0, 0.0, -1.5708, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]],
                    dtype=torch.float64)


@pytest.fixture(scope="module")
def checker():
    return AmmrChecker(Scene([pack_obstacle((1.6, 1.0), height=0.7)]))


def _random(n, seed):
    lo, hi = rk.robot("ammr9").joint_limits
    g = torch.Generator().manual_seed(seed)
    return lo + (hi - lo) * torch.rand(n, 9, generator=g, dtype=torch.float64)


def test_the_primitives_ride_on_the_ammr9_chain(checker):
    q = _random(200, seed=1)
    assert float((checker.flange_pose(q) - rk.robot("ammr9").forward(q)).abs().max()) < 1e-12


def test_pairs_skip_links_one_joint_apart_and_name_every_obstacle(checker):
    names = checker.pair_names
    selfs = names[:checker.n_self_pairs]
    adjacent = {frozenset(p) for p in zip(LINKS, LINKS[1:], strict=False)}
    assert all(frozenset(n.split(" / ")) not in adjacent for n in selfs)
    assert "mobile_base / upper_arm_link" in selfs and "upper_arm_link / wrist_2_link" in selfs
    obstacle = names[checker.n_self_pairs:]
    assert len(obstacle) == len(PRIMITIVES) + 1 and all(n.endswith("obstacle 0 (box)") for n in obstacle)


def test_home_is_free_and_known_contacts_are_named(checker):
    assert checker.check(HOME).reasons()[0].startswith("free")
    down = HOME.clone()
    down[0, 4] = 1.2  # shoulder lifted the other way: the upper arm into the base's box
    r = checker.check(down)
    assert not bool(r.collision_free[0]) and r.pair[0].startswith("mobile_base / ")
    reach = HOME.clone()
    reach[0, 1] = 1.3  # the base 0.5 m from the pack's edge, the arm stretched towards it
    reach[0, 3:] = 0.0  # DH zero: stretched along the base's -x, at the shoulder's height (0.68 m)
    r = checker.check(reach)
    assert not bool(r.collision_free[0]) and r.pair[0].endswith("obstacle 0 (box)")
    assert float(r.depth[0]) > 0


def _segment_box_distance(p0, p1, radius, half, samples=4001):
    """Brute force: the least box SDF over points along the segment, minus the radius."""
    t = np.linspace(0.0, 1.0, samples)[:, None]
    x = p0 + t * (p1 - p0)
    q = np.abs(x) - half
    sdf = np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(1), 0.0)
    return sdf.min() - radius


def test_capsule_to_pack_distances_match_brute_force_point_sampling(checker):
    q = _random(60, seed=2)
    q[:, 1:3] = q[:, 1:3].clamp(-1.6, 1.6)  # bases near the pack: small and negative distances
    table = checker.check(q, all_pairs=True).distances
    links = checker.link_poses(q).numpy()
    half = np.array([0.8, 0.5, 0.35])
    centre = np.array([0.0, 0.0, 0.35])
    compared = 0
    for g, (link, kind, radius, length, _, _) in enumerate(PRIMITIVES, start=1):
        if kind != "capsule":
            continue
        column = checker.n_self_pairs + g  # geometry g (0: the base's box) against the pack
        assert checker.pair_names[column] == f"{link} / obstacle 0 (box)"
        local = checker.geometries[g][2].numpy()
        for r in range(len(q)):
            W = links[r, LINKS.index(link)] @ local
            axis = W[:3, 2] * length / 2
            d = _segment_box_distance(W[:3, 3] - axis - centre, W[:3, 3] + axis - centre, radius, half)
            if d < 0.3:
                assert float(table[r, column]) == pytest.approx(d, abs=2e-4)
                compared += 1
    assert compared > 50


def test_collide_and_distance_agree_on_random_configurations(checker):
    r = checker.check(_random(300, seed=3), all_pairs=True)
    assert 0.1 < float((~r.collision_free).double().mean()) < 0.9
    assert torch.equal(r.distances.min(1).values < 0, ~r.collision_free)
    assert torch.allclose(r.min_distance, r.distances.min(1).values, rtol=0, atol=0)


@pytest.mark.parametrize("kwargs, field", [({"base_size": (0.5, -0.4, 0.5)}, "base_size"),
                                           ({"base_size": (0.5, 0.4)}, "base_size"),
                                           ({"mount_height": float("nan")}, "mount_height"),
                                           ({"scene": "shelf.json"}, "scene")])
def test_bad_arguments_are_named(kwargs, field):
    with pytest.raises(InvalidInputError, match=field):
        AmmrChecker(**kwargs)


def test_bad_packs_and_configurations_are_named(checker):
    with pytest.raises(InvalidInputError, match="height"):
        pack_obstacle((1.6, 1.0), height=float("nan"))
    with pytest.raises(InvalidInputError, match="size"):
        pack_obstacle((1.6, 1.0, 0.7))
    with pytest.raises(InvalidInputError):
        checker.check(torch.zeros(2, 6, dtype=torch.float64))


def test_a_turned_pack_is_checked_as_turned():
    # a 1.6 x 0.2 m slab turned by 90°: the base at y = 0.5 m is 0.4 m clear of it, not inside
    slab = AmmrChecker(Scene([pack_obstacle((1.6, 0.2), height=0.7, yaw=np.pi / 2)]))
    q = HOME.clone()
    q[0, 1:3] = torch.tensor([0.0, 0.5], dtype=torch.float64)
    assert not bool(slab.check(q).collision_free[0])  # along y it reaches y = 0.8: the base's in it
    q[0, 1:3] = torch.tensor([0.5, 0.0], dtype=torch.float64)
    r = slab.check(q, all_pairs=True)
    base_slab = r.pair_names.index("mobile_base / obstacle 0 (box)")
    assert float(r.distances[0, base_slab]) == pytest.approx(0.5 - 0.1 - 0.25, abs=1e-6)
    with pytest.raises(InvalidInputError, match="yaw"):
        pack_obstacle((1.6, 1.0), yaw=float("inf"))


def test_obstacles_can_be_left_out_of_a_check():
    under = pack_obstacle((1.6, 1.0), center=(2.0, 0.0), height=0.7)  # where HOME's base stands
    both = AmmrChecker(Scene([pack_obstacle((1.6, 1.0), height=0.7), under]))
    assert not bool(both.check(HOME).collision_free[0])
    r = both.check(HOME, all_pairs=True, obstacles=[0])
    assert bool(r.collision_free[0])
    skipped = [j for j, name in enumerate(r.pair_names) if name.endswith("obstacle 1 (box)")]
    assert torch.isnan(r.distances[0, skipped]).all() and not torch.isnan(r.distances[0, :skipped[0]]).any()
    assert float(r.min_distance[0]) == float(r.distances[0].nan_to_num(nan=np.inf).min())
    with pytest.raises(InvalidInputError, match="obstacles"):
        both.check(HOME, obstacles=[2])


def test_reach_bounds_every_primitive_horizontally(checker):
    q = _random(300, seed=4)
    W = checker.geometry_poses(q)
    assert W.shape == (300, len(checker.geometries), 4, 4)
    worst = 0.0
    for g, (_, _, radius, length, _, _) in enumerate(PRIMITIVES, start=1):
        for end in (-1.0, 1.0):  # a capsule's or cylinder's axis ends, then its radius
            p = W[:, g, :3, 3] + end * W[:, g, :3, 2] * length / 2
            worst = max(worst, float(torch.linalg.vector_norm(p[:, :2] - q[:, 1:3], dim=-1).max()) + radius)
    assert worst <= checker.reach < worst + 0.5  # a bound, and not a loose one
