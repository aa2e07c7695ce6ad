import json
import math

import numpy as np
import pytest
import torch

import robkinet as rk
from robkinet.cli import main
from robkinet.config import load_config
from robkinet.pretrained import PRETRAINED_NAMES
from robkinet.refine import refine
from robkinet.scenarios import ReachScenario, urdf_spec

pytest.importorskip("pytorch_kinematics")
pin = pytest.importorskip("pinocchio")
from robkinet.kinematics.urdf import example_urdf  # noqa: E402

from .conftest import fd_geometric_jacobian, random_q  # noqa: E402

PANDA = ("panda_description/urdf/panda.urdf", "panda_hand", 7)
UR5 = ("ur_description/urdf/ur5_robot.urdf", "tool0", 6)
_UR_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
              "wrist_2_joint", "wrist_3_joint")
#: the arm suite (rk.pretrained(NAME)): URDF, end link, the chain's joints from the URDF's root
SUITE = {
    "panda": (*PANDA[:2], tuple(f"panda_joint{i}" for i in range(1, 8))),
    "ur5": (*UR5[:2], _UR_JOINTS),
    "ur10": ("ur_description/urdf/ur10_robot.urdf", "tool0", _UR_JOINTS),
    "kinova": ("kinova_description/robots/kinova.urdf", "j2s6s200_end_effector",
               tuple(f"j2s6s200_joint_{i}" for i in range(1, 7))),
    "z1": ("z1_description/urdf/z1.urdf", "link06", tuple(f"joint{i}" for i in range(1, 7))),
    # the lift and the arm; the wheels and the head are off the path from base_footprint
    "tiago": ("tiago_description/robots/tiago_no_hand.urdf", "arm_tool_link",
              ("torso_lift_joint", *(f"arm_{i}_joint" for i in range(1, 8)))),
    "baxter": ("baxter_description/urdf/baxter.urdf", "left_gripper",
               tuple(f"left_{j}" for j in ("s0", "s1", "e0", "e1", "w0", "w1", "w2"))),
}


def _pin_fk(path, frame, names, q):
    """Pinocchio's pose of ``frame`` at ``q`` (robkinet's joint order ``names``; a continuous
    joint is (cos, sin) in Pinocchio)."""
    model = pin.buildModelFromUrdf(str(path))
    data = model.createData()
    fid = model.getFrameId(frame)
    out = []
    for row in q:
        qp = pin.neutral(model)
        for name, v in zip(names, row.tolist(), strict=True):
            joint = model.joints[model.getJointId(name)]
            qp[joint.idx_q:joint.idx_q + joint.nq] = [v] if joint.nq == 1 else [math.cos(v), math.sin(v)]
        pin.framesForwardKinematics(model, data, qp)
        out.append(data.oMf[fid].homogeneous.copy())
    return torch.from_numpy(np.stack(out))


def _pin_limits(path, names):
    """Pinocchio's joint limits of ``names``; a continuous joint (nq = 2): [-pi, pi]."""
    model = pin.buildModelFromUrdf(str(path))
    lo, hi = [], []
    for name in names:
        joint = model.joints[model.getJointId(name)]
        a, b = ((-math.pi, math.pi) if joint.nq == 2 else
                (model.lowerPositionLimit[joint.idx_q], model.upperPositionLimit[joint.idx_q]))
        lo.append(a)
        hi.append(b)
    return torch.tensor(lo, dtype=torch.float64), torch.tensor(hi, dtype=torch.float64)


@pytest.mark.parametrize("name", SUITE)
def test_fk_joints_and_limits_match_pinocchio_in_float64(name):
    rel, end, joints = SUITE[name]
    path = example_urdf(rel)
    robot = rk.robot_from_urdf(path, end)
    assert robot.joint_names == joints and robot.dof == len(joints)
    lo, hi = robot.joint_limits
    pin_lo, pin_hi = _pin_limits(path, joints)
    assert torch.allclose(lo, pin_lo, atol=1e-12) and torch.allclose(hi, pin_hi, atol=1e-12)
    assert bool((hi > lo).all())
    g = torch.Generator().manual_seed(0)
    q = lo + (hi - lo) * torch.rand(20, robot.dof, generator=g, dtype=torch.float64)
    T = robot.forward(q)
    assert T.dtype == torch.float64
    assert float((T - _pin_fk(path, end, joints, q)).abs().max()) < 1e-9
    # each joint moves the end link (a chain that dropped or froze one would pass at q alone)
    for i in range(robot.dof):
        dq = torch.zeros(robot.dof, dtype=torch.float64)
        dq[i] = 0.25 * float(hi[i] - lo[i])
        assert float((robot.forward(q[:1] + dq) - T[:1]).abs().max()) > 1e-3


#: the suite's arms shipped by the URDF recipe alone (panda and ur5 predate it: their own flags)
BY_RECIPE = ("ur10", "kinova", "z1", "tiago", "baxter")


@pytest.mark.parametrize("name", [n for n in SUITE if n in PRETRAINED_NAMES])
def test_shipped_suite_samplers_are_the_tested_chains(name):
    from robkinet.pretrained import pretrained_dir
    from robkinet.scenarios import URDF_TRAIN_DEFAULTS

    rel, end, joints = SUITE[name]
    scn = rk.pretrained(name).scenario
    assert scn.name == urdf_spec("example-robot-data:" + rel, end)
    assert scn.robot.joint_names == joints
    if name in BY_RECIPE:  # `robkinet train --urdf F --end-link L` with no training flag
        info = json.loads((pretrained_dir(name) / "config.json").read_text())
        flags = {"--" + k.replace("_", "-") for k in URDF_TRAIN_DEFAULTS}
        assert not flags & set(info["command"].replace("--no-", "--").split())
        assert {k: info["config"][k] for k in URDF_TRAIN_DEFAULTS} == dict(URDF_TRAIN_DEFAULTS)


def test_urdf_chain_batch_shapes_dtypes_and_gradients():
    robot = rk.robot_from_urdf(example_urdf(PANDA[0]), PANDA[1])
    q = torch.zeros(3, 5, 7, dtype=torch.float64)
    assert robot.forward(q).shape == (3, 5, 4, 4)
    assert robot.forward(q[0, 0]).shape == (4, 4)
    assert robot.forward(q[:0]).shape == (0, 5, 4, 4)
    T32 = robot.forward(q.float())
    assert T32.dtype == torch.float32
    assert torch.allclose(T32.double(), robot.forward(q), atol=1e-6)
    qq = torch.full((2, 7), 0.3, dtype=torch.float64, requires_grad=True)
    robot.forward(qq)[..., :3, 3].sum().backward()
    assert qq.grad is not None and bool(torch.isfinite(qq.grad).all()) and float(qq.grad.abs().sum()) > 0


@pytest.mark.parametrize("rel, end, base", [(*PANDA[:2], None), (*PANDA[:2], "panda_link2"),
                                             (*UR5[:2], None), (*UR5[:2], "shoulder_link")])
def test_product_form_fk_equals_pytorch_kinematics(rel, end, base):
    chain = rk.robot_from_urdf(example_urdf(rel), end, base)
    q = random_q(chain, (50,), seed=7)
    pk_chain = chain.pk_chain
    ref = pk_chain.forward_kinematics_tensor(q)[int(pk_chain.get_frame_indices(end)[0])]
    assert float((chain.forward_unchecked(q) - ref).abs().max()) < 1e-12
    J_pk = pk_chain.jacobian_tensor(q)
    assert float((chain.jacobian(q)[1] - J_pk).abs().max()) < 1e-12


@pytest.mark.parametrize("mobile", [False, True])
def test_panda_jacobian_matches_finite_differences(mobile):
    chain = rk.robot_from_urdf(example_urdf(PANDA[0]), PANDA[1], mobile=mobile)
    q = random_q(chain, (10,), seed=6)
    T, J = chain.jacobian(q)
    assert J.shape == (10, 6, chain.dof) and torch.allclose(T, chain.forward_unchecked(q), atol=1e-14)
    assert float((J - fd_geometric_jacobian(chain, q)).abs().max()) < 1e-7


def test_panda_limits_come_from_the_urdf():
    lo, hi = rk.robot_from_urdf(example_urdf(PANDA[0]), PANDA[1]).joint_limits
    assert float(lo[3]) == pytest.approx(-3.0718) and float(hi[3]) == pytest.approx(-0.0698)


def test_base_link_and_mobile_mount():
    path = example_urdf(UR5[0])
    arm = rk.robot_from_urdf(path, "tool0", base_link="base_link")
    mobile = rk.robot_from_urdf(path, "tool0", base_link="base_link", mobile=True, mount_height=0.5)
    assert mobile.dof == 9 and mobile.joint_names[:3] == ("psi", "x", "y")
    q = torch.tensor([[math.pi / 2, 1.0, -2.0, 0.1, -0.5, 0.4, 0.2, 0.3, -0.1]], dtype=torch.float64)
    T_arm = arm.forward(q[:, 3:])
    expect = T_arm.clone()
    Rz90 = torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=torch.float64)
    expect[:, :3, :3] = Rz90 @ T_arm[:, :3, :3]
    p = T_arm[0, :3, 3]
    expect[0, :3, 3] = torch.tensor([1.0 - float(p[1]), -2.0 + float(p[0]), 0.5 + float(p[2])],
                                    dtype=torch.float64)
    assert torch.allclose(mobile.forward(q), expect, atol=1e-12)


def test_bad_urdf_input_is_a_clear_error(tmp_path):
    with pytest.raises(rk.UnknownNameError, match="unknown URDF link 'hand'.*panda_hand"):
        rk.robot_from_urdf(example_urdf(PANDA[0]), "hand")
    with pytest.raises(rk.InvalidInputError, match="cannot be read"):
        rk.robot_from_urdf(tmp_path / "missing.urdf", "tool0")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'/>")
    with pytest.raises(rk.InvalidInputError, match="not a readable URDF"):
        rk.robot_from_urdf(bad, "a")
    with pytest.raises(rk.InvalidInputError, match="path: expected a URDF file path, got NoneType"):
        rk.robot_from_urdf(None, "a")
    with pytest.raises(rk.InvalidInputError, match="end_link: expected a link name"):
        rk.robot_from_urdf(example_urdf(PANDA[0]), 7)


def test_urdf_scenario_round_trips_through_its_name_and_checks_fk_targets():
    spec = urdf_spec(example_urdf(UR5[0]), "tool0", mobile=True)
    scn = rk.scenario(spec)
    assert isinstance(scn, ReachScenario) and scn.name == spec and scn.out_dim == 9
    assert scn.periodic[0] and not any(scn.periodic[1:3])  # ψ wraps, x and y do not
    T, q = scn.sample_labelled(64, seed=1, dtype=torch.float64)
    res = scn.check(q, T)
    assert bool(res.ok.all()) and float(res.position_error.max()) < 1e-12
    # and fails a configuration that misses by 2 mm
    miss = scn.check(q, T @ rk.kinematics.translation(torch.tensor([0.002, 0.0, 0.0],
                                                                   dtype=torch.float64)))
    assert not bool(miss.ok.any())
    assert scn.features(T).shape == (64, scn.feature_dim) == (64, 9)
    with pytest.raises(rk.InvalidInputError, match="unknown option"):
        rk.scenario(spec + "#wheels")


def test_refinement_on_the_panda_reaches_1e_5_m_and_keeps_limits():
    scn = rk.scenario(urdf_spec(example_urdf(PANDA[0]), PANDA[1]))
    T, q = scn.sample_labelled(400, seed=2, dtype=torch.float64)
    g = torch.Generator().manual_seed(3)
    start = (q + 0.2 * torch.randn(q.shape, generator=g, dtype=torch.float64)).clamp(scn.lower, scn.upper)
    out = refine(scn, start, T, iterations=10)
    res = scn.check(out, T)
    assert bool(res.in_limits.all())
    tight = (res.position_error <= 1e-5) & (res.rotation_error <= math.radians(0.01))
    # measured 96.5 %; clamping alone, without freezing the joints held on a limit, gives 89.5 %
    assert float(tight.double().mean()) >= 0.93


def test_cli_train_on_a_urdf_then_evaluate(tmp_path, capsys):
    run = tmp_path / "ur5"
    assert main(["train", "--urdf", str(example_urdf(UR5[0])), "--end-link", "tool0", "--epochs", "1",
                 "--n-train", "512", "--n-eval", "64", "--hidden", "16", "--out", str(run),
                 "--no-progress"]) == 0
    assert "trained robkinet on urdf:" in capsys.readouterr().out
    assert main(["evaluate", str(run), "--n", "50"]) == 0
    assert "rotation error (deg)" in capsys.readouterr().out
    assert main(["train", "--urdf", str(example_urdf(UR5[0])), "--out", str(tmp_path / "x")]) == 2
    assert "--urdf and --end-link go together" in capsys.readouterr().err


def test_panda_scenario_answers_its_long_revolute_joints_as_angles_and_spreads_head_homes():
    scn = ReachScenario(rk.robot_from_urdf(example_urdf(PANDA[0]), PANDA[1]))
    assert scn.robot.revolute == (True,) * 7
    # ±166° joints (1, 3, 5, 7) are angles; the shoulder (±101°), elbow and wrist pitch are not
    assert scn.angular == (True, False, True, False, True, False, True)
    homes = scn.homes(8)
    assert homes.shape == (8, 7) and torch.equal(homes[0], scn.home)
    assert bool((homes >= scn.lower).all()) and bool((homes <= scn.upper).all())
    assert float(torch.cdist(homes, homes).add(torch.eye(8) * 9).min()) > 0.5  # spread out
    assert torch.equal(scn.homes(8), homes)  # fixed seed
    mobile = rk.robot_from_urdf(example_urdf(PANDA[0]), PANDA[1], mobile=True)
    assert mobile.revolute == (True, False, False, *(True,) * 7)


def test_example_robot_data_files_have_a_portable_scenario_name():
    spec = urdf_spec("example-robot-data:" + PANDA[0], PANDA[1])
    assert spec == f"urdf:example-robot-data:{PANDA[0]}#{PANDA[1]}"  # no machine's path in it
    portable = rk.scenario(spec)
    local = rk.scenario(urdf_spec(example_urdf(PANDA[0]), PANDA[1]))
    q = random_q(local.robot, (5,), seed=8)
    assert torch.equal(portable.robot.forward(q), local.robot.forward(q))
    with pytest.raises(rk.InvalidInputError, match="no nothing.urdf in example-robot-data"):
        rk.scenario(urdf_spec("example-robot-data:nothing.urdf", "tool0"))


def test_angular_outputs_are_a_config_switch_and_old_runs_keep_theirs():
    scn = rk.scenario(urdf_spec("example-robot-data:" + PANDA[0], PANDA[1]))
    on = rk.make_sampler("robkinet").setup(scn, rk.TrainConfig(scenario=scn.name, hidden=(8,)))
    off = rk.make_sampler("robkinet").setup(scn, rk.TrainConfig(scenario=scn.name, hidden=(8,),
                                                                 angular=False))
    assert on.net.head.raw_dim == 11 and off.net.head.raw_dim == 7
    saved = rk.TrainConfig(scenario=scn.name).to_dict()
    del saved["angular"]  # a run saved before the field existed was trained without it
    assert rk.TrainConfig.from_saved(saved).angular is False
    assert rk.TrainConfig.from_dict(saved).angular is True  # a user's partial config: the default


#: the tiny runs' flags, as config fields
_TINY = {"n_train": 64, "n_eval": 16, "hidden": (8,)}


def _trained_config(tmp_path, *argv):
    """The config a tiny `robkinet train` run saved (:data:`_TINY`, 1 epoch)."""
    run = tmp_path / "run"
    assert main(["train", *argv, "--n-train", "64", "--n-eval", "16", "--hidden", "8",
                 "--out", str(run), "--overwrite", "--no-progress"]) == 0
    return load_config(run / "config.json")


def test_cli_trains_a_urdf_robot_with_the_urdf_recipe_where_no_flag_sets_a_field(tmp_path):
    from robkinet.scenarios import URDF_TRAIN_DEFAULTS

    urdf = ["--urdf", "example-robot-data:" + UR5[0], "--end-link", UR5[1]]
    recipe = dict(URDF_TRAIN_DEFAULTS)
    assert {k: getattr(rk.TrainConfig(), k) for k in recipe} != recipe  # it changes something
    got = _trained_config(tmp_path, *urdf, "--epochs", "1")
    assert {k: getattr(got, k) for k in recipe} == {**recipe, "epochs": 1}
    # every flag wins over the recipe, a value equal to TrainConfig's default included
    got = _trained_config(tmp_path, *urdf, "--epochs", "1", "--heads", "1", "--batch-size", "32",
                          "--lr", "0.003", "--no-redraw-targets", "--grad-pca", "2", "--bound", "clamp")
    assert ((got.heads, got.batch_size, got.lr, got.redraw_targets, got.grad_pca, got.bound)
            == (1, 32, 3e-3, False, 2, "clamp"))
    # so does a field a partial --config sets; a run's complete config.json sets every field
    partial = tmp_path / "partial.json"
    partial.write_text('{"heads": 2, "epochs": 1}')
    got = _trained_config(tmp_path, *urdf, "--config", str(partial))
    assert (got.heads, got.epochs, got.batch_size, got.redraw_targets) == (2, 1, 128, True)
    saved = tmp_path / "saved.json"
    saved.write_text(json.dumps({"config": rk.TrainConfig(epochs=1, heads=3).to_dict()}))
    got = _trained_config(tmp_path, *urdf, "--config", str(saved))
    assert got == rk.TrainConfig(epochs=1, heads=3, scenario=got.scenario, **_TINY)
    # a named scenario keeps TrainConfig's defaults
    got = _trained_config(tmp_path, "--scenario", "planar2", "--epochs", "1")
    assert got == rk.TrainConfig(epochs=1, **_TINY)


def test_train_help_gives_the_urdf_recipe_beside_each_default(capsys):
    from robkinet.scenarios import URDF_TRAIN_DEFAULTS

    with pytest.raises(SystemExit):
        main(["train", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for k, v in URDF_TRAIN_DEFAULTS.items():
        assert f"[{getattr(rk.TrainConfig(), k)}; URDF robots: {v}]" in text, k
