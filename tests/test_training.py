import json

import pytest
import torch

import robkinet as rk
from robkinet.training import CHECKPOINT, CONFIG, METRICS, MODEL

TINY = rk.TrainConfig(epochs=3, n_train=2048, n_eval=256, batch_size=128, hidden=(32, 32))


def test_loss_falls_and_drp_rises(tmp_path):
    s = rk.make_sampler("robkinet")
    h = rk.fit(s, rk.scenario("planar2"), TINY, out_dir=tmp_path, progress=False)
    assert [r["epoch"] for r in h] == [0, 1, 2, 3]
    assert h[3]["loss"] < 0.5 * h[1]["loss"]
    assert h[0]["drp"] == 0.0 and h[3]["drp"] > 0.6
    assert h[3]["steps"] == 3 * 16 and h[3]["samples"] == 3 * 2048 and h[3]["train_seconds"] > 0
    for name in (CHECKPOINT, MODEL, METRICS, CONFIG):
        assert (tmp_path / name).exists()
    info = json.loads((tmp_path / CONFIG).read_text())
    assert info["seed"] == 0 and info["config"]["epochs"] == 3 and "git_commit" in info
    metrics = json.loads((tmp_path / METRICS).read_text())
    assert metrics["summary"]["final_epoch"] == 3 and len(metrics["history"]) == 4


def _strip(h):
    return [{k: v for k, v in r.items() if k != "train_seconds"} for r in h]


def test_same_seed_gives_identical_weights_and_metrics():
    scn = rk.scenario("planar2")
    a, b = rk.make_sampler("robkinet"), rk.make_sampler("robkinet")
    ha, hb = rk.fit(a, scn, TINY, progress=False), rk.fit(b, scn, TINY, progress=False)
    assert _strip(ha) == _strip(hb)
    for x, y in zip(a.net.state_dict().values(), b.net.state_dict().values(), strict=True):
        assert torch.equal(x, y)
    c = rk.make_sampler("robkinet")
    hc = rk.fit(c, scn, TINY.replace(seed=1), progress=False)
    assert hc[-1]["loss"] != ha[-1]["loss"]


class _Interrupt(Exception):
    pass


def test_interrupted_run_resumes_to_the_same_result(tmp_path):
    scn = rk.scenario("planar2")
    ref = rk.make_sampler("robkinet")
    h_ref = rk.fit(ref, scn, TINY, out_dir=tmp_path / "ref", progress=False)

    steps = {"n": 0}

    def die_in_epoch_3(_module):
        steps["n"] += 1
        if steps["n"] == 2 * 16 + 5:  # mid-way through epoch 3
            raise _Interrupt

    with pytest.raises(_Interrupt):
        rk.fit(rk.make_sampler("robkinet"), scn, TINY, out_dir=tmp_path / "cut", progress=False,
                                        on_step=die_in_epoch_3)
    assert not (tmp_path / "cut" / MODEL).exists()  # the run did not finish
    res = rk.make_sampler("robkinet")
    h_res = rk.fit(res, scn, TINY, out_dir=tmp_path / "cut", resume=True, progress=False)
    assert _strip(h_res) == _strip(h_ref)
    for a, b in zip(ref.net.state_dict().values(), res.net.state_dict().values(), strict=True):
        assert torch.equal(a, b)


def test_existing_run_is_not_overwritten(tmp_path):
    scn = rk.scenario("planar2")
    rk.fit(rk.make_sampler("robkinet"), scn, TINY.replace(epochs=1), out_dir=tmp_path, progress=False)
    before = (tmp_path / MODEL).read_bytes()
    with pytest.raises(rk.RunDirectoryError, match="already holds a run"):
        rk.fit(rk.make_sampler("robkinet"), scn, TINY, out_dir=tmp_path, progress=False)
    assert (tmp_path / MODEL).read_bytes() == before


def test_resume_with_other_config_is_refused(tmp_path):
    scn = rk.scenario("planar2")
    rk.fit(rk.make_sampler("robkinet"), scn, TINY.replace(epochs=1), out_dir=tmp_path, progress=False)
    with pytest.raises(rk.RunDirectoryError, match="differs in: lr"):
        rk.fit(rk.make_sampler("robkinet"), scn, TINY.replace(epochs=1, lr=0.1), out_dir=tmp_path,
                                        resume=True, progress=False)


def test_load_run_and_corrupt_model(tmp_path):
    scn = rk.scenario("planar2")
    s = rk.make_sampler("robkinet")
    rk.fit(s, scn, TINY.replace(epochs=1), out_dir=tmp_path, progress=False)
    loaded = rk.load_run(tmp_path)
    T = scn.sample_targets(32, seed=1)
    assert torch.equal(loaded.sample(T)[0], s.sample(T)[0])
    (tmp_path / MODEL).write_bytes((tmp_path / MODEL).read_bytes()[:-100])
    with pytest.raises(rk.CheckpointError, match="corrupt"):
        rk.load_run(tmp_path)


def test_config_validation():
    with pytest.raises(rk.InvalidInputError, match="epochs"):
        rk.TrainConfig(epochs=0)
    with pytest.raises(rk.InvalidInputError, match="loss: unknown value"):
        rk.TrainConfig(loss="l7")
    with pytest.raises(rk.InvalidInputError, match="collision_at: unknown value 'after'"):
        rk.TrainConfig(collision_at="after")
    with pytest.raises(rk.InvalidInputError, match="unknown config fields: nope"):
        rk.TrainConfig().replace(nope=1)


def test_stop_at_drp_ends_early_and_stays_resumable(tmp_path):
    scn = rk.scenario("planar2")
    cfg = TINY.replace(epochs=6)
    h = rk.fit(rk.make_sampler("robkinet"), scn, cfg, out_dir=tmp_path, progress=False,
                                        stop_at_drp=0.5)
    first = next(r["epoch"] for r in h if r["drp"] >= 0.5)
    assert h[-1]["epoch"] == first < 6 and not (tmp_path / MODEL).exists()
    h2 = rk.fit(rk.make_sampler("robkinet"), scn, cfg, out_dir=tmp_path, resume=True, progress=False)
    assert h2[-1]["epoch"] == 6 and (tmp_path / MODEL).exists()


def test_init_starts_from_another_runs_weights_and_records_them(tmp_path):
    import hashlib

    scn = rk.scenario("planar2")
    first = rk.make_sampler("robkinet")
    h1 = rk.fit(first, scn, TINY, out_dir=tmp_path / "a", progress=False)
    second = rk.make_sampler("robkinet")
    h2 = rk.fit(second, scn, TINY.replace(init=str(tmp_path / "a"), epochs=1, lr=1e-4),
                out_dir=tmp_path / "b", progress=False)
    # epoch 0 of the second run evaluates the first run's final weights, not a fresh network
    assert h2[0]["mean_error_m"] == pytest.approx(h1[-1]["mean_error_m"], rel=1e-6)
    assert h2[0]["mean_error_m"] < 0.5 * h1[0]["mean_error_m"]
    info = json.loads((tmp_path / "b" / CONFIG).read_text())
    assert info["config"]["init"] == str(tmp_path / "a")
    sha = hashlib.sha256((tmp_path / "a" / MODEL).read_bytes()).hexdigest()
    assert info["init_run"]["weights_sha256"] == sha
    assert info["init_run"]["command"] == json.loads((tmp_path / "a" / CONFIG).read_text())["command"]
    # a fresh run's config names no init
    assert "init_run" not in json.loads((tmp_path / "a" / CONFIG).read_text())


def test_a_bad_init_is_one_clear_error_and_writes_nothing(tmp_path):
    scn = rk.scenario("planar2")
    for init, words in (("nonesuch", "neither a run directory nor a shipped sampler"),
                        ("planar2", "does not fit this run's (.*body\\.")):
        out = tmp_path / init
        with pytest.raises(rk.InvalidInputError, match=words.replace("(", r"\(", 1)):
            rk.fit(rk.make_sampler("robkinet"), scn, TINY.replace(init=init), out_dir=out,
                   progress=False)
        assert not out.exists()
    rk.fit(rk.make_sampler("ann"), scn, TINY.replace(method="ann", epochs=1),
           out_dir=tmp_path / "ann", progress=False)
    with pytest.raises(rk.InvalidInputError,
                       match="holds a sampler of method 'ann'; this run trains 'robkinet'"):
        rk.fit(rk.make_sampler("robkinet"), scn, TINY.replace(init=str(tmp_path / "ann")),
               progress=False)
