"""``robkinet view``: the page is served, a target is answered and drawn, Ctrl-C stops it.

Everything runs on loopback (127.0.0.1) with free ports; the scene is driven through viser's
Python API (the gizmo's pose, :meth:`SamplerView.update`), no browser needed.
"""

from __future__ import annotations

import math
import select
import signal
import socket
import subprocess
import sys
import time
import urllib.request

import numpy as np
import pytest
import torch

pytest.importorskip("viser")
pytest.importorskip("yourdfpy")

import robkinet as rk  # noqa: E402
from robkinet.cli import main  # noqa: E402
from robkinet.shapes import dh_arm_shapes  # noqa: E402
from robkinet.view import SamplerView  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def get(url: str, timeout: float = 5.0):
    with urllib.request.urlopen(url, timeout=timeout) as r:
        return r.status, r.read()


@pytest.fixture(scope="module")
def planar():
    view = SamplerView(rk.pretrained("planar2"), host="127.0.0.1", port=0, seed=0)
    yield view
    view.stop()


def test_the_page_is_served_on_loopback(planar):
    assert planar.host == "127.0.0.1" and planar.port > 0
    status, body = get(planar.url + "/")
    assert status == 200 and b"<html" in body.lower()


def test_a_gizmo_move_is_answered_and_the_robot_follows(planar):
    yaw = 0.4
    planar.gizmo.position = (0.3, 0.2, 0.07)  # off the arm's plane: projected onto z = 0
    planar.gizmo.wxyz = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    answer = planar.update_from_gizmo()
    T = answer.target
    assert T.shape == (1, 4, 4) and T.dtype == torch.float64
    assert torch.allclose(T[0, :3, 3], torch.tensor([0.3, 0.2, 0.0], dtype=torch.float64))
    assert math.isclose(math.atan2(T[0, 1, 0], T[0, 0, 0]), yaw, abs_tol=1e-9)
    q, ok = planar.sampler.sample(T, refine=planar.refine)
    assert np.array_equal(planar.robot.joint_state, q[0].numpy())  # what the page shows
    assert np.array_equal(planar.last_config, q[0].numpy()) and answer.ok == bool(ok[0])
    res = planar.scenario.check(q, T)
    assert answer.position_error == float(res.position_error[0]) and answer.reason == res.reasons()[0]
    # the scene nodes moved there: the elbow joint and the last link end at the FK
    l1 = float(planar.scenario.robot.lengths[0])
    elbow = l1 * np.array([math.cos(q[0, 0]), math.sin(q[0, 0]), 0.0])
    assert np.allclose(planar.robot.joints[1].position, elbow, atol=1e-6)
    rod = planar.robot.links[-1].handle
    tip = 2 * np.asarray(rod.position) - elbow
    assert np.allclose(tip, planar.scenario.robot.forward(q)[0, :3, 3].numpy(), atol=1e-6)
    assert "ms" in planar.gui_latency.content
    # the shipped planar2 has 8 heads: every one is a labelled ghost, best first
    assert planar.max_alternatives == planar.sampler.heads == 8 == len(answer.alternatives)
    alts, ok8 = planar.sampler.sample_many(T, 8, refine=planar.refine)
    assert [a.ok for a in answer.alternatives] == ok8[0].tolist()


def test_a_random_target_moves_the_gizmo_there(planar):
    T = planar.random_target()
    assert torch.equal(planar.last_answer.target, T) and planar.last_answer.ok
    assert np.allclose(planar.gizmo.position, T[0, :3, 3].numpy())


def test_panda_from_its_urdf_meshes_with_eight_ghosts():
    pytest.importorskip("pytorch_kinematics")
    sampler = rk.pretrained("panda")
    view = SamplerView(sampler, port=0, seed=1)
    try:
        assert view.alternatives == sampler.heads == 8 and len(view.ghosts) == 8
        T = sampler.scenario.sample_targets(1, seed=5, dtype=torch.float64)
        answer = view.update(T)
        q, _ = sampler.sample(T, refine=True)
        assert np.array_equal(view.robot.joint_state, q[0].numpy())
        assert np.array_equal(view.robot.cfg[:7], q[0].numpy())  # the URDF joints drawn
        alts, ok = sampler.sample_many(T, 8, refine=True)
        assert [a.ok for a in answer.alternatives] == ok[0].tolist()
        for i, ghost in enumerate(view.ghosts):
            assert np.array_equal(ghost.joint_state, alts[0, i].numpy())
            # drawn unless it is the answer itself (then only its label and tool marker)
            assert ghost.visible == (not torch.allclose(alts[0, i], q[0], rtol=0, atol=1e-9))
            assert view.ghost_labels[i].visible and view.ghost_tools[i].visible
            assert view.ghost_labels[i].text.startswith(f"#{i + 1} {'ok' if ok[0, i] else 'failed'}")
        view.alternatives = 3
        view.update(T)
        assert [g.visible for g in view.ghost_labels] == [True] * 3 + [False] * 5
        assert not any(g.visible for g in view.ghosts[3:])
    finally:
        view.stop()


def test_ammr_dc_shows_the_whole_configuration_with_the_tool_down():
    sampler = rk.pretrained("ammr-dc")
    view = SamplerView(sampler, port=0)
    try:
        bolt = sampler.scenario.sample_targets(1, seed=3, dtype=torch.float64)
        tilted = bolt[0].numpy().copy()
        tilt = np.array([[1, 0, 0], [0, math.cos(0.3), -math.sin(0.3)], [0, math.sin(0.3), math.cos(0.3)]])
        tilted[:3, :3] = tilted[:3, :3] @ tilt  # tilted about the tool x axis: only yaw counts
        answer = view.update(tilted)
        assert torch.allclose(answer.target, bolt, atol=1e-6)
        base, _ = sampler.sample(answer.target, refine=True)
        full = sampler.scenario.full_configuration(base, answer.target)
        assert view.last_config.shape == (9,) and np.array_equal(view.last_config, full[0].numpy())
        assert np.array_equal(view.robot.joint_state, full[0].numpy()) and answer.ok
        # the drawn flange frame is the robot's FK
        frames = view.robot.frames(view.robot.joint_state)
        fk = sampler.scenario.robot.forward(full)[0].numpy()
        assert np.allclose(frames[-1], fk, atol=1e-9)
        assert np.allclose(view.robot.base.position[:2], full[0, 1:3].numpy())
        # drawn from the solids the battery animation draws too
        solids = dh_arm_shapes(sampler.scenario.robot, view.robot.joint_state)
        for handle, joint in zip(view.robot.joints, solids.joints, strict=True):
            assert np.allclose(handle.position, joint.center)
        assert np.allclose(view.robot.flange.position, solids.flange.center)
        assert len(answer.alternatives) == 2
    finally:
        view.stop()


def test_view_flags_are_checked_in_one_line(capsys):
    assert main(["view", "--pretrained", "planar2", "--end-link", "panda_hand"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("robkinet: error:") and len(err.splitlines()) == 1
    with pytest.raises(SystemExit) as e:
        main(["view", "--help"])
    assert e.value.code == 0 and "--port" in capsys.readouterr().out


def test_the_cli_serves_and_stops_cleanly_on_sigint():
    port = free_port()
    # SIGINT at its default in the child, as in a terminal (a background job inherits "ignored")
    proc = subprocess.Popen(
        [sys.executable, "-m", "robkinet.cli", "view", "--pretrained", "planar2", "--port", str(port)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        # ready once it prints its address (the port opens a little earlier, mid set-up)
        ready, _, _ = select.select([proc.stdout], [], [], 60)
        assert ready, "no address printed within 60 s"
        first = proc.stdout.readline()
        assert f"http://127.0.0.1:{port}" in first, (first, proc.poll())
        assert get(f"http://127.0.0.1:{port}/")[0] == 200
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=15)
        assert time.monotonic() - t0 < 10
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode in (0, 130), err
    assert err.strip().splitlines() == ["robkinet view: stopped"], err


def test_a_collision_aware_sampler_shows_its_obstacles():
    pytest.importorskip("pinocchio")
    sampler = rk.pretrained("panda-shelf")
    view = SamplerView(sampler, port=0, seed=2)
    try:
        scene = sampler.scenario.collision.scene
        assert len(view.obstacles) == len(scene)  # boxes only: one handle each
        for handle, o in zip(view.obstacles, scene, strict=True):
            assert np.allclose(handle.position, o.matrix().numpy()[:3, 3])
            assert np.allclose(handle.dimensions, o.size)
        T = sampler.scenario.sample_targets(1, seed=4, dtype=torch.float64)
        answer = view.update(T)
        q, ok = sampler.sample(T, refine=True)
        assert np.array_equal(view.robot.joint_state, q[0].numpy()) and answer is not None
    finally:
        view.stop()
