"""The JAX learners: a run end to end (card, curve, checkpoint, resume, policy, evaluation),
what a run's states say, and the policy file's refusals."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

pytest.importorskip("jax")

from agents.jaxrl.train import JaxRun, train
from agents.policy_file import MlpPolicy, load

TINY = {"num_envs": 8, "num_steps": 4, "hidden": [8], "eval_envs": 2, "minibatches": 2}
ENV = {"decision_every": 10}


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_a_run_trains_resumes_and_is_scored_by_evaluate(algo, tmp_path, capsys):
    """Two iterations' budget, then one more: the card says finished and counts the env steps
    of both sessions, the curve has a row an iteration, the second session resumes from the
    first's checkpoint, and the policy file is scored by ``gearshift evaluate``."""
    from gearshift_cli.main import main

    hp = dict(TINY)
    if algo == "sac":
        hp = {k: v for k, v in hp.items() if k != "minibatches"}
        hp |= {"learning_starts": 8, "batch": 8, "updates_per_decision": 1, "buffer": 256}
    out = tmp_path / algo
    run = JaxRun(algo=algo, seed=1, env_kwargs=ENV, hyperparameters=hp, env_steps=1.0)
    first = run
    lines: list[str] = []
    train(first, out, log=lines.append)
    card = json.loads((out / "run_card.json").read_text())
    assert card["status"] == "finished" and card["iterations"] == 1
    steps = card["env_steps_done"]
    assert 0 < steps <= 8 * 4 * 10 and card["config"]["step"] == "auto"
    again = dataclasses.replace(run, env_steps=steps + 1.0)
    train(again, out, log=lines.append)
    assert any(line.startswith("resuming from iteration 1") for line in lines)
    card = json.loads((out / "run_card.json").read_text())
    assert card["status"] == "finished" and card["iterations"] == 2 and card["sessions"] == 2
    rows = (out / "learning_curve.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 2
    policy = load(out)
    assert policy.env == ENV and policy.meta["algo"] == algo and policy.obs_dim == 26
    a = policy(np.zeros(26))
    assert a.shape == (3,) and np.all(np.abs(a) <= 1)
    args = ["evaluate", str(out), "--scenarios", "default", "--no-plots", "--out"]
    assert main([*args, str(tmp_path / "ev")]) == 0
    assert "| default |" in capsys.readouterr().out


def test_a_run_of_another_configuration_or_without_its_card_is_refused(tmp_path):
    run = JaxRun(algo="ppo", env_kwargs=ENV, hyperparameters=TINY, minutes=None, env_steps=1.0)
    out = tmp_path / "run"
    train(run, out, log=lambda s: None)
    other = dataclasses.replace(run, seed=5)
    with pytest.raises(ValueError, match="another configuration"):
        train(other, out)
    (out / "run_card.json").unlink()
    with pytest.raises(ValueError, match="without its run_card"):
        train(run, out)


def test_a_crash_is_recorded_as_failed_with_its_error(tmp_path, monkeypatch):
    from agents.jaxrl import train as T

    def broken(self):
        raise OSError("No space left on device")

    monkeypatch.setattr(T._Session, "_learn", broken)
    run = JaxRun(algo="ppo", env_kwargs=ENV, hyperparameters=TINY, minutes=None, env_steps=1.0)
    with pytest.raises(OSError):
        train(run, tmp_path / "run")
    card = json.loads((tmp_path / "run" / "run_card.json").read_text())
    assert card["status"] == "failed" and card["error"] == "No space left on device"
    assert not (tmp_path / "run" / "policy.npz").exists()


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        ({"algo": "dqn"}, "invalid algo"),
        ({"minutes": None, "env_steps": None}, "needs a budget"),
        ({"hyperparameters": {"gamma": 2.0}}, "invalid gamma"),
        ({"hyperparameters": {"lr": 1e-3}}, "unknown ppo hyperparameters"),
        ({"step": "gpu"}, "invalid step"),
        ({"minutes": float("nan")}, "invalid minutes"),
    ],
)
def test_bad_run_settings_are_refused_with_one_line(bad, message):
    with pytest.raises(ValueError, match=message):
        JaxRun(**bad)


def test_a_damaged_or_foreign_policy_file_is_named_and_a_wrong_observation_refused(tmp_path):
    policy = MlpPolicy((np.ones((26, 4)), np.ones((4, 3))), (np.zeros(4), np.zeros(3)))
    policy.save(tmp_path)
    assert load(tmp_path)(np.zeros(26)).shape == (3,)
    with pytest.raises(ValueError, match="26"):
        load(tmp_path)(np.zeros(25))
    npz = tmp_path / "policy.npz"
    npz.write_bytes(npz.read_bytes()[:100])
    with pytest.raises(ValueError, match="policy.npz"):
        load(tmp_path)
    (tmp_path / "policy.json").write_text('{"format": 7}')
    with pytest.raises(ValueError, match="policy.json"):
        load(tmp_path)


def test_backend_jax_without_the_extra_names_it(monkeypatch, capsys):
    import builtins

    from gearshift_cli.main import main

    real = builtins.__import__

    def no_jax(name, *args, **kwargs):
        if name == "optax":
            raise ImportError("No module named 'optax'")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_jax)
    assert main(["train", "--backend", "jax", "--algo", "ppo"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "[jax]" in err[0]
