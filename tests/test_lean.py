"""The batch-1 fast path (robkinet.methods.lean + robkinet.kinematics.kernels): it answers what
the ordinary torch path answers, raises what it raises, and is really taken."""

from __future__ import annotations

import copy
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

import robkinet as rk
from robkinet.kinematics import DHChain
from robkinet.methods import lean
from robkinet.pretrained import PRETRAINED_NAMES
from robkinet.scenarios import HELD_OUT_SEED, Planar2
from robkinet.scenarios.base import ScenarioKernelSpec

N_TARGETS = 100
#: shipped samplers with a kernel form (a scenario with a collision model, panda-shelf, has none)
FAST = [n for n in PRETRAINED_NAMES if n != "panda-shelf"]
SRC = str(Path(__file__).resolve().parents[1] / "src")


@pytest.fixture(scope="module")
def samplers():
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = rk.pretrained(name)
        return cache[name]

    return get


def _fast(sampler, t, refine):
    """``sample`` through the fast path; fails unless the fast path answered."""
    before = lean.calls["lean"]
    out = sampler.sample(t, refine=refine)
    return out, lean.calls["lean"] - before


# -- parity with the ordinary path -------------------------------------------------------------
@pytest.mark.parametrize("name", FAST)
def test_the_fast_path_answers_what_the_torch_path_answers(name, samplers):
    pytest.importorskip("numba")
    torch.set_num_threads(1)
    s = samplers(name)
    T64 = s.scenario.sample_targets(N_TARGETS, seed=HELD_OUT_SEED, dtype=torch.float64)
    report = []
    for dtype in (torch.float32, torch.float64):
        T = T64.to(dtype)
        same_head, taken, restarts = 0, {False: 0, True: 0}, 0
        worst = {False: 0.0, True: 0.0}
        for i in range(N_TARGETS):
            t = T[i : i + 1]
            with lean.disabled():
                ref = {r: s.sample(t, refine=r) for r in (False, True)}
                heads = s.propose_many(t, s.heads)[0]  # every head, as the torch path has them
            torch_head = int((heads - ref[False][0]).abs().amax(-1).argmin())
            assert torch.equal(heads[torch_head], ref[False][0][0])
            got = {}
            for r in (False, True):
                before = dict(lean.calls)
                got[r] = s.sample(t, refine=r)
                taken[r] += lean.calls["lean"] - before["lean"]
                restarts += lean.calls["restarts"] - before["restarts"]
                (q, ok), (q_ref, ok_ref) = got[r], ref[r]
                assert type(q) is torch.Tensor and q.dtype == q_ref.dtype == dtype
                assert q.shape == q_ref.shape == (1, s.scenario.out_dim) and q.is_contiguous()
                assert ok.dtype == ok_ref.dtype == torch.bool and ok.shape == ok_ref.shape == (1,)
                assert not q.requires_grad
                assert bool(ok) == bool(ok_ref), f"{name} {dtype} target {i} refine={r}: ok differs"
                lo, hi = s.scenario.limits_like(q.double())
                assert bool(((q.double() >= lo) & (q.double() <= hi)).all())  # inside in float64
                assert bool(ok) == bool(s.scenario.check(q, t).ok)  # ok is the float64 check
            lean_head = int((heads - got[False][0]).abs().amax(-1).argmin())
            if lean_head == torch_head:
                same_head += 1
                for r in (False, True):
                    d = float((got[r][0].double() - ref[r][0].double()).abs().max())
                    worst[r] = max(worst[r], d)
                    assert d <= 1e-5, f"{name} {dtype} target {i} refine={r}: |dq| = {d:.2e} rad"
        report.append(f"{dtype}: same head {same_head}/{N_TARGETS}, max |dq| {worst[False]:.1e} "
                      f"/ refined {worst[True]:.1e}, restarts {restarts}")
        assert same_head >= 0.98 * N_TARGETS, report[-1]
        assert taken[False] == N_TARGETS, f"the fast path answered {taken[False]} of {N_TARGETS}"
        assert taken[True] == N_TARGETS
    print(f"{name}: " + "; ".join(report))


def test_the_fast_path_is_taken_only_for_cpu_targets_and_one_attempt(samplers):
    pytest.importorskip("numba")
    s = samplers("planar2")
    T = s.scenario.sample_targets(20, seed=1)
    for call in (lambda: s.sample(T[:1], attempts=2), lambda: s.sample_many(T[:1], 1)):
        before = dict(lean.calls)
        call()
        assert lean.calls["lean"] == before["lean"]
    for t in (T, T[:1].tolist()):  # a batch, and a list the torch path validates first
        (_, _), taken = _fast(s, t, False)
        assert taken == len(t)
    (_, _), taken = _fast(s, T[:1], False)
    assert taken == 1
    with lean.disabled():
        (_, _), taken = _fast(s, T[:1], False)
    assert taken == 0 and lean.enabled()
    # out of reach: every refined head misses, the random restarts run (in the kernels) and fail
    far = s.scenario.target_from_values([0.9, 0.1]).float()
    before = dict(lean.calls)
    q, ok = s.sample(far, refine=True)
    assert lean.calls["lean"] == before["lean"] + 1
    assert lean.calls["restarts"] == before["restarts"] + 1
    with lean.disabled():
        q_ref, ok_ref = s.sample(far, refine=True)
    assert float((q - q_ref).abs().max()) < 1e-5 and torch.equal(ok, ok_ref) and not bool(ok)


@pytest.mark.parametrize("scenario", ["planar2", "ammr-wbc"])
@pytest.mark.parametrize("bound, activation, angular, heads",
                         [("sin", "silu", True, 3), ("tanh", "relu", False, 1),
                          ("clamp", "tanh", True, 2), ("clamp", "gelu", True, 1)])
def test_every_network_configuration_agrees_or_falls_back(scenario, bound, activation, angular,
                                                           heads):
    """Untrained networks of each head bound and activation (GELU has no numpy twin here: the
    ordinary path answers); refined only on planar2 (elsewhere an untrained network's misses
    all go to the random restarts, slow in torch)."""
    pytest.importorskip("numba")
    scn = rk.scenario(scenario)
    cfg = rk.TrainConfig(hidden=(32, 32), bound=bound, activation=activation, angular=angular,
                         heads=heads)
    s = rk.make_sampler("robkinet").setup(scn, cfg)
    T = scn.sample_targets(10, seed=9)
    answered = 0
    for i in range(len(T)):
        for refine in (False, True) if scenario == "planar2" else (False,):
            (q, ok), taken = _fast(s, T[i : i + 1], refine)
            answered += taken
            with lean.disabled():
                q_ref, ok_ref = s.sample(T[i : i + 1], refine=refine)
            assert torch.equal(ok, ok_ref) and q.dtype == q_ref.dtype
            if not refine:  # refined answers of an untrained network may end in other solutions
                assert float((q - q_ref).abs().max()) <= 1e-5
    assert (answered == 0) if activation == "gelu" else (answered >= len(T))


def test_the_one_target_kernels_features_are_torchs_bytes(samplers):
    """kernels._features_one (Plan.sample's features) gives the bytes of torch's
    ``features_unchecked`` cast to float32, for the pose features and both planar encodings, in
    both dtypes, the planar arm's origin (no pull) and targets far out of reach (pulled in)
    included; but the polar encoding's ``sqrt(1 - r)``, where torch's float32 square root is an
    ulp from the correctly rounded one the kernel takes."""
    pytest.importorskip("numba")
    from robkinet.scenarios.planar2 import Planar2

    cases = [samplers("kinova").scenario, rk.scenario("ammr-wbc"), Planar2("polar"),
             Planar2("xy")]
    for scn in cases:
        s = rk.make_sampler("robkinet").setup(scn, rk.TrainConfig(hidden=(8,), heads=2))
        plan = lean.plan(s)
        assert plan is not None
        for dtype in (torch.float32, torch.float64):
            T = scn.sample_targets(200, seed=3, dtype=dtype)
            if isinstance(scn, Planar2):
                T[:40, :2, 3] *= torch.linspace(0.0, 30.0, 40, dtype=dtype)[:, None]
            want = scn.features_unchecked(T).to(torch.float32).numpy()
            f32, fkind, feat = plan._propose_args[T.numpy().dtype.type][:3]
            got = np.stack([plan.k._features_one(T[i].numpy(), fkind, feat, f32)
                            for i in range(len(T))])
            assert got.dtype == np.float32 and got.shape == want.shape
            exact = slice(None) if got.shape[1] != 6 else slice(0, 5)
            assert got[:, exact].tobytes() == want[:, exact].tobytes(), (type(scn).__name__, dtype)
            if got.shape[1] == 6:  # sqrt(1 - r): torch's float32 sqrt is not IEEE's, 1 ulp off
                assert (np.abs(got[:, 5] - want[:, 5]) <= np.spacing(want[:, 5])).all()


@pytest.mark.parametrize("activation", ["silu", "relu", "tanh"])
def test_the_one_target_kernels_body_is_torchs_to_float32_rounding(activation, samplers):
    """kernels._body_one (the MLP of Plan.sample, sums in SIMD order) is within a few float32
    roundings of torch's body: against the float64 body, no more than 4 times torch's own
    float32 error plus 1e-6 of the largest output; weights scaled up so that the activations
    work far from zero."""
    pytest.importorskip("numba")
    scn = samplers("kinova").scenario
    s = rk.make_sampler("robkinet").setup(scn, rk.TrainConfig(hidden=(256, 64), heads=3,
                                                              activation=activation))
    with torch.no_grad():
        for p in s.net.parameters():
            p.mul_(3.0)
    plan = lean.plan(s)
    T = scn.sample_targets(100, seed=6, dtype=torch.float32)
    x = scn.features_unchecked(T).to(torch.float32)
    with torch.no_grad():
        want32 = s.net.body(x).numpy()
        want64 = copy.deepcopy(s.net.body).double()(x.double()).numpy()
    got = np.stack([plan.k._body_one(x[i].numpy(), plan.Ws, plan.bs, plan.acts)[0]
                    for i in range(len(x))])
    assert got.dtype == np.float32 and got.shape == want32.shape
    err, err_torch = np.abs(got - want64).max(), np.abs(want32 - want64).max()
    assert err <= 4 * err_torch + 1e-6 * np.abs(want64).max(), (activation, err, err_torch)


@pytest.mark.parametrize("bound, angular", [("sin", True), ("tanh", False), ("clamp", True)])
def test_a_batchs_compiled_head_is_the_torch_heads_to_an_ulp(bound, angular, samplers):
    """Plan.propose_batch (the body in torch, the head and the clamp into the limits in
    kernels.heads_batch, split over two threads) gives what the torch path's propose_many gives,
    within two float32 ulps (torch's float32 atan2 and sin are not libm's), outputs pushed onto
    the head's bounds and the limits included, in both dtypes; inside the limits; the same bytes
    on 1 and 2 threads."""
    pytest.importorskip("numba")
    cases = []
    for scenario in ("planar2", "ammr-wbc", "kinova"):
        scn = samplers(scenario).scenario if scenario == "kinova" else rk.scenario(scenario)
        s = rk.make_sampler("robkinet").setup(scn, rk.TrainConfig(hidden=(16, 16), bound=bound,
                                                                  angular=angular, heads=3))
        with torch.no_grad():
            for p in s.net.parameters():
                p.mul_(4.0)
        cases.append(s)
    threads = torch.get_num_threads()
    for s in [*cases, samplers("z1")]:
        plan = lean.plan(s)
        assert plan is not None and plan.head_consts is not None
        for dtype in (torch.float32, torch.float64):
            T = s.scenario.sample_targets(4 * lean.MIN_PER_THREAD + 3, seed=4, dtype=dtype)
            with torch.no_grad():
                with lean.disabled():  # the torch head
                    want = s.propose_many(T, s.heads)
                torch.set_num_threads(2)
                try:
                    got = plan.propose_batch(T)
                    torch.set_num_threads(1)
                    got1 = plan.propose_batch(T)
                finally:
                    torch.set_num_threads(threads)
            assert got.dtype == want.dtype == dtype and got.shape == want.shape
            assert torch.equal(got, got1)
            # an ulp of the largest term (an angle, a mid-range, a half-range: up to ~2 pi)
            ulp = np.spacing(np.maximum(np.abs(want.numpy()), 4.0).astype(np.float32))
            err = (got.double() - want.double()).abs().numpy()
            assert (err <= 2 * ulp).all(), (type(s.scenario).__name__, bound, dtype, err.max())
            inf = torch.full((s.scenario.out_dim,), math.inf, dtype=dtype)
            lo, hi = s.scenario.inside_limits(-inf), s.scenario.inside_limits(inf)
            assert bool(((got >= lo) & (got <= hi)).all())


# -- invalid input: the same errors --------------------------------------------------------------
def _bad_inputs(T):
    one = T[:1]
    nan = one.clone()
    nan[0, 0, 3] = float("nan")
    inf = one.clone()
    inf[0, 1, 1] = float("inf")
    row = one.clone()
    row[0, 3, 0] = 0.5
    skew = one.clone()
    skew[0, :3, 0] *= 1.001
    huge = one.double().clone()
    huge[0, 0, 3] = 1e300
    return {"nan": nan, "inf": inf, "bottom row": row, "not orthonormal": skew, "shape (4, 4)": one[0],
            "shape (1, 3, 4)": one[:, :3], "float16": one.half(), "bfloat16": one.bfloat16(),
            "int64": one.long(), "bool": one.bool(), "list": one.tolist(), "numpy": one.numpy(),
            "requires_grad": one.clone().requires_grad_(True), "huge float64": huge,
            "empty": T[:0], "string": "target"}


def _outcome(fn):
    try:
        q, ok = fn()
    except Exception as exc:  # noqa: BLE001 - the error itself is the outcome compared
        return f"{type(exc).__name__}: {exc}"
    return (q.dtype, tuple(q.shape), q.tolist(), ok.tolist())


@pytest.mark.parametrize("name", ["planar2", "panda"])
def test_invalid_input_gives_the_same_error_as_the_torch_path(name, samplers):
    pytest.importorskip("numba")
    s = samplers(name)
    T = s.scenario.sample_targets(2, seed=3)
    for what, x in _bad_inputs(T).items():
        for refine in (False, True):
            with lean.disabled():
                want = _outcome(lambda: s.sample(x, refine=refine))  # noqa: B023
            got = _outcome(lambda: s.sample(x, refine=refine))  # noqa: B023
            if isinstance(want, str) or isinstance(got, str):
                assert got == want, f"{what}: {got} != {want}"
            else:
                assert got[:2] == want[:2] and got[3] == want[3], what
                assert np.allclose(got[2], want[2], atol=1e-5), what
    for kwargs in ({"attempts": 0}, {"attempts": True}, {"attempts": 1.0}):
        with lean.disabled():
            want = _outcome(lambda: s.sample(T[:1], **kwargs))  # noqa: B023
        assert _outcome(lambda: s.sample(T[:1], **kwargs)) == want  # noqa: B023
        assert want.startswith("InvalidInputError")


def test_the_kernels_sincos_is_libms_to_1_2e_16():
    """kernels.sincos (the joints' sin and cos: one reduction by pi/2, fdlibm's polynomials)
    against math.sin / math.cos: within 1.2e-16 over joint ranges and beyond, every quadrant's
    edges (multiples of pi/4) included; libm's own values past the reduction's range, for inf
    and NaN."""
    pytest.importorskip("numba")
    from robkinet.kinematics import kernels

    rng = np.random.default_rng(3)
    xs = [*rng.uniform(-7.0, 7.0, 20_000), *rng.uniform(-1e-3, 1e-3, 2_000),
          *rng.uniform(-2e3, 2e3, 5_000), *(k * math.pi / 4 for k in range(-40, 41)),
          0.0, -0.0, 1e-300, -5e-324, math.nextafter(kernels.SINCOS_REDUCED, 0.0)]
    for x in xs:
        s, c = kernels.sincos(x)
        assert abs(s - math.sin(x)) <= 1.2e-16 and abs(c - math.cos(x)) <= 1.2e-16, x
    for x in (kernels.SINCOS_REDUCED, -3e7, 1e300):
        assert kernels.sincos(x) == (math.sin(x), math.cos(x))
    for x in (math.inf, -math.inf, math.nan):
        assert all(math.isnan(v) for v in kernels.sincos(x))


def test_a_batch_the_validity_kernel_passes_is_one_torchs_validation_passes(samplers):
    """kernels.plainly_valid_poses (the batch route's validation) is a hair stricter than
    Sampler._targets: poses pushed around each of its limits (last row, orthonormality, size)
    that the kernel passes, torch passes unchanged; NaN, inf, a wrong last row, a skewed
    rotation or a float32-overflowing value it leaves to torch (which raises for them)."""
    pytest.importorskip("numba")
    from robkinet.kinematics import kernels

    s = samplers("ur5")
    T = s.scenario.sample_targets(40, seed=8, dtype=torch.float64)
    assert kernels.plainly_valid_poses(T.numpy()) and kernels.plainly_valid_poses(T.float().numpy())
    g = torch.Generator().manual_seed(0)
    passed = 0
    scales = (1e-7, 5e-7, 1e-6, 2e-6, 1e-5, 2e-5, 5e-5, 1e-4, 2e-4)
    for part, scale in [(p, k) for p in ("last row", "rotation") for k in scales]:
        for dtype in (torch.float32, torch.float64):
            P = T.clone()
            if part == "last row":
                P[:, 3, :] += scale * torch.randn(len(P), 4, generator=g, dtype=torch.float64)
            else:
                P[:, :3, :3] += scale * torch.randn(len(P), 3, 3, generator=g, dtype=torch.float64)
            P = P.to(dtype)
            for i in range(len(P)):
                if kernels.plainly_valid_poses(P[i : i + 1].numpy()):
                    passed += 1
                    assert torch.equal(s._targets(P[i : i + 1]), P[i : i + 1])
    assert 0 < passed < 2 * 2 * len(scales) * len(T)  # both outcomes were tried
    beyond = T[:1].clone()
    beyond[0, 2, 3] = 3.45e38  # past float32's range, which the network works in
    for what, bad in [*_bad_inputs(T.float()).items(), ("past float32", beyond)]:
        if isinstance(bad, torch.Tensor) and bad.dim() == 3 and bad.numel() and bad.dtype in (
                torch.float32, torch.float64) and not bad.requires_grad:
            assert not kernels.plainly_valid_poses(bad.numpy()), what
            with pytest.raises(rk.InvalidInputError):
                s.sample(bad)


# -- kernels against the torch chains ------------------------------------------------------------
PRISMATIC_URDF = """<robot name="slider">
  <link name="base"/><link name="a"/><link name="b"/><link name="c"/><link name="tip"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="a"/>
    <origin xyz="0.1 0 0.2" rpy="0.3 -0.2 0.1"/><axis xyz="0 0.6 0.8"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="j2" type="prismatic"><parent link="a"/><child link="b"/>
    <origin xyz="0 0.3 0" rpy="0 0.5 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.2" upper="0.4" effort="1" velocity="1"/></joint>
  <joint name="fixed" type="fixed"><parent link="b"/><child link="c"/>
    <origin xyz="0 0 0.15" rpy="0.2 0 0"/></joint>
  <joint name="j3" type="continuous"><parent link="c"/><child link="tip"/>
    <origin xyz="0.05 0 0" rpy="0 0 0.4"/><axis xyz="0 0 1"/></joint>
</robot>"""


def _chains(tmp_path):
    pytest.importorskip("pytorch_kinematics")
    panda = ("example-robot-data:panda_description/urdf/panda.urdf", "panda_hand")
    (tmp_path / "slider.urdf").write_text(PRISMATIC_URDF)
    return {
        "planar": rk.robot("planar2"),
        "dh": rk.robot("ur10e"),
        "dh-modified": DHChain([0.0, 0.2, 0.1, 0.3], [0.1, 0.0, 0.2, 0.05], [0.3, -1.2, 0.7, 0.0],
                               [-3.0] * 4, [3.0] * 4, offset=[0.1, 0.0, -0.2, 0.3], modified=True),
        "dh-offsets": DHChain([0.0, 0.4, 0.3], [0.2, 0.0, 0.1], [1.5708, 0.0, -0.4], [-3.0] * 3,
                              [3.0] * 3, offset=[0.2, -0.7, 0.1]),
        "mobile-dh": rk.robot("ammr9"),
        "urdf": rk.robot_from_urdf(*panda),
        "urdf-prismatic": rk.robot_from_urdf(tmp_path / "slider.urdf", "tip"),
        "mobile-urdf": rk.robot_from_urdf(*panda, mobile=True, mount_height=0.3),
    }


def test_kernel_fk_and_jacobian_match_every_chain_type_to_1e_12(tmp_path):
    pytest.importorskip("numba")
    from robkinet.kinematics import kernels

    for name, chain in _chains(tmp_path).items():
        spec = chain.kernel_spec()
        assert spec is not None and spec.kind == "product", name
        arrays = kernels.chain_arrays(spec)
        g = torch.Generator().manual_seed(0)
        lo, hi = chain.joint_limits
        q = lo + (hi - lo) * torch.rand(40, chain.dof, generator=g, dtype=torch.float64)
        T_ref, J_ref = chain.jacobian(q)
        T_fk = np.stack([kernels.forward(row, *arrays) for row in q.numpy()])
        TJ = [kernels.jacobian(row, *arrays) for row in q.numpy()]
        assert np.abs(T_fk - chain.forward(q).numpy()).max() <= 1e-12, name
        assert np.abs(np.stack([t for t, _ in TJ]) - T_ref.numpy()).max() <= 1e-12, name
        assert np.abs(np.stack([j for _, j in TJ]) - J_ref.numpy()).max() <= 1e-12, name
    # the test can fail: a wrong constant shows
    spec = rk.robot("ur10e").kernel_spec()
    arrays = list(kernels.chain_arrays(spec))
    arrays[0] = arrays[0].copy()
    arrays[0][2, 0, 3] += 1e-9
    q0 = np.zeros(6)
    assert np.abs(kernels.forward(q0, *arrays) - rk.robot("ur10e").forward(torch.zeros(6)).numpy()
                  ).max() > 1e-12


@pytest.mark.parametrize(("name", "tol"), [("ur5", 1e-7), ("panda", 1e-6)])
def test_kernel_lm_takes_refines_steps_none_longer_than_max_step(name, tol):
    """kernels.lm (the fast path's LM) against refine (torch) from random starts: the same
    steps (the Panda, redundant, to 1e-6: its steps' self-motion parts are rounding magnified
    by 1/λ), and a first step never longer than max_step in norm, as the uncapped one is on
    most rows."""
    from robkinet.refine import refine

    s = rk.pretrained(name)
    plan, scn = s._plan(), s.scenario
    g = torch.Generator().manual_seed(5)
    lo, hi = scn.lower.double(), scn.upper.double()
    q = lo + (hi - lo) * torch.rand(2, 64, scn.out_dim, generator=g, dtype=torch.float64)
    T = scn.robot.forward(q[0])
    c_lo, c_hi, turn, rot, _, damp, ptol, rtol, max_step, _ = plan.lm_consts
    assert max_step == 1.0  # refine's default, read by the plan
    for iterations, cap in ((1, 0.3), (10, max_step), (1, math.inf)):
        got = np.stack([plan.k.lm(a, t, *plan.chain, c_lo, c_hi, turn, plan.region, rot,
                                  iterations, damp, ptol, rtol, cap)
                        for a, t in zip(q[1].numpy(), T.numpy(), strict=True)])
        want = refine(scn, q[1], T, iterations=iterations, max_step=cap).numpy()
        assert np.abs(got - want).max() <= tol, (iterations, cap)
        if iterations == 1:  # a full turn's joints wrap: the step is the shortest way round
            moved = got - q[1].numpy()
            moved = np.where(plan.turn, (moved + math.pi) % (2 * math.pi) - math.pi, moved)
            length = np.linalg.norm(moved, axis=1)
            if cap < math.inf:
                assert length.max() <= cap + 1e-12
            else:
                assert (length > 0.5).mean() > 0.5


def test_kernel_ur_ik_matches_the_torch_closed_form():
    pytest.importorskip("numba")
    from robkinet.kinematics import kernels
    from robkinet.kinematics.ur_ik import ur_ik_clamped

    arm = rk.robot("ur10e")
    g = torch.Generator().manual_seed(1)
    lo, hi = arm.joint_limits
    T = arm.forward(lo + (hi - lo) * torch.rand(100, 6, generator=g, dtype=torch.float64))
    T[50:, :3, 3] *= 1.4  # half of them out of reach: clamped branches
    Q_ref, _ = ur_ik_clamped(arm, T)
    dh = np.stack([arm.a.numpy(), arm.d.numpy(), torch.cos(arm.alpha).numpy(),
                   torch.sin(arm.alpha).numpy()])
    Q = np.stack([kernels.ur_ik_clamped(t, dh) for t in T.numpy()])
    assert np.abs(Q - Q_ref.numpy()).max() <= 1e-10


# -- when the fast path applies ----------------------------------------------------------------------
def test_specs_come_from_the_classes_and_overrides_opt_out():
    for name in ("planar2", "ammr-dc", "ammr-wbc"):
        spec = rk.scenario(name).kernel_spec()
        assert isinstance(spec, ScenarioKernelSpec) and spec.chain.kind == "product"
    assert rk.scenario("ammr-dc").kernel_spec().kind == "base-ur"

    class Shifted(Planar2):
        def features_unchecked(self, targets):
            return super().features_unchecked(targets) + 1

    assert Shifted().kernel_spec() is None
    scn = rk.scenario("planar2")
    scn.collision = object()  # a collision model: checked after the kernels (collision_route)
    assert isinstance(scn.kernel_spec(), ScenarioKernelSpec)
    with pytest.raises(ValueError, match="writable|read-only"):
        rk.robot("planar2").kernel_spec().pre[0, 0, 0] = 2.0


def test_a_changed_network_is_seen_and_an_unsupported_one_falls_back():
    pytest.importorskip("numba")
    s = rk.pretrained("planar2")
    t = s.scenario.sample_targets(1, seed=5)

    def agree():
        (q, ok), taken = _fast(s, t, False)
        with lean.disabled():
            q_ref, ok_ref = s.sample(t)
        assert torch.equal(ok, ok_ref) and float((q - q_ref).abs().max()) <= 1e-5
        return q, taken

    q0, taken = agree()
    assert taken == 1
    with torch.no_grad():  # in place: the plan's weights are views of the parameters
        s.net.body[-1].bias.add_(0.3)
    q1, taken = agree()
    assert taken == 1 and float((q1 - q0).abs().max()) > 1e-3
    state = s.state_dict()
    state["net"] = {k: v + 0.01 for k, v in state["net"].items()}
    s.load_state_dict(state)  # new values: the plan is dropped
    assert s._lean_plan is None
    q2, taken = agree()
    assert taken == 1 and float((q2 - q1).abs().max()) > 0
    s.net.double()  # float64 parameters: no fast path, the ordinary one still answers
    q3, taken = agree()
    assert taken == 0 and s._lean_plan is False


# -- import and switches -------------------------------------------------------------------------------
def _python(code, **env):
    env = {**os.environ, "PYTHONPATH": SRC, **env}
    run = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                         text=True, env=env, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    return run.stdout


def test_import_robkinet_does_not_import_numba_and_without_numba_sampling_works():
    out = _python("""
        import sys
        import robkinet as rk
        assert "numba" not in sys.modules, "import robkinet imported numba"
        sys.modules["numba"] = None  # as if it were not installed
        from robkinet.methods import lean
        s = rk.pretrained("planar2")
        T = s.scenario.sample_targets(1, seed=2)
        q, ok = s.sample(T, refine=True)
        assert bool(ok) and q.shape == (1, 2) and not lean.available()
        assert lean.calls == {"lean": 0, "restarts": 0}, lean.calls
        print("ok")
    """)
    assert out.strip() == "ok"


def test_the_environment_switch_turns_the_fast_path_off():
    out = _python("""
        from robkinet.methods import lean
        print(lean.enabled())
    """, ROBKINET_LEAN="0")
    assert out.strip() == "False"


def test_kernels_cache_in_a_temporary_folder_where_no_other_place_is_writable():
    pytest.importorskip("numba")
    out = _python("""
        import numba.core.caching as caching
        if not hasattr(caching.CacheImpl, "_locator_classes"):
            print("skip")
            raise SystemExit
        class Nowhere:  # neither next to the source nor in the user's cache directory
            @classmethod
            def from_function(cls, py_func, py_file):
                return None
        caching.CacheImpl._locator_classes = [caching.UserProvidedCacheLocator, Nowhere]
        import numba
        from robkinet.kinematics import kernels
        print(type(kernels.lm._cache).__name__, numba.config.CACHE_DIR)
    """, NUMBA_CACHE_DIR="")
    if out.strip() == "skip":
        pytest.skip("numba's cache locators have moved")
    kind, folder = out.split()
    assert kind == "FunctionCache" and "robkinet-numba" in folder


def _drained(n, threads, propose=True, answer=True):
    """What one thread draining a lean._Schedule of n targets on `threads` threads runs, in
    order: ("p" | "a", first, last)."""
    got = []
    schedule = lean._Schedule(n, threads, (lambda a, b: got.append(("p", a, b))) if propose
                              else None, (lambda a, b: got.append(("a", a, b))) if answer
                              else None)
    schedule.drain()
    assert schedule.take() is None
    return got


def test_a_batch_is_proposed_in_equal_parts_then_answered_in_shrinking_chunks_once_in_order():
    """lean._Schedule (a batch's work over its threads): the proposal first, in one equal part
    per thread covering [0, n) in order; then the answers, covering [0, n) exactly once in
    order, each chunk inside one proposed part, none below MIN_CHUNK (but a part's whole
    remainder), shrinking within a part but for a remainder joined to the last, the first a
    1 / (2 threads) share of the batch; answers alone without a proposal, a proposal alone
    without answers."""
    for n, threads in ((1000, 2), (71, 2), (64, 4), (5000, 3), (9, 2), (1003, 2)):
        got = _drained(n, threads)
        props = [(a, b) for k, a, b in got if k == "p"]
        answers = [(a, b) for k, a, b in got if k == "a"]
        assert got[:threads] == [("p", a, b) for a, b in props] and len(props) == threads
        assert props == [(round(i * n / threads), round((i + 1) * n / threads))
                         for i in range(threads)]
        assert answers[0][0] == 0 and answers[-1][1] == n
        assert all(a[1] == b[0] for a, b in zip(answers[:-1], answers[1:], strict=True))
        for a, b in props:
            sizes = [d - c for c, d in answers if a <= c < b]
            assert sum(sizes) == b - a and all(c < b or d <= b for c, d in answers if c < b)
            assert all(s >= lean.MIN_CHUNK for s in sizes) or sizes == [b - a]
            assert sizes[:-1] == sorted(sizes[:-1], reverse=True)
            assert len(sizes) < 2 or sizes[-1] < sizes[-2] + lean.MIN_CHUNK
        first = max(lean.MIN_CHUNK, -(-n // (2 * threads)))
        assert answers[0][1] in (first, props[0][1])
    got = _drained(500, 2, propose=False)
    assert {k for k, _, _ in got} == {"a"} and sum(b - a for _, a, b in got) == 500
    assert _drained(500, 2, answer=False) == [("p", 0, 250), ("p", 250, 500)]


def test_a_batch_on_threads_answers_a_stalled_threads_share_elsewhere_and_stops_on_a_failure():
    """lean._in_parts on 2 pool threads: while one thread's proposal is held up, the other
    answers every target of its own part, then the held part's once it is proposed; every
    target is answered once, after its proposal (also where one function is both stages). A
    proposal that raises raises from _in_parts, and its part is never answered."""
    import threading
    import time

    n = 200
    held = threading.Event()
    proposed, answered, lock = set(), [], threading.Lock()

    def propose(a, b):
        if a == 0:
            assert held.wait(10)
        with lock:
            proposed.update(range(a, b))

    def answer(a, b):
        with lock:
            assert set(range(a, b)) <= proposed
            answered.extend(range(a, b))
            if sorted(answered) == list(range(100, 200)):
                held.set()  # the other part done while this one was held

    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        start = time.perf_counter()
        lean._in_parts(n, propose, answer)
        assert time.perf_counter() - start < 10
        assert held.is_set() and sorted(answered) == list(range(n))
        seen = []

        def both(a, b):  # one function as both stages
            with lock:
                seen.extend(range(a, b))

        lean._in_parts(n, both, both)
        assert sorted(seen) == sorted(list(range(n)) * 2)

        def broken(a, b):
            if a == 0:
                time.sleep(0.05)
                raise RuntimeError("part 0")
            proposed.update(range(a, b))

        proposed.clear()
        answered.clear()
        with pytest.raises(RuntimeError, match="part 0"):
            lean._in_parts(n, broken, answer)
        assert not set(answered) & set(range(100))
    finally:
        torch.set_num_threads(threads)


@pytest.mark.parametrize("name", FAST)
def test_a_batch_goes_through_the_kernels_with_the_torch_paths_answers_on_any_thread_count(
        name, samplers):
    """The batch route (every head checked, ranked, refined, the other heads and the restarts in
    the kernels) answers what the torch path answers, and the same bits on 1 and 2 threads
    (the batch split in two)."""
    pytest.importorskip("numba")
    s = samplers(name)
    threads = torch.get_num_threads()
    for dtype in (torch.float32, torch.float64):
        T = s.scenario.sample_targets(2 * lean.MIN_PER_THREAD + 7, seed=12, dtype=dtype)
        if name == "planar2":  # out of reach: every head misses, the restarts run and fail
            T[5] = s.scenario.target_from_values([0.9, 0.1]).to(dtype)[0]
        for refine in (False, True):
            before = dict(lean.calls)
            torch.set_num_threads(1)
            try:
                q, ok = s.sample(T, refine=refine)
                torch.set_num_threads(2)
                q2, ok2 = s.sample(T, refine=refine)
            finally:
                torch.set_num_threads(threads)
            assert lean.calls["lean"] - before["lean"] == 2 * len(T)
            assert torch.equal(q, q2) and torch.equal(ok, ok2)
            with lean.disabled():
                q_ref, ok_ref = s.sample(T, refine=refine)
            assert q.dtype == q_ref.dtype == dtype and q.shape == q_ref.shape
            assert ok.dtype == torch.bool and torch.equal(ok, ok_ref), f"{name} {dtype} {refine}"
            assert float((q.double() - q_ref.double()).abs().max()) < 1e-5
            assert torch.equal(s.scenario.check(q, T).ok, ok)  # ok is the float64 check
            if name == "planar2" and refine:
                assert not bool(ok[5])
                assert lean.calls["restarts"] - before["restarts"] >= 2


def test_an_invalid_batch_gets_the_torch_paths_error(samplers):
    pytest.importorskip("numba")
    s = samplers("panda")
    T = s.scenario.sample_targets(5, seed=2, dtype=torch.float64)
    T[3, 0, 3] = float("nan")
    with pytest.raises(rk.InvalidInputError) as fast:
        s.sample(T, refine=True)
    with lean.disabled(), pytest.raises(rk.InvalidInputError) as ref:
        s.sample(T, refine=True)
    assert str(fast.value) == str(ref.value) and "nan" in str(fast.value).lower()


def test_the_kernels_lane_atan2_is_libms_to_4_5e_16():
    """kernels.atan2_lanes (the heads' angles, every head of a target in SIMD lanes) against
    math.atan2: within 4.5e-16 over magnitudes from 1e-13 to 1e13 and every octant's edges
    (|y| = |x|, |y| / |x| at the 0.66 switch); libm's exact values, signed zeros, for zeros,
    infinities and NaN; the float32 rounding (what the head keeps) equal almost everywhere."""
    pytest.importorskip("numba")
    from robkinet.kinematics import kernels

    rng = np.random.default_rng(5)
    n = 200_000
    Y = rng.standard_normal(n) * np.exp(rng.uniform(-30, 30, n))
    X = rng.standard_normal(n) * np.exp(rng.uniform(-30, 30, n))
    edges = np.array([1.0, -1.0, 0.66, -0.66, np.nextafter(0.66, 1), 1 / 0.66, 1e-300, 1e300])
    Y = np.concatenate([Y, edges, -edges, edges, -edges])
    X = np.concatenate([X, np.ones(16), -np.ones(16)])
    got = kernels.atan2_lanes(Y, X)
    want = np.array([math.atan2(y, x) for y, x in zip(Y, X, strict=True)])
    assert np.abs(got - want).max() <= 4.5e-16
    assert (got.astype(np.float32) != want.astype(np.float32)).sum() <= 2
    odd = [0.0, -0.0, 1.0, -1.0, math.inf, -math.inf, math.nan, 5e-324]
    Yo = np.array([y for y in odd for _ in odd])
    Xo = np.array([x for _ in odd for x in odd])
    got = kernels.atan2_lanes(Yo, Xo)
    for y, x, g in zip(Yo, Xo, got, strict=True):
        w = math.atan2(y, x)
        same = g == w and math.copysign(1, g) == math.copysign(1, w)
        assert (math.isnan(g) and math.isnan(w)) or same, (y, x)


def test_the_kernels_lane_fk_gives_the_scalar_fks_bits(samplers):
    """kernels.fk_lanes (every head's answer of a target at once, in SIMD lanes, in blocks of
    kernels.LANES) gives kernels.forward's bits on revolute, prismatic and fixed joints: random
    configurations past the limits, a block's edge (LANES + 3 rows), angles past the sine's
    reduction range, zeros and signed zeros, inf and NaN (NaN where forward gives NaN)."""
    pytest.importorskip("numba")
    from robkinet.kinematics import kernels

    rng = np.random.default_rng(11)
    for name in ("kinova", "tiago"):  # tiago: a prismatic lift
        arrays = kernels.chain_arrays(samplers(name).scenario.kernel_spec().chain)
        dof = arrays[6].max() + 1
        Q = rng.uniform(-7.0, 7.0, (3 * kernels.LANES + 3, dof))
        Q[0, 0], Q[1, -1], Q[2, 0], Q[3, :], Q[4, 0] = 2e5, -math.inf, math.nan, 0.0, -0.0
        got = kernels.fk_lanes(Q, *arrays)
        want = np.stack([kernels.forward(q, *arrays) for q in Q])
        assert np.array_equal(got, want, equal_nan=True), name
        assert np.isnan(got[2]).any() and np.isfinite(got[5:]).all()
