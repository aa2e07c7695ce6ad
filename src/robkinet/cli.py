"""Command line: ``robkinet train | evaluate | sample | reproduce | tune | demo | export | view`` (each
with ``--help``).

Errors a user can cause are printed as one line (``robkinet: error: …``) with exit status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

from .config import TrainConfig, load_config_fields
from .errors import RobkinetError
from .experiments.budgets import BUDGETS
from .methods import TRAINABLE
from .pretrained import PRETRAINED_NAMES
from .scenarios import HELD_OUT_SEED, URDF_TRAIN_DEFAULTS

__all__ = ["main", "build_parser"]



# -- config flags generated from the dataclass ------------------------------------------
def _add_config_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("training config (defaults in brackets)")
    for f in dataclasses.fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        urdf = (f"; URDF robots: {URDF_TRAIN_DEFAULTS[f.name]}" if f.name in URDF_TRAIN_DEFAULTS
                else "")
        kw = {"default": argparse.SUPPRESS, "dest": f.name,
              "help": f"{f.metadata['help']} [{f.default}{urdf}]"}
        t = str(f.type)
        if t == "bool":
            g.add_argument(flag, action=argparse.BooleanOptionalAction, **kw)
        elif t.startswith("tuple"):
            g.add_argument(flag, type=int, nargs="+", metavar="W", **kw)
        else:
            g.add_argument(flag, type={"int": int, "float": float}.get(t, str), **kw)


def _config_from_args(args) -> tuple[TrainConfig, frozenset[str]]:
    """The config of ``--config`` (or, resuming, the run's) with the flags applied, and the
    fields the user set (by a flag or in the file): the others may take the scenario's
    ``train_defaults``."""
    base, given = TrainConfig(), frozenset()
    if args.config or args.resume:
        base, given = load_config_fields(args.config or Path(args.out) / "config.json")
    changes = {f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig)
               if hasattr(args, f.name)}
    return base.replace(**changes), given | set(changes)


# -- verbs -----------------------------------------------------------------------------
def cmd_train(args) -> int:
    from .methods import make_sampler
    from .scenarios import scenario
    from .training import fit, summarize

    config, given = _config_from_args(args)
    if args.urdf or args.end_link or args.scene or args.collide:
        from .errors import InvalidInputError
        from .scenarios import urdf_spec

        if not (args.urdf and args.end_link):
            raise InvalidInputError("--urdf and --end-link go together (and --scene, --collide "
                                    "with them)")
        scene = _scene_into_run(args) if args.scene else None
        config = config.replace(scenario=urdf_spec(args.urdf, args.end_link, args.base_link,
                                                   args.mobile, collide=args.collide, scene=scene))
    scn = scenario(config.scenario, base_dir=args.out)
    config = config.with_defaults(scn.train_defaults, given)
    sampler = make_sampler(config.method)
    history = fit(sampler, scn, config, out_dir=args.out,
                  resume=args.resume, overwrite=args.overwrite, progress=not args.no_progress)
    s = summarize(history)
    print(f"trained {config.method} on {config.scenario} for {s['final_epoch']} epochs "
          f"({s['train_seconds']:.1f} s): DRP {100 * s['final_drp']:.2f} %, "
          f"accuracy {100 * s['final_accuracy']:.2f} % on {config.n_eval} eval targets, "
          f"98 % DRP at epoch {s['epochs_to_98_drp']}; run in {args.out}")
    return 0


def _scene_into_run(args) -> str:
    """Validate ``--scene`` and copy it into the run directory as ``scene.json`` (the run's
    scenario names it relative to the run, so the run rebuilds it wherever it is moved); a
    directory that already holds a run keeps its files unless ``--overwrite``."""
    from .collision import Scene
    from .training import CHECKPOINT, MODEL

    scene = Scene.from_json(args.scene)
    out = Path(args.out)
    if args.overwrite or not ((out / CHECKPOINT).exists() or (out / MODEL).exists()):
        out.mkdir(parents=True, exist_ok=True)
        scene.to_json(out / "scene.json")
    return "scene.json"


def _load(args):
    from .pretrained import pretrained
    from .training import load_run

    if args.pretrained:
        return pretrained(args.pretrained, device=args.device)
    return load_run(args.run, device=args.device)


def _add_sampler_source(p):
    """``--pretrained NAME | --run DIR`` (one required) on ``p``, as :func:`_load` reads them;
    returns the group, for a verb that offers one more source."""
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--pretrained", metavar="NAME", help="a shipped sampler: "
                     f"{', '.join(PRETRAINED_NAMES)} (a URDF robot's needs the urdf extra)")
    src.add_argument("--run", metavar="DIR", help="a run directory")
    return src


def _format_eval(ev: dict, with_rotation: bool) -> str:
    pct = "  ".join(f"{k} {1e3 * v:.4f}" for k, v in ev["position_error_m"].items())
    rot = "  ".join(f"{k} {math.degrees(v):.4f}" for k, v in ev["rotation_error_rad"].items())
    return (f"accuracy {100 * ev['accuracy']:.2f} % of {ev['n_targets']} held-out targets "
            f"(attempts {ev['attempts']})\nposition error (mm): {pct}"
            + (f"\nrotation error (deg): {rot}" if with_rotation else ""))


def cmd_evaluate(args) -> int:
    from .checkpoint import atomic_write_json
    from .training import evaluate, load_run

    sampler = load_run(args.run_dir, device=args.device)
    targets = sampler.scenario.sample_targets(args.n, seed=args.seed)
    ev = evaluate(sampler, targets, attempts=args.attempts)
    print(_format_eval(ev, sampler.scenario.rotation_tolerance is not None))
    if args.json:
        atomic_write_json(args.json, ev)
    return 0


def cmd_sample(args) -> int:
    sampler = _load(args)
    scn = sampler.scenario
    target = scn.target_from_values(args.target)
    configs, ok = sampler.sample(target, refine=args.refine)
    res = scn.check(configs, target.to(configs))
    q = configs[0].tolist()
    print("configuration: " + ", ".join(
        f"{n} = {v:+.6f}" + (f" ({math.degrees(v):+.2f} deg)" if n.startswith(("theta", "q", "psi"))
                             else "") for n, v in zip(scn.output_names, q, strict=True)))
    if scn.out_dim != scn.robot.dof:  # a partial answer (ammr-dc's base): the rest of the robot
        full = scn.full_configuration(configs, target.to(configs))[0].tolist()
        rest = zip(scn.robot.joint_names[scn.out_dim:], full[scn.out_dim:], strict=True)
        print("rest of the configuration: " + ", ".join(f"{n} = {v:+.6f}" for n, v in rest))
    rot = (f", rotation error {math.degrees(float(res.rotation_error[0])):.4f} deg"
           if scn.rotation_tolerance is not None else "")
    print(f"check: {'ok' if bool(ok[0]) else 'FAILED'} — position error "
          f"{1e3 * float(res.position_error[0]):.4f} mm{rot}; {res.reasons()[0]}")
    return 0 if bool(ok[0]) else 1


def cmd_reproduce(args) -> int:
    from .experiments import comparison, report
    from .experiments.budgets import budget

    b = budget(args.budget)
    out = Path(args.out)
    if args.what == "tasks":
        from .experiments.battery.report import cli_tasks

        return cli_tasks(args, out)
    if args.what == "task2-gif":
        from .experiments.battery.animation import GIF_NAME, task2_gif

        print(f"wrote {task2_gif(out / GIF_NAME)}")
        return 0
    from .errors import InvalidInputError
    from .scenarios import scenario

    scenario(args.scenario)  # unknown names fail here, before any work
    from_tune = Path(args.from_tune) if args.from_tune else None
    if from_tune is not None and args.what not in ("table1", "table2"):
        raise InvalidInputError("--from-tune feeds table1 and table2 only")
    if args.what == "table1":
        rows = comparison.table1(args.scenario, args.seeds, b, out, progress=not args.no_progress,
                                 skip_after_miss=args.skip_after_miss, from_tune=from_tune)
    elif args.what == "table2":
        rows = comparison.table2(args.scenario, b, out, progress=not args.no_progress,
                                 from_tune=from_tune)
    else:
        from .experiments.figures import make_figures

        for path in make_figures(args.scenario, b, out, progress=not args.no_progress):
            print(f"wrote {path}")
        return 0
    path = report.write_table(out, args.what, rows)
    print((out / f"{args.what}.md").read_text(), end="")
    print(f"wrote {path} and {path.with_suffix('.md')}")
    return 0


def cmd_tune(args) -> int:
    from .experiments.tuning import BEST, METRICS, TRIALS, best_file, run_search

    res = run_search(args.scenario, args.method, args.budget, args.out, address=args.address,
                     num_samples=args.num_samples, num_cpus=args.num_cpus, metric=args.select,
                     max_failures=args.max_failures, progress=not args.no_progress)
    print((res.out / f"{TRIALS}.md").read_text(), end="")
    if not res.complete:
        ended = sum(r["status"] != "unfinished" for r in res.rows)
        print(f"robkinet: search interrupted ({ended} of {len(res.rows)} trials ended); run the same "
              "command again to resume it", file=sys.stderr)
        return 130
    if res.best is None:
        print(f"robkinet: error: every trial failed; see {res.out / TRIALS}.md", file=sys.stderr)
        return 1
    others = ", ".join(best_file(m) for m in METRICS if m in res.best_by)
    print(f"wrote {res.out / TRIALS}.csv, .md, {res.out / BEST} (the winner by {args.select}) and "
          f"{others}; reproduce the winner with `robkinet train --config {res.out / BEST} --out DIR`")
    return 0


def cmd_demo(args) -> int:
    from .demo import run_demo

    report = run_demo(Path(args.out), epochs=args.epochs, progress=not args.no_progress)
    print(f"report written to {report}")
    return 0


def cmd_export(args) -> int:
    from .export import export_run

    path = export_run(args.run_dir, args.format, args.out)
    print(f"wrote {path} (targets (n, 4, 4) float32 -> configs (n, out_dim))")
    return 0


def cmd_view(args) -> int:
    try:
        from .view import serve, urdf_sampler, with_scene

        if (args.urdf is None) != (args.end_link is None):
            from .errors import InvalidInputError

            raise InvalidInputError("--urdf and --end-link go together")
        if args.urdf:
            sampler = urdf_sampler(args.urdf, args.end_link, args.device, scene=args.scene)
        else:
            sampler = _load(args)
            if args.scene:
                sampler = with_scene(sampler, args.scene)
        return serve(sampler, args.host, args.port)
    except KeyboardInterrupt:
        print("robkinet view: interrupted", file=sys.stderr)
        return 130


# -- parser ----------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="robkinet", description=(
        "Kinematics-informed neural networks (RobKiNet) that sample robot configurations "
        "inside the continuous feasible set."))
    sub = p.add_subparsers(dest="verb", required=True, metavar="VERB")
    _add_train(sub)
    _add_evaluate(sub)
    _add_sample(sub)
    _add_reproduce(sub)
    _add_tune(sub)
    _add_demo(sub)
    _add_export(sub)
    _add_view(sub)
    return p


def _add_train(sub) -> None:
    t = sub.add_parser("train", help="train a sampler; writes a run directory",
                       description="Train a sampler with the shared loop. The run directory gets "
                       "config.json, a checkpoint every epoch, model.ckpt and metrics.json.")
    t.add_argument("--out", required=True, help="run directory")
    t.add_argument("--config", help="JSON file of config fields (e.g. a run's config.json)")
    t.add_argument("--resume", action="store_true", help="continue the run in --out")
    t.add_argument("--overwrite", action="store_true", help="replace a run already in --out")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    g = t.add_argument_group("a URDF robot instead of a named scenario (needs robkinet[urdf]): "
                             "reach 6-D poses, targets from FK of random configurations; trained "
                             "with the URDF recipe (below: 'URDF robots') for every setting not "
                             "given by a flag or --config")
    g.add_argument("--urdf", metavar="FILE", help="URDF file, or example-robot-data:RELATIVE/PATH "
                   "for one shipped by that package (e.g. example-robot-data:panda_description/"
                   "urdf/panda.urdf)")
    g.add_argument("--end-link", metavar="NAME", help="end-effector link of the chain")
    g.add_argument("--base-link", metavar="NAME", help="base link of the chain [the URDF's root]")
    g.add_argument("--mobile", action="store_true", help="mount the arm on the planar base (psi, x, y)")
    g.add_argument("--collide", action="store_true", help="exact self-collision check in ok, "
                   "collision-free targets, the sphere model's cost in the loss (needs pin)")
    g.add_argument("--scene", metavar="FILE", help="obstacles (robkinet.Scene JSON), copied into "
                   "the run; implies --collide")
    _add_config_flags(t)
    t.set_defaults(fn=cmd_train)


def _add_evaluate(sub) -> None:
    e = sub.add_parser("evaluate", help="accuracy and error percentiles of a trained run",
                       description="Exact check on held-out targets (a fixed seed unseen in "
                       "training or per-epoch evaluation).")
    e.add_argument("run_dir", help="run directory written by `robkinet train`")
    e.add_argument("--n", type=int, default=2000, help="held-out targets [2000]")
    e.add_argument("--seed", type=int, default=HELD_OUT_SEED, help="seed of the held-out targets")
    e.add_argument("--attempts", type=int, default=1, help="proposals per target [1]")
    e.add_argument("--device", default="cpu", help="torch device [cpu]")
    e.add_argument("--json", help="also write the figures to this JSON file")
    e.set_defaults(fn=cmd_evaluate)


def _add_sample(sub) -> None:
    s = sub.add_parser("sample", help="one configuration for one target, with its check",
                       description="Answer one target and print the exact check. Exit 1 when "
                       "the answer fails the check (e.g. an unreachable target).")
    _add_sampler_source(s)
    s.add_argument("--target", type=float, nargs="+", required=True, metavar="V",
                   help="target values, metres/radians; planar2: X Y [YAW]; ammr-dc, ammr-wbc: "
                   "X Y Z [YAW] of a bolt in the world frame (tool pointing down); a URDF robot "
                   "(panda): X Y Z [RX RY RZ] (rotation vector)")
    s.add_argument("--refine", action="store_true", help="polish the answer by Levenberg–Marquardt "
                   "steps (a multi-head network tries its other heads if needed)")
    s.add_argument("--device", default="cpu", help="torch device [cpu]")
    s.set_defaults(fn=cmd_sample)


def _add_reproduce(sub) -> None:
    r = sub.add_parser("reproduce", help="the paper's tables and figures",
                       description="Reproduce the paper's Table 1 (epochs to 98 % DRP), Table 2 "
                       "(sampling accuracy) or figures. Every method is tuned first, with an "
                       "equal budget: on the built-in learning-rate x batch-size grid (DDPG's "
                       "points also carry its noise and tau), or from `robkinet tune` outputs "
                       "(--from-tune). Table 1 trains each method's winner by epochs to 98 % "
                       "DRP, Table 2 its winner by accuracy; runs are resumable and reused.")
    r.add_argument("what", choices=["table1", "table2", "figures", "tasks", "task2-gif"],
                   help="task2-gif: the first Task 2 episode of `tasks` as an animated GIF of the "
                        "meshed AMMR, OUT/battery_task2.gif (`make gif`: into docs/img)")
    r.add_argument("--scenario", default="planar2", help="scenario [planar2]")
    r.add_argument("--seeds", type=int, default=3, help="seeds for table1 [3]")
    r.add_argument("--skip-after-miss", action="store_true",
                   help="table1: a method whose seed 0 misses 98 %% DRP within its cap trains no "
                        "further seeds (its mean is undefined anyway); they are listed as not run")
    r.add_argument("--budget", default="full", help=f"{' | '.join(BUDGETS)} [full]")
    r.add_argument("--from-tune", metavar="DIR",
                   help="table1, table2: each trainable method's configuration from the `robkinet "
                        "tune` output in DIR/<method>/ (best_epochs98.json for table1, "
                        "best_accuracy.json for table2; made with --budget equal to this one) "
                        "instead of the built-in grid")
    r.add_argument("--out", default="results", help="output directory [results]")
    r.add_argument("--no-progress", action="store_true", help="no progress bars")
    r.add_argument("--episodes", type=int, default=None,
                   help="tasks: episodes per task [smoke 3, full 100]")
    r.add_argument("--relative-perception", action=argparse.BooleanOptionalAction, default=None,
                   help="tasks: the arm sees the bolt relative to the robot (the paper) or solves "
                   "from the measured base [both: on, then off for comparison]")
    r.add_argument("--arm", choices=("ik", "wbc", "auto"), default=None,
                   help="tasks: ik = the DC sampler's base + closed-form IK [default]; wbc = the "
                        "WBC sampler's base and arm; auto = wbc when shipped")
    r.add_argument("--tasks", nargs="+", default=None, metavar="TASK",
                   help="tasks: which of task1 task2 task3 [all]")
    r.set_defaults(fn=cmd_reproduce)


def _add_tune(sub) -> None:
    from .experiments.tuning import METRICS

    u = sub.add_parser("tune", help="hyperparameter search with Ray Tune (needs robkinet[tune])",
                       description="Search MLP structure x learning rate x batch size (the paper's "
                       "3 x 6 x 8 grid at --budget full) with Ray Tune; ASHA stops poor trials early. "
                       "Every method gets the same budget: as many trials, of as many epochs; "
                       "DDPG's trials also draw its exploration noise and tau. Writes trials.csv/.md, "
                       "best_<metric>.json for every metric and best.json (the --select winner, for "
                       "`train --config`) into --out; the same command on an existing --out "
                       "resumes the search.")
    u.add_argument("--scenario", default="planar2", help="scenario [planar2]")
    u.add_argument("--method", default="robkinet", help=f"{' | '.join(TRAINABLE)} [robkinet]")
    u.add_argument("--budget", default="full", help=f"{' | '.join(BUDGETS)} [full]")
    u.add_argument("--out", required=True, help="output directory (shared storage on a cluster)")
    u.add_argument("--address", help="a running Ray cluster, e.g. HEAD_IP:6379 [start Ray locally]")
    u.add_argument("--num-samples", type=int, help="search K distinct points of the shared "
                   "structure x lr x batch grid drawn with seed 0, the same K and points for every "
                   "method [the shared grid's size: 144 at full]")
    u.add_argument("--num-cpus", type=int, help="CPUs of the local Ray, one per trial [all]")
    u.add_argument("--select", "--metric", dest="select", default="drp", metavar="METRIC",
                   help=f"{' | '.join(METRICS)}: the winner in best.json: the highest last DRP or "
                        "accuracy, or the fewest epochs to 98 %% DRP (ties: accuracy, then DRP); "
                        "ASHA ranks by accuracy for accuracy, else by DRP [drp]")
    u.add_argument("--max-failures", type=int, default=1, help="retries of a crashed trial [1]")
    u.add_argument("--no-progress", action="store_true", help="no Ray status tables")
    u.set_defaults(fn=cmd_tune)


def _add_demo(sub) -> None:
    d = sub.add_parser("demo", help="train RobKiNet on planar2 and write a report (~2 min)",
                       description="Train RobKiNet on the 2-DOF arm, evaluate it on 2,000 "
                       "held-out targets, and write report.md with plots into --out "
                       "(the demo's own directory: its previous contents are replaced).")
    d.add_argument("--out", default="runs/demo", help="output directory [runs/demo]")
    d.add_argument("--epochs", type=int, default=None, help="override the demo's epochs")
    d.add_argument("--no-progress", action="store_true", help="no progress bar")
    d.set_defaults(fn=cmd_demo)


def _add_export(sub) -> None:
    x = sub.add_parser("export", help="write a trained network as ONNX or TorchScript",
                       description="Export the network of a run directory, with the scenario's "
                       "feature encoding inside the graph: input targets (n, 4, 4) float32, output "
                       "configs (n, out_dim). The exact check, refinement and (ammr-dc) the arm's "
                       "closed-form IK stay outside.")
    x.add_argument("run_dir", help="run directory written by `robkinet train`")
    x.add_argument("--format", required=True, choices=["onnx", "torchscript"], help="file format")
    x.add_argument("--out", help="output file [RUN_DIR/model.onnx or RUN_DIR/model.torchscript.pt]")
    x.set_defaults(fn=cmd_export)


def _add_view(sub) -> None:
    v = sub.add_parser("view", help="a browser page: drag a target, the robot follows (needs robkinet[view])",
                       description="Serve an interactive 3-D page (viser) on --host:--port: drag or "
                       "turn the gizmo and the sampler answers; a multi-head network's alternatives "
                       "are translucent ghosts labelled ok/failed with their errors (and the "
                       "colliding pair, among a scene's obstacles). Controls: "
                       "refinement on/off, number of alternatives, a random reachable target. "
                       "Ctrl-C stops it.")
    src = _add_sampler_source(v)
    src.add_argument("--urdf", metavar="FILE", help="a URDF robot without a trained sampler: "
                     "random sampling plus refinement (with --end-link; FILE may be "
                     "example-robot-data:RELATIVE/PATH)")
    v.add_argument("--end-link", metavar="NAME", help="end-effector link of the --urdf chain")
    v.add_argument("--scene", metavar="FILE", help="obstacles (robkinet.Scene JSON) for a URDF "
                   "robot: drawn, and the exact check counts collisions with them (and "
                   "self-collisions); a sampler that has a scene (panda-shelf) gets this one "
                   "instead; a trained network is unchanged")
    v.add_argument("--host", default="127.0.0.1", help="address to serve on [127.0.0.1]")
    v.add_argument("--port", type=int, default=8080, help="port to serve on; the next free one if "
                   "taken [8080]")
    v.add_argument("--device", default="cpu", help="torch device [cpu]")
    v.set_defaults(fn=cmd_view)


def _out_of_memory(exc: BaseException) -> bool:
    msg = str(exc).lower()
    return isinstance(exc, MemoryError) or "out of memory" in msg or "can't allocate memory" in msg


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.fn(args)
    except RobkinetError as exc:
        print(f"robkinet: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # the file system refused: permissions, a full disk, a file for a dir
        where = exc.filename2 or exc.filename or ""  # os.replace: filename2 is the destination
        print(f"robkinet: error: {exc.strerror or exc}: {where}".rstrip(": "), file=sys.stderr)
        return 2
    except (MemoryError, RuntimeError) as exc:
        if not _out_of_memory(exc):
            raise
        print("robkinet: error: out of memory; use fewer targets (--n, --n-train, --n-eval) or a "
              "smaller --batch-size", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("robkinet: interrupted; a run directory keeps its last complete epoch "
              "(continue with --resume)", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
