import json

import pytest
import torch

import robkinet as rk
from robkinet.pretrained import PRETRAINED_NAMES, pretrained_dir
from robkinet.scenarios import HELD_OUT_SEED


def test_planar2_shipped_sampler_is_accurate():
    s = rk.pretrained("planar2")
    T = s.scenario.sample_targets(2000, seed=HELD_OUT_SEED)
    configs, ok = s.sample(T)
    assert configs.shape == (2000, 2) and float(ok.float().mean()) >= 0.999


def test_planar2_shipped_sampler_answers_both_elbows():
    """8 heads trained for coverage: where both elbows reach the target within the limits,
    ``sample_many(T, 8)`` holds a passing answer on each (elbow up: θ2 > 0, down: θ2 < 0)."""
    s = rk.pretrained("planar2")
    scn = s.scenario
    T = scn.sample_targets(2000, seed=HELD_OUT_SEED)
    elbows = scn.solutions(T.double())                                  # (n, 2, 2): up, down
    both = scn.check(elbows[:, 0], T).ok & scn.check(elbows[:, 1], T).ok
    both &= elbows[:, 0, 1] > 1e-3                                      # distinct (not stretched)
    q, ok = s.sample_many(T, 8)
    up, down = (ok & (q[..., 1] > 0)).any(1), (ok & (q[..., 1] < 0)).any(1)
    assert s.heads == 8 and int(both.sum()) > 1900
    assert float((up & down)[both].float().mean()) >= 0.99
    assert torch.equal(q[:, 0], s.sample(T)[0])  # the single answer is the best alternative


@pytest.mark.parametrize("name", PRETRAINED_NAMES)
def test_shipped_runs_record_how_they_were_made(name):
    info = json.loads((pretrained_dir(name) / "config.json").read_text())
    assert info["command"].startswith("robkinet train") and f"--seed {info['seed']}" in info["command"]
    # named after its scenario; a URDF robot's after its file (portable: example-robot-data)
    scenario = info["config"]["scenario"]
    assert scenario == name or (scenario.startswith("urdf:example-robot-data:") and name in scenario)
    assert len(info["git_commit"]) >= 40


def test_ammr_dc_shipped_sampler_answers_bases():
    s = rk.pretrained("ammr-dc")
    T = s.scenario.sample_targets(300, seed=HELD_OUT_SEED)
    configs, ok = s.sample(T)
    assert configs.shape == (300, 3) and float(ok.float().mean()) >= 0.995
    assert bool(s.scenario.ws.base_ok(configs[ok, 1:3]).all())
    # two heads: two alternative bases per bolt, best first
    both, ok2 = s.sample_many(T, 2)
    assert both.shape == (300, 2, 3) and torch.equal(both[:, 0], configs)
    assert float(ok2[:, 1].float().mean()) > 0.9


def test_unknown_pretrained_lists_the_shipped_ones():
    with pytest.raises(rk.UnknownNameError, match="valid: " + ", ".join(PRETRAINED_NAMES)):
        rk.pretrained("nope")


def test_ammr_wbc_shipped_sampler_answers_whole_body_configurations():
    s = rk.pretrained("ammr-wbc")
    T = s.scenario.sample_targets(300, seed=HELD_OUT_SEED)
    configs, ok = s.sample(T)
    assert configs.shape == (300, 9) and float(ok.float().mean()) >= 0.99
    res = s.scenario.check(configs, T)
    assert bool((res.position_error[ok] <= 1e-3).all())
    assert bool(s.scenario.ws.base_ok(configs[ok, 1:3]).all())


def test_panda_shipped_sampler_is_exact_after_refinement():
    from importlib import metadata

    pytest.importorskip("pytorch_kinematics")
    try:
        metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        pytest.skip("needs the urdf extra (example-robot-data)")
    s = rk.pretrained("panda")
    assert s.heads == 8 and s.scenario.robot.dof == 7
    T = s.scenario.sample_targets(300, seed=HELD_OUT_SEED)
    raw, ok_raw = s.sample(T)
    err = s.scenario.check(raw, T)
    assert raw.shape == (300, 7) and float(err.position_error.median()) < 5e-3  # mm-level raw
    configs, ok = s.sample(T, refine=True)
    assert float(ok.float().mean()) >= 0.98 and bool((ok | ~ok_raw).all())
    assert torch.equal(s.scenario.check(configs, T).ok, ok)


def _independent_float64_verdict(scn, q, T):
    """ok recomputed from scratch in float64: limits compared in float64 and the task errors of
    the float64 values of the answers (what a float64 controller sees)."""
    q64, T64 = q.double(), T.double()
    pos, rot = scn.task_error(q64, T64)
    inside = ((q64 >= scn.lower) & (q64 <= scn.upper)).all(-1)
    ok = inside & (pos <= scn.position_tolerance)
    return ok & (rot <= scn.rotation_tolerance) if scn.rotation_tolerance is not None else ok


@pytest.mark.parametrize("name", PRETRAINED_NAMES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_answers_come_in_the_targets_dtype_and_ok_holds_in_float64(name, dtype):
    s = rk.pretrained(name)
    T = s.scenario.sample_targets(200, seed=HELD_OUT_SEED + 1, dtype=dtype)
    for refine in (False, True):
        q, ok = s.sample(T, refine=refine)
        assert q.dtype == dtype
        res = s.scenario.check(q, T)
        assert res.position_error.dtype == torch.float64  # the check computes in float64
        assert torch.equal(ok, res.ok)
        if s.scenario.out_dim == s.scenario.robot.dof:  # ammr-dc: ok also needs its arm branch
            assert not (ok & ~_independent_float64_verdict(s.scenario, q, T)).any()
        assert bool(((q.double() >= s.scenario.lower) & (q.double() <= s.scenario.upper)).all())


def test_inside_limits_rounds_float32_limits_inward():
    scn = rk.scenario("planar2")
    q = torch.tensor([[10.0, -10.0]], dtype=torch.float32)
    inside = scn.inside_limits(q).double()
    assert bool((inside >= scn.lower).all() and (inside <= scn.upper).all())
    assert 0 < float(scn.upper[0] - inside[0, 0]) < 1e-6  # one float32 step inside pi
    assert float(torch.tensor(torch.pi, dtype=torch.float32).double()) > torch.pi  # the hazard


def test_a_variant_name_puts_the_shipped_weights_on_that_scenario():
    pytest.importorskip("pinocchio")
    plain, variant = rk.pretrained("ammr-wbc"), rk.pretrained("ammr-wbc#collide")
    assert plain.scenario.collision is None and variant.scenario.collision is not None
    T = plain.scenario.sample_targets(20, seed=4)
    with torch.no_grad():
        assert torch.equal(plain.propose_many(T, plain.heads), variant.propose_many(T, variant.heads))
    with pytest.raises(rk.InvalidInputError, match="unknown option"):
        rk.pretrained("ammr-wbc#bogus")
