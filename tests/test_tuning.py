"""The Ray Tune search: the paper's grid, a smoke search end to end, crashes and resume."""

import csv
import dataclasses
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
from robkinet.experiments.budgets import BUDGETS, METHOD_KNOBS
from robkinet.experiments.tuning import (
    BEST,
    METRICS,
    PAPER_SPACE,
    SEARCH,
    SPACES,
    SearchSpace,
    best_file,
    best_trial,
    epochs_to_98,
    point_name,
    run_search,
    search_spec,
    trial_config,
    trial_row,
)
from robkinet.methods import TRAINABLE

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
    # every method's trials train the first 100 epochs of the 1,000-epoch cap's schedule
    full = BUDGETS["full"]
    assert all(full.cap("planar2", m) == 1000 for m in TRAINABLE)
    assert full.search_schedule("planar2") == 1000 == spec["schedule_epochs"]
    assert full.search_epochs("planar2") == 100 == spec["epochs_per_trial"]
    assert spec["grace_epochs"] == full.tune_epochs
    assert all(c.threads == 1 and c.epochs == 1000 for c in configs)
    assert search_spec("planar2", "ann", "full", overrides={"epochs": 7})["epochs_per_trial"] == 7
    assert SPACES["full"] is PAPER_SPACE and SPACES["smoke"].shape == (1, 2, 2)


def test_ddpg_space_has_its_knobs_and_a_drawn_trial_sets_them():
    knobs = METHOD_KNOBS["ddpg"]
    assert knobs["ddpg_noise"] == (0.02, 0.05, 0.1, 0.2, 0.3) and knobs["ddpg_tau"] == (0.001, 0.005, 0.02)
    assert PAPER_SPACE.grid_size("ddpg") == 144 * 15 and PAPER_SPACE.grid_size("robkinet") == 144
    spec = search_spec("planar2", "ddpg", "full")
    assert spec["knobs"] == {k: list(v) for k, v in knobs.items()} and spec["grid_size"] == 2160
    combos = {(p["ddpg_noise"], p["ddpg_tau"]) for p in spec["points"]}
    assert len(combos) == 15  # 144 points deal all 15 combinations, each 9 or 10 times
    for point in spec["points"]:
        cfg = trial_config(spec["base"], point)
        assert (cfg.ddpg_noise, cfg.ddpg_tau) == (point["ddpg_noise"], point["ddpg_tau"])
        assert cfg.ddpg_noise in knobs["ddpg_noise"] and cfg.ddpg_tau in knobs["ddpg_tau"]
        assert "-ddpg_noise" in point_name(point) and "-ddpg_tau" in point_name(point)
    assert len({point_name(p) for p in spec["points"]}) == 144  # distinct run directories
    # the other methods carry no knobs of DDPG's
    assert all(set(p) == {"hidden", "lr", "batch_size"}
               for p in search_spec("planar2", "robkinet", "full")["points"])


@pytest.mark.parametrize("budget, k", [("full", None), ("full", 10), ("smoke", None), ("smoke", 3)])
def test_every_method_gets_the_same_trials(budget, k):
    specs = {m: search_spec("planar2", m, budget, num_samples=k) for m in TRAINABLE}
    shared = {m: [{f: p[f] for f in ("hidden", "lr", "batch_size")} for p in s["points"]]
              for m, s in specs.items()}
    want = k if k is not None else SPACES[budget].size
    for s in specs.values():
        assert s["trials"] == len(s["points"]) == want
        assert s["epochs_per_trial"] == specs["robkinet"]["epochs_per_trial"]
        assert s["grace_epochs"] == specs["robkinet"]["grace_epochs"]
    # the same shared points for every method: DDPG's differ only by their knobs
    assert shared["ann"] == shared["ddpg"] == shared["robkinet"]
    with pytest.raises(InvalidInputError, match=f"1..{SPACES[budget].size}"):
        search_spec("planar2", "ddpg", budget, num_samples=SPACES[budget].size + 1)


def test_num_samples_draws_distinct_points_reproducibly():
    a = PAPER_SPACE.sample(10)
    assert a == PAPER_SPACE.sample(10) and len({point_name(p) for p in a}) == 10
    assert all(p in PAPER_SPACE.points() for p in a) and a != PAPER_SPACE.points()[:10]
    assert PAPER_SPACE.sample(None) == PAPER_SPACE.points()
    for bad in (0, 145):
        with pytest.raises(InvalidInputError, match="1..144"):
            PAPER_SPACE.sample(bad)


# -- selection (hand-made rows, no Ray needed) --------------------------------------------------
def _row(name, status, history, accuracy):
    """A trial row as a search builds it: ``history`` of (epoch, drp), the last one final."""
    point = {"hidden": [8], "lr": float(name), "batch_size": 128}
    epoch, drp = history[-1] if history else (None, None)
    return trial_row(point, status, {"epoch": epoch, "drp": drp, "accuracy": accuracy}, history)


def test_epochs_to_98_reads_the_reported_history():
    assert epochs_to_98([(1, 0.5), (2, 0.97), (3, 0.981), (4, 0.99)]) == 3
    assert epochs_to_98([(4, 0.99), (2, 0.985), (1, 0.5)]) == 2  # any order
    assert epochs_to_98([(1, 0.99), (1, 0.5), (2, 0.98)]) == 2  # a re-reported epoch keeps its last
    assert epochs_to_98([(1, 0.5), (10, 0.979)]) is None and epochs_to_98([]) is None


def test_epochs98_selection_picks_the_trial_with_the_fewest_epochs():
    rows = [
        _row("1", "complete", [(1, 0.9), (2, 0.97), (3, 0.99), (9, 0.999)], 0.99),   # 98 % at 3
        # ASHA stopped it at epoch 4, after it reached 98 % at 2: it counts, and wins
        _row("2", "stopped early", [(1, 0.95), (2, 0.981), (3, 0.97), (4, 0.975)], 0.10),
        # stopped before reaching 98 %: not reached, although its last DRP is the highest
        _row("3", "stopped early", [(1, 0.979), (2, 0.9799)], 0.50),
        _row("4", "complete", [(1, 0.99)], 0.0),                                    # 98 % at 1, but
        _row("5", "complete", [(1, 0.5), (9, 0.97)], 0.6),                          # never reached
    ]
    rows[3]["status"] = "error"  # ... it crashed later: errors never win
    assert rows[2]["epochs_to_98_drp"] is None and rows[1]["epochs_to_98_drp"] == 2
    assert best_trial(rows, "epochs98")["trial"] == rows[1]["trial"]
    # a tie on epochs goes to the higher final accuracy, then the higher final DRP
    tie = _row("6", "complete", [(1, 0.9), (2, 0.98), (9, 0.99)], 0.20)
    assert best_trial([*rows, tie], "epochs98") is tie
    tie2 = _row("7", "complete", [(1, 0.9), (2, 0.98), (9, 0.995)], 0.20)
    assert best_trial([*rows, tie, tie2], "epochs98") is tie2
    # nobody reached 98 %: the highest final accuracy
    assert best_trial([rows[2], rows[4]], "epochs98") is rows[4]
    # the other metrics still rank only the trials that trained every epoch
    assert best_trial(rows, "drp") is rows[0] and best_trial(rows, "accuracy") is rows[0]
    assert best_trial([rows[3]], "epochs98") is None
    with pytest.raises(UnknownNameError, match="metric"):
        best_trial(rows, "loss")
    assert METRICS == ("drp", "accuracy", "epochs98")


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
    assert json.loads((out / best_file("drp")).read_text())["config"] == best["config"]
    spec = json.loads((out / SEARCH).read_text())
    assert spec["trials"] == len(rows) == SPACES["smoke"].size and spec["epochs_per_trial"] == cfg.epochs
    for metric in ("epochs98", "accuracy"):
        doc = json.loads((out / best_file(metric)).read_text())
        assert doc["selected_by"] == metric and doc["search"]["trials"] == len(rows)
    e98 = [r for r in rows if r["epochs_to_98_drp"]]
    if e98:  # the fewest epochs to 98 % DRP, from the trials' reported rows
        fewest = min(int(r["epochs_to_98_drp"]) for r in e98)
        doc = json.loads((out / best_file("epochs98")).read_text())
        assert int(doc["trial"]["epochs_to_98_drp"]) == fewest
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
    for name, values in METHOD_KNOBS.get(method, {}).items():  # DDPG's trials drew its knobs
        assert getattr(res.best, name) == by[1e-3][name] and by[1e-3][name] in values
        assert name in _table(tmp_path / "tune")[0]
    assert load_config(tmp_path / "tune" / BEST) == res.best
    assert "lr: expected > 0" in (tmp_path / "tune" / "trials.md").read_text()


def test_a_trial_trains_the_first_epochs_of_the_caps_schedule(ray_session, tmp_path, monkeypatch):
    """With ``trial_epochs`` below the cap a trial stops there (complete, no model.ckpt) on the
    cap's learning-rate schedule, and best.json keeps the cap's epochs."""
    monkeypatch.setitem(BUDGETS, "smoke", dataclasses.replace(BUDGETS["smoke"], trial_epochs=2))
    space = SearchSpace(structures=((16,),), lrs=(1e-3,), batch_sizes=(256,))
    res = run_search("planar2", "robkinet", "smoke", tmp_path / "tune", space=space, progress=False)
    (row,) = res.rows
    assert res.complete and row["status"] == "complete" and row["epochs"] == 2
    spec = json.loads((tmp_path / "tune" / SEARCH).read_text())
    assert (spec["epochs_per_trial"], spec["schedule_epochs"]) == (2, 3) and res.best.epochs == 3
    run = tmp_path / "tune" / "runs" / row["trial"]
    assert not (run / "model.ckpt").exists()
    assert [h["epoch"] for h in json.loads((run / "metrics.json").read_text())["history"]] == [0, 1, 2]
    assert "up to 2 epochs (the first of a 3-epoch schedule)" in (tmp_path / "tune" / "trials.md").read_text()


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
