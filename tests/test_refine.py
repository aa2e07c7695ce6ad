import math

import pytest
import torch

import robkinet as rk
from robkinet.refine import log_so3, pose_residual, refine, residual_jacobian
from robkinet.scenarios import HELD_OUT_SEED, Workstation

from .conftest import random_q


@pytest.mark.parametrize("name", ["planar2", "ur10e", "ammr9"])
@pytest.mark.parametrize("rotation", [True, False])
def test_jacobian_matches_finite_differences(name, rotation):
    chain = rk.robot(name)
    q = random_q(chain, (16,), seed=1)
    T = chain.forward_unchecked(random_q(chain, (16,), seed=2))
    r, J = residual_jacobian(chain, q, T, rotation)
    assert r.shape == (16, 6 if rotation else 3) and J.shape == (16, r.shape[1], chain.dof)
    h = 1e-6
    fd = torch.stack([(pose_residual(chain.forward_unchecked(q + h * e), T, rotation)
                       - pose_residual(chain.forward_unchecked(q - h * e), T, rotation)) / (2 * h)
                      for e in torch.eye(chain.dof, dtype=torch.float64)], dim=-1)
    assert float((J - fd).abs().max()) < 1e-7
    assert torch.allclose(r, pose_residual(chain.forward_unchecked(q), T, rotation))


def test_log_so3_is_axis_times_angle():
    axis = torch.nn.functional.normalize(torch.randn(50, 3, dtype=torch.float64), dim=-1)
    angle = torch.linspace(0.0, 3.1, 50, dtype=torch.float64)
    K = torch.zeros(50, 3, 3, dtype=torch.float64)
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    K = K - K.transpose(1, 2)
    R = torch.linalg.matrix_exp(angle[:, None, None] * K)
    assert torch.allclose(log_so3(R), axis * angle[:, None], atol=1e-10)


def _planar2_perturbed(n=500, noise=0.1, seed=0):
    scn = rk.scenario("planar2")
    T, q = scn.sample_labelled(n, seed=seed, dtype=torch.float64)
    g = torch.Generator().manual_seed(seed + 1)
    start = q + noise * torch.randn(q.shape, generator=g, dtype=torch.float64)
    return scn, T, start


def test_planar2_refines_perturbed_starts_to_1e_5_m_within_limits():
    scn, T, start = _planar2_perturbed()
    before = scn.check(start.clamp(scn.lower, scn.upper), T)
    assert before.accuracy < 0.1  # the starts are centimetres off
    q = refine(scn, start, T, iterations=10)
    res = scn.check(q, T)
    assert bool(res.in_limits.all())
    # a start may sit across the θ2 limit from its solution's elbow; the rest converge
    assert float((res.position_error <= 1e-5).double().mean()) >= 0.99
    assert float(res.position_error.median()) < 1e-9


def test_refine_wraps_periodic_joints_and_clamps_bounded_ones():
    scn = rk.scenario("planar2")
    goal = torch.tensor([[math.pi - 0.02, 1.0], [0.3, 5 * math.pi / 6 - 1e-3]], dtype=torch.float64)
    T = scn.robot.forward_unchecked(goal)
    # θ1 starts just across the ±π seam; θ2 starts beyond its upper limit
    start = torch.tensor([[-math.pi + 0.02, 1.05], [0.25, 5 * math.pi / 6 + 0.3]], dtype=torch.float64)
    q = refine(scn, start, T)
    assert bool(((q >= scn.lower) & (q <= scn.upper)).all())
    assert float(scn.check(q, T).position_error.max()) < 1e-7


def test_refine_never_leaves_the_limits_for_unreachable_targets():
    scn = rk.scenario("planar2")
    # θ2 beyond both elbows' limits: inside the inner dead zone of the workspace
    T = scn.robot.forward_unchecked(torch.tensor([[0.0, 5 * math.pi / 6 + 0.2]], dtype=torch.float64))
    q = refine(scn, torch.tensor([[0.1, 2.0]], dtype=torch.float64), T)
    assert bool(((q >= scn.lower) & (q <= scn.upper)).all())
    assert float(q[0, 1]) == pytest.approx(5 * math.pi / 6)  # pressed against the limit


def test_project_base_moves_the_least_into_the_allowed_region():
    ws = Workstation()
    g = torch.Generator().manual_seed(0)
    xy = (2 * torch.rand(20_000, 2, generator=g, dtype=torch.float64) - 1) * 2.7
    p = ws.project_base(xy)
    assert bool(ws.base_ok(p).all())
    ok = ws.base_ok(xy)
    assert torch.equal(p[ok], xy[ok])
    keep = ~ok & (xy.norm(dim=-1) < 2.4)  # only the keep-out rule is broken
    need = ws.keep_out_margin + 1e-6 - ws.footprint_distance(xy[keep])
    assert torch.allclose((p[keep] - xy[keep]).norm(dim=-1), need, atol=1e-12)


def test_ammr_wbc_refinement_keeps_the_base_out_of_the_keep_out_zone():
    scn = rk.scenario("ammr-wbc")
    T, q = scn.sample_labelled(200, seed=3, dtype=torch.float64)
    g = torch.Generator().manual_seed(4)
    start = q + 0.02 * torch.randn(q.shape, generator=g, dtype=torch.float64)
    # half of the bases moved 5 cm into the keep-out zone, straight towards the pack
    xy = start[:100, 1:3].clone().requires_grad_(True)
    fd = scn.ws.footprint_distance(xy)
    (grad,) = torch.autograd.grad(fd.sum(), xy)
    start[:100, 1:3] -= (fd.detach() - (scn.ws.keep_out_margin - 0.05))[:, None] * grad
    assert not bool(scn.ws.base_ok(start[:100, 1:3]).any())
    out = refine(scn, start, T, iterations=10)
    res = scn.check(out, T)
    assert bool(scn.ws.base_ok(out[:, 1:3]).all()) and bool(res.in_limits.all())
    tight = (res.position_error <= 1e-5) & (res.rotation_error <= math.radians(0.01)) & res.ok
    assert float(tight.double().mean()) >= 0.97


def test_ammr_dc_refines_in_the_whole_body_sense_and_returns_bases():
    scn = rk.scenario("ammr-dc")
    T, base = scn.sample_labelled(100, seed=5, dtype=torch.float64)
    # move every base 40 cm further from its bolt: most are then out of the arm's reach
    away = torch.nn.functional.normalize(base[:, 1:3] - T[:, :2, 3], dim=-1)
    start = base.clone()
    start[:, 1:3] += 0.40 * away
    before = scn.check(start, T).accuracy
    out = refine(scn, start, T, iterations=10)
    assert out.shape == (100, 3)
    res = scn.check(out, T)
    assert res.accuracy > before + 0.2 and res.accuracy >= 0.95
    assert bool(scn.ws.base_ok(out[res.ok, 1:3]).all())


def test_sample_with_refine_on_the_shipped_planar2_sampler():
    s = rk.pretrained("planar2")
    T = s.scenario.sample_targets(2000, seed=HELD_OUT_SEED)
    raw, _ = s.sample(T)
    q, ok = s.sample(T, refine=True)
    assert q.shape == (2000, 2) and q.dtype == raw.dtype and bool(ok.all())
    res = s.scenario.check(q.double(), T.double())
    assert float(res.position_error.max()) <= 1e-5 < float(s.scenario.check(raw, T).position_error.max())


def test_sample_n_with_refine_refines_every_alternative():
    cfg = rk.TrainConfig(hidden=(16,), heads=2, seed=0)
    s = rk.make_sampler("robkinet").setup(rk.scenario("planar2"), cfg)
    T = s.scenario.sample_targets(50, seed=1)
    q, ok = s.sample_many(T, 2, refine=True)
    assert q.shape == (50, 2, 2) and ok.shape == (50, 2)
    assert float(ok[:, 0].double().mean()) >= 0.9  # an untrained network, refined


def test_refine_rejects_mismatched_shapes():
    scn = rk.scenario("planar2")
    with pytest.raises(rk.InvalidInputError, match="leading"):
        refine(scn, torch.zeros(3, 2), torch.eye(4).expand(2, 4, 4))
    with pytest.raises(rk.InvalidInputError):
        refine(scn, torch.zeros(3, 3), torch.eye(4).expand(3, 4, 4))
    assert refine(scn, torch.zeros(0, 2), torch.zeros(0, 4, 4)).shape == (0, 2)


def test_log_so3_inverts_the_exponential_up_to_and_near_pi():
    g = torch.Generator().manual_seed(0)
    a = torch.randn(500, 3, dtype=torch.float64, generator=g)
    a = a / a.norm(dim=-1, keepdim=True)
    # uniform angles plus a cluster within 1e-4 rad of π and near 0, where a sine test fails
    theta = torch.cat([torch.rand(300, dtype=torch.float64, generator=g) * math.pi,
                       math.pi - 1e-4 * torch.rand(100, dtype=torch.float64, generator=g),
                       1e-5 * torch.rand(100, dtype=torch.float64, generator=g)])
    K = torch.zeros(500, 3, 3, dtype=torch.float64)
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -a[:, 2], a[:, 1], -a[:, 0]
    K = K - K.transpose(-1, -2)
    R = torch.linalg.matrix_exp(K * theta[:, None, None])
    assert torch.allclose(log_so3(R), a * theta[:, None], atol=1e-9)


@pytest.mark.parametrize("bad", [{"iterations": 2.7}, {"iterations": -1}, {"damping": 0.0},
                                 {"damping": float("nan")}, {"max_step": 0.0},
                                 {"max_step": float("nan")}, {"max_step": True},
                                 {"max_step": "0.5"}])
def test_refine_options_are_checked(bad):
    scn = rk.scenario("planar2")
    T = scn.sample_targets(4, seed=0)
    with pytest.raises(rk.InvalidInputError, match=next(iter(bad))):
        refine(scn, scn.solutions(T)[:, 0], T, **bad)


def test_random_restarts_solve_what_the_answers_missed_and_are_deterministic():
    scn = rk.scenario("planar2")
    s = rk.make_sampler("rs").setup(scn, rk.TrainConfig(scenario="planar2", method="rs"))
    T = scn.sample_targets(20, seed=3, dtype=torch.float64)
    runs = []
    for _ in range(2):
        q = torch.zeros(20, 2, dtype=torch.float64)
        ok = torch.zeros(20, dtype=torch.bool)
        ok[0] = True  # an answer that passed is kept as it is
        s._refine_from_restarts(T, q, ok)
        runs.append(q)
        assert bool(ok.all()) and torch.equal(q[0], torch.zeros(2, dtype=torch.float64))
        assert bool(scn.check(q[1:], T[1:]).ok.all())
    assert torch.equal(runs[0], runs[1])
