"""The three battery-disassembly tasks, simulated with a real AMMR's error sources.

**Error model.** A base decision is *commanded*; the base drives there and lands at
``true = commanded + drive error`` (σ ``drive_sigma`` per axis, ``drive_yaw_sigma_deg`` in yaw);
it then localises itself at ``measured = true + localisation noise`` (σ ``loc_sigma``,
``loc_yaw_sigma_deg``). The arm's joints are solved by the closed-form IK (branch: the feasible one
with most clearance, or the one nearest a whole-body sampler's arm answer) and *executed from the
true base*, so a bolt is judged by ``FK(true base, joints)`` against the bolt, by the true base's
keep-out, and by contacts at the true base (:meth:`ArmModel.judge`: the arm and the base against
every pack, the arm against itself and the base, by :class:`~robkinet.collision.AmmrChecker`).

Two ways to aim the arm, both reported:

* ``relative_perception = True`` (the paper's pipeline): a camera on the arm re-perceives the bolt
  relative to the robot, so the IK solves for the bolt in the robot's own frame (with optional
  perception noise ``perception_sigma``, default 0). The tool error is then independent of how
  well the base knows where it is; what remains are drive errors that take a bolt out of reach
  (the robot sees this, and re-plans a base) and the true base inside a keep-out zone.
* ``relative_perception = False``: the IK solves for the bolt's *world* pose from the *measured*
  base, so the tool lands off by the localisation error (about 1 cm at σ = 1 cm, plus the yaw
  error times the reach) — honest arithmetic says this mode cannot meet 1 mm without vision.

**Retries** (bounded). A missed bolt is detected (the tool does not engage): the robot
re-localises (or re-perceives) and re-solves, up to ``arm_attempts`` executions; a miss after
the last one is final (moving the base does not cure localisation noise). A bolt the robot *sees*
it cannot do from where it stands (no feasible branch from its view of the bolt: e.g. the drive
error took it out of reach) goes back to the pool and gets another base, up to
``max_bases_per_bolt`` bases. A failed bolt's cause is that of its last try.

**Tasks.** ``task1``: one pack, one bolt, the robot starting 3–5 m away. ``task2``: >= 15 bolts
on one pack (realistic layouts or random ones), starting 3–5 m away. ``task3``: 3–5 packs
(areas) on a 14 m × 14 m floor, 3–10 bolts each, the robot starting anywhere on the floor
at least 0.5 m clear of every keep-out zone; the packs are visited in the order of
:func:`~.planner.order_areas`. Base travel is the straight-line distance between landed poses
(no path planning around packs).
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import dataclass, field

import torch

from ...errors import InvalidInputError, lookup
from ...kinematics import exp_so3, make_transform
from .arm import CAUSES, CONTACT_KINDS, OK, ArmModel
from .planner import BasePlanner, order_areas, path_length
from .workcell import Pack, Workcell

__all__ = ["TaskConfig", "Episode", "TASKS", "make_episode", "run_episode", "summarize",
           "load_sampler"]

TASKS = ("task1", "task2", "task3")
TASK2_LAYOUTS = ("perimeter:0.25", "grid:3x5", "grid:3x6", "rows:2x8", "random:15", "random:20")
TASK3_LAYOUTS = ("grid:2x3", "rows:2x4", "perimeter:0.5", "random:3", "random:6")
_F64 = torch.float64


def _f(default, help: str):
    return field(default=default, metadata={"help": help})


@dataclass(frozen=True)
class TaskConfig:
    """Everything that decides a task simulation (lengths in metres, angles in degrees)."""

    episodes: int = _f(100, "randomised episodes per task")
    seed: int = _f(0, "seed of the episodes and of every noise draw")
    relative_perception: bool = _f(True, "the arm re-perceives the bolt relative to the robot "
                                   "(the paper); off: it solves from the measured base")
    drive_sigma: float = _f(0.02, "std of where the base lands around its command, per axis (m)")
    drive_yaw_sigma_deg: float = _f(1.0, "std of the landed yaw around the command (deg)")
    loc_sigma: float = _f(0.01, "std of the localisation error, per axis (m)")
    loc_yaw_sigma_deg: float = _f(0.5, "std of the localised yaw error (deg)")
    perception_sigma: float = _f(0.0, "std of the camera's bolt position error, per axis (m)")
    perception_rot_sigma_deg: float = _f(0.0, "std of the camera's bolt orientation error (deg)")
    keep_out_margin: float = _f(0.08, "commanded bases keep this much more than the keep-out rule")
    robust_radius: float = _f(0.06, "a bolt must stay in reach if the base lands this far off")
    collision_margin: float = _f(0.01, "planned poses keep this far from the packs and from "
                                 "themselves (AmmrChecker's pairs; the tool flange may near the lid)")
    box_clearance: float = _f(0.01, "the packs' collision boxes end this far below the lid")
    max_bases_per_bolt: int = _f(3, "bases tried for a bolt the robot finds out of its reach")
    arm_attempts: int = _f(3, "executions per bolt from one base (re-localising in between)")
    arm: str = _f("ik", "who answers: ik (the DC sampler's base, the arm by closed-form IK) | wbc "
                  "(the WBC sampler's base, its arm picking the IK branch) | auto (wbc when shipped)")
    grouping: str = _f("cover", "base decisions: cover (the sampler's base serving the most "
                       "bolts first) | nearest (the nearest bolt's base, then who else it serves)")

    def __post_init__(self):
        if self.episodes < 1 or self.max_bases_per_bolt < 1 or self.arm_attempts < 1:
            raise InvalidInputError("episodes, max_bases_per_bolt and arm_attempts must be >= 1")
        for name in ("drive_sigma", "drive_yaw_sigma_deg", "loc_sigma", "loc_yaw_sigma_deg",
                     "perception_sigma", "perception_rot_sigma_deg", "keep_out_margin",
                     "robust_radius", "collision_margin", "box_clearance"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise InvalidInputError(f"{name}: expected a finite number >= 0, got {v!r}")
        lookup("arm answer", {"auto": 0, "ik": 0, "wbc": 0}, self.arm)
        lookup("grouping", {"cover": 0, "nearest": 0}, self.grouping)


@dataclass(frozen=True)
class Episode:
    """One randomised task instance: the workcell, each pack's bolts ``(n_k, 4, 4)``, the robot's
    start ``(3,)`` (ψ, x, y) and each pack's layout name."""

    task: str
    cell: Workcell
    bolts: tuple[torch.Tensor, ...]
    start: torch.Tensor
    layouts: tuple[str, ...]


def _u(g, lo, hi):
    return lo + (hi - lo) * float(torch.rand((), generator=g, dtype=_F64))


def _pick(g, options):
    return options[int(torch.randint(len(options), (), generator=g))]


def _random_pack(g, x, y) -> Pack:
    return Pack(x, y, _u(g, -math.pi, math.pi), top=_u(g, 0.70, 0.90))


def _start_near(g, center) -> torch.Tensor:
    r, a = _u(g, 3.0, 5.0), _u(g, -math.pi, math.pi)
    return torch.tensor([_u(g, -math.pi, math.pi), float(center[0]) + r * math.cos(a),
                         float(center[1]) + r * math.sin(a)], dtype=_F64)


def make_episode(task: str, generator: torch.Generator) -> Episode:
    """A random instance of ``task`` (``task1`` | ``task2`` | ``task3``, module doc)."""
    lookup("task", dict.fromkeys(TASKS), task)
    g = generator
    if task in ("task1", "task2"):
        pack = _random_pack(g, _u(g, -1, 1), _u(g, -1, 1))
        layout = "random:1" if task == "task1" else _pick(g, TASK2_LAYOUTS)
        return Episode(task, Workcell((pack,)), (pack.bolts(layout, g),),
                       _start_near(g, pack.center_xy), (layout,))
    n_packs = 3 + int(torch.randint(3, (), generator=g))
    centres: list[tuple[float, float]] = []
    misses = 0
    while len(centres) < n_packs:  # packs at least 5.5 m apart: workcells do not overlap
        c = (_u(g, -7, 7), _u(g, -7, 7))
        if all(math.dist(c, o) >= 5.5 for o in centres):
            centres.append(c)
        else:
            misses += 1
            if misses > 200:  # the first packs leave no room for the rest: place all anew
                centres, misses = [], 0
    packs = tuple(_random_pack(g, *c) for c in centres)
    layouts = tuple(_pick(g, TASK3_LAYOUTS) for _ in packs)
    cell = Workcell(packs)
    while True:  # the robot starts on the floor, at least 0.5 m clear of every keep-out zone
        start = torch.tensor([_u(g, -math.pi, math.pi), _u(g, -7, 7), _u(g, -7, 7)], dtype=_F64)
        if float(cell.base_clearances(start[1:3], 0)[0]) >= 0.5:
            break
    bolts = tuple(p.bolts(lay, g) for p, lay in zip(packs, layouts, strict=True))
    return Episode(task, cell, bolts, start, layouts)


def load_sampler(arm: str = "ik"):
    """The shipped sampler the tasks use and its name: ``ammr-wbc`` when shipped and ``arm`` is
    ``auto`` or ``wbc``, else ``ammr-dc``."""
    from ...pretrained import PRETRAINED_NAMES, pretrained

    if arm in ("auto", "wbc") and "ammr-wbc" in PRETRAINED_NAMES:
        return pretrained("ammr-wbc"), "ammr-wbc"
    if arm == "wbc":
        raise InvalidInputError("arm 'wbc' needs shipped ammr-wbc weights; none are shipped "
                                "(use arm 'ik' or 'auto')")
    return pretrained("ammr-dc"), "ammr-dc"


def _noisy(base, sigma, yaw_sigma_deg, g):
    e = torch.randn(3, generator=g, dtype=_F64) * torch.tensor(
        [math.radians(yaw_sigma_deg), sigma, sigma], dtype=_F64)
    out = base + e
    out[0] = math.atan2(math.sin(float(out[0])), math.cos(float(out[0])))
    return out


def _perceived(T_bolt, sigma, rot_sigma_deg, g):
    """The bolt as the arm's camera sees it, in the world through the *true* base (so the base's
    localisation error does not enter): off by ``sigma`` per axis and ``rot_sigma_deg`` about
    each axis, both in the bolt's own frame; exact when both are 0."""
    if sigma == 0 and rot_sigma_deg == 0:
        return T_bolt
    w = torch.randn(3, generator=g, dtype=_F64) * math.radians(rot_sigma_deg)
    dT = make_transform(exp_so3(w), torch.randn(3, generator=g, dtype=_F64) * sigma)
    return T_bolt @ dT


def run_episode(ep: Episode, sampler, cfg: TaskConfig, generator: torch.Generator,
                use_wbc_arm: bool = False) -> dict:
    """Simulate ``ep``; returns its record (see :func:`summarize` for the fields used)."""
    arm = ArmModel(ep.cell, clearance=cfg.box_clearance)
    planner = BasePlanner(sampler, arm, cfg.keep_out_margin, cfg.collision_margin,
                          cfg.robust_radius)
    g = generator
    true = ep.start.clone()
    measured = _noisy(true, cfg.loc_sigma, cfg.loc_yaw_sigma_deg, g)
    centres = torch.stack([p.center_xy for p in ep.cell.packs])
    order = order_areas(measured[1:3], centres)
    rec = {"task": ep.task, "bolts": sum(len(b) for b in ep.bolts), "ok": 0, "base_moves": 0,
           "travel_m": 0.0, "decision_s": 0.0, "sampler_s": 0.0, "own_base_ok": 0, "failures": Counter(),
           "recovered": Counter(), "sources": Counter(), "order": order, "layouts": list(ep.layouts),
           "area_path_m": path_length(ep.start[1:3], centres, order),
           "area_path_given_m": path_length(ep.start[1:3], centres, range(len(centres))),
           "stops": [], "outcomes": []}
    for k in order:
        T = ep.bolts[k]
        t0 = time.perf_counter()
        net_bases, wbc_arm = planner.network(k, T)
        rec["sampler_s"] += time.perf_counter() - t0
        cover = planner.coverage(k, T, net_bases) if cfg.grouping == "cover" else None
        if cover is not None:  # bolts whose own sampler base (best head) serves them robustly
            rec["own_base_ok"] += int(cover[1].diagonal().sum())
        rec["decision_s"] += time.perf_counter() - t0
        todo, tries, seen = list(range(len(T))), {}, Counter()
        while todo:
            t0 = time.perf_counter()
            plan = planner.plan(k, T, todo, measured[1:3], net_bases, tries, cover)
            rec["decision_s"] += time.perf_counter() - t0
            for b, code in plan.failed.items():
                rec["failures"][CAUSES[code]] += 1
                rec["outcomes"].append((k, b, CAUSES[code]))
                todo.remove(b)
            if plan.base is None:
                continue
            rec["sources"][plan.source] += 1
            new_true = _noisy(plan.base, cfg.drive_sigma, cfg.drive_yaw_sigma_deg, g)
            rec["travel_m"] += float(torch.linalg.vector_norm(new_true[1:3] - true[1:3]))
            rec["base_moves"] += 1
            true = new_true
            measured = _noisy(true, cfg.loc_sigma, cfg.loc_yaw_sigma_deg, g)
            stop = {"pack": k, "commanded": plan.base.tolist(), "true": true.tolist(),
                    "bolts": [], "arm": []}
            rec["stops"].append(stop)
            for b in plan.group:
                code, executed, misses = _do_bolt(
                    arm, cfg, g, k, T[b], true, measured,
                    wbc_arm[b] if (use_wbc_arm and wbc_arm is not None) else None, rec, stop)
                todo.remove(b)
                seen.update((b, CAUSES[c]) for c in misses)
                if code == OK:
                    rec["ok"] += 1
                    rec["outcomes"].append((k, b, "ok"))
                    for (bolt, cause), n in seen.items():
                        if bolt == b:
                            rec["recovered"][cause] += n
                    continue
                if not executed:  # the robot saw it cannot do the bolt from here: another base
                    seen[(b, CAUSES[code])] += 1
                    tries[b] = tries.get(b, 0) + 1
                    if tries[b] < cfg.max_bases_per_bolt:
                        todo.append(b)
                        continue
                rec["failures"][CAUSES[code]] += 1
                rec["outcomes"].append((k, b, CAUSES[code]))
            measured = _noisy(true, cfg.loc_sigma, cfg.loc_yaw_sigma_deg, g)
    rec["completed"] = rec["ok"] == rec["bolts"]
    rec["contacts"] = dict(arm.contacts)
    return rec


def _do_bolt(arm: ArmModel, cfg: TaskConfig, g, pack: int, T_bolt, true, measured, prefer,
             rec, stop) -> tuple[int, bool, list[int]]:
    """Aim and execute at one bolt from the current stop, up to ``arm_attempts`` times
    (re-localising, or re-perceiving, in between). Returns ``(cause code, executed, causes of
    the failed executions before the last)``; ``executed`` is False when the robot saw from here
    that no branch is feasible (it then asks for another base)."""
    misses: list[int] = []
    for attempt in range(cfg.arm_attempts):
        t0 = time.perf_counter()
        if cfg.relative_perception:  # the IK sees the bolt in the robot's own (true) frame
            belief = true
            target = _perceived(T_bolt, cfg.perception_sigma, cfg.perception_rot_sigma_deg, g)
        else:
            belief, target = measured, T_bolt
        q, plan_code = arm.branches(belief, target).choose(0.0, prefer)
        rec["decision_s"] += time.perf_counter() - t0
        if int(plan_code) != OK:
            return int(plan_code), attempt > 0, misses
        code = arm.judge(true, q, T_bolt, pack)
        stop["bolts"].append(T_bolt[:3, 3].tolist())
        stop["arm"].append(q.tolist())
        if code == OK:
            return OK, True, misses
        if attempt + 1 < cfg.arm_attempts:
            misses.append(code)
        measured = _noisy(true, cfg.loc_sigma, cfg.loc_yaw_sigma_deg, g)  # re-localise
    return code, True, misses


def summarize(task: str, records: list[dict], cfg: TaskConfig, sampler_name: str,
              arm_name: str) -> dict:
    """One row of ``tasks.json`` from the episode records of ``task``."""
    n = len(records)
    bolts = sum(r["bolts"] for r in records)
    fails, recovered, sources, contacts = Counter(), Counter(), Counter(), Counter()
    for r in records:
        fails.update(r["failures"])
        recovered.update(r["recovered"])
        sources.update(r["sources"])
        contacts.update(r.get("contacts", {}))
    mean = lambda k: sum(r[k] for r in records) / n  # noqa: E731
    moves = sum(sources.values())
    row = {
        "task": task,
        "mode": "relative-perception" if cfg.relative_perception else "measured-base",
        "relative_perception": cfg.relative_perception,
        "episodes": n,
        "bolts": bolts,
        "completion_rate": sum(r["completed"] for r in records) / n,
        "bolt_success_rate": sum(r["ok"] for r in records) / max(1, bolts),
        "base_moves": mean("base_moves"),
        "base_moves_per_bolt": sum(r["base_moves"] for r in records) / max(1, bolts),
        "base_travel_m": mean("travel_m"),
        "decision_ms_per_bolt": 1e3 * sum(r["decision_s"] for r in records) / max(1, bolts),
        "sampler_ms_per_bolt": 1e3 * sum(r.get("sampler_s", 0.0) for r in records) / max(1, bolts),
        "failures_by_cause": {c: fails.get(c, 0) for c in CAUSES[1:]},
        "recovered_by_cause": {c: recovered.get(c, 0) for c in CAUSES[1:]},
        "contacts": {"checker": "AmmrChecker", "branches_checked": contacts.get("checked", 0),
                     **{stage: {k: contacts.get(f"{stage}:{k}", 0) for k in CONTACT_KINDS}
                        for stage in ("planned", "executed")}},
        "base_sources": {s: sources.get(s, 0) / max(1, moves)
                         for s in ("sampler", "sampler-nearby", "ring")},
        "sampler_base_serves_own_bolt": (sum(r.get("own_base_ok", 0) for r in records)
                                         / max(1, bolts) if cfg.grouping == "cover" else None),
        "sampler": sampler_name,
        "arm": arm_name,
        "paper_completion_rate": 0.9733,
        "config": {k: getattr(cfg, k) for k in cfg.__dataclass_fields__},
    }
    if task == "task3":
        row["area_path_m"] = mean("area_path_m")
        row["area_path_given_order_m"] = mean("area_path_given_m")
    return row
