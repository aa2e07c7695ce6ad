import math

import pytest
import torch

from robkinet.kinematics import (
    compose,
    invert,
    make_transform,
    pose_error,
    rot_x,
    rot_z,
    rotation_angle,
    translation,
)


def random_pose(shape, seed=0):
    g = torch.Generator().manual_seed(seed)
    a = torch.randn(*shape, 3, generator=g, dtype=torch.float64)
    p = torch.randn(*shape, 3, generator=g, dtype=torch.float64)
    R = rot_z(a[..., 0]) @ rot_x(a[..., 1]) @ rot_z(a[..., 2])
    return make_transform(R, p)


@pytest.mark.parametrize("shape", [(), (1,), (3, 5)])
def test_invert_round_trips(shape):
    T = random_pose(shape)
    eye = torch.eye(4, dtype=torch.float64).expand_as(T)
    assert torch.allclose(compose(T, invert(T)), eye, atol=1e-12)
    assert torch.allclose(invert(invert(T)), T, atol=1e-12)


def test_compose_translations_add():
    a = translation(torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64))
    b = translation(torch.tensor([-0.5, 0.25, 1.0], dtype=torch.float64))
    assert torch.allclose(compose(a, b)[:3, 3], torch.tensor([0.5, 2.25, 4.0], dtype=torch.float64))


@pytest.mark.parametrize("angle", [0.0, 1e-6, 0.3, math.pi / 2, 3.0, math.pi - 1e-7])
def test_rotation_angle_of_known_rotations(angle):
    t = torch.tensor(angle, dtype=torch.float64)
    assert abs(float(rotation_angle(rot_x(t))) - angle) < 1e-9
    assert abs(float(rotation_angle(rot_z(-t))) - angle) < 1e-9


def test_pose_error_zero_iff_equal_and_symmetric():
    A, B = random_pose((8,), seed=1), random_pose((8,), seed=2)
    pos, rot = pose_error(A, A)
    assert float(pos.abs().max()) == 0.0 and float(rot.max()) < 1e-11
    pab, rab = pose_error(A, B)
    pba, rba = pose_error(B, A)
    assert bool((pab > 0).all()) and bool((rab > 0).all())
    assert torch.allclose(pab, pba) and torch.allclose(rab, rba, atol=1e-12)
    assert torch.allclose(pab, (A[:, :3, 3] - B[:, :3, 3]).norm(dim=-1))


def test_pose_error_gradcheck():
    B = random_pose((3,), seed=4)

    def f(a):
        R = rot_z(a[:, 0]) @ rot_x(a[:, 1])
        pos, rot = pose_error(make_transform(R, a[:, 2:5]), B)
        return pos, rot

    a = torch.randn(3, 5, dtype=torch.float64, generator=torch.Generator().manual_seed(5))
    assert torch.autograd.gradcheck(f, (a.requires_grad_(),))


def test_exp_so3_matches_rot_z_and_log_so3_inverts_it():
    from robkinet.kinematics import exp_so3, log_so3, rot_z

    t = torch.linspace(-3.0, 3.0, 13, dtype=torch.float64)
    w = torch.stack([torch.zeros_like(t), torch.zeros_like(t), t], -1)
    assert torch.allclose(exp_so3(w), rot_z(t), atol=1e-12)
    assert torch.allclose(log_so3(exp_so3(w)), w, atol=1e-9)


def test_hat_and_vee_are_inverse_and_hat_is_the_cross_product():
    from robkinet.kinematics.transforms import hat_so3, vee_so3

    w, v = torch.randn(2, 7, 3, dtype=torch.float64)
    W = hat_so3(w)
    assert torch.allclose(W, -W.transpose(-1, -2)) and torch.equal(vee_so3(W), w)
    assert torch.allclose((W @ v[..., None])[..., 0], torch.linalg.cross(w, v), atol=1e-15)
