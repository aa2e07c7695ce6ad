"""URDF scenarios with collisions: the exact check in ``ok``, collision-free targets, the spec."""

import json

import pytest
import torch

pytest.importorskip("pinocchio")
pytest.importorskip("pytorch_kinematics")

import robkinet as rk  # noqa: E402
from robkinet.collision import Obstacle, Scene  # noqa: E402
from robkinet.scenarios import urdf_spec  # noqa: E402

from .conftest import PANDA_URDF  # noqa: E402

HOME = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]


@pytest.fixture(scope="module")
def scene_at_the_hand():
    arm = rk.robot_from_urdf(*PANDA_URDF)
    T = arm.forward(torch.tensor([HOME], dtype=torch.float64))[0]
    return Scene([Obstacle.box([0.05, 0.05, 0.05], T.tolist())])


def test_spec_round_trips_collide_and_scene(tmp_path, scene_at_the_hand):
    assert urdf_spec(*PANDA_URDF, collide=True).endswith("#panda_hand#collide")
    scene_at_the_hand.to_json(tmp_path / "scene.json")
    spec = urdf_spec(*PANDA_URDF, scene="scene.json")
    assert spec.endswith("#scene=scene.json")
    scn = rk.scenario(spec, base_dir=tmp_path)
    assert scn.collision is not None and len(scn.collision.scene) == 1
    with pytest.raises(rk.InvalidInputError):
        rk.scenario(spec, base_dir=tmp_path / "elsewhere")  # a missing scene file is named


def test_ok_requires_collision_free_and_reasons_name_the_pair(scene_at_the_hand):
    plain = rk.scenario(urdf_spec(*PANDA_URDF))
    scn = rk.ReachScenario(plain.robot, scene=scene_at_the_hand)
    q = torch.tensor([HOME], dtype=torch.float64)
    T = plain.robot.forward(q)
    assert bool(plain.check(q, T).ok[0]) and plain.check(q, T).collision_free is None
    res = scn.check(q, T)
    assert not bool(res.ok[0]) and not bool(res.collision_free[0])
    assert res.position_error[0] < 1e-9 and "collision panda_" in res.reasons()[0]
    assert "mm deep" in res.reasons()[0] and float(res.collision_depth[0]) > 0


def test_targets_come_from_collision_free_configurations(scene_at_the_hand):
    scn = rk.ReachScenario(rk.robot_from_urdf(*PANDA_URDF), scene=scene_at_the_hand)
    T, q = scn.sample_labelled(64, seed=1, dtype=torch.float64)
    assert bool(scn.check(q, T).ok.all())
    free = scn.collision.check(q, distances=False).collision_free
    assert bool(free.all())
    # the plain scenario's draw with the same seed has colliding ones (self or the box): the
    # rejection is real
    plain = rk.scenario(urdf_spec(*PANDA_URDF))
    _, q0 = plain.sample_labelled(400, seed=1, dtype=torch.float64)
    assert not bool(scn.collision.check(q0, distances=False).collision_free.all())


def test_a_run_rebuilds_its_scene_from_the_run_directory(tmp_path, scene_at_the_hand):
    run = tmp_path / "run"
    run.mkdir()
    scene_at_the_hand.to_json(run / "scene.json")
    spec = urdf_spec(*PANDA_URDF, scene="scene.json")
    cfg = rk.TrainConfig(scenario=spec, method="rs", epochs=1, n_train=64, n_eval=16)
    rk.fit(rk.make_sampler("rs"), rk.scenario(spec, base_dir=run), cfg, out_dir=run, overwrite=True,
           progress=False)
    loaded = rk.load_run(run)
    assert loaded.scenario.collision is not None
    assert json.loads((run / "scene.json").read_text()) == scene_at_the_hand.to_dict()


def test_cli_train_with_a_scene_copies_it_into_the_run_and_evaluate_rebuilds_it(tmp_path,
                                                                                  scene_at_the_hand):
    from robkinet.cli import main

    scene_at_the_hand.to_json(tmp_path / "mine.json")
    run = tmp_path / "run"
    code = main(["train", "--urdf", PANDA_URDF[0], "--end-link",
                 PANDA_URDF[1], "--scene", str(tmp_path / "mine.json"), "--method", "rs",
                 "--epochs", "1", "--n-train", "32", "--n-eval", "8", "--no-progress",
                 "--out", str(run)])
    assert code == 0
    assert json.loads((run / "scene.json").read_text()) == scene_at_the_hand.to_dict()
    moved = tmp_path / "moved"
    run.rename(moved)  # the run finds its scene wherever it is
    assert rk.load_run(moved).scenario.collision is not None
    assert main(["train", "--scenario", "planar2", "--scene", str(tmp_path / "mine.json"),
                 "--out", str(tmp_path / "x")]) == 2
