import json

import pytest

from robkinet.cli import main
from robkinet.config import TrainConfig
from robkinet.errors import InvalidInputError, RunDirectoryError
from robkinet.experiments.budgets import BUDGETS, METHOD_KNOBS, base_config
from robkinet.experiments.comparison import (
    SELECT,
    grid_points,
    method_config,
    run_dir,
    table1,
    trained_run,
    tune,
)
from robkinet.experiments.report import merge_rows
from robkinet.experiments.tuning import best_file
from robkinet.methods import TRAINABLE
from robkinet.metrics import drp, epochs_to, explained_variance, optimisation_factor

pytest.importorskip("stable_baselines3")


def test_smoke_tables_and_figures(tmp_path, capsys):
    out = tmp_path / "res"
    assert main(["reproduce", "table1", "--seeds", "2", "--budget", "smoke", "--out", str(out),
                 "--no-progress"]) == 0
    t1 = json.loads((out / "table1.json").read_text())["rows"]
    assert [r["method"] for r in t1] == ["ann", "ddpg", "robkinet"]
    for r in t1:
        assert r["scenario"] == "planar2" and len(r["epochs_to_98_drp"]["per_seed"]) == 2
        assert set(r["epochs_to_98_drp"]) == {"mean", "per_seed"}
        assert {"steps_to_98_drp", "samples_to_98_drp", "seconds_to_98_drp"} <= set(r)
    # a third seed with --skip-after-miss: trained only for methods whose seed 0 reached 98 %
    assert main(["reproduce", "table1", "--seeds", "3", "--skip-after-miss", "--budget", "smoke",
                 "--out", str(out), "--no-progress"]) == 0
    t1b = {r["method"]: r for r in json.loads((out / "table1.json").read_text())["rows"]}
    for r in t1b.values():
        missed = r["epochs_to_98_drp"]["per_seed"][0] is None
        assert r["seeds_skipped"] == ([2] if missed else [])  # seed 1 was already trained
        assert len(r["epochs_to_98_drp"]["per_seed"]) == 3  # one entry per seed, in seed order
        assert r["epochs_to_98_drp"]["per_seed"][:2] == next(
            x for x in t1 if x["method"] == r["method"])["epochs_to_98_drp"]["per_seed"]
        assert (r["epochs_to_98_drp"]["mean"] is None) or not missed
    assert t1b["ann"]["seeds_skipped"] == [2]  # the smoke ANN never reaches 98 % DRP
    assert not list((out / "runs").glob("ann-planar2-*s2"))
    assert "not run" in (out / "table1.md").read_text()
    n = len(BUDGETS["smoke"].lrs) * len(BUDGETS["smoke"].batch_sizes)
    for method in TRAINABLE:  # the same number of trials for every method, a winner per metric
        tuning = json.loads((out / "tuning" / f"planar2-{method}.json").read_text())
        assert len(tuning["trials"]) == tuning["searched"]["trials"] == n
        assert set(tuning["best"]) == {"drp", "accuracy", "epochs98"}
        assert t1b[method]["tuning"]["selected_by"] == "epochs98"
        assert t1b[method]["tuning"]["point"] == {
            "hidden": list(BUDGETS["smoke"].hidden), **tuning["best"]["epochs98"]}
    assert all(set(METHOD_KNOBS["ddpg"]) <= set(t) for t in json.loads(
        (out / "tuning" / "planar2-ddpg.json").read_text())["trials"])
    assert "winner by epochs98" in (out / "table1.md").read_text()
    # a subset of the methods reuses the same runs (nothing trains) and gives the same rows
    sub = table1("planar2", 3, BUDGETS["smoke"], out, progress=False, skip_after_miss=True,
                 methods=("ddpg", "robkinet"))
    assert sub == [t1b["ddpg"], t1b["robkinet"]]
    with pytest.raises(InvalidInputError, match="including ddpg"):
        table1("planar2", 1, BUDGETS["smoke"], out, methods=("robkinet",))
    from robkinet.experiments.figures import table1_drp_curves

    assert table1_drp_curves(list(t1b.values()), out, out / "t1_drp.png").stat().st_size > 0
    assert main(["reproduce", "table2", "--budget", "smoke", "--out", str(out),
                 "--no-progress"]) == 0
    t2 = json.loads((out / "table2.json").read_text())["rows"]
    assert [r["method"] for r in t2] == ["rs", "ann", "ddpg", "robkinet"]
    for r in t2:
        assert 0 <= r["accuracy_at_1"] <= r["accuracy_at_300"] <= 1 and r["n_targets"] == 256
        assert r["tuning"]["selected_by"] == (None if r["method"] == "rs" else "accuracy")
    assert "| planar2 | RobKiNet |" in (out / "table2.md").read_text()
    capsys.readouterr()
    assert main(["reproduce", "figures", "--budget", "smoke", "--out", str(out),
                 "--no-progress"]) == 0
    pngs = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert pngs == ["a_cfs.png", "b_outputs_over_training.png", "c_drp.png", "d_grad_pca.png",
                    "e_critic_q_maps.png"]


def test_merge_rows_replaces_only_the_same_scenario(tmp_path):
    path = tmp_path / "t.json"
    path.write_text(json.dumps({"rows": [{"scenario": "a", "v": 1}, {"scenario": "b", "v": 2}]}))
    merged = merge_rows(path, [{"scenario": "b", "v": 3}])
    assert merged == [{"scenario": "a", "v": 1}, {"scenario": "b", "v": 3}]


def test_metric_functions_on_hand_computed_inputs():
    assert drp(0.02, 1.0) == pytest.approx(0.98)
    assert epochs_to([0.0, 0.5, 0.97, 0.981, 0.99], 0.98) == 3
    assert epochs_to([0.1, 0.2], 0.98) is None
    assert epochs_to([0.0, 0.99], 0.98, epochs=[0, 7]) == 7
    assert optimisation_factor(321.67, 4.33) == pytest.approx(74.29, abs=0.01)
    assert optimisation_factor(None, 3) is None
    import torch

    # gradients along one direction (plus its mean): PC1 explains everything
    d = torch.tensor([1.0, 2.0, -1.0])
    G = torch.stack([d * s for s in (1.0, -2.0, 3.0, 0.5)])
    assert explained_variance(G, 2) == pytest.approx([1.0, 0.0], abs=1e-9)
    # two orthogonal directions with variances 4:1
    G = torch.tensor([[2.0, 0], [-2.0, 0], [0, 1.0], [0, -1.0]])
    assert explained_variance(G, 2) == pytest.approx([0.8, 0.2])


def test_unknown_budget_is_named(capsys):
    assert main(["reproduce", "table1", "--budget", "huge", "--out", "/tmp/robkinet-never"]) == 2
    assert "valid: full, smoke" in capsys.readouterr().err


# -- the equal grid and --from-tune (no training, no Ray) ---------------------------------------
def test_built_in_grid_gives_every_method_the_same_trials():
    for b in BUDGETS.values():
        points = {m: grid_points(m, b) for m in TRAINABLE}
        n = len(b.lrs) * len(b.batch_sizes)
        assert all(len(p) == n for p in points.values())
        shared = {m: [(p["lr"], p["batch_size"]) for p in pts] for m, pts in points.items()}
        assert shared["ann"] == shared["ddpg"] == shared["robkinet"]
        for p in points["ddpg"]:  # DDPG's points carry its own knobs, drawn from its grid
            assert all(p[k] in v for k, v in METHOD_KNOBS["ddpg"].items())
        assert grid_points("ddpg", b) == points["ddpg"]  # a fixed seed
    assert SELECT == {"table1": "epochs98", "table2": "accuracy"}


def test_an_old_tuning_cache_is_refused(tmp_path):
    path = tmp_path / "tuning" / "planar2-ann.json"
    path.parent.mkdir()
    path.write_text(json.dumps({"best": {"lr": 1e-3, "batch_size": 128}, "searched": {
        "lr": [1e-3, 3e-3], "batch_size": [128, 256], "epochs_per_trial": 1}, "trials": []}))
    with pytest.raises(RunDirectoryError, match="planar2-ann.json holds another tuning search"):
        tune("planar2", "ann", BUDGETS["smoke"], tmp_path)


def _winner(tune_dir, method, metric, budget="smoke", file=None, **point):
    """A winner file of `robkinet tune` made by hand in ``tune_dir/<method>/``."""
    cfg = TrainConfig(scenario="planar2", method=method, **point)
    where = tune_dir / method
    where.mkdir(parents=True, exist_ok=True)
    (where / (file or best_file(metric))).write_text(json.dumps({
        "config": cfg.to_dict(), "selected_by": metric,
        "search": {"scenario": "planar2", "method": method, "budget": budget, "metric": metric}}))


def test_from_tune_reads_each_methods_winner(tmp_path):
    b, tuned = BUDGETS["smoke"], tmp_path / "tuned"
    _winner(tuned, "robkinet", "epochs98", hidden=(16, 8), lr=0.02, batch_size=64)
    _winner(tuned, "ann", "accuracy", file="best.json", hidden=(24,), lr=0.004, batch_size=32)
    _winner(tuned, "ddpg", "epochs98", hidden=(12,), lr=0.005, batch_size=96, ddpg_noise=0.3,
            ddpg_tau=0.02, n_train=99)
    cfg, rec = method_config("planar2", "robkinet", b, tmp_path / "out", "epochs98", tuned)
    assert (cfg.hidden, cfg.lr, cfg.batch_size) == ((16, 8), 0.02, 64)
    assert rec == {"selected_by": "epochs98", "source": str(tuned / "robkinet" / "best_epochs98.json"),
                   "point": {"hidden": [16, 8], "lr": 0.02, "batch_size": 64}}
    # only the tuned fields come from the file: caps, sizes and seeds stay the budget's
    cfg, _ = method_config("planar2", "ddpg", b, tmp_path / "out", "epochs98", tuned)
    assert (cfg.ddpg_noise, cfg.ddpg_tau, cfg.lr, cfg.hidden) == (0.3, 0.02, 0.005, (12,))
    assert cfg == base_config("planar2", "ddpg", b).replace(
        hidden=(12,), lr=0.005, batch_size=96, ddpg_noise=0.3, ddpg_tau=0.02)
    # a best.json serves when its search ranked by the metric the table needs
    cfg, rec = method_config("planar2", "ann", b, tmp_path / "out", "accuracy", tuned)
    assert cfg.lr == 0.004 and rec["source"].endswith("ann/best.json")
    assert method_config("planar2", "rs", b, tmp_path / "out", "accuracy", tuned)[1]["point"] == {}
    with pytest.raises(RunDirectoryError, match=r"best_epochs98.json not found \(.*ranks by accuracy"):
        method_config("planar2", "ann", b, tmp_path / "out", "epochs98", tuned)
    _winner(tuned, "robkinet", "accuracy", budget="full", lr=0.01)
    with pytest.raises(InvalidInputError, match="at budget full; expected robkinet on planar2 at "
                                                "budget smoke"):
        method_config("planar2", "robkinet", b, tmp_path / "out", "accuracy", tuned)
    assert not (tmp_path / "out").exists()  # nothing tuned or trained


def test_from_tune_names_the_missing_file_and_its_command(tmp_path, capsys):
    tuned, out = tmp_path / "tuned", tmp_path / "res"
    _winner(tuned, "ann", "epochs98", lr=0.004)
    assert main(["reproduce", "table1", "--budget", "smoke", "--from-tune", str(tuned),
                 "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"{tuned / 'ddpg' / 'best_epochs98.json'} not found" in err
    assert (f"robkinet tune --scenario planar2 --method ddpg --budget smoke --out {tuned / 'ddpg'}"
            in err)
    assert not out.exists()  # refused before any training
    assert main(["reproduce", "table2", "--budget", "smoke", "--from-tune", str(tuned),
                 "--out", str(out)]) == 2
    assert f"{tuned / 'ann' / 'best_accuracy.json'} not found" in capsys.readouterr().err
    assert main(["reproduce", "figures", "--budget", "smoke", "--from-tune", str(tuned),
                 "--out", str(out)]) == 2
    assert "table1 and table2 only" in capsys.readouterr().err


def test_a_run_directory_of_another_config_is_refused(tmp_path):
    cfg = base_config("planar2", "ann", BUDGETS["smoke"])
    run = run_dir(tmp_path, cfg)
    assert run.name == "ann-planar2-h32x32-lr0.003-bs256-s0"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"config": cfg.replace(n_eval=99).to_dict()}))
    with pytest.raises(RunDirectoryError, match="another config \\(differs in: n_eval\\)"):
        trained_run(cfg, tmp_path)


def test_a_run_may_stop_past_its_drp_threshold_and_resumes_there(tmp_path):
    """``trained_run(stop_at_drp, past)``: ``past`` epochs after the first epoch at the
    threshold (here the untrained epoch 0), never past the cap; a second call trains nothing."""
    cfg = base_config("planar2", "robkinet", BUDGETS["smoke"]).replace(epochs=10)
    _, history = trained_run(cfg, tmp_path, progress=False, stop_at_drp=-1.0, past=2)
    assert [h["epoch"] for h in history] == [0, 1, 2]
    run = run_dir(tmp_path, cfg)
    assert not (run / "model.ckpt").exists()
    stamp = (run / "metrics.json").stat().st_mtime_ns
    sampler, again = trained_run(cfg, tmp_path, progress=False, stop_at_drp=-1.0, past=2)
    assert sampler is None and again == history and (run / "metrics.json").stat().st_mtime_ns == stamp
    short = cfg.replace(epochs=3)
    _, capped = trained_run(short, tmp_path / "b", progress=False, stop_at_drp=-1.0, past=50)
    assert capped[-1]["epoch"] == 3 and (run_dir(tmp_path / "b", short) / "model.ckpt").exists()


def test_full_budget_caps_planar2_at_1000_epochs_and_table1_stops_past_98():
    full = BUDGETS["full"]
    assert all(full.cap("planar2", m) == 1000 for m in TRAINABLE)
    assert full.past_98_epochs == 10 and BUDGETS["smoke"].past_98_epochs is None
