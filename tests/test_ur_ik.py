import torch

import robkinet as rk
from robkinet.kinematics import make_transform, pose_error, rot_x
from robkinet.kinematics.ur_ik import UR_BRANCHES, ur_ik, ur_ik_clamped

from .conftest import random_q

ARM = rk.robot("ur10e")


def _targets(n=500, seed=0):
    q = random_q(ARM, (n,), seed=seed)
    return q, ARM.forward(q)


def test_every_valid_branch_reaches_the_pose_to_1e9():
    _, T = _targets()
    Q, ok = ur_ik(ARM, T)
    assert Q.shape == (500, UR_BRANCHES, 6) and ok.shape == (500, UR_BRANCHES)
    err = (ARM.forward(Q.nan_to_num()) - T[:, None]).abs().amax((-1, -2))
    # 1e-9 away from the wrist singularity (sin θ5 = 0, where θ4 and θ6 are coupled and the
    # error grows as 1/|sin θ5|); 1e-7 for every branch of these 500 random poses
    generic = ok & (torch.sin(Q[..., 4]).abs() > 0.05)
    assert float(err[generic].max()) < 1e-9 and float(err[ok].max()) < 1e-7
    assert bool((ok.sum(-1) >= 2).all())  # the generating configuration's branch pair exists


def test_the_generating_configuration_is_one_of_the_branches():
    q, T = _targets(seed=1)
    Q, ok = ur_ik(ARM, T)
    d = torch.remainder(Q - q[:, None] + torch.pi, 2 * torch.pi) - torch.pi
    assert bool(((d.abs().amax(-1) < 1e-6) & ok).any(-1).all())


def test_generic_pose_has_eight_distinct_branches():
    q = torch.tensor([[0.3, -1.2, 1.0, -0.8, 1.1, 0.4]], dtype=torch.float64)
    Q, ok = ur_ik(ARM, ARM.forward(q))
    assert bool(ok.all())
    diffs = (Q[0, :, None] - Q[0, None]).abs().amax(-1) + torch.eye(8, dtype=torch.float64)
    assert float(diffs.min()) > 1e-3


def test_clamped_matches_where_reachable_and_measures_distance_elsewhere():
    _, T = _targets(seed=2)
    Q, ok = ur_ik(ARM, T)
    Qc, okc = ur_ik_clamped(ARM, T)
    assert torch.equal(ok, okc) and torch.allclose(Qc[ok], Q[ok])
    pos, _ = pose_error(ARM.forward(Qc), T[:, None])
    assert float(pos[ok].max()) < 1e-9
    far = make_transform(rot_x(torch.tensor(torch.pi, dtype=torch.float64)),
                         torch.tensor([3.0, 0.0, 0.5], dtype=torch.float64))
    Qf, okf = ur_ik_clamped(ARM, far[None])
    assert not bool(okf.any()) and torch.isfinite(Qf).all()
    pos_far, _ = pose_error(ARM.forward(Qf), far[None, None])
    assert float(pos_far.min()) > 1.0  # 3 m away, reach ~1.3 m


def test_gradients_match_finite_differences_away_from_singularities():
    q = torch.tensor([[0.3, -1.2, 1.0, -0.8, 1.1, 0.4]], dtype=torch.float64)
    T0 = ARM.forward(q)

    def f(p):
        T = T0.clone()
        T[..., :3, 3] = T0[..., :3, 3] + p
        return ur_ik(ARM, T)[0]

    p = torch.zeros(1, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(f, (p,))
