"""The AMMR's batched collision test (Pinocchio's model of its primitives) and the collision-aware
AMMR scenarios (``ammr-dc#collide``, ``ammr-wbc#collide``)."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
import torch

pytest.importorskip("pinocchio")

import robkinet as rk  # noqa: E402
from robkinet.collision import AmmrChecker, Scene, pack_obstacle  # noqa: E402
from robkinet.collision.ur10e import PackUnderTool  # noqa: E402
from robkinet.errors import InvalidInputError  # noqa: E402
from robkinet.scenarios import HELD_OUT_SEED, AmmrDC  # noqa: E402
from robkinet.scenarios.ammr import LID_CLEARANCE  # noqa: E402


@pytest.fixture(scope="module")
def checker():
    """A pack under the tool at the origin and a fixed pack beside it, 2.4 m out along x."""
    return AmmrChecker(Scene([pack_obstacle((1.6, 1.0), center=(2.4, 0.0), height=0.8)]),
                       pack_under_tool=PackUnderTool())


def _random(n, seed, spread=2.4):
    lo, hi = rk.robot("ammr9").joint_limits
    g = torch.Generator().manual_seed(seed)
    q = lo + (hi - lo) * torch.rand(n, 9, generator=g, dtype=torch.float64)
    q[:, 1:3] = (2 * torch.rand(n, 2, generator=g, dtype=torch.float64) - 1) * spread
    q[:, 1] += 1.2  # bases around and between the two packs
    return q


def _kind(pair: str) -> str:
    a, b = pair.split(" / ")
    if "pack" in b or "obstacle" in b:
        return ("base-" if a == "mobile_base" else "arm-") + ("lid pack" if "tool" in b else "scene")
    return "arm-base" if a == "mobile_base" else "arm-self"


def test_the_batched_test_is_the_per_pair_check(checker):
    """``collision_free`` (broad phase + narrow phase in one C++ call) answers what ``check``'s
    loop over every pair answers, on random configurations with free rows and rows colliding
    in every way: arm-self, arm-base, arm and base against both packs."""
    q = _random(1500, seed=1)
    slow = checker.check(q, distances=False)
    fast = checker.collision_free(q)
    assert torch.equal(fast, slow.collision_free)
    kinds = Counter(_kind(p) for p in slow.pair if p)
    assert 0.2 < float(fast.double().mean()) < 0.8, kinds
    for kind in ("arm-self", "arm-base", "arm-lid pack", "arm-scene", "base-lid pack", "base-scene"):
        assert kinds[kind] >= 5, kinds
    # and with distances (each pair's collide and distance in turn)
    assert torch.equal(checker.check(q[:300]).collision_free, fast[:300])
    # the numpy entry point takes the same rows
    assert np.array_equal(checker.collision_free_unchecked(q.numpy()), fast.numpy())
    assert checker.collision_free_unchecked(np.zeros((0, 9))).shape == (0,)


def test_the_pack_under_the_tool_is_the_last_obstacle(checker):
    assert checker.n_obstacles == 2 and "pack under the tool" in repr(checker)
    q = _random(200, seed=4)
    all_pairs = checker.check(q, all_pairs=True)
    lid = checker.check(q, all_pairs=True, obstacles=[1])
    scene = [j for j, n in enumerate(lid.pair_names) if n.endswith("obstacle 0 (box)")]
    kept = [j for j, n in enumerate(lid.pair_names) if n.endswith("pack under the tool (box)")]
    assert len(kept) == 10 and torch.isnan(lid.distances[:, scene]).all()
    assert torch.equal(lid.distances[:, kept], all_pairs.distances[:, kept])
    with pytest.raises(InvalidInputError, match=r"obstacles: expected indices in \[0, 2\)"):
        checker.check(q[:1], obstacles=[2])


def test_without_obstacles_and_with_a_scene_only():
    q = _random(500, seed=2)
    for c in (AmmrChecker(), AmmrChecker(Scene([pack_obstacle((1.6, 1.0), height=0.7)]))):
        slow = c.check(q, distances=False).collision_free
        assert torch.equal(c.collision_free(q), slow)
        assert 0.1 < float(slow.double().mean()) < 0.95


def test_pinocchio_flange_and_lid_follow_the_chain(checker):
    import pinocchio as pin

    q = _random(200, seed=3)
    F = checker.flange_pose(q).numpy()
    assert float((checker.flange_pose(q) - rk.robot("ammr9").forward(q)).abs().max()) < 1e-12
    Q = checker.pinocchio_configuration(q.numpy())
    worst = 0.0
    for r in range(len(q)):
        pin.framesForwardKinematics(checker.model, checker.data, Q[r])
        worst = max(worst, float(np.abs(checker.data.oMf[checker.flange_frame].homogeneous - F[r]).max()))
    assert worst < 1e-12
    assert np.abs(checker.flange_height(q.numpy()) - F[:, 2, 3]).max() < 1e-12
    # the pack under the tool: its box's top LID_CLEARANCE below the flange, in both paths
    under = checker.pack_under_tool
    box = under.obstacle(float(F[0, 2, 3]))
    assert box.matrix()[2, 3] + box.size[2] / 2 == pytest.approx(F[0, 2, 3] - under.clearance, abs=1e-12)
    pin.updateGeometryPlacements(checker.model, checker.data, checker.geometry_model,
                                 checker.geometry_data, Q[0])
    k = checker.geometry_model.getGeometryId(under.label())
    placed = checker.geometry_data.oMg[k].homogeneous
    assert np.abs(placed - box.matrix().numpy()).max() < 1e-12


def test_the_tool_on_the_lid_is_clear_and_the_arm_below_it_is_not():
    """A labelled answer of ammr-dc#collide (the flange on its bolt): no contact, its tool end
    LID_CLEARANCE above the pack's box; the same arm with the lid 2 cm higher than the flange
    (clearance −2 cm) has the tool in the pack."""
    scn = rk.scenario("ammr-dc#collide")
    T, base = scn.sample_labelled(20, seed=7)
    q = scn.full_configuration(base, T)
    res = scn.collision.check(q, all_pairs=True)
    assert bool(res.collision_free.all())
    tool = [j for j, n in enumerate(res.pair_names) if n == "wrist_3_link / pack under the tool (box)"]
    gap = res.distances[:, tool].min(1).values
    assert float(gap.min()) == pytest.approx(LID_CLEARANCE - 0.0005, abs=3e-4)  # ~0.5 mm past the flange
    sunk = AmmrChecker(pack_under_tool=PackUnderTool(clearance=0.0))
    assert not bool(sunk.collision_free(q).any())  # the tool end pokes 0.5 mm past the flange


def test_collision_aware_scenarios_by_spec():
    for name in ("ammr-dc", "ammr-wbc"):
        plain, collide = rk.scenario(name), rk.scenario(f"{name}#collide")
        assert plain.collision is None and plain.name == name
        assert isinstance(collide.collision, AmmrChecker) and collide.name == f"{name}#collide"
        assert collide.collision.pack_under_tool == PackUnderTool((1.6, 1.0), (0.0, 0.0), 0.0, LID_CLEARANCE)
        assert collide.kernel_spec() is not None  # the compiled route answers it
        # the same held-out targets as the plain scenario's; collision-free labels
        T, q = collide.sample_labelled(300, seed=HELD_OUT_SEED)
        T0, _ = plain.sample_labelled(300, seed=HELD_OUT_SEED)
        assert torch.equal(T, T0)
        res = collide.check(q, T)
        assert bool(res.ok.all()) and bool(res.collision_free.all())
    with pytest.raises(InvalidInputError, match="unknown option 'crash'.*collide"):
        rk.scenario("ammr-dc#crash")
    with pytest.raises(InvalidInputError, match="planar2: none"):
        rk.scenario("planar2#collide")
    with pytest.raises(InvalidInputError, match="collide"):
        AmmrDC(collide="yes")


def test_dc_takes_a_collision_free_branch_where_one_passes():
    """ammr-dc#collide's arm: wherever some IK branch reaches the bolt within the limits and
    clear of everything (brute force over all 8), the one it takes is such a branch, by the
    compiled best branch (``full_configuration``) and by torch (``clear_branch``) alike."""
    from robkinet.kinematics import invert, pose_error
    from robkinet.kinematics.ur_ik import ur_ik_clamped

    scn = rk.scenario("ammr-dc#collide")
    n = 400
    T = scn.ws.sample_bolts(n, torch.Generator().manual_seed(5))
    g = torch.Generator().manual_seed(6)
    u = torch.rand(n, 3, generator=g, dtype=torch.float64)
    bearing, rho = 2 * np.pi * u[:, 0], 0.4 + 0.8 * u[:, 1]
    xy = T[:, :2, 3] + rho[:, None] * torch.stack([bearing.cos(), bearing.sin()], -1)
    base = torch.cat([(2 * u[:, 2:] - 1) * np.pi, xy], -1)
    T_local = invert(scn.robot.mount_pose(base)) @ T
    Q, _ = ur_ik_clamped(scn.arm, T_local)
    pos, rot = pose_error(scn.arm.forward_unchecked(Q), T_local[:, None])
    lo, hi = scn.arm.limits_like(Q)
    passes = ((Q >= lo) & (Q <= hi)).all(-1) & (pos <= 1e-3) & (rot <= np.radians(1.0))
    free = scn.collision.collision_free(torch.cat([base[:, None].expand(-1, 8, 3), Q], -1).reshape(-1, 9))
    some = (passes & free.view(n, 8)).any(-1)
    assert 0.05 < float(some.double().mean()) < 0.95
    plain = rk.scenario("ammr-dc").full_configuration(base, T)
    assert bool((passes.any(-1) & ~scn.collision.collision_free(plain)).any())  # the best one collides
    for q in (scn.full_configuration(base, T), torch.cat([base, scn.clear_branch(base, T)], -1)):
        taken = scn.collision.collision_free(q)
        assert torch.equal(taken & passes.any(-1), some)
        p, r = pose_error(scn.arm.forward_unchecked(q[:, 3:]), T_local)
        assert bool(((p <= 1e-3) & (r <= np.radians(1.0)))[some].all())
    assert torch.equal(scn.check(base, T).ok, some & scn.check(base, T, collisions=False).ok)


@pytest.mark.parametrize("name", ["ammr-dc", "ammr-wbc"])
def test_a_shipped_sampler_under_the_collision_aware_scenario(name):
    """The plain scenario's shipped sampler, rebuilt on ``NAME#collide`` with its weights: its
    raw answers are unchanged (ammr-wbc's) and ok only where collision-free; refined, every
    answer passes every constraint, and ``sample()``'s ok is the scenario's check."""
    shipped = rk.pretrained(name)
    config = shipped.config.replace(scenario=f"{name}#collide")
    s = rk.make_sampler(config.method).setup(rk.scenario(config.scenario), config)
    s.load_state_dict(shipped.model_state())
    T = s.scenario.sample_targets(200, seed=HELD_OUT_SEED, dtype=torch.float64)
    raw_q, raw_ok = s.sample(T)
    plain_q, plain_ok = shipped.sample(T)
    assert torch.equal(raw_q, plain_q)
    res = s.scenario.check(raw_q, T)
    assert torch.equal(res.ok, raw_ok) and torch.equal(raw_ok, plain_ok & res.collision_free)
    q, ok = s.sample(T, refine=True)
    assert torch.equal(s.scenario.check(q, T).ok, ok)
    assert bool(ok.all())
    one_q, one_ok = s.sample(T[:1], refine=True)
    assert bool(one_ok[0]) and float((one_q[0] - q[0]).abs().max()) <= 1e-5  # to rounding


@pytest.mark.parametrize("name", ["ammr-dc", "ammr-wbc"])
def test_the_compiled_route_and_the_torch_path_agree_under_collisions(name):
    """``sample(refine=True)`` on ``NAME#collide``: the compiled collision route and the
    ordinary torch path call the same targets ok (every one), each answer passing the check."""
    from robkinet.methods import lean

    pytest.importorskip("numba")
    shipped = rk.pretrained(name)
    config = shipped.config.replace(scenario=f"{name}#collide")
    s = rk.make_sampler(config.method).setup(rk.scenario(config.scenario), config)
    s.load_state_dict(shipped.model_state())
    T = s.scenario.sample_targets(120, seed=HELD_OUT_SEED + 3, dtype=torch.float64)
    before = lean.calls["lean"]
    fast_q, fast_ok = s.sample(T, refine=True)
    assert lean.calls["lean"] > before  # the route answered
    with lean.disabled():
        slow_q, slow_ok = s.sample(T, refine=True)
        raw_q, raw_ok = s.sample(T)
    assert torch.equal(fast_ok, slow_ok) and bool(fast_ok.all())
    assert torch.equal(s.scenario.check(slow_q, T).ok, slow_ok)
    assert torch.equal(raw_ok, s.sample(T)[1]) and not bool(raw_ok.all())  # some raw answers collide


@pytest.mark.parametrize("q, match", [
    (torch.zeros(3, 6, dtype=torch.float64), "shape"),
    (torch.zeros(9, dtype=torch.float64), "shape"),
    (torch.full((2, 9), float("nan"), dtype=torch.float64), "NaN"),
    ("abc", "q"),
])
def test_bad_configurations_are_one_line_errors(checker, q, match):
    with pytest.raises(InvalidInputError, match=match) as info:
        checker.collision_free(q)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("kwargs, field", [
    ({"size": (1.6, -1.0)}, "size"), ({"size": (1.6,)}, "size"), ({"center": (0.0, float("nan"))}, "center"),
    ({"yaw": float("inf")}, "yaw"), ({"clearance": -0.01}, "clearance"), ({"depth": 0.0}, "depth")])
def test_bad_packs_under_the_tool_are_named(kwargs, field):
    with pytest.raises(InvalidInputError, match=field):
        PackUnderTool(**kwargs)
    with pytest.raises(InvalidInputError, match="pack_under_tool"):
        AmmrChecker(pack_under_tool=(1.6, 1.0))
