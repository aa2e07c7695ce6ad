"""The Ray Tune search: the paper's grid, a smoke search end to end, crashes and resume."""

import csv
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from robkinet.cli import main
from robkinet.config import TrainConfig, load_config
from robkinet.errors import InvalidInputError, UnknownNameError
from robkinet.experiments.tuning import (
    BEST,
    PAPER_SPACE,
    SEARCH,
    SPACES,
    SearchSpace,
    point_name,
    run_search,
    search_spec,
    trial_config,
)

SMALL = {"include_dashboard": False, "object_store_memory": 100 * 2**20, "log_to_driver": False}


@pytest.fixture(scope="module")
def ray_session():
    """One local Ray (2 CPUs, no dashboard, 100 MB object store) for every search below."""
    ray = pytest.importorskip("ray")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    ray.init(address="local", num_cpus=2, **SMALL)
    yield ray
    ray.shutdown()


def _table(out):
    with open(out / "trials.csv", newline="") as f:
        return list(csv.DictReader(f))


# -- the search space (no Ray needed) ---------------------------------------------------------
def test_paper_space_has_the_papers_counts():
    assert PAPER_SPACE.shape == (3, 6, 8) and PAPER_SPACE.size == 144
    points = PAPER_SPACE.points()
    assert len({point_name(p) for p in points}) == 144  # distinct run directories
    spec = search_spec("planar2", "robkinet", "full")
    assert spec["space_shape"] == [3, 6, 8] and spec["points"] == points
    configs = [trial_config(spec["base"], p) for p in points]  # every point is a valid config
    assert {c.hidden for c in configs} == set(PAPER_SPACE.structures)
    assert {c.lr for c in configs} == set(PAPER_SPACE.lrs)
    assert {c.batch_size for c in configs} == set(PAPER_SPACE.batch_sizes)
    assert all(c.threads == 1 and c.epochs == 300 for c in configs)
    assert SPACES["full"] is PAPER_SPACE and SPACES["smoke"].shape == (1, 2, 2)


def test_num_samples_draws_distinct_points_reproducibly():
    a = PAPER_SPACE.sample(10)
    assert a == PAPER_SPACE.sample(10) and len({point_name(p) for p in a}) == 10
    assert all(p in PAPER_SPACE.points() for p in a) and a != PAPER_SPACE.points()[:10]
    assert PAPER_SPACE.sample(None) == PAPER_SPACE.points()
    for bad in (0, 145):
        with pytest.raises(InvalidInputError, match="1..144"):
            PAPER_SPACE.sample(bad)


def test_spec_checks_names_before_any_work():
    with pytest.raises(UnknownNameError, match="trainable method 'rs'"):
        search_spec("planar2", "rs")
    with pytest.raises(UnknownNameError, match="scenario"):
        search_spec("nope", "robkinet")
    with pytest.raises(UnknownNameError, match="metric"):
        search_spec("planar2", "ann", metric="loss")


def test_an_out_holding_another_search_is_refused(tmp_path, capsys):
    out = tmp_path / "tune"
    out.mkdir()
    (out / SEARCH).write_text(json.dumps(search_spec("planar2", "robkinet", "smoke")))
    assert main(["tune", "--method", "ann", "--budget", "smoke", "--out", str(out)]) == 2
    assert "differs in: method" in capsys.readouterr().err
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x").write_text("")
    assert main(["tune", "--budget", "smoke", "--out", str(tmp_path / "other")]) == 2
    assert "not empty" in capsys.readouterr().err


# -- searches -----------------------------------------------------------------------------------
def test_smoke_search_writes_table_and_best_that_train_reproduces(ray_session, tmp_path, capsys):
    out = tmp_path / "tune"
    argv = ["tune", "--scenario", "planar2", "--method", "robkinet", "--budget", "smoke",
            "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    rows = _table(out)
    assert sorted(r["trial"] for r in rows) == sorted(point_name(p) for p in SPACES["smoke"].points())
    assert all(r["status"] in ("complete", "stopped early") and not r["error"] for r in rows)
    assert "| trial | hidden | lr |" in (out / "trials.md").read_text()
    best = json.loads((out / BEST).read_text())
    winner = max((r for r in rows if r["status"] == "complete"), key=lambda r: float(r["drp"]))
    assert best["trial"]["trial"] == winner["trial"] and best["search"]["budget"] == "smoke"
    cfg = load_config(out / BEST)
    assert (cfg.lr, cfg.batch_size, cfg.threads) == (float(winner["lr"]), int(winner["batch_size"]), 1)
    # `train --config best.json` accepts it and reproduces the winning trial
    run = tmp_path / "retrain"
    assert main(["train", "--config", str(out / BEST), "--out", str(run), "--no-progress"]) == 0
    history = json.loads((run / "metrics.json").read_text())["history"]
    assert history[-1]["epoch"] == cfg.epochs
    assert history[-1]["drp"] == pytest.approx(float(winner["drp"]), abs=1e-9)
    # the same command on the finished directory restores the search without training again
    model = out / "runs" / winner["trial"] / "model.ckpt"
    stamp = model.stat().st_mtime_ns
    capsys.readouterr()
    assert main(argv) == 0
    assert _table(out) == rows and model.stat().st_mtime_ns == stamp


def test_a_crashing_trial_is_recorded_and_the_others_complete(ray_session, tmp_path):
    method = "ddpg" if _has("stable_baselines3") else "ann"
    space = SearchSpace(structures=((16,),), lrs=(1e-3, -1.0), batch_sizes=(256,))
    res = run_search("planar2", method, "smoke", tmp_path / "tune", space=space, max_failures=0,
                     progress=False)
    assert res.complete
    by = {r["lr"]: r for r in res.rows}
    assert by[-1.0]["status"] == "error" and "lr: expected > 0" in by[-1.0]["error"]
    assert by[1e-3]["status"] == "complete" and by[1e-3]["epochs"] == 3 and not by[1e-3]["error"]
    assert isinstance(res.best, TrainConfig) and res.best.lr == 1e-3 and res.best.method == method
    assert load_config(tmp_path / "tune" / BEST) == res.best
    assert "lr: expected > 0" in (tmp_path / "tune" / "trials.md").read_text()


def test_interrupted_search_resumes_from_out(ray_session, tmp_path):
    """SIGINT a search (a separate process with its own Ray) mid-trial, then run it again."""
    out = tmp_path / "tune"
    args = dict(space=SearchSpace(((32, 32),), (1e-3,), (128, 256)), overrides={"epochs": 40})
    code = (f"from robkinet.experiments.tuning import SearchSpace, run_search\n"
            f"run_search('planar2', 'robkinet', 'smoke', {str(out)!r}, num_cpus=1, "
            f"space=SearchSpace(((32, 32),), (1e-3,), (128, 256)), overrides={{'epochs': 40}}, "
            f"progress=False)\n")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "RAY_USAGE_STATS_ENABLED": "0"}
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300  # Ray starts slowly on a loaded machine
        while not list(out.glob("runs/*/checkpoint.ckpt")):  # the first trial trains
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()[-2000:]
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    rows = _table(out)
    assert not (out / BEST).exists() and "unfinished" in {r["status"] for r in rows}
    res = run_search("planar2", "robkinet", "smoke", out, progress=False, **args)
    assert res.complete and (out / BEST).exists()
    first = next(r for r in res.rows if r["batch_size"] == 128)
    assert first["status"] == "complete" and first["epochs"] == 40 and first["resumed_from"] >= 1
    # resumed bit-identically: the same config trained without interruption ends the same
    from robkinet.methods import make_sampler
    from robkinet.scenarios import scenario
    from robkinet.training import fit

    cfg = trial_config(search_spec("planar2", "robkinet", "smoke", **args)["base"],
                       {"hidden": [32, 32], "lr": 1e-3, "batch_size": 128})
    straight = fit(make_sampler("robkinet"), scenario("planar2"), cfg, progress=False)
    assert first["drp"] == pytest.approx(straight[-1]["drp"], abs=1e-9)
    history = json.loads((out / "runs" / first["trial"] / "metrics.json").read_text())["history"]
    assert [h["epoch"] for h in history] == list(range(41))


def _has(module: str) -> bool:
    try:
        __import__(module)
    except ImportError:
        return False
    return True
