"""Property-based tests (hypothesis) over the public API: shapes, bad values, invariants."""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import robkinet as rk
from robkinet.kinematics import invert, pose_error
from robkinet.kinematics.ur_ik import ur_ik

ROBOTS = {name: rk.robot(name) for name in ("planar2", "ur10e", "ammr9")}
shapes = st.lists(st.integers(0, 3), min_size=0, max_size=3).map(tuple)
FAST = settings(max_examples=25, deadline=None)


@FAST
@given(name=st.sampled_from(sorted(ROBOTS)), shape=shapes, seed=st.integers(0, 2**16),
       dtype=st.sampled_from([torch.float32, torch.float64]))
def test_forward_any_batch_shape(name, shape, seed, dtype):
    robot = ROBOTS[name]
    q = torch.randn(*shape, robot.dof, generator=torch.Generator().manual_seed(seed), dtype=dtype)
    T = robot.forward(q)
    assert T.shape == (*shape, 4, 4) and T.dtype == dtype and torch.isfinite(T).all()
    if T.numel():
        R = T[..., :3, :3].double()
        eye = torch.eye(3, dtype=torch.float64)
        assert float((R.transpose(-1, -2) @ R - eye).abs().max()) < 1e-5


@FAST
@given(name=st.sampled_from(sorted(ROBOTS)), bad=st.sampled_from([math.nan, math.inf, -math.inf]),
       where=st.integers(0, 8))
def test_non_finite_joints_are_refused(name, bad, where):
    robot = ROBOTS[name]
    q = torch.zeros(2, robot.dof, dtype=torch.float64)
    q[1, where % robot.dof] = bad
    with pytest.raises(rk.InvalidInputError, match="NaN or inf"):
        robot.forward(q)


@FAST
@given(name=st.sampled_from(sorted(ROBOTS)), extra=st.integers(1, 3))
def test_wrong_last_dimension_is_refused(name, extra):
    robot = ROBOTS[name]
    with pytest.raises(rk.InvalidInputError, match=f"expected shape \\(\\.\\.\\., {robot.dof}\\)"):
        robot.forward(torch.zeros(4, robot.dof + extra))


@FAST
@given(seed=st.integers(0, 2**16), scale=st.sampled_from([1e-3, 1.0, 1e3, 1e6]))
def test_pose_error_nonnegative_and_inverse_round_trips(seed, scale):
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(5, 6, generator=g, dtype=torch.float64)
    T = ROBOTS["ur10e"].forward(q)
    T[..., :3, 3] *= scale
    T2 = ROBOTS["ur10e"].forward(q.flip(0))
    pos, rot = pose_error(T, T2)
    assert bool((pos >= 0).all()) and bool((rot >= 0).all()) and bool((rot <= math.pi).all())
    p0, r0 = pose_error(T, T)
    assert float(p0.max()) == 0.0 and float(r0.max()) < 1e-7
    eye = torch.eye(4, dtype=torch.float64)
    assert torch.allclose(T @ invert(T), eye.expand_as(T), atol=1e-9 * max(1.0, scale))


@FAST
@given(seed=st.integers(0, 2**16))
def test_fk_of_ik_is_the_identity_where_reachable(seed):
    arm = ROBOTS["ur10e"]
    lo, hi = arm.joint_limits
    q = lo + (hi - lo) * torch.rand(8, 6, generator=torch.Generator().manual_seed(seed),
                                    dtype=torch.float64)
    T = arm.forward(q)
    Q, ok = ur_ik(arm, T)
    assert bool(ok.any(-1).all())
    err = (arm.forward(Q.nan_to_num()) - T[:, None]).abs().amax((-1, -2))
    assert float(err[ok].max()) < 1e-6


@FAST
@given(n=st.integers(0, 4), name=st.sampled_from(["planar2", "ammr-dc", "ammr-wbc"]))
def test_check_handles_empty_and_small_batches(n, name):
    scn = rk.scenario(name)
    T = scn.sample_targets(n, seed=n)
    res = scn.check(torch.zeros(n, scn.out_dim), T)
    assert res.ok.shape == (n,) and res.ok.dtype == torch.bool


@FAST
@given(bad=st.sampled_from([math.nan, math.inf]), name=st.sampled_from(["planar2", "ammr-dc"]))
def test_samplers_refuse_non_finite_targets(bad, name):
    scn = rk.scenario(name)
    s = rk.make_sampler("rs").setup(scn, rk.TrainConfig(scenario=name))
    T = scn.sample_targets(3, seed=0)
    T[1, 0, 3] = bad
    with pytest.raises(rk.InvalidInputError, match="targets: contains NaN or inf"):
        s.sample(T)
