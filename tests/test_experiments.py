import json

import pytest

from robkinet.cli import main
from robkinet.experiments.budgets import BUDGETS
from robkinet.experiments.report import merge_rows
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
    assert not (out / "runs" / "ann-planar2-s2").exists()
    assert "not run" in (out / "table1.md").read_text()
    tuning = json.loads((out / "tuning" / "planar2-ddpg.json").read_text())
    assert len(tuning["trials"]) == len(BUDGETS["smoke"].lrs) * len(BUDGETS["smoke"].batch_sizes)
    assert main(["reproduce", "table2", "--budget", "smoke", "--out", str(out),
                 "--no-progress"]) == 0
    t2 = json.loads((out / "table2.json").read_text())["rows"]
    assert [r["method"] for r in t2] == ["rs", "ann", "ddpg", "robkinet"]
    for r in t2:
        assert 0 <= r["accuracy_at_1"] <= r["accuracy_at_300"] <= 1 and r["n_targets"] == 256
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
