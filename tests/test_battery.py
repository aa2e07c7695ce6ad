"""Battery-task simulation: contacts by AmmrChecker, workcell geometry, planner, episodes, CLI."""

import dataclasses
import itertools
import json
import math

import pytest
import torch

pytest.importorskip("coal")  # the simulation's contacts are AmmrChecker's (coal)

from robkinet.cli import main  # noqa: E402
from robkinet.errors import InvalidInputError
from robkinet.experiments.battery import (
    CONTACT_KINDS,
    ArmModel,
    BasePlanner,
    Episode,
    Pack,
    TaskConfig,
    Workcell,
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


def _ammr(base, q) -> torch.Tensor:
    return torch.cat([torch.as_tensor(base, dtype=F64), torch.as_tensor(q, dtype=F64)])[None]


def test_contacts_come_from_the_ammr_checker_with_the_pair_named():
    # base 1.2 m in front of pack 0, facing away from it (ψ = π/2): the arm stretched at DH zero
    # points along world −y at about the shoulder's height, into pack 1 (a neighbour, 1.1 m off)
    base = torch.tensor([math.pi / 2, 0.0, -1.2], dtype=F64)
    stretched = torch.zeros(6, dtype=F64)
    pair_cell = ArmModel(Workcell((Pack(), Pack(0.0, -2.8))))
    alone = ArmModel(Workcell((Pack(),)))
    assert float(pair_cell.cell.base_clearances(base[None, 1:3], 0)[0][0]) >= 0  # a legal base
    hit = pair_cell.checker.check(_ammr(base, stretched))
    assert not bool(hit.collision_free[0]) and hit.pair[0] == "wrist_1_link / obstacle 1 (box)"
    clear, _, kind = pair_cell.contacts_of(base[None], stretched[None])
    assert float(clear[0]) < -0.1 and CONTACT_KINDS[int(kind[0])] == "arm-pack"
    # without the neighbour the same pose is free
    assert alone.checker.check(_ammr(base, stretched)).reasons()[0].startswith("free")
    assert float(alone.contacts_of(base[None], stretched[None])[0][0]) > 0
    # the elbow folded back: the arm against itself
    folded = torch.tensor([0.0, -math.pi / 2, 3.0, 0.0, 0.0, 0.0], dtype=F64)
    assert alone.checker.check(_ammr(base, folded)).pair[0] == "upper_arm_link / wrist_2_link"
    assert CONTACT_KINDS[int(alone.contacts_of(base[None], folded[None])[2][0])] == "arm-self"


def test_a_planned_bolt_pose_is_free_and_keeps_the_margin_but_at_the_tool():
    pack = Pack()
    arm = ArmModel(Workcell((pack,)), clearance=0.01)
    T = pack.bolts("random:1", torch.Generator().manual_seed(2))[0]
    base = torch.tensor([-math.pi / 2, float(T[0, 3]), -1.2], dtype=F64)
    br = arm.branches(base, T)
    q, code = br.choose()
    assert int(code) == OK and int(br.stage(0.01)) == OK
    res = arm.checker.check(_ammr(base, q))
    assert res.reasons()[0].startswith("free")
    # the flange and the wrist-3 housing end ~0.5 mm past the flange, so the lid's 1 cm becomes
    # ~9.5 mm there; everything else keeps the 1 cm margin
    k = int((br.q - q).abs().sum(-1).argmin())
    assert 0.009 < float(br.clearance[k]) < 0.01 <= float(br.body_clearance[k])
    assert res.pair[0].startswith(("wrist_2_link / obstacle 0", "wrist_3_link / obstacle 0"))
    # some of the branches that reach fold through the lid: counted, by the deepest pair's kind
    assert arm.contacts["checked"] == int((br.reaches & br.in_limits).sum())
    planned = sum(v for k, v in arm.contacts.items() if k.startswith("planned:"))
    assert planned == int(((br.clearance < 0) & br.reaches & br.in_limits).sum()) >= 1
    assert arm.contacts["planned:arm-pack"] >= 1


def test_pack_obstacle_is_the_pack_placed_in_the_world():
    p = Pack(1.0, -2.0, 0.7, top=0.85)
    box = p.obstacle(0.01)
    assert box.size == pytest.approx((*p.workstation.pack_size, 0.84))
    T = box.matrix()
    assert torch.allclose(T[:2, 3], p.center_xy) and float(T[2, 3]) == pytest.approx(0.42)
    assert torch.allclose(T[:3, :3], rot_z(torch.tensor(0.7, dtype=F64)), atol=1e-12)
    with pytest.raises(InvalidInputError, match="clearance"):
        p.obstacle(0.9)
    assert Workcell((p, Pack())).scene(0.01).labels() == ["obstacle 0 (box)", "obstacle 1 (box)"]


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
    assert arm.checker.check(_ammr(base, q_low)).pair[0].endswith(" / obstacle 0 (box)")
    assert arm.contacts["executed:arm-pack"] == 1  # only the folded pose was executed in contact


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


def test_an_episodes_contact_counts_are_the_ammr_checkers(dc, monkeypatch):
    from robkinet.collision import AmmrChecker

    ep = _one_bolt_episode(Pack(), (0.2, -0.1))
    rec = run_episode(ep, dc, TaskConfig(), torch.Generator().manual_seed(0))
    assert rec["completed"] and rec["contacts"]["checked"] > 0
    seen = []
    real = AmmrChecker.check

    def spy(self, q, *args, **kwargs):  # the real check, rows counted
        seen.append(len(q))
        return real(self, q, *args, **kwargs)

    monkeypatch.setattr(AmmrChecker, "check", spy)
    again = run_episode(ep, dc, TaskConfig(), torch.Generator().manual_seed(0))
    assert again["contacts"] == rec["contacts"]
    # every checked branch and the one executed pose went through the checker
    assert sum(seen) == rec["contacts"]["checked"] + 1

    def everything_touches(self, q, *args, **kwargs):  # every pair 1 m deep
        r = real(self, q, *args, **kwargs)
        return dataclasses.replace(r, collision_free=torch.zeros_like(r.collision_free),
                                   min_distance=r.min_distance - 1.0, distances=r.distances - 1.0)

    monkeypatch.setattr(AmmrChecker, "check", everything_touches)
    stuck = run_episode(ep, dc, TaskConfig(), torch.Generator().manual_seed(0))
    assert dict(stuck["failures"]) == {"collision": 1} and stuck["ok"] == 0
    planned = sum(v for k, v in stuck["contacts"].items() if k.startswith("planned:"))
    assert planned == stuck["contacts"]["checked"] > rec["contacts"].get("planned:arm-pack", 0)
    row = summarize("task1", [stuck], TaskConfig(), "ammr-dc", "ik")
    assert row["contacts"]["branches_checked"] == planned == sum(row["contacts"]["planned"].values())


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
