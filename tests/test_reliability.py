"""Interruption safety, corrupt checkpoints and determinism (issue 8).

The kill tests run ``robkinet train`` in subprocesses (1 torch thread each, as the reference
run) and compare everything a run leaves behind except wall-clock seconds: the metrics.json
history and summary, the final weights, the optimiser and schedule state and the RNG states.
"""

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time

import pytest
import torch

import robkinet as rk
from robkinet.checkpoint import load_checkpoint, save_checkpoint
from robkinet.cli import main
from robkinet.training import CHECKPOINT, CONFIG, METRICS, MODEL

EPOCHS = 40
TRAIN = ["train", "--scenario", "planar2", "--method", "robkinet", "--epochs", str(EPOCHS),
         "--n-train", "2048", "--n-eval", "128", "--batch-size", "128", "--hidden", "32", "32",
         "--seed", "3", "--threads", "1", "--no-progress"]
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}
TIMING = ("train_seconds", "seconds_to_98_drp")  # wall-clock: the only figures allowed to differ


def _cli(*args) -> list[str]:
    return [sys.executable, "-m", "robkinet.cli", *args]


def _run(*args, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run(_cli(*args), env=ENV, capture_output=True, text=True, timeout=timeout)


def _no_timing(d: dict) -> dict:
    return {k: v for k, v in d.items() if k not in TIMING}


def _outcome(run) -> dict:
    """Everything a finished run leaves, wall-clock seconds removed."""
    metrics = json.loads((run / METRICS).read_text())
    last = load_checkpoint(run / CHECKPOINT)
    return {"history": [_no_timing(r) for r in metrics["history"]],
            "summary": _no_timing(metrics["summary"]),
            "model": load_checkpoint(run / MODEL)["model"],
            "sampler": last["sampler"], "rng": last["rng"]}


def _assert_identical(a, b, where="run"):
    """Nested dicts/lists of tensors and numbers, equal bit for bit."""
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for k in a:
            _assert_identical(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_identical(x, y, f"{where}[{i}]")
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def _epoch(run) -> int:
    """Epoch of the run's checkpoint (0 before the first one)."""
    path = run / CHECKPOINT
    return int(load_checkpoint(path)["epoch"]) if path.exists() else 0


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run, started in the background; ``reference()`` waits for its outcome."""
    run = tmp_path_factory.mktemp("reference") / "run"
    proc = subprocess.Popen(_cli(*TRAIN, "--out", str(run)), env=ENV, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    cache = {}

    def outcome():
        if not cache:
            _, err = proc.communicate(timeout=300)
            assert proc.returncode == 0, err
            cache["v"] = _outcome(run)
        return cache["v"]

    yield outcome
    if proc.poll() is None:
        proc.kill()
        proc.wait()


def test_sigkill_at_an_arbitrary_moment_then_resume_is_bit_identical(tmp_path, reference):
    seed = int(os.environ.get("RK_KILL_SEED", random.SystemRandom().randrange(2**32)))
    rng = random.Random(seed)
    target, delay = rng.randint(1, EPOCHS - 10), rng.uniform(0.0, 0.06)
    why = f"kill seed {seed} (RK_KILL_SEED={seed} repeats it): after epoch {target} + {delay:.3f} s"
    run = tmp_path / "run"
    proc = subprocess.Popen(_cli(*TRAIN, "--out", str(run)), env=ENV, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 240
        while _epoch(run) < target:
            assert proc.poll() is None, f"{why}: training ended first ({proc.stderr.read()})"
            assert time.monotonic() < deadline, why
            time.sleep(0.01)
        time.sleep(delay)  # somewhere inside a later epoch, its evaluation or checkpoint write
        assert proc.poll() is None, f"{why}: training finished before the kill"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL, why
    killed_at = _epoch(run)
    assert target <= killed_at < EPOCHS and not (run / MODEL).exists(), (why, killed_at)

    res = _run("train", "--resume", "--out", str(run), "--no-progress")
    assert res.returncode == 0, (why, res.stderr)
    assert f"for {EPOCHS} epochs" in res.stdout
    assert not list(run.glob(".*.tmp")), "stale temporary files left after resume"
    _assert_identical(reference(), _outcome(run), why)


def test_sigkill_during_the_checkpoint_write_keeps_the_previous_one(tmp_path, reference):
    """The process is killed inside the checkpoint write of epoch 3, after half of the bytes reached
    the temporary file: epoch 2's checkpoint stays intact and the run resumes from it."""
    run = tmp_path / "run"
    script = (
        "import os, signal, sys\n"
        "import robkinet.checkpoint as ck\n"
        "from robkinet.cli import main\n"
        "real, n = os.replace, [0]\n"
        "def replace(src, dst):\n"
        "    if str(dst).endswith('checkpoint.ckpt'):\n"
        "        n[0] += 1\n"
        "        if n[0] == 3:\n"
        "            os.truncate(src, os.path.getsize(src) // 2)\n"
        "            os.kill(os.getpid(), signal.SIGKILL)\n"
        "    real(src, dst)\n"
        "ck.os.replace = replace\n"
        "sys.exit(main(sys.argv[1:]))\n")
    proc = subprocess.run([sys.executable, "-c", script, *TRAIN, "--out", str(run)], env=ENV,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert _epoch(run) == 2 and not (run / MODEL).exists()
    (torn,) = run.glob(".checkpoint.ckpt.*.tmp")
    assert 0 < torn.stat().st_size < (run / CHECKPOINT).stat().st_size

    res = _run("train", "--resume", "--out", str(run), "--no-progress")
    assert res.returncode == 0, res.stderr
    assert not torn.exists()
    _assert_identical(reference(), _outcome(run), "resumed after a torn write")


@pytest.fixture(scope="module")
def partial_run(tmp_path_factory):
    """A run stopped after 2 of 4 epochs (checkpoint.ckpt, config.json, metrics.json)."""
    run = tmp_path_factory.mktemp("partial") / "run"
    cfg = rk.TrainConfig(epochs=4, n_train=256, n_eval=64, batch_size=128, hidden=(8,))
    rk.fit(rk.make_sampler("robkinet"), rk.scenario("planar2"), cfg, out_dir=run, progress=False,
                                    stop_after=2)
    return run


def _one_line(capsys, argv, match):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("robkinet: error:") and match in err and len(err.splitlines()) == 1, err
    return err


@pytest.mark.parametrize("damage", ["truncate", "flip a byte", "empty"])
def test_corrupt_checkpoint_is_reported_and_never_overwritten(tmp_path, capsys, partial_run,
                                                              damage):
    run = tmp_path / "run"
    shutil.copytree(partial_run, run)
    raw = bytearray((run / CHECKPOINT).read_bytes())
    if damage == "truncate":
        raw = raw[: len(raw) - 1000]
    elif damage == "flip a byte":
        raw[len(raw) // 2] ^= 0x01
    else:
        raw = bytearray()
    (run / CHECKPOINT).write_bytes(bytes(raw))
    before = {p.name: p.read_bytes() for p in run.iterdir()}

    err = _one_line(capsys, ["train", "--resume", "--out", str(run), "--no-progress"],
                    str(run / CHECKPOINT))
    assert "corrupt" in err or "not a robkinet checkpoint" in err
    _one_line(capsys, ["train", "--epochs", "4", "--out", str(run), "--no-progress"],
              "already holds a run")
    _one_line(capsys, ["evaluate", str(run), "--n", "10"], str(run / CHECKPOINT))
    with pytest.raises(rk.CheckpointError):
        rk.load_run(run)
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before  # nothing written


def test_a_checkpoint_of_another_run_is_refused(tmp_path, capsys, partial_run):
    run = tmp_path / "run"
    shutil.copytree(partial_run, run)
    state = load_checkpoint(run / CHECKPOINT)
    state["config"] = {**state["config"], "lr": 0.1}  # a valid file, but not this run's
    save_checkpoint(run / CHECKPOINT, state)
    before = (run / CHECKPOINT).read_bytes()
    _one_line(capsys, ["train", "--resume", "--out", str(run), "--no-progress"],
              "belongs to another run")
    (run / CONFIG).write_text("{not json")
    _one_line(capsys, ["train", "--resume", "--out", str(run), "--no-progress"],
              "not readable JSON")
    assert (run / CHECKPOINT).read_bytes() == before


def test_resume_after_the_last_epoch_only_writes_the_results(tmp_path, partial_run):
    """Killed after the final checkpoint but before model.ckpt/metrics.json: resume finishes."""
    run = tmp_path / "run"
    shutil.copytree(partial_run, run)
    cfg = rk.TrainConfig(epochs=4, n_train=256, n_eval=64, batch_size=128, hidden=(8,))
    h = rk.fit(rk.make_sampler("robkinet"), rk.scenario("planar2"), cfg, out_dir=run, resume=True,
                                        progress=False)
    (run / MODEL).unlink()
    (run / METRICS).unlink()
    h2 = rk.fit(rk.make_sampler("robkinet"), rk.scenario("planar2"), cfg, out_dir=run, resume=True,
                                         progress=False)
    assert h2 == h and (run / MODEL).exists()
    assert json.loads((run / METRICS).read_text())["history"] == h


def _weights(sampler) -> dict:
    return sampler.model_state()


def test_ann_same_seed_is_bit_identical_other_seed_is_not():
    scn = rk.scenario("planar2")
    cfg = rk.TrainConfig(method="ann", epochs=2, n_train=1024, n_eval=128, batch_size=128,
                         hidden=(32, 32))
    runs = [rk.make_sampler("ann") for _ in range(3)]
    hist = [rk.fit(s, scn, cfg.replace(seed=1 if i == 2 else 0), progress=False)
            for i, s in enumerate(runs)]
    _assert_identical([_no_timing(r) for r in hist[0]], [_no_timing(r) for r in hist[1]])
    _assert_identical(_weights(runs[0]), _weights(runs[1]))
    assert not torch.equal(runs[0].net.body[0].weight, runs[2].net.body[0].weight)
    assert hist[2][-1]["loss"] != hist[0][-1]["loss"]


def test_ddpg_same_seed_and_resume_are_bit_identical(tmp_path):
    """Two DDPG runs with one seed: one uninterrupted, one stopped after epoch 1 and resumed from
    its run directory (which must restore numpy's and the env's RNGs and sb3's pending state)."""
    pytest.importorskip("stable_baselines3")
    scn = rk.scenario("planar2")
    cfg = rk.TrainConfig(method="ddpg", epochs=2, n_train=256, n_eval=64, batch_size=128,
                         hidden=(16, 16))
    a = rk.make_sampler("ddpg")
    ha = rk.fit(a, scn, cfg, progress=False)
    rk.fit(rk.make_sampler("ddpg"), scn, cfg, out_dir=tmp_path, progress=False, stop_after=1)
    b = rk.make_sampler("ddpg")
    hb = rk.fit(b, scn, cfg, out_dir=tmp_path, resume=True, progress=False)
    _assert_identical([_no_timing(r) for r in ha], [_no_timing(r) for r in hb])
    _assert_identical(_weights(a), _weights(b))
    _assert_identical(_weights(b), load_checkpoint(tmp_path / MODEL)["model"])


# -- bad input through the CLI and config files: one line, exit status 2 ------------------------

@pytest.mark.parametrize("fields, match", [
    ({"epochs": "ten"}, "epochs: expected an integer, got 'ten'"),
    ({"lr": None}, "lr: expected a finite number, got None"),
    ({"hidden": [0, 16]}, "hidden: expected positive layer widths"),
    ({"hidden": "32"}, "hidden: expected a list of integers"),
    ({"seed": -1}, "seed: expected an integer in [0, 2**32)"),
    ({"activation": "swish"}, "activation: unknown value 'swish'"),
    ({"redraw_targets": "yes"}, "redraw_targets: expected true or false"),
    ({"device": "gpu"}, "device: 'gpu' is not a torch device"),
])
def test_bad_config_files_are_one_line(tmp_path, capsys, fields, match):
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({"epochs": 1, "n_train": 64, "n_eval": 16, **fields}))
    _one_line(capsys, ["train", "--config", str(cfg), "--out", str(tmp_path / "run"),
                       "--no-progress"], match)
    assert not (tmp_path / "run" / CHECKPOINT).exists()


def test_file_system_refusals_are_one_line(tmp_path, capsys, partial_run):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    _one_line(capsys, ["train", "--epochs", "1", "--n-train", "64", "--n-eval", "16",
                       "--hidden", "8", "--out", str(blocker / "run"), "--no-progress"],
              "Not a directory")
    run = tmp_path / "run"
    shutil.copytree(partial_run, run)
    _one_line(capsys, ["evaluate", str(run), "--n", "10", "--json", str(tmp_path)],
              f"Is a directory: {tmp_path}")  # the destination, not the temporary file
    assert not list(tmp_path.parent.glob(f".{tmp_path.name}.*.tmp"))
    _one_line(capsys, ["evaluate", str(run), "--n", "0"], "n >= 1")
    _one_line(capsys, ["reproduce", "table1", "--seeds", "0", "--budget", "smoke", "--out",
                       str(tmp_path / "results")], "seeds: expected an integer >= 1")


def test_far_targets_are_unreachable_data_not_errors(capsys):
    for target in (["2.0", "0.0"], ["1e30", "0"], ["5", "3e38"]):
        assert main(["sample", "--pretrained", "planar2", "--target", *target]) == 1
        out = capsys.readouterr().out
        assert "check: FAILED" in out and "position error" in out
    _one_line(capsys, ["sample", "--pretrained", "planar2", "--target", "1e300", "0"],
              "beyond the torch.float32 range")


def test_python_api_type_errors_are_invalid_input():
    scn = rk.scenario("planar2")
    with pytest.raises(rk.InvalidInputError, match="scenario: expected a Scenario"):
        rk.make_sampler("rs").setup("planar2", rk.TrainConfig())
    with pytest.raises(rk.InvalidInputError, match="config: expected a TrainConfig"):
        rk.fit(rk.make_sampler("robkinet"), scn, {"epochs": 1})
    with pytest.raises(rk.InvalidInputError, match="method 'robkinet'.* fit got 'planar2' and 'ann'"):
        rk.fit(rk.make_sampler("ann"), scn, rk.TrainConfig(epochs=1), out_dir="/tmp/robkinet-never")
    with pytest.raises(rk.InvalidInputError, match="not a UR-type arm"):
        from robkinet.kinematics.ur_ik import ur_ik

        ur_ik(rk.robot("planar2"), torch.eye(4))
    with pytest.raises(rk.InvalidInputError, match="run_dir: expected a path"):
        rk.load_run(None)
