import math

import pytest
import torch

import robkinet as rk
from robkinet.cli import main
from robkinet.export import export_sampler
from robkinet.pretrained import pretrained_dir
from robkinet.scenarios import HELD_OUT_SEED

ort = pytest.importorskip("onnxruntime")
# torch marks tracing, torch.jit.load and the TorchScript-based ONNX exporter as deprecated
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def _angle_aware_diff(a, b, periodic):
    d = (a - b).abs()
    wrap = torch.remainder(a - b + math.pi, 2 * math.pi) - math.pi
    mask = torch.tensor(periodic)
    return torch.where(mask, wrap.abs(), d)


def _samplers():
    yield "planar2", rk.pretrained("planar2")
    yield "ammr-dc", rk.pretrained("ammr-dc")
    cfg = rk.TrainConfig(scenario="ammr-wbc", hidden=(32, 32), seed=3)
    yield "ammr-wbc", rk.make_sampler("robkinet").setup(rk.scenario("ammr-wbc"), cfg)
    spec = "urdf:example-robot-data:panda_description/urdf/panda.urdf#panda_hand"
    try:  # a URDF robot with angular outputs (the Panda's ±166° joints) and two heads
        panda = rk.scenario(spec)
    except rk.RobkinetError:  # no urdf extra
        return
    cfg = rk.TrainConfig(scenario=spec, hidden=(32, 32), heads=2, seed=4)
    yield "panda", rk.make_sampler("robkinet").setup(panda, cfg)


@pytest.mark.parametrize("name, sampler", list(_samplers()), ids=lambda x: x if isinstance(x, str) else "")
def test_onnx_and_torchscript_match_pytorch(name, sampler, tmp_path):
    scn = sampler.scenario
    # a batch size other than the 8 used when tracing: the batch axis is dynamic
    T = scn.sample_targets(257, seed=HELD_OUT_SEED, dtype=torch.float32)
    heads = sampler.net.heads
    with torch.no_grad():  # every head's answer (one head: the sampler's own answer)
        ref = sampler.propose(T) if heads == 1 else sampler.propose_many(T, heads)
    assert ref.shape == ((257, scn.out_dim) if heads == 1 else (257, heads, scn.out_dim))

    onnx_path = export_sampler(sampler, "onnx", tmp_path / f"{name}.onnx")
    sess = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    got = torch.from_numpy(sess.run(["configs"], {"targets": T.numpy()})[0])
    assert got.shape == ref.shape
    assert float(_angle_aware_diff(got, ref, scn.periodic).max()) <= 1e-5

    ts_path = export_sampler(sampler, "torchscript", tmp_path / f"{name}.pt")
    with torch.no_grad():
        got_ts = torch.jit.load(str(ts_path))(T)
    assert got_ts.shape == ref.shape
    assert float(_angle_aware_diff(got_ts, ref, scn.periodic).max()) <= 1e-5
    # the export must answer configurations that actually solve targets (not just any numbers):
    # for a multi-head network (the shipped planar2 has 8), one of its heads' answers per target
    if name == "planar2":
        per_head = got_ts.reshape(len(T), -1, scn.out_dim).double()
        ok = torch.stack([scn.check(per_head[:, k], T.double()).ok
                          for k in range(per_head.shape[1])], 1)
        assert float(ok.any(1).float().mean()) >= 0.99


def test_export_help(capsys):
    with pytest.raises(SystemExit) as e:
        main(["export", "--help"])
    assert e.value.code == 0 and "targets (n, 4, 4)" in capsys.readouterr().out


def test_cli_export(tmp_path, capsys):
    out = tmp_path / "p2.onnx"
    assert main(["export", str(pretrained_dir("planar2")), "--format", "onnx", "--out", str(out)]) == 0
    assert out.exists() and str(out) in capsys.readouterr().out
    out_ts = tmp_path / "p2.pt"
    assert main(["export", str(pretrained_dir("planar2")), "--format", "torchscript",
                 "--out", str(out_ts)]) == 0
    heads = rk.pretrained("planar2").heads  # every head's answer: (n, heads, out_dim)
    assert torch.jit.load(str(out_ts))(torch.eye(4).expand(3, 4, 4)).shape == (3, heads, 2)


def test_cli_export_errors_are_one_line(tmp_path, capsys):
    assert main(["export", str(tmp_path / "no-run"), "--format", "onnx"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("robkinet: error:") and "run directory not found" in err
    with pytest.raises(SystemExit) as e:
        main(["export", str(tmp_path), "--format", "pickle"])
    assert e.value.code == 2


def test_export_refuses_a_sampler_without_network():
    s = rk.make_sampler("rs").setup(rk.scenario("planar2"), rk.TrainConfig(method="rs"))
    with pytest.raises(rk.InvalidInputError, match="only a built network"):
        export_sampler(s, "onnx", "/tmp/never.onnx")
