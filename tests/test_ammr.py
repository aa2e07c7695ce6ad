import math

import pytest
import torch

import robkinet as rk
from robkinet.scenarios import Workstation

WS = Workstation()


def test_bolts_point_down_on_the_pack_top():
    T = WS.sample_bolts(500, torch.Generator().manual_seed(0))
    assert torch.allclose(T[:, :3, 2], torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64))
    assert float(T[:, 2, 3].min()) >= 0.70 and float(T[:, 2, 3].max()) <= 0.90
    assert float(T[:, 0, 3].abs().max()) <= 0.75 and float(T[:, 1, 3].abs().max()) <= 0.45


def test_footprint_distance_and_base_rules():
    pts = torch.tensor([[0.0, 0.0], [1.0, 0.0], [1.1, 0.9], [0.0, -0.85], [3.0, 0.0]],
                       dtype=torch.float64)
    d = WS.footprint_distance(pts)
    assert torch.allclose(d, torch.tensor([-0.5, 0.2, math.hypot(0.3, 0.4), 0.35, 2.2],
                                          dtype=torch.float64), atol=1e-9)
    assert WS.base_ok(pts).tolist() == [False, False, True, True, False]
    v = WS.base_violation(pts)
    assert torch.equal(v == 0, WS.base_ok(pts)) and float(v[0]) == pytest.approx(0.85)


def test_workstation_rejects_impossible_cells():
    with pytest.raises(rk.InvalidInputError, match="cell_radius"):
        Workstation(cell_radius=1.0)


@pytest.mark.parametrize("name, dim", [("ammr-dc", 3), ("ammr-wbc", 9)])
def test_labels_pass_the_exact_check(name, dim):
    scn = rk.scenario(name)
    T, q = scn.sample_labelled(300, seed=1, dtype=torch.float64)
    assert q.shape == (300, dim) and scn.features(T).shape == (300, scn.feature_dim)
    res = scn.check(q, T)
    assert res.ok.all() and float(res.position_error.max()) < 1e-9
    assert float(scn.loss(q, T).max()) < 1e-9


def test_dc_base_in_keep_out_fails_and_wbc_agrees_with_dc():
    dc, wbc = rk.scenario("ammr-dc"), rk.scenario("ammr-wbc")
    T, base = dc.sample_labelled(50, seed=2, dtype=torch.float64)
    full = dc.full_configuration(base, T)
    assert wbc.check(full, T).ok.all()
    bad = base.clone()
    bad[:, 1:] = 0.0  # the pack's centre
    res = dc.check(bad, T)
    assert not res.ok.any() and not res.in_limits.any()
    assert "outside the joint limits" in res.reasons()[0]
    assert bool((dc.loss(bad, T) >= 0.35).all())  # the keep-out hinge alone (plus slack)


def test_dc_loss_gradient_matches_finite_differences():
    dc = rk.scenario("ammr-dc")
    T, base = dc.sample_labelled(4, seed=3, dtype=torch.float64)
    start = (base + torch.tensor([0.2, 0.3, -0.2], dtype=torch.float64)).requires_grad_()
    assert torch.autograd.gradcheck(lambda b: dc.loss(b, T), (start,))


def test_target_from_values_points_down():
    T = rk.scenario("ammr-dc").target_from_values([0.2, 0.1, 0.8, 0.5])
    assert T.shape == (1, 4, 4) and float(T[0, 2, 2]) == pytest.approx(-1.0)
    with pytest.raises(rk.InvalidInputError, match="expected X Y Z"):
        rk.scenario("ammr-wbc").target_from_values([0.2, 0.1])
