"""Property-based tests (hypothesis) over the public API: shapes, bad values, invariants."""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import robkinet as rk
from robkinet.kinematics import compose, invert, pose_error
from robkinet.kinematics.ur_ik import ur_ik
from robkinet.methods import METHOD_NAMES

from .conftest import ROBOTS as ROBOT_NAMES
from .conftest import SCENARIOS as SCENARIO_NAMES
from .conftest import make_robot

ROBOTS = {name: make_robot(name) for name in ROBOT_NAMES}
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
@given(n=st.integers(0, 4), name=st.sampled_from(SCENARIO_NAMES))
def test_check_handles_empty_and_small_batches(n, name):
    scn = rk.scenario(name)
    T = scn.sample_targets(n, seed=n)
    res = scn.check(torch.zeros(n, scn.out_dim), T)
    assert res.ok.shape == (n,) and res.ok.dtype == torch.bool


@FAST
@given(bad=st.sampled_from([math.nan, math.inf]), name=st.sampled_from(SCENARIO_NAMES),
       method=st.sampled_from(METHOD_NAMES))
def test_samplers_refuse_non_finite_targets(bad, name, method):
    scn = SCENARIOS[name]
    s = SETUP[method, name]
    T = scn.sample_targets(3, seed=0)
    T[1, 0, 3] = bad
    with pytest.raises(rk.InvalidInputError, match="targets: contains NaN or inf"):
        s.sample(T)


# -- fuzzing the public API: every input either works or raises InvalidInputError -------------
# (issue 8) Any other exception is a crash. Kinds of bad input: wrong dtypes (int8/int64/uint8 are
# converted; bool, float16, bfloat16, complex refused), NaN/±inf, huge finite values, wrong and
# zero-sized shapes, non-rigid "poses", non-array objects.

SCENARIOS = {name: rk.scenario(name) for name in SCENARIO_NAMES}
#: every registered method set up (untrained) on every scenario
SETUP = {(m, name): rk.make_sampler(m).setup(scn, rk.TrainConfig(scenario=name, method=m,
                                                                 hidden=(8,)))
         for m in METHOD_NAMES for name, scn in SCENARIOS.items()}
SAMPLERS = {"pretrained planar2": rk.pretrained("planar2"),
            "rs ammr-dc": rk.make_sampler("rs").setup(SCENARIOS["ammr-dc"],
                                                      rk.TrainConfig(scenario="ammr-dc"))}
ARM = ROBOTS["ur10e"]
FUZZ = settings(max_examples=40, deadline=None)
NP_DTYPES = ["float64", "float32", "float16", "int64", "int8", "uint8", "bool", "complex128"]
REFUSED = {torch.bool: "boolean", torch.float16: "too coarse", torch.bfloat16: "too coarse",
           torch.complex64: "complex", torch.complex128: "complex"}
WILD = st.floats(allow_nan=True, allow_infinity=True, width=16)


def _wild_arrays(trailing=()):
    """numpy arrays of any dtype above, any (possibly empty) batch shape, the given trailing dims,
    values including NaN, ±inf and extremes of their dtype."""
    def build(dtype, batch):
        return hnp.arrays(dtype, (*batch, *trailing), elements=None if dtype.kind in "iub"
                          else WILD.map(lambda v: complex(v, 1.0) if dtype.kind == "c" else v))
    return st.tuples(st.sampled_from(NP_DTYPES).map(np.dtype),
                     hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=4)
                     ).flatmap(lambda a: build(*a))


def _valid_poses(n, seed):
    return SCENARIOS["planar2"].sample_targets(n, seed=seed, dtype=torch.float64)


@st.composite
def _damaged_poses(draw):
    """Rigid poses ``(n, 4, 4)`` with one kind of damage (or none): a cast, a NaN/inf, a huge
    translation, a sheared rotation, a wrong last row, an extra batch dimension, a wrong shape,
    a Python list."""
    n = draw(st.integers(0, 4))
    T = _valid_poses(n, draw(st.integers(0, 100)))
    kind = draw(st.sampled_from(["none", "dtype", "nonfinite", "huge", "shear", "last row",
                                 "batch", "shape", "list"]))
    if n == 0 and kind in ("nonfinite", "shear", "last row"):
        kind = "none"  # nothing to damage
    if kind == "dtype":
        T = T.to(draw(st.sampled_from([torch.float32, torch.float16, torch.bfloat16, torch.int64,
                                       torch.bool, torch.complex64])))
    elif kind == "nonfinite" and n:
        T[draw(st.integers(0, n - 1)), draw(st.integers(0, 3)), draw(st.integers(0, 3))] = \
            draw(st.sampled_from([math.nan, math.inf, -math.inf]))
    elif kind == "huge":
        T[:, :3, 3] *= draw(st.sampled_from([1e3, 1e12, 1e20, 1e38, 1e300]))
    elif kind == "shear" and n:
        T[:, 0, 1] += 0.1
    elif kind == "last row" and n:
        T[:, 3, 0] = 1.0
    elif kind == "batch":
        T = T[:, None]
    elif kind == "shape":
        T = T[..., :3, :]
    elif kind == "list":
        T = T.tolist() if n else T  # an empty list has no pose shape
    return T, kind


def _refused_or_works(fn, *args):
    """Call ``fn``: True if it returned, False if it raised InvalidInputError (anything else fails
    the test as a crash); the message must be one line."""
    try:
        fn(*args)
        return True
    except rk.InvalidInputError as exc:
        assert "\n" not in str(exc) and str(exc)
        return False


@FUZZ
@given(name=st.sampled_from(sorted(ROBOTS)), data=st.data())
def test_forward_never_crashes_on_wild_arrays(name, data):
    robot = ROBOTS[name]
    q = data.draw(_wild_arrays((robot.dof,)) | _wild_arrays())
    if _refused_or_works(robot.forward, q):
        t = torch.as_tensor(q)
        assert t.dtype not in REFUSED and t.shape[-1:] == (robot.dof,)
        assert bool(torch.isfinite(t).all())


@FUZZ
@given(name=st.sampled_from(sorted(SCENARIOS)), poses=_damaged_poses(), data=st.data())
def test_scenario_methods_never_crash_on_damaged_input(name, poses, data):
    scn = SCENARIOS[name]
    T, kind = poses
    n = len(T)
    configs = data.draw(st.one_of(
        st.just(torch.zeros(n, scn.out_dim, dtype=torch.float64)),
        _wild_arrays((scn.out_dim,)), _wild_arrays()))
    # float32 keeps a pose a pose; int64 truncates its rotation (fine only when there is none)
    sane = kind in ("none", "huge") or (kind == "dtype" and (
        T.dtype == torch.float32 or (T.dtype == torch.int64 and n == 0)))
    assert _refused_or_works(scn.features, T) == (sane or kind in ("list", "batch"))
    for fn in (scn.check, scn.loss, scn.task_error):
        _refused_or_works(fn, configs, T)
    if sane and n:
        res = scn.check(torch.zeros(n, scn.out_dim, dtype=torch.float64), T)
        assert res.ok.shape == (n,) and len(res.reasons()) == n
        if kind == "huge":  # unreachable is data, not an error
            assert not bool(res.ok.any()) and all("position error" in r for r in res.reasons())


@FUZZ
@given(label=st.sampled_from(sorted(SAMPLERS)), poses=_damaged_poses(),
       attempts=st.sampled_from([1, 2, 0, -1, 2.5, "3", True]))
def test_sampler_sample_never_crashes(label, poses, attempts):
    sampler = SAMPLERS[label]
    T, kind = poses
    if _refused_or_works(sampler.sample, T, attempts):
        configs, ok = sampler.sample(T, attempts)
        assert configs.shape == (len(T), sampler.scenario.out_dim) and ok.shape == (len(T),)
        assert bool(torch.isfinite(configs).all())
        if kind == "huge" and len(T):
            assert not bool(ok.any())
    else:  # refused: bad attempts, damage, or a translation beyond float32 (the sampler's dtype)
        assert not (kind == "none" and type(attempts) is int and attempts >= 1)


@FUZZ
@given(poses=_damaged_poses(), chain=st.sampled_from(["ur10e", "planar2", "ammr9"]))
def test_ur_ik_never_crashes(poses, chain):
    T, kind = poses
    if _refused_or_works(ur_ik, ROBOTS[chain], T):
        assert chain == "ur10e"
        Q, ok = ur_ik(ROBOTS[chain], T)
        batch = torch.as_tensor(T).shape[:-2]
        assert Q.shape == (*batch, 8, 6) and ok.shape == (*batch, 8)
        if kind == "huge":
            assert not bool(ok.any())


@FUZZ
@given(name=st.sampled_from(sorted(ROBOTS)), dtype=st.sampled_from(sorted(REFUSED, key=str)))
def test_refused_dtypes_are_named(name, dtype):
    robot = ROBOTS[name]
    q = torch.zeros(2, robot.dof).to(dtype)
    with pytest.raises(rk.InvalidInputError, match=f"^q: .*{REFUSED[dtype]}"):
        robot.forward(q)
    with pytest.raises(rk.InvalidInputError, match=REFUSED[dtype]):
        SCENARIOS["planar2"].check(torch.zeros(1, 2).to(dtype), _valid_poses(1, 0))


@FUZZ
@given(name=st.sampled_from(sorted(ROBOTS)), shape=shapes, seed=st.integers(0, 2**16),
       dtype=st.sampled_from([torch.int8, torch.int32, torch.int64, torch.uint8]))
def test_integer_joints_are_converted_not_refused(name, shape, seed, dtype):
    robot = ROBOTS[name]
    q = torch.randint(0, 7, (*shape, robot.dof), generator=torch.Generator().manual_seed(seed))
    T = robot.forward(q.to(dtype))
    assert T.dtype == torch.get_default_dtype() and torch.equal(T, robot.forward(q.float()))


@FUZZ
@given(name=st.sampled_from(sorted(ROBOTS)), scale=st.sampled_from([1e6, 1e12, 1e18]),
       seed=st.integers(0, 2**16))
def test_huge_finite_joints_give_finite_rigid_poses(name, scale, seed):
    robot = ROBOTS[name]
    q = scale * torch.randn(3, robot.dof, generator=torch.Generator().manual_seed(seed),
                            dtype=torch.float64)
    lo, hi = robot.joint_limits
    if name == "ammr9":  # base x, y are metres: keep them reasonable, spin the joints
        q[:, 1:3] = 0.0
    T = robot.forward(q)
    assert bool(torch.isfinite(T).all())
    R = T[..., :3, :3]
    assert float((R.transpose(-1, -2) @ R - torch.eye(3, dtype=torch.float64)).abs().max()) < 1e-9


@FUZZ
@given(name=st.sampled_from(sorted(SCENARIOS)), batch=shapes)
def test_features_and_ik_take_any_batch_shape(name, batch):
    scn = SCENARIOS[name]
    T = _valid_poses(math.prod(batch), 1).reshape(*batch, 4, 4)
    assert scn.features(T).shape == (*batch, scn.feature_dim)
    Q, ok = ur_ik(ARM, ARM.forward(torch.zeros(*batch, 6, dtype=torch.float64)))
    assert Q.shape == (*batch, 8, 6) and ok.shape == (*batch, 8)


@FUZZ
@given(name=st.sampled_from(sorted(SCENARIOS)))
def test_empty_batches_everywhere(name):
    scn = SCENARIOS[name]
    T0, C0 = _valid_poses(0, 0), torch.zeros(0, scn.out_dim, dtype=torch.float64)
    assert scn.loss(C0, T0).shape == (0,) and scn.features(T0).shape == (0, scn.feature_dim)
    pos, rot = scn.task_error(C0, T0)
    assert pos.shape == rot.shape == (0,)
    assert scn.check(C0, T0).accuracy == 0.0
    Q, ok = ur_ik(ARM, T0)
    assert Q.shape == (0, 8, 6) and ok.shape == (0, 8)
    configs, ok = SAMPLERS["pretrained planar2"].sample(T0)
    assert configs.shape == (0, 2) and ok.shape == (0,)
    with pytest.raises(rk.InvalidInputError, match="n >= 1"):
        rk.evaluate(SAMPLERS["pretrained planar2"], T0)


@FUZZ
@given(n=st.sampled_from([-1, 2.5, "3", None, True]), dtype=st.sampled_from(
    [None, torch.float16, torch.int64, "float32"]))
def test_sample_targets_checks_its_arguments(n, dtype):
    with pytest.raises(rk.InvalidInputError, match="^(n|dtype): "):
        SCENARIOS["planar2"].sample_targets(n, dtype=dtype)


# -- kinematics invariants ----------------------------------------------------------------------

def _random_poses(seed, n=6):
    q = torch.randn(n, 6, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    return ARM.forward(q)


@FUZZ
@given(seed=st.integers(0, 2**16), other=st.integers(1, 2**16))
def test_pose_error_is_zero_iff_the_poses_are_equal_and_symmetric(seed, other):
    A, B = _random_poses(seed), _random_poses(seed + other)
    pos, rot = pose_error(A, B)
    assert bool(((pos > 0) | (rot > 0)).all())  # different random poses are never both zero
    pos_ba, rot_ba = pose_error(B, A)
    assert torch.allclose(pos, pos_ba, atol=0) and torch.allclose(rot, rot_ba, atol=1e-9)
    C = A.clone()
    C[:, 0, 3] += 1e-9  # 1 nm off: the error sees it
    assert bool((pose_error(A, C)[0] > 0).all())


@FUZZ
@given(seed=st.integers(0, 2**16))
def test_se3_inverse_round_trips(seed):
    A, B = _random_poses(seed), _random_poses(seed + 1)
    assert torch.allclose(invert(invert(A)), A, atol=1e-12)
    assert torch.allclose(invert(compose(A, B)), compose(invert(B), invert(A)), atol=1e-12)
    assert torch.allclose(compose(invert(A), A), torch.eye(4, dtype=torch.float64).expand_as(A),
                          atol=1e-12)


@FUZZ
@given(seed=st.integers(0, 2**16))
def test_planar2_fk_of_closed_form_ik_is_the_identity_where_reachable(seed):
    scn = SCENARIOS["planar2"]
    T = scn.sample_targets(16, seed=seed, dtype=torch.float64)  # FK of in-limit joints: reachable
    sols = scn.solutions(T)  # (n, 2, 2): both elbows
    reached = scn.robot.forward(sols)[..., :3, 3]
    err = (reached - T[:, None, :3, 3]).norm(dim=-1)
    assert float(err.max()) < 1e-9
    ok = torch.stack([scn.check(sols[:, k], T).ok for k in range(2)], -1)
    assert bool(ok.any(-1).all())  # at least one elbow is inside the limits and passes the check


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**16))
def test_ammr_dc_labels_pass_the_check_and_fk_of_their_arm_reaches_the_bolt(seed):
    scn = SCENARIOS["ammr-dc"]
    T, base = scn.sample_labelled(4, seed=seed, dtype=torch.float64)
    assert bool(scn.check(base, T).ok.all())
    q9 = scn.full_configuration(base, T)
    pos, rot = pose_error(scn.robot.forward(q9), T)
    assert float(pos.max()) <= 1e-3 and float(rot.max()) <= math.radians(1.0)
