import math

import pytest
import torch

import robkinet as rk
from robkinet.kinematics import DHChain, compose, mount_offset
from robkinet.robots import UR10E_DH

from .conftest import BATCH_SHAPES, ROBOTS, fd_geometric_jacobian, make_robot, random_q


def test_planar2_closed_form():
    arm = rk.robot("planar2")
    q = random_q(arm, (50,))
    T = arm.forward(q)
    t1, t2 = q[:, 0], q[:, 1]
    x = 0.30 * torch.cos(t1) + 0.25 * torch.cos(t1 + t2)
    y = 0.30 * torch.sin(t1) + 0.25 * torch.sin(t1 + t2)
    assert torch.allclose(T[:, 0, 3], x, atol=1e-14) and torch.allclose(T[:, 1, 3], y, atol=1e-14)
    assert torch.allclose(T[:, 2, 3], torch.zeros_like(x))
    assert torch.allclose(torch.atan2(T[:, 1, 0], T[:, 0, 0]),
                          torch.atan2(torch.sin(t1 + t2), torch.cos(t1 + t2)), atol=1e-12)


def test_planar2_limits_match_design():
    lo, hi = rk.robot("planar2").joint_limits
    assert torch.allclose(lo, torch.tensor([-math.pi, -5 * math.pi / 6], dtype=torch.float64))
    assert torch.allclose(hi, torch.tensor([math.pi, 5 * math.pi / 6], dtype=torch.float64))


def test_ur10e_at_zero_matches_design():
    T = rk.robot("ur10e").forward(torch.zeros(6, dtype=torch.float64))
    expected = torch.tensor([-1.18425, -0.2907, 0.06085], dtype=torch.float64)
    assert torch.allclose(T[:3, 3], expected, atol=1e-12)


def test_ur10e_limits():
    lo, hi = rk.robot("ur10e").joint_limits
    want = torch.tensor([2, 2, 1, 2, 2, 2], dtype=torch.float64) * math.pi
    assert torch.equal(hi, want) and torch.equal(lo, -want)


def _pinocchio_ur10e():
    pin = pytest.importorskip("pinocchio")
    import numpy as np

    def dh(a, d, alpha):  # Tz(d) Tx(a) Rx(alpha), the fixed part of a standard DH row
        c, s = math.cos(alpha), math.sin(alpha)
        R = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
        return pin.SE3(R, np.array([a, 0.0, d]))

    model = pin.Model()
    parent, placement = 0, pin.SE3.Identity()
    for i in range(6):
        parent = model.addJoint(parent, pin.JointModelRZ(), placement, f"q{i + 1}")
        placement = dh(UR10E_DH["a"][i], UR10E_DH["d"][i], UR10E_DH["alpha"][i])
    return pin, model, placement  # placement: last joint → flange


def test_ur10e_against_pinocchio():
    pin, model, tool = _pinocchio_ur10e()
    data = model.createData()
    arm = rk.robot("ur10e")
    q = random_q(arm, (40,), seed=3)
    T = arm.forward(q)
    for k in range(len(q)):
        pin.forwardKinematics(model, data, q[k].numpy())
        ref = (data.oMi[6] * tool).homogeneous
        assert float((T[k] - torch.from_numpy(ref)).abs().max()) < 1e-9


def test_modified_dh_equals_standard_with_shifted_columns():
    # Tx(a)Rx(α) commutes, so a standard table equals a modified one whose (a, α) move
    # one row down (UR10e's last a and α are zero, so no tool transform is left over).
    std = rk.robot("ur10e")
    mod = DHChain(a=[0.0, *UR10E_DH["a"][:5]], d=UR10E_DH["d"],
                  alpha=[0.0, *UR10E_DH["alpha"][:5]], lower=UR10E_DH["lower"],
                  upper=UR10E_DH["upper"], modified=True)
    q = random_q(std, (20,), seed=4)
    assert torch.allclose(std.forward(q), mod.forward(q), atol=1e-12)


@pytest.mark.parametrize("name", [*ROBOTS, "ur10e-modified-dh"])
def test_closed_form_jacobians_match_finite_differences(name):
    chain = make_robot(name) if name in ROBOTS else None
    if chain is None:  # the modified-DH branch, on the UR10e table shifted as above
        chain = DHChain(a=[0.0, *UR10E_DH["a"][:5]], d=UR10E_DH["d"],
                        alpha=[0.0, *UR10E_DH["alpha"][:5]], lower=UR10E_DH["lower"],
                        upper=UR10E_DH["upper"], modified=True)
    q = random_q(chain, (12,), seed=5)
    T, J = chain.jacobian(q)
    assert J.shape == (12, 6, chain.dof) and torch.equal(T, chain.forward_unchecked(q))
    assert float((J - fd_geometric_jacobian(chain, q)).abs().max()) < 1e-7
    # the generic autodiff fallback (for user chains) agrees with the closed forms
    assert torch.allclose(rk.kinematics.Chain.jacobian(chain, q)[1], J, atol=1e-12)


@pytest.mark.parametrize("shape", BATCH_SHAPES)
def test_jacobian_takes_any_batch_shape_and_validates(any_robot, shape):
    q = random_q(any_robot, shape, seed=9)
    T, J = any_robot.jacobian(q)
    assert T.shape == (*shape, 4, 4) and J.shape == (*shape, 6, any_robot.dof)
    flat_T, flat_J = any_robot.jacobian(q.reshape(-1, any_robot.dof))
    assert torch.allclose(J.reshape(-1, 6, any_robot.dof), flat_J)
    with pytest.raises(rk.InvalidInputError):
        any_robot.jacobian(torch.full((2, any_robot.dof), float("nan"), dtype=torch.float64))


def test_ammr9_is_base_mount_arm():
    ammr, arm = rk.robot("ammr9"), rk.robot("ur10e")
    q = random_q(ammr, (16,), seed=5)
    psi, x, y = q[:, 0], q[:, 1], q[:, 2]
    c, s, z, o = torch.cos(psi), torch.sin(psi), torch.zeros_like(psi), torch.ones_like(psi)
    base = torch.stack([torch.stack([c, -s, z, x], -1), torch.stack([s, c, z, y], -1),
                        torch.stack([z, z, o, z], -1), torch.stack([z, z, z, o], -1)], -2)
    expected = compose(base, mount_offset(0.5), arm.forward(q[:, 3:]))
    assert torch.allclose(ammr.forward(q), expected, atol=1e-12)
    assert ammr.dof == 9 and ammr.joint_names[:3] == ("psi", "x", "y")


@pytest.mark.parametrize("shape", BATCH_SHAPES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_batch_shapes_and_dtypes(any_robot, shape, dtype):
    q = random_q(any_robot, shape, dtype=dtype)
    T = any_robot.forward(q)
    assert T.shape == (*shape, 4, 4) and T.dtype == dtype
    flat = any_robot.forward(q.reshape(-1, any_robot.dof)).reshape(*shape, 4, 4)
    assert torch.allclose(T, flat, atol=1e-6 if dtype == torch.float32 else 1e-12)
    assert torch.allclose(T[..., 3, :], torch.tensor([0, 0, 0, 1], dtype=dtype).expand(*shape, 4))


@pytest.mark.parametrize("name", ROBOTS)
def test_forward_gradcheck(name):
    robot = make_robot(name)
    q = random_q(robot, (3,), seed=6).requires_grad_()
    assert torch.autograd.gradcheck(robot.forward, (q,))


def test_bad_input_is_named():
    arm = rk.robot("ur10e")
    with pytest.raises(rk.InvalidInputError, match=r"q: expected shape \(\.\.\., 6\)"):
        arm.forward(torch.zeros(3, 5))
    with pytest.raises(rk.InvalidInputError, match="NaN or inf"):
        arm.forward(torch.tensor([0.0, float("nan"), 0, 0, 0, 0]))
    with pytest.raises(rk.UnknownNameError, match="valid: ammr9, planar2, ur10e"):
        rk.robot("ur5")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_forward_on_cuda_matches_cpu(any_robot):
    q = random_q(any_robot, (7,))
    T = any_robot.forward(q.cuda())
    assert T.device.type == "cuda" and torch.allclose(T.cpu(), any_robot.forward(q), atol=1e-12)
