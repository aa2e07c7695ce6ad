import pytest

from robkinet.cli import main

VERBS = ["train", "evaluate", "sample", "reproduce", "tune", "demo", "export", "view"]


@pytest.mark.parametrize("verb", VERBS)
def test_help(verb, capsys):
    with pytest.raises(SystemExit) as e:
        main([verb, "--help"])
    assert e.value.code == 0
    assert "usage: robkinet" in capsys.readouterr().out


def one_line_error(capsys, argv, match):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("robkinet: error:") and match in err and "Traceback" not in err
    assert len(err.splitlines()) == 1


def test_train_evaluate_sample_round_trip(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "--epochs", "2", "--n-train", "1024", "--n-eval", "128",
                 "--hidden", "16", "16", "--out", str(run), "--no-progress"]) == 0
    assert "trained robkinet on planar2 for 2 epochs" in capsys.readouterr().out
    assert main(["evaluate", str(run), "--n", "100"]) == 0
    assert "of 100 held-out targets" in capsys.readouterr().out
    code = main(["sample", "--run", str(run), "--target", "0.3", "0.2"])
    out = capsys.readouterr().out
    assert code in (0, 1) and "configuration: theta1" in out and "position error" in out
    one_line_error(capsys, ["train", "--epochs", "2", "--out", str(run)], "already holds a run")
    # resume of a finished run trains nothing more and succeeds
    assert main(["train", "--resume", "--out", str(run), "--no-progress"]) == 0


def test_sample_pretrained(capsys):
    assert main(["sample", "--pretrained", "planar2", "--target", "0.3", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "check: ok" in out


def test_sample_refine_makes_the_answer_exact(capsys):
    assert main(["sample", "--pretrained", "planar2", "--target", "0.3", "0.2"]) == 0
    raw = float(capsys.readouterr().out.split("position error ")[1].split(" mm")[0])
    assert main(["sample", "--pretrained", "planar2", "--target", "0.3", "0.2", "--refine"]) == 0
    refined = float(capsys.readouterr().out.split("position error ")[1].split(" mm")[0])
    assert refined <= 1e-4 < raw  # printed to 0.0001 mm: the refined answer is exact


def test_unreachable_target_exits_1_with_reason(capsys):
    assert main(["sample", "--pretrained", "planar2", "--target", "2.0", "0.0"]) == 1
    assert "FAILED" in capsys.readouterr().out


@pytest.mark.parametrize("argv, match", [
    (["sample", "--pretrained", "planar9", "--target", "0", "0"], "unknown pretrained sampler"),
    (["sample", "--pretrained", "planar2", "--target", "0.1"], "expected X Y"),
    (["sample", "--pretrained", "planar2", "--target", "nan", "0.1"], "finite"),
    (["train", "--scenario", "nope", "--out", "/tmp/robkinet-never"], "unknown scenario 'nope'"),
    (["train", "--method", "nope", "--epochs", "1", "--out", "/tmp/robkinet-never"],
     "unknown method 'nope'"),
    (["train", "--loss", "l9", "--out", "/tmp/robkinet-never"], "loss: unknown value"),
    (["evaluate", "/tmp/robkinet-no-such-run"], "run directory not found"),
    (["train", "--resume", "--out", "/tmp/robkinet-no-such-run"], "config file not found"),
])
def test_bad_input_is_one_line(capsys, argv, match):
    one_line_error(capsys, argv, match)


def test_corrupt_run_is_reported(tmp_path, capsys):
    run = tmp_path / "run"
    main(["train", "--epochs", "1", "--n-train", "256", "--n-eval", "64", "--hidden", "8",
          "--out", str(run), "--no-progress"])
    (run / "model.ckpt").write_bytes(b"RKCKPT1\n" + b"0" * 64 + b"\nbroken")
    one_line_error(capsys, ["evaluate", str(run)], "corrupt")


def test_demo_writes_report(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--epochs", "2", "--no-progress"]) == 0
    report = (out / "report.md").read_text()
    assert "accuracy at 1 mm" in report
    for png in ("drp.png", "error_histogram.png", "solutions.png"):
        assert (out / png).stat().st_size > 10_000


@pytest.mark.skipif(__import__("torch").cuda.is_available(), reason="checks the no-GPU message")
def test_cuda_without_gpu_is_a_clear_error(capsys):
    one_line_error(capsys, ["sample", "--pretrained", "planar2", "--device", "cuda",
                            "--target", "0.3", "0.2"], "CUDA is not available")


def test_sample_pretrained_ammr_dc_prints_the_arm(capsys):
    code = main(["sample", "--pretrained", "ammr-dc", "--target", "0.2", "0.1", "0.8", "0.3"])
    out = capsys.readouterr().out
    assert code == 0 and "configuration: psi" in out and "rest of the configuration: q1" in out
    assert "rotation error" in out
