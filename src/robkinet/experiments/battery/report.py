"""``robkinet reproduce tasks``: run the tasks over randomised episodes, write ``tasks.json``,
``tasks.md`` and the figures."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import torch

from ...checkpoint import atomic_write_bytes, atomic_write_json
from ...errors import InvalidInputError, lookup
from ...training import git_commit
from .tasks import TASKS, TaskConfig, load_sampler, make_episode, run_episode, summarize

__all__ = ["TASK_EPISODES", "run_task", "reproduce_tasks", "tasks_markdown", "write_rows", "cli_tasks"]

#: episodes per task for each budget (at least 100 at the full budget)
TASK_EPISODES = {"smoke": 3, "full": 100}
EPISODE_SEED = 7_000_000  #: episode i of task t uses seed EPISODE_SEED + 1000·t + i


def run_task(task: str, cfg: TaskConfig, sampler=None, sampler_name: str | None = None,
             progress: bool = False) -> tuple[dict, list]:
    """Run ``cfg.episodes`` episodes of ``task``; returns ``(row, [(episode, record), ...])``.
    Episode i is drawn from its own seed, the same in both perception modes."""
    if sampler is None:
        sampler, sampler_name = load_sampler(cfg.arm)
    use_wbc = cfg.arm != "ik" and sampler_name == "ammr-wbc"
    t_index = TASKS.index(task)
    runs = []
    for i in range(cfg.episodes):
        g = torch.Generator().manual_seed(cfg.seed + EPISODE_SEED + 1000 * t_index + i)
        ep = make_episode(task, g)
        runs.append((ep, run_episode(ep, sampler, cfg, g, use_wbc_arm=use_wbc)))
        if progress:
            print(f"\r{task} ({'relative' if cfg.relative_perception else 'measured'}): "
                  f"{i + 1}/{cfg.episodes}", end="", file=sys.stderr, flush=True)
    if progress:
        print(file=sys.stderr)
    arm = "WBC-guided closed-form IK" if use_wbc else "closed-form IK"
    return summarize(task, [r for _, r in runs], cfg, sampler_name, arm), runs


def _key(row):
    return (row["task"], row["mode"])


def write_rows(out: Path, rows: list[dict], sensitivity: list[dict] | None = None) -> Path:
    """Merge ``rows`` into ``out/tasks.json`` (replacing rows of the same task and mode; a new
    ``sensitivity`` list replaces the old one) and rewrite ``out/tasks.md``."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "tasks.json"
    old = json.loads(path.read_text()) if path.exists() else {}
    new = {_key(r) for r in rows}
    merged = [r for r in old.get("rows", []) if _key(r) not in new] + rows
    merged.sort(key=lambda r: (r["task"], r["mode"] != "relative-perception"))
    sweep = sensitivity if sensitivity else old.get("sensitivity", [])
    atomic_write_json(path, {"rows": merged, "sensitivity": sweep})
    atomic_write_bytes(out / "tasks.md", tasks_markdown(merged, sweep).encode())
    return path


def _causes(d: dict) -> str:
    parts = [f"{k} {v}" for k, v in d.items() if v]
    return ", ".join(parts) if parts else "none"


def _contacts(c: dict | None) -> str:
    """``"1.23 % of 4,567 (arm-pack 1.00 %, arm-self 0.23 %)"`` for a row's ``contacts``."""
    if not c or not c.get("branches_checked"):
        return "—"
    n = c["branches_checked"]
    kinds = {k: v for k, v in c["planned"].items() if v}
    share = ", ".join(f"{k} {100 * v / n:.2f} %" for k, v in kinds.items())
    executed = sum(c["executed"].values())
    return (f"{100 * sum(kinds.values()) / n:.2f} % of {n:,}" + (f" ({share})" if share else "")
            + (f"; executed poses in contact: {executed}" if executed else ""))


def tasks_markdown(rows: list[dict], sensitivity: list[dict] | None = None) -> str:
    out = ["| task | arm aimed by | episodes | bolts | completion | bolts done | base moves / episode "
           "| base travel / episode | decision ms / bolt (sampler) | failed bolts by cause "
           "| recovered by retry | base moves to a sampler base | IK branches in contact |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        mode = ("camera, bolt relative to the robot" if r["relative_perception"]
                else "measured base (no camera)")
        out.append(
            f"| {r['task']} | {mode} | {r['episodes']} | {r['bolts']} | "
            f"{100 * r['completion_rate']:.2f} % | {100 * r['bolt_success_rate']:.2f} % | "
            f"{r['base_moves']:.2f} | {r['base_travel_m']:.2f} m | {r['decision_ms_per_bolt']:.1f} "
            f"({r.get('sampler_ms_per_bolt', float('nan')):.1f}) | "
            f"{_causes(r['failures_by_cause'])} | {_causes(r['recovered_by_cause'])} | "
            f"{100 * r['base_sources']['sampler']:.1f} % | {_contacts(r.get('contacts'))} |")
    if rows:
        r = rows[0]
        c = r["config"]
        out.append("")
        out.append(f"Sampler: `{r['sampler']}` (shipped weights), arm: {r['arm']}; paper (real "
                   f"robot, three tasks): {100 * r['paper_completion_rate']:.2f} % completion. Base "
                   f"lands σ = {100 * c['drive_sigma']:g} cm / {c['drive_yaw_sigma_deg']:g}° off its "
                   f"command; localisation σ = {100 * c['loc_sigma']:g} cm / "
                   f"{c['loc_yaw_sigma_deg']:g}°; camera σ = {1000 * c['perception_sigma']:g} mm / "
                   f"{c['perception_rot_sigma_deg']:g}°; success = 1 mm and 1° at the true base, "
                   f"joints in limits, base outside keep-out, no contact (AmmrChecker: the arm "
                   f"and the base against every pack, the arm against itself and the base). "
                   f"*IK branches in contact*: of the branches reaching a bolt within the limits "
                   f"that planning checked, the share in contact, by the deepest pair's kind.")
    own = [r for r in rows if r.get("sampler_base_serves_own_bolt") is not None]
    if own:
        out.append("A *sampler base* is the sampler's answer for some bolt (pushed out to the "
                   f"{100 * rows[0]['config']['keep_out_margin']:g} cm planning margin when "
                   "inside it); the rest come from candidates near it or a ring around the bolt "
                   "(planner docs). The sampler's base for a bolt serves that bolt robustly "
                   "(margins, drive error, collisions) for "
                   + ", ".join(f"{r['task']} {100 * r['sampler_base_serves_own_bolt']:.1f} %"
                               for r in own if r["relative_perception"])
                   + " of bolts; the collision model and margins are beyond what it was trained on.")
    t3 = [r for r in rows if r["task"] == "task3" and "area_path_m" in r]
    if t3:
        r = t3[0]
        out.append(f"Task 3 area order (start → pack centres, mean over episodes): "
                   f"{r['area_path_m']:.2f} m ordered vs {r['area_path_given_order_m']:.2f} m in "
                   f"the order the packs were generated.")
    if sensitivity:
        out += ["", "Task 1 against the noise that decides it (completion over "
                f"{sensitivity[0]['episodes']} episodes):", "",
                "| arm aimed by | localisation σ | camera σ | completion | failed bolts by cause |",
                "|---|---|---|---|---|"]
        for r in sensitivity:
            rel = r["mode"] == "relative-perception"
            out.append(f"| {'camera (relative)' if rel else 'measured base'} | "
                       f"{1000 * r['loc_sigma']:g} mm / {r['loc_yaw_sigma_deg']:g}° | "
                       f"{1000 * r['perception_sigma']:g} mm / {r['perception_rot_sigma_deg']:g}° | "
                       f"{100 * r['completion_rate']:.2f} % | {_causes(r['failures_by_cause'])} |")
    return "\n".join(out) + "\n"


def reproduce_tasks(out: Path, budget: str = "full", episodes: int | None = None,
                    modes: tuple[bool, ...] = (True, False), tasks: tuple[str, ...] = TASKS,
                    figures: bool = True, sensitivity: bool = True, progress: bool = True,
                    **config) -> list[dict]:
    """Run ``tasks`` in each perception mode of ``modes`` (True: relative perception), write
    ``out/tasks.json``, ``out/tasks.md`` and (``figures``, from the relative-perception runs)
    ``out/figures/tasks_*``; with ``sensitivity`` and ``task1`` among the tasks, also Task 1's
    noise sweeps (:func:`sensitivity_rows`). Returns the rows. ``config`` overrides
    :class:`TaskConfig` fields."""
    n = lookup("budget", TASK_EPISODES, budget) if episodes is None else int(episodes)
    for t in tasks:
        lookup("task", dict.fromkeys(TASKS), t)
    if not modes:
        raise InvalidInputError("modes: expected at least one perception mode")
    sampler, name = load_sampler(config.get("arm", TaskConfig.arm))
    rows, written = [], []
    label = budget if episodes is None else f"{episodes} episodes"
    for mode in modes:
        cfg = TaskConfig(**{**config, "episodes": n, "relative_perception": bool(mode)})
        for t in tasks:
            t0 = time.perf_counter()
            row, runs = run_task(t, cfg, sampler, name, progress=progress)
            row.update(budget=label, wall_seconds=time.perf_counter() - t0,
                       load_average=os.getloadavg()[0], git_commit=git_commit(),
                       torch_version=torch.__version__)
            rows.append(row)
            write_rows(out, [row])  # each finished row is kept, even if a later one is cut short
            if figures and mode:  # pictures of the paper's pipeline
                from .figures import task_figures

                written += task_figures(t, runs, out / "figures", cfg)
    if sensitivity and "task1" in tasks:
        write_rows(out, [], sensitivity_rows(sampler, name, n, config, progress))
    for p in written:
        print(f"wrote {p}")
    return rows


#: Task 1 sweeps: localisation σ (m) with the arm solved from the measured base (yaw σ 0.5° per
#: cm), and camera σ (m) with relative perception (rotation σ 0.1° per mm)
LOC_SIGMAS = (0.0001, 0.0003, 0.001, 0.003, 0.01)
CAMERA_SIGMAS = (0.0001, 0.0003, 0.0005, 0.001)


def sensitivity_rows(sampler, name: str, episodes: int, config: dict, progress: bool) -> list[dict]:
    """Task 1 completion against the noise that decides it in each mode (module constants)."""
    out = []
    settings = ([dict(relative_perception=False, loc_sigma=s, loc_yaw_sigma_deg=50 * s)
                 for s in LOC_SIGMAS]
                + [dict(relative_perception=True, perception_sigma=s,
                        perception_rot_sigma_deg=100 * s) for s in CAMERA_SIGMAS])
    for change in settings:
        cfg = TaskConfig(**{**config, **change, "episodes": episodes})
        row, _ = run_task("task1", cfg, sampler, name, progress=progress)
        out.append({"task": "task1", "mode": row["mode"], "episodes": episodes,
                    "loc_sigma": cfg.loc_sigma, "loc_yaw_sigma_deg": cfg.loc_yaw_sigma_deg,
                    "perception_sigma": cfg.perception_sigma,
                    "perception_rot_sigma_deg": cfg.perception_rot_sigma_deg,
                    "completion_rate": row["completion_rate"],
                    "failures_by_cause": row["failures_by_cause"],
                    "recovered_by_cause": row["recovered_by_cause"]})
    return out


def cli_tasks(args, out: Path) -> int:
    """``robkinet reproduce tasks``: the CLI's arguments → :func:`reproduce_tasks`."""
    if args.episodes is not None and args.episodes < 1:
        raise InvalidInputError(f"--episodes: expected >= 1, got {args.episodes}")
    modes = (True, False) if args.relative_perception is None else (bool(args.relative_perception),)
    extra = {} if args.arm is None else {"arm": args.arm}
    rows = reproduce_tasks(out, budget=args.budget, episodes=args.episodes, modes=modes,
                           tasks=tuple(args.tasks or TASKS), progress=not args.no_progress, **extra)
    print((out / "tasks.md").read_text(), end="")
    print(f"wrote {out / 'tasks.json'} and {out / 'tasks.md'} ({len(rows)} rows)")
    return 0
