import math

import pytest
import torch

import robkinet as rk


def planar_ik(targets, elbow=1.0):
    """Closed-form planar2 IK (one elbow), for checking the scenario's check."""
    p = targets[:, :2, 3]
    r2 = (p * p).sum(-1)
    c2 = ((r2 - 0.30**2 - 0.25**2) / (2 * 0.30 * 0.25)).clamp(-1, 1)
    t2 = elbow * torch.acos(c2)
    t1 = torch.atan2(p[:, 1], p[:, 0]) - torch.atan2(0.25 * torch.sin(t2), 0.30 + 0.25 * torch.cos(t2))
    t1 = torch.atan2(torch.sin(t1), torch.cos(t1))
    return torch.stack([t1, t2], -1)


@pytest.fixture
def scn():
    return rk.scenario("planar2")


def test_targets_are_seeded_and_reachable(scn):
    a = scn.sample_targets(500, seed=3, dtype=torch.float64)
    b = scn.sample_targets(500, seed=3, dtype=torch.float64)
    c = scn.sample_targets(500, seed=4, dtype=torch.float64)
    assert a.shape == (500, 4, 4) and torch.equal(a, b) and not torch.equal(a, c)
    r = a[:, :2, 3].norm(dim=-1)
    r_min = math.sqrt(0.3**2 + 0.25**2 + 2 * 0.3 * 0.25 * math.cos(5 * math.pi / 6))
    assert float(r.max()) <= 0.55 + 1e-12 and float(r.min()) >= r_min - 1e-12


@pytest.mark.parametrize("elbow", [1.0, -1.0])
def test_both_elbow_solutions_pass_the_check(scn, elbow):
    T = scn.sample_targets(1000, seed=5, dtype=torch.float64)
    res = scn.check(planar_ik(T, elbow), T)
    assert res.ok.all() and float(res.position_error.max()) < 1e-9
    assert res.accuracy == 1.0


def test_check_fails_for_errors_and_limits(scn):
    T = scn.sample_targets(4, seed=6, dtype=torch.float64)
    q = planar_ik(T)
    q[0, 0] += 0.01                      # 3–5 mm off
    q[1, 1] = 3.0                        # beyond the 150° elbow limit
    res = scn.check(q, T)
    assert res.ok.tolist() == [False, False, True, True]
    reasons = res.reasons()
    assert "position error" in reasons[0] and "outside the joint limits" in reasons[1]
    assert reasons[2] == "ok"


def test_unreachable_target_is_data_not_an_error(scn):
    far = scn.target_from_values([1.0, 1.0])
    res = scn.check(torch.zeros(1, 2, dtype=torch.float64), far)
    assert not bool(res.ok[0]) and float(res.position_error[0]) > 1.0


def test_loss_is_zero_at_a_solution_and_differentiable(scn):
    T = scn.sample_targets(16, seed=7, dtype=torch.float64)
    q = planar_ik(T)
    assert float(scn.loss(q, T).max()) < 1e-9
    q2 = (q + 0.1).requires_grad_()
    loss = scn.loss(q2, T).sum()
    loss.backward()
    assert torch.isfinite(q2.grad).all() and float(q2.grad.abs().sum()) > 0
    assert torch.autograd.gradcheck(lambda x: scn.loss(x, T), ((q + 0.1).requires_grad_(),))


@pytest.mark.parametrize("configs, targets, match", [
    (torch.zeros(3, 3), torch.eye(4).expand(3, 4, 4), r"configs: expected shape \(\.\.\., 2\)"),
    (torch.zeros(3, 2), torch.eye(4).expand(2, 4, 4), "same n"),
    (torch.zeros(1, 2), torch.full((1, 4, 4), float("nan")), "NaN or inf"),
    (torch.tensor([[0.0, float("inf")]]), torch.eye(4)[None], "NaN or inf"),
    (torch.zeros(1, 2), torch.ones(1, 4, 4), "last row"),
])
def test_check_rejects_bad_input(scn, configs, targets, match):
    with pytest.raises(rk.InvalidInputError, match=match):
        scn.check(configs, targets)


def test_unknown_scenario_lists_valid_names():
    with pytest.raises(rk.UnknownNameError, match="valid: ammr-dc, ammr-wbc, panda-shelf, planar2"):
        rk.scenario("planar3")


def test_target_from_values(scn):
    T = scn.target_from_values([0.3, 0.2])
    assert T.shape == (1, 4, 4) and torch.allclose(T[0, :3, 3], torch.tensor([0.3, 0.2, 0.0],
                                                                           dtype=T.dtype))
    with pytest.raises(rk.InvalidInputError, match="expected X Y"):
        scn.target_from_values([0.3])
