"""Battery-task simulation: capsule–box distance, workcell geometry, planner, episodes, CLI."""

import itertools
import json
import math

import pytest
import torch

from robkinet.cli import main
from robkinet.errors import InvalidInputError
from robkinet.experiments.battery import (
    ArmModel,
    BasePlanner,
    Episode,
    Pack,
    TaskConfig,
    Workcell,
    arm_clearance,
    box_sdf,
    capsule_box_distance,
    load_sampler,
    make_episode,
    order_areas,
    path_length,
    run_episode,
    summarize,
    write_rows,
)
from robkinet.experiments.battery.arm import COLLISION, KEEP_OUT, OK, TOLERANCE, UNREACHABLE
from robkinet.kinematics import make_transform, rot_x, rot_z
from robkinet.scenarios import Workstation

F64 = torch.float64


@pytest.fixture(scope="module")
def dc():
    return load_sampler("ik")[0]


def _brute_segment_box(p0, p1, half, n=4001):
    """min over a dense grid of t of the point–box signed distance, computed by clamping."""
    t = torch.linspace(0, 1, n, dtype=F64)
    pts = p0[:, None] + t[None, :, None] * (p1 - p0)[:, None]
    h = half[:, None].expand_as(pts)
    closest = torch.maximum(torch.minimum(pts, h), -h)
    outside = torch.linalg.vector_norm(pts - closest, dim=-1)
    inside = (h - pts.abs()).amin(-1)
    return torch.where(outside > 0, outside, -inside).amin(-1)


def test_capsule_box_distance_matches_brute_force():
    g = torch.Generator().manual_seed(3)
    n = 300
    p0 = torch.rand(n, 3, generator=g, dtype=F64) * 3 - 1.5
    p1 = torch.rand(n, 3, generator=g, dtype=F64) * 3 - 1.5
    half = torch.rand(n, 3, generator=g, dtype=F64) * 0.8 + 0.1
    r = torch.rand(n, generator=g, dtype=F64) * 0.1
    got = capsule_box_distance(p0, p1, r, half)
    want = _brute_segment_box(p0, p1, half) - r
    step = torch.linalg.vector_norm(p1 - p0, dim=-1) / 4000
    # the grid can only overestimate the minimum, by at most one grid step
    assert bool((got <= want + 1e-9).all())
    assert bool((want - got <= step + 1e-9).all())
    assert bool((got < 0).any()) and bool((got > 0).any())  # both overlapping and clear cases


def test_capsule_box_distance_exact_cases():
    half = torch.tensor([1.0, 0.5, 0.25], dtype=F64)
    P = lambda *v: torch.tensor(v, dtype=F64)  # noqa: E731
    # parallel to the top face, 0.3 above it
    assert float(capsule_box_distance(P(-2, 0, 0.55), P(2, 0, 0.55), 0.1, half)) == pytest.approx(0.2)
    # pointing at a corner from outside: the end point is nearest
    d = float(capsule_box_distance(P(2, 1, 1), P(3, 2, 2), 0.0, half))
    assert d == pytest.approx(math.sqrt(1 + 0.25 + 0.75 ** 2))
    # passing through the box's centre: inside by the least half extent
    assert float(capsule_box_distance(P(-3, 0, 0), P(3, 0, 0), 0.05, half)) == pytest.approx(-0.30)
    # a minimum strictly inside the segment (a skew segment over an edge)
    d = float(capsule_box_distance(P(1.5, -1, 0.25 + 0.2), P(1.5, 1, 0.25 + 0.2), 0.0, half))
    assert d == pytest.approx(math.hypot(0.5, 0.2))
    assert float(box_sdf(P(0, 0, 0), half)) == pytest.approx(-0.25)


def test_trimmed_tool_capsule_clears_the_lid_by_the_clearance():
    # a vertical tool from 0.1166 m above the bolt down to the bolt, the box ending 1 cm below it
    half = torch.tensor([[0.8, 0.5, 0.395]], dtype=F64)
    T_box_world = make_transform(torch.eye(3, dtype=F64), torch.tensor([0, 0, -0.395], dtype=F64))[None]
    pts = torch.tensor([[0, 0, 0.4], [0.0, 0, 0.1166 + 0.8], [0.0, 0, 0.8]], dtype=F64)
    d = arm_clearance(pts, (0.01, 0.06), T_box_world, half)  # box top at z = 0.79
    assert float(d[-1]) == pytest.approx(0.01, abs=1e-9)
    untrimmed = arm_clearance(pts, (0.01, 0.06), T_box_world, half, trim_tool=False)
    assert float(untrimmed[-1]) == pytest.approx(0.01 - 0.06, abs=1e-9)


def test_pack_frames_and_rules():
    p = Pack(1.0, -2.0, 0.7, top=0.85)
    base = torch.tensor([[0.3, 0.4, -1.5], [-3.0, 1.0, 1.0]], dtype=F64)
    back = p.local_base(p.world_base(base))
    assert torch.allclose(back[:, 1:], base[:, 1:]) and torch.allclose(
        torch.cos(back[:, 0] - base[:, 0]), torch.ones(2, dtype=F64))
    ws = p.workstation
    edge = p.world_xy(torch.tensor([[0.0, ws.pack_size[1] / 2 + ws.keep_out_margin]], dtype=F64))
    assert float(p.keep_out_clearance(edge)[0]) == pytest.approx(0.0, abs=1e-9)
    assert float(p.cell_clearance(p.center_xy[None])[0]) == pytest.approx(ws.cell_radius)
    T = p.bolts("grid:3x5", torch.Generator().manual_seed(0))
    assert T.shape == (15, 4, 4)
    assert torch.allclose(T[:, 2, 3], torch.full((15,), 0.85, dtype=F64))
    local = p.local_pose(T)[:, :2, 3]
    inner = torch.tensor(ws.pack_size, dtype=F64) / 2 - ws.bolt_edge_margin
    assert bool((local.abs() <= inner + 1e-9).all())
    assert bool((T[:, :3, 2] @ torch.tensor([0, 0, 1.0], dtype=F64) < -0.999).all())  # tool down


@pytest.mark.parametrize("layout,n", [("perimeter:0.25", 20), ("grid:3x6", 18), ("rows:2x8", 16),
                                      ("random:17", 17)])
def test_layouts(layout, n):
    assert len(Pack().bolts(layout, torch.Generator().manual_seed(1))) == n


@pytest.mark.parametrize("layout", ["grid:3", "hex:4", "random:0", "perimeter:-1"])
def test_bad_layout_is_an_input_error(layout):
    with pytest.raises(InvalidInputError, match="bolt layout"):
        Pack().bolts(layout, torch.Generator())


def test_area_order_is_never_longer_than_the_given_order():
    g = torch.Generator().manual_seed(5)
    for n in (3, 4, 5, 9):
        for _ in range(5):
            start = torch.rand(2, generator=g, dtype=F64) * 20 - 10
            pts = torch.rand(n, 2, generator=g, dtype=F64) * 20 - 10
            order = order_areas(start, pts)
            assert sorted(order) == list(range(n))
            given = path_length(start, pts, range(n))
            assert path_length(start, pts, order) <= given + 1e-12
            if n <= 5:  # exact: no permutation is shorter
                best = min(path_length(start, pts, o) for o in itertools.permutations(range(n)))
                assert path_length(start, pts, order) == pytest.approx(best)
    # the nearest-neighbour + 2-opt path (no enumeration) on points along a line is optimal
    pts = torch.tensor([[5.0, 0], [1.0, 0], [3.0, 0], [2.0, 0], [4.0, 0]], dtype=F64)
    order = order_areas(torch.zeros(2, dtype=F64), pts, exact_up_to=0)
    assert order == [1, 3, 2, 4, 0]


def test_judge_reports_keep_out_collision_and_tolerance():
    pack = Pack()
    arm = ArmModel(Workcell((pack,)))
    T = pack.bolts("random:1", torch.Generator().manual_seed(2))[0]
    base = torch.tensor([-math.pi / 2, float(T[0, 3]), -1.2], dtype=F64)
    q, code = arm.branches(base, T).choose()
    assert int(code) == OK and arm.judge(base, q, T, 0) == OK
    moved = base + torch.tensor([0.0, 0.01, 0.0], dtype=F64)  # 1 cm off: the tool misses
    assert arm.judge(moved, q, T, 0) == TOLERANCE
    inside = torch.tensor([0.0, 0.0, -0.6], dtype=F64)  # inside the keep-out zone
    assert arm.judge(inside, q, T, 0) == KEEP_OUT
    # an arm folded down through the lid collides
    low = T.clone()
    low[2, 3] = 0.3
    q_low, _ = arm.branches(base, low).choose(margin=-10)
    assert arm.judge(base, q_low, low, 0) == COLLISION


def test_planner_pushes_bases_out_of_the_margin(dc):
    pack = Pack()
    planner = BasePlanner(dc, ArmModel(Workcell((pack,))), keep_out_margin=0.08)
    ws = pack.workstation
    base = torch.tensor([[0.0, 0.2, -(ws.pack_size[1] / 2 + ws.keep_out_margin + 0.01)]], dtype=F64)
    pushed = planner.push_out(base, 0)
    assert float(pack.keep_out_clearance(pushed[:, 1:3])[0]) == pytest.approx(0.08, abs=1e-5)
    assert int(planner.arm.base_code(base, 0, 0.08)[0]) == KEEP_OUT


def test_a_covered_bolt_is_always_in_the_group(dc, monkeypatch):
    # re-checking a bolt in another batch shape may land a hair across a tolerance: the plan
    # must still serve the bolts its coverage counted, or the episode would never progress
    pack = Pack()
    planner = BasePlanner(dc, ArmModel(Workcell((pack,))))
    T = pack.bolts("random:3", torch.Generator().manual_seed(0))
    bases = torch.tensor([[0.0, 0.0, -1.2]] * 3, dtype=F64)
    serves = torch.eye(3, dtype=torch.bool)
    monkeypatch.setattr(planner, "serve_codes", lambda b, T_, p: torch.full(
        (len(b), len(T_)), UNREACHABLE))
    plan = planner.plan(0, T, [0, 1, 2], torch.zeros(2, dtype=F64), bases[:, None], {},
                        (bases, serves))
    assert len(plan.group) == 1 and plan.base is not None


@pytest.mark.parametrize("task", ["task1", "task2", "task3"])
def test_smoke_episode_per_task(dc, task):
    g = torch.Generator().manual_seed(11)
    ep = make_episode(task, g)
    rec = run_episode(ep, dc, TaskConfig(), g)
    assert rec["bolts"] == sum(len(b) for b in ep.bolts) and rec["bolts"] >= {"task1": 1,
                                                                             "task2": 15,
                                                                             "task3": 9}[task]
    assert rec["ok"] + sum(rec["failures"].values()) == rec["bolts"]
    assert rec["ok"] >= 0.9 * rec["bolts"]
    assert rec["base_moves"] >= 1 and rec["travel_m"] > 0 and rec["decision_s"] > 0
    if task == "task1":
        start_dist = float(torch.linalg.vector_norm(ep.start[1:3] - ep.cell.packs[0].center_xy))
        assert 3.0 <= start_dist <= 5.0
    if task == "task3":
        assert len(ep.cell.packs) >= 3 and sorted(rec["order"]) == list(range(len(ep.cell.packs)))
        assert float(ep.cell.base_clearances(ep.start[1:3], 0)[0]) >= 0.5
        assert rec["area_path_m"] <= rec["area_path_given_m"] + 1e-9


def _one_bolt_episode(pack: Pack, xy, top=None) -> Episode:
    top = pack.top if top is None else top
    T = make_transform(rot_z(torch.tensor(0.3, dtype=F64)) @ rot_x(torch.tensor(math.pi, dtype=F64)),
                       torch.tensor([*xy, top], dtype=F64))[None]
    return Episode("task1", Workcell((pack,)), (T,), torch.tensor([0.0, 4.0, 0.0], dtype=F64),
                   ("custom",))


def test_every_full_budget_episode_can_be_drawn():
    # the full run draws these 300 episodes; a rejection loop that can get stuck (task 3 once
    # placed packs that left no room for the last one) would hang it
    from robkinet.experiments.battery.report import EPISODE_SEED, TASK_EPISODES

    for t, task in enumerate(("task1", "task2", "task3")):
        for i in range(TASK_EPISODES["full"]):
            ep = make_episode(task, torch.Generator().manual_seed(EPISODE_SEED + 1000 * t + i))
            centres = torch.stack([p.center_xy for p in ep.cell.packs])
            assert bool((torch.pdist(centres) >= 5.5).all()) if len(centres) > 1 else True


def test_unreachable_bolt_is_failed_with_its_reason(dc):
    huge = Pack(workstation=Workstation(pack_size=(6.0, 6.0), cell_radius=6.0))
    rec = run_episode(_one_bolt_episode(huge, (0.0, 0.0)), dc, TaskConfig(),
                      torch.Generator().manual_seed(0))
    assert rec["ok"] == 0 and not rec["completed"]
    assert dict(rec["failures"]) == {"unreachable": 1}
    assert rec["outcomes"] == [(0, 0, "unreachable")]
    far = run_episode(_one_bolt_episode(Pack(), (5.5, 0.0)), dc, TaskConfig(),
                      torch.Generator().manual_seed(0))  # 3 m outside the 2.5 m workcell
    assert far["ok"] == 0 and sum(far["failures"].values()) == 1
    assert set(far["failures"]) <= {"unreachable", "keep-out"}


def test_measured_base_misses_unless_localisation_is_perfect(dc):
    ep = _one_bolt_episode(Pack(), (0.2, -0.1))
    off = TaskConfig(relative_perception=False)
    rec = run_episode(ep, dc, off, torch.Generator().manual_seed(0))
    assert dict(rec["failures"]) == {"tolerance": 1}
    perfect = TaskConfig(relative_perception=False, loc_sigma=0.0, loc_yaw_sigma_deg=0.0)
    assert run_episode(ep, dc, perfect, torch.Generator().manual_seed(0))["completed"]
    assert run_episode(ep, dc, TaskConfig(), torch.Generator().manual_seed(0))["completed"]
    blurry = TaskConfig(perception_sigma=0.005)  # a 5 mm camera cannot meet 1 mm
    assert dict(run_episode(ep, dc, blurry, torch.Generator().manual_seed(0))["failures"]) == {
        "tolerance": 1}


class _FakeSampler:
    """Wraps the DC sampler as a whole-body one (base + the best IK branch's arm) or as a
    two-head one whose first head is useless (a base in the middle of the pack)."""

    def __init__(self, dc, kind):
        self.dc, self.kind = dc, kind
        self.heads = 1 if kind == "wbc" else 2

    def sample(self, targets):
        base, ok = self.dc.sample(targets)
        assert self.kind == "wbc"
        q, _, _, _ = self.dc.scenario.best_branch(base.double(), targets.double())
        return torch.cat([base.double(), q], -1), ok

    def sample_many(self, targets, k):
        assert k == 2
        base, ok = self.dc.sample(targets)
        bad = torch.zeros_like(base)
        return torch.stack([bad, base], 1), torch.stack([torch.zeros_like(ok), ok], 1)


def test_whole_body_and_multi_head_samplers_plug_in(dc):
    g = torch.Generator().manual_seed(4)
    ep = make_episode("task2", g)
    wbc = run_episode(ep, _FakeSampler(dc, "wbc"), TaskConfig(), torch.Generator().manual_seed(0),
                      use_wbc_arm=True)
    assert wbc["ok"] >= 0.9 * wbc["bolts"]
    heads = run_episode(ep, _FakeSampler(dc, "heads"), TaskConfig(),
                        torch.Generator().manual_seed(0))
    assert heads["ok"] >= 0.9 * heads["bolts"] and heads["sources"]["sampler"] >= 1


def test_task_config_checks_its_fields():
    with pytest.raises(InvalidInputError):
        TaskConfig(loc_sigma=-0.01)
    with pytest.raises(LookupError):
        TaskConfig(arm="telepathy")


def test_write_rows_merges_by_task_and_mode(tmp_path):
    def row(task, relative, done):
        rec = {"task": task, "bolts": 2, "ok": done, "completed": done == 2, "base_moves": 1,
               "travel_m": 3.0, "decision_s": 0.01, "failures": {"tolerance": 2 - done},
               "recovered": {}, "sources": {"sampler": 1}}
        return summarize(task, [rec], TaskConfig(relative_perception=relative), "ammr-dc", "ik")

    write_rows(tmp_path, [row("task1", True, 1), row("task1", False, 0)])
    write_rows(tmp_path, [row("task1", True, 2)])
    rows = json.loads((tmp_path / "tasks.json").read_text())["rows"]
    assert [(r["mode"], r["completion_rate"]) for r in rows] == [("relative-perception", 1.0),
                                                                ("measured-base", 0.0)]
    assert rows[1]["failures_by_cause"]["tolerance"] == 2
    md = (tmp_path / "tasks.md").read_text()
    assert "100.00 %" in md and "tolerance 2" in md


def test_cli_reproduce_tasks(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    out = tmp_path / "res"
    assert main(["reproduce", "tasks", "--budget", "smoke", "--episodes", "2", "--tasks", "task1",
                 "--out", str(out), "--no-progress"]) == 0
    rows = json.loads((out / "tasks.json").read_text())["rows"]
    assert [(r["task"], r["mode"]) for r in rows] == [("task1", "relative-perception"),
                                                      ("task1", "measured-base")]
    for r in rows:
        assert r["episodes"] == 2 and set(r["failures_by_cause"]) == {
            "keep-out", "unreachable", "limits", "collision", "tolerance"}
        assert {"completion_rate", "base_moves", "base_travel_m", "decision_ms_per_bolt"} <= set(r)
    assert (out / "figures" / "tasks_task1_topdown.png").stat().st_size > 0
    assert "task1" in capsys.readouterr().out
    assert main(["reproduce", "tasks", "--episodes", "0", "--out", str(out)]) == 2
