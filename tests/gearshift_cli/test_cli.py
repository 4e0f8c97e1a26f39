"""The command line refuses what it cannot do before it works: one line on stderr, exit 2,
nothing left behind."""

from __future__ import annotations

import pytest

from gearshift_cli.main import main


@pytest.mark.parametrize(
    "args, message",
    [
        (["solve", "--out", "/proc/gearshift/sol.npz"], "cannot write /proc/gearshift/sol.npz"),
        (["bench", "--out", "/proc/gearshift/x.json"], "cannot write /proc/gearshift/x.json"),
        (["reproduce", "--out", "/proc/gearshift"], "cannot write /proc/gearshift"),
        (["reproduce", "--starts", "0"], "invalid --starts 0: must be >= 1"),
        (["select", "/nonexistent/run"], "/nonexistent/run"),
        (["refresh", "/nonexistent/solutions"], "no solution folder /nonexistent/solutions"),
    ],
)
def test_an_output_or_input_that_cannot_work_is_refused_before_the_work(args, message, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "args, message",
    [
        (["--num-envs", "0"], "invalid num_envs = 0"),
        (["--env", "Nope-v0"], "unknown env id 'Nope-v0'"),
        (["--hyperparameters", '{"n_steps": "x"}'], "invalid hyperparameter n_steps = 'x'"),
        (["--hyperparameters", '{"gamma": true}'], "invalid hyperparameter gamma = True"),
        (["--hyperparameters", '{"batch_size": 0}'], "invalid hyperparameter batch_size = 0"),
        (["--hyperparameters", '{"gamma": 2.0}'], "invalid hyperparameter gamma = 2.0: in (0, 1]"),
        (["--hyperparameters", '{"learning_rate": NaN}'], "hyperparameter learning_rate = nan"),
        (["--hyperparameters", '{"learning_rate": Infinity}'], "learning_rate = inf: a finite"),
    ],
)
def test_training_settings_out_of_range_leave_no_run_folder(args, message, tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", *args, "--out", str(run)]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not run.exists()


def test_a_run_without_its_run_card_is_not_resumed(tmp_path, capsys):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "vecnormalize_512.npz").write_bytes(b"")
    assert main(["train", "--timesteps", "1024", "--out", str(run), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "without its run_card.json" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "args, message",
    [
        (["simulate", "--seed", "-1"], "argument --seed: -1 is below 0"),
        (["bench", "--shifts", "0"], "argument --shifts: 0 is below 1"),
        (["bench", "--sizes", "64,0"], "argument --sizes: 0 is below 1"),
        (["pool", "--jobs", "0"], "argument --jobs: 0 is below 1"),
        (["pool", "--smooth", "-1"], "argument --smooth: -1 is below 0"),
        (["demonstrations", "--jobs", "0"], "argument --jobs: 0 is below 1"),
        (["jstar", "--jobs", "x"], "argument --jobs: not an int: 'x'"),
        (["jstar", "--jobs", "0"], "argument --jobs: 0 is below 1"),
    ],
)
def test_a_count_out_of_range_is_a_usage_error_before_any_work(args, message, capsys):
    with pytest.raises(SystemExit) as stop:
        main(args)
    assert stop.value.code == 2 and message in capsys.readouterr().err


def test_a_file_that_is_no_policy_is_named(tmp_path, capsys):
    junk = tmp_path / "junk.bin"
    junk.write_bytes(b"not a zip")
    assert main(["evaluate", str(junk), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "is no policy" in err and len(err.strip().splitlines()) == 1
