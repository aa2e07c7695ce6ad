import math

import numpy as np
import pytest
import torch

import robkinet as rk
from robkinet.kinematics import make_transform, rot_z
from robkinet.shapes import ARM_SIZES, Cylinder, dh_arm_shapes, pack_shapes


@pytest.mark.parametrize("name", ["ammr9", "ur10e"])
def test_arm_solids_follow_the_dh_frames_to_the_fk(name):
    robot = rk.robot(name)
    lo, hi = robot.joint_limits
    g = torch.Generator().manual_seed(0)
    for _ in range(5):
        q = (lo + (hi - lo) * torch.rand(robot.dof, generator=g, dtype=lo.dtype)).double()
        s = dh_arm_shapes(robot, q.numpy())
        arm = robot.arm if name == "ammr9" else robot
        assert np.allclose(s.frames[-1], robot.forward(q).numpy(), atol=1e-12)
        # one unbroken chain of rods, each as long as its DH offset, from the mount to the tool
        assert len(s.rods) == 2 * arm.dof and np.allclose(s.rods[0][0], s.frames[0][:3, 3])
        for i in range(arm.dof):
            (a0, a1), (b0, b1) = s.rods[2 * i], s.rods[2 * i + 1]
            assert np.allclose(a1, b0) and np.allclose(b1, s.frames[i + 1][:3, 3])
            assert math.isclose(np.linalg.norm(a1 - a0), abs(float(arm.d[i])), abs_tol=1e-12)
            assert math.isclose(np.linalg.norm(b1 - b0), abs(float(arm.a[i])), abs_tol=1e-12)
            # each joint's cylinder turns about its axis: the z axis of the frame before it
            assert np.allclose(s.joints[i].axis, s.frames[i][:3, 2])
        # the flange's outer face is the tool frame
        assert np.allclose(s.flange.ends[1], s.frames[-1][:3, 3], atol=1e-12)
        if name == "ammr9":  # the base box stands on the floor under the base pose, turned by psi
            assert np.allclose(s.base.center[:2], q[1:3].numpy()) and s.base.center[2] > 0
            assert np.allclose(s.base.R[:2, 0], [math.cos(q[0]), math.sin(q[0])])
            assert math.isclose(s.base.center[2] * 2, s.base.size[2])
            assert tuple(s.base.size[:2]) == ARM_SIZES["base_xy"]
        else:
            assert s.base is None


def test_pack_solids_stand_on_the_floor_in_the_pack_frame():
    T = make_transform(rot_z(torch.tensor(0.7, dtype=torch.float64)),
                       torch.tensor([1.0, -2.0, 0.0], dtype=torch.float64)).numpy()
    bolts = np.tile(np.eye(4), (2, 1, 1))
    bolts[:, :3, 3] = [[1.1, -1.9, 0.8], [0.9, -2.2, 0.85]]
    p = pack_shapes(T, (1.6, 1.0), (0.1, 0.0), 0.8, bolts)
    assert np.allclose(p.box.center, T[:3, :3] @ [0.1, 0.0, 0.4] + T[:3, 3])
    assert np.allclose(p.box.R, T[:3, :3]) and np.allclose(p.box.size, [1.6, 1.0, 0.8])
    for stud, head, B in zip(p.studs, p.heads, bolts, strict=True):
        assert math.isclose(stud.ends[0][2], 0.8) and stud.ends[1][2] >= B[2, 3]  # lid to head
        assert np.allclose(head.ends[1], B[:3, 3])  # the head's top at the bolt pose


def test_a_rod_between_two_points():
    c = Cylinder.between(np.zeros(3), np.array([0.0, 3.0, 4.0]), 0.1)
    assert math.isclose(c.length, 5.0) and np.allclose(c.axis, [0, 0.6, 0.8])
    assert np.allclose(c.ends[0], 0) and np.allclose(c.ends[1], [0, 3, 4])
    assert Cylinder.between(np.ones(3), np.ones(3), 0.1) is None
