"""rl-zoo3: the hyperparameter files are gearshift train's defaults, rl-zoo3 trains from them, the
scaled-cost wrapper gives the learner the scaled cost while the env keeps the true one, a zoo
run is evaluated with the env options it trained with."""

from __future__ import annotations

import json
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import gearshift_env  # noqa: F401
from agents.config import HYPERPARAMS, algorithm_kwargs, zoo_entry, zoo_env_kwargs
from agents.saving import UntrustedPickle
from agents.vec_env import FAILURE_PENALTY, REWARD_CLIP, REWARD_SCALE
from agents.zoo import EnvOptions, LearningReward, import_run, zoo_run


def test_train_defaults_are_the_hyperparameter_files():
    from agents.config import DEFAULTS, NUM_ENVS, TrainConfig

    for algo in ("ppo", "sac"):
        assert DEFAULTS[algo] == algorithm_kwargs(algo)
        assert NUM_ENVS[algo] == zoo_entry(algo)["n_envs"]
        assert TrainConfig(algo=algo).merged() == DEFAULTS[algo]
        assert zoo_entry(algo, "Gearshift-v0") == zoo_entry(algo)  # one entry, two ids
    assert DEFAULTS["ppo"]["gamma"] == 0.999 and DEFAULTS["ppo"]["n_steps"] == 256


def test_the_learner_sees_the_scaled_cost_and_the_env_keeps_the_true_one():
    raw = gym.make("Gearshift-v0", reward="cost")  # the true cost, which the wrapper transforms
    wrapped = LearningReward(gym.make("Gearshift-v0"))
    raw.reset(seed=0)
    wrapped.reset(seed=0)
    zero = np.zeros(3, np.float32)  # fails at the end of the torque phase
    total = 0.0
    while True:
        _, r, term, trunc, info = raw.step(zero)
        _, s, term2, trunc2, info2 = wrapped.step(zero)
        assert (term, trunc) == (term2, trunc2)
        total += r
        failed = (term or trunc) and not info["shift"]["success"]
        assert s == pytest.approx((max(r, -REWARD_CLIP) - FAILURE_PENALTY * failed) / REWARD_SCALE)
        if term or trunc:
            break
    assert failed and info2["shift"]["J"] == pytest.approx(-total)
    with pytest.raises(ValueError, match="transform"):
        LearningReward(gym.make("Gearshift-v0"), transform="log")
    with pytest.raises(ValueError, match="algo"):
        zoo_entry("dqn")


def test_rl_zoo3_trains_from_the_file_and_the_run_is_evaluated(tmp_path):
    pytest.importorskip("rl_zoo3")
    from agents.evaluate import evaluate, load_policy

    cmd = [sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo", "--env", "Gearshift-v0"]
    cmd += ["--gym-packages", "gearshift_env", "--conf-file", str(HYPERPARAMS / "ppo.yml")]
    cmd += ["-n", "4096", "-f", str(tmp_path / "logs"), "--seed", "0", "--eval-freq", "-1"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    run = tmp_path / "logs" / "ppo" / "Gearshift-v0_1"
    found = zoo_run(run)
    assert found is not None and found.algo == "ppo" and found.normalization is not None
    assert found.env_options == zoo_env_kwargs("ppo")  # read back from the run's config.yml
    shipped = HYPERPARAMS.parents[1] / "results" / "jstar"
    with pytest.raises(UntrustedPickle, match="vecnormalize.pkl.*--trust-pickle"):
        load_policy(str(run))  # rl-zoo3 pickles its normalisation: loaded only when trusted
    policy = load_policy(str(run), trust_pickle=True)
    result = evaluate(policy, "default", shipped, None, plots=False, solve=False)
    (row,) = result["rows"]
    assert row["scenario"] == "default" and np.isfinite(row["J"]) and np.isfinite(row["gap"])
    assert zoo_run(tmp_path) is None
    # imported as a run folder without pickles, it scores the same
    imported = import_run(run, tmp_path / "imported")
    assert not list(imported.glob("*.pkl"))
    again = evaluate(load_policy(str(imported)), "default", shipped, None, plots=False, solve=False)
    assert again["rows"][0]["J"] == row["J"]
    card = json.loads((imported / "run_card.json").read_text())
    assert card["config"]["env_kwargs"] == zoo_env_kwargs("ppo") and card["timesteps_done"] > 0


def test_training_leaves_the_defaults_as_the_files_say(tmp_path):
    """SB3 adds entries to the policy_kwargs it is given; the defaults must not change."""
    from agents.config import DEFAULTS, TrainConfig
    from agents.train import train

    config = TrainConfig(
        algo="sac",
        env_id="Gearshift-v0",
        timesteps=64,
        num_envs=1,
        hyperparameters={"learning_starts": 32},
        progress_bar=False,
    )
    train(config, tmp_path / "sac")
    assert DEFAULTS["sac"] == algorithm_kwargs("sac")


def test_the_batched_zoo_trains_and_searches_with_the_files_options(tmp_path):
    pytest.importorskip("rl_zoo3")
    pytest.importorskip("optuna")
    from agents.zoo_batched import batched_env

    venv = batched_env("Gearshift-v0", 2, {}, lambda env: EnvOptions(env, decision_every=5))
    assert venv.venv.decision_every == 5 and venv.reward_transform is None
    scaled = batched_env("Gearshift-v0", 2, {}, lambda env: LearningReward(env))
    assert scaled.reward_transform == "scaled" and scaled.venv.template.reward == "cost"
    base = [sys.executable, "-m", "agents.zoo_batched", "--algo", "ppo", "--env", "Gearshift-v0"]
    base += ["--gym-packages", "gearshift_env", "--conf-file", str(HYPERPARAMS / "ppo.yml")]
    base += ["-f", str(tmp_path / "logs"), "--seed", "0"]
    done = subprocess.run(
        [*base, "-n", "4096", "--eval-freq", "-1"],
        capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    run = tmp_path / "logs" / "ppo" / "Gearshift-v0_1"
    assert (run / "batched.monitor.csv").is_file()  # the batched env's VecMonitor
    found = zoo_run(run)
    assert found is not None and found.env_options == zoo_env_kwargs("ppo")
    search = [*base, "-optimize", "--n-trials", "2", "-n", "2048", "--n-evaluations", "1"]
    search += ["--eval-episodes", "1", "--no-optim-plots", "--sampler", "random"]
    done = subprocess.run(search, capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "Number of finished trials:  2" in done.stdout
    assert "log_std_init" in done.stdout  # this task's search space, not rl-zoo3's
