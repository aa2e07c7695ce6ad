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
    assert configs.shape == (2000, 2) and float(ok.float().mean()) >= 0.995


@pytest.mark.parametrize("name", PRETRAINED_NAMES)
def test_shipped_runs_record_how_they_were_made(name):
    info = json.loads((pretrained_dir(name) / "config.json").read_text())
    assert info["command"].startswith("robkinet train") and f"--seed {info['seed']}" in info["command"]
    # named after its scenario; a URDF robot's after its file (portable: example-robot-data)
    scenario = info["config"]["scenario"]
    assert scenario == name or scenario.startswith(f"urdf:example-robot-data:{name}_description/")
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
