"""``robkinet view --scene FILE``: a URDF robot's sampler checked against, and drawn with, a scene.

The scene is one box around a target's hand position, so every answer that reaches the target
collides with it. The CLI runs with ``serve`` replaced by a stand-in that keeps the sampler
(nothing is served, nothing blocks); the views run on free loopback ports.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

pytest.importorskip("viser")
pytest.importorskip("yourdfpy")
pytest.importorskip("pinocchio")

import robkinet as rk  # noqa: E402
import robkinet.view  # noqa: E402
from robkinet.cli import main  # noqa: E402
from robkinet.collision import Obstacle, Scene  # noqa: E402
from robkinet.errors import InvalidInputError  # noqa: E402
from robkinet.scenarios.shelf import PANDA_URDF  # noqa: E402
from robkinet.view import SamplerView, urdf_sampler, with_scene  # noqa: E402

#: side of the box around the target's hand position (m): an answer within 0.15 m collides
BOX = 0.3


@pytest.fixture(scope="module")
def panda():
    return rk.pretrained("panda")


@pytest.fixture(scope="module")
def labelled(panda):
    """A target ``(1, 4, 4)`` and the configuration ``(1, 7)`` it is the hand pose of."""
    return panda.scenario.sample_labelled(1, seed=5, dtype=torch.float64)


@pytest.fixture(scope="module")
def target(labelled):
    return labelled[0]


@pytest.fixture(scope="module")
def scene_file(target, tmp_path_factory):
    pose = torch.eye(4, dtype=torch.float64)
    pose[:3, 3] = target[0, :3, 3]
    path = tmp_path_factory.mktemp("scene") / "box.json"
    Scene([Obstacle.box([BOX] * 3, pose.tolist())]).to_json(path)
    return path


@pytest.fixture
def served(monkeypatch):
    """``robkinet view`` runs up to ``serve``; the sampler it would serve lands in the list."""
    samplers = []

    def fake_serve(sampler, host, port):
        samplers.append(sampler)
        return 0

    monkeypatch.setattr(robkinet.view, "serve", fake_serve)
    return samplers


def assert_obstacles_drawn(view, scene):
    assert len(view.obstacles) == len(scene)
    for handle, o in zip(view.obstacles, scene, strict=True):
        assert np.allclose(handle.position, o.matrix().numpy()[:3, 3])
        assert np.allclose(handle.dimensions, o.size)


def test_a_bare_urdf_view_draws_the_scene_and_labels_a_colliding_answer(target, scene_file,
                                                                        served):
    assert main(["view", "--urdf", PANDA_URDF[0], "--end-link", PANDA_URDF[1],
                 "--scene", str(scene_file), "--port", "0"]) == 0
    (sampler,) = served
    assert sampler.name == "rs" and sampler.scenario.collision.scene == Scene.from_json(scene_file)
    view = SamplerView(sampler, port=0)
    try:
        assert_obstacles_drawn(view, Scene.from_json(scene_file))
        answer = view.update(target)
        res = view.scenario.check(torch.as_tensor(answer.config)[None], target)
        assert not answer.ok and not bool(res.collision_free[0])
        pair = res.collision_pair[0]
        assert pair.endswith("obstacle 0 (box)") and answer.collision_pair == pair
        assert f"collides {pair}" in view.target_label.text  # the label on the page
        assert pair in view.gui_status.content                # and the panel's reason
    finally:
        view.stop()


def test_a_pretrained_panda_is_checked_against_the_scene(panda, labelled, scene_file, served):
    target, q = labelled  # q reaches the target exactly: ok without the scene
    assert bool(panda.scenario.check(q, target).ok[0]) and panda.scenario.collision is None
    assert main(["view", "--pretrained", "panda", "--scene", str(scene_file), "--port", "0"]) == 0
    (sampler,) = served
    scn = sampler.scenario
    assert scn.collision.scene == Scene.from_json(scene_file)
    assert scn.robot.joint_names == panda.scenario.robot.joint_names
    # the same network: every head proposes what the shipped sampler's does
    assert torch.equal(sampler.propose_many(target, sampler.heads),
                       panda.propose_many(target, panda.heads))
    res = scn.check(q, target)  # the same answer, its hand inside the box
    assert not bool(res.ok[0]) and not bool(res.collision_free[0])
    view = SamplerView(sampler, port=0, refine=False)
    try:
        assert_obstacles_drawn(view, Scene.from_json(scene_file))
        answer = view.update(target)
        assert not answer.ok
        colliding = [(i, a) for i, a in enumerate(answer.alternatives) if a.collision_pair]
        assert colliding  # heads that reach the target collide, and their ghosts say with what
        for i, alt in colliding:
            assert not alt.ok and f"collides {alt.collision_pair}" in view.ghost_labels[i].text
    finally:
        view.stop()


def test_a_sampler_with_a_scene_gets_the_given_one_instead(scene_file):
    shelf = rk.pretrained("panda-shelf")
    assert len(shelf.scenario.collision.scene) > 1
    rebuilt = with_scene(shelf, scene_file)
    assert rebuilt.scenario.collision.scene == Scene.from_json(scene_file)


def test_scene_on_a_robot_that_is_not_a_urdf_chain_is_one_line(scene_file, served, capsys):
    assert main(["view", "--pretrained", "planar2", "--scene", str(scene_file)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("robkinet: error: --scene needs a URDF robot; planar2 is a PlanarChain, not a "
                   "URDF chain"), err
    assert not served


def bad_scene(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"obstacles": [{"type": "box", "size": [0.1, -0.1, 0.1],
                                               "pose": np.eye(4).tolist()}]}))
    return path


@pytest.mark.parametrize(("source", "make_file"), [
    (["--urdf", PANDA_URDF[0], "--end-link", PANDA_URDF[1]], lambda tmp: tmp / "missing.json"),
    (["--urdf", PANDA_URDF[0], "--end-link", PANDA_URDF[1]], bad_scene),
    (["--pretrained", "panda"], bad_scene),
], ids=["urdf-missing-file", "urdf-invalid-field", "pretrained-invalid-field"])
def test_a_bad_scene_file_gives_the_loaders_error(source, make_file, tmp_path, served, capsys):
    path = make_file(tmp_path)
    with pytest.raises(InvalidInputError) as loader:
        Scene.from_json(path)
    assert ("field 'size'" if path.exists() else "cannot be read") in str(loader.value)
    assert main(["view", *source, "--scene", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"robkinet: error: {loader.value}" and len(err.splitlines()) == 1
    assert not served


def test_urdf_sampler_without_a_scene_checks_no_collisions():
    assert urdf_sampler(*PANDA_URDF).scenario.collision is None
