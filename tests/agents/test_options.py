"""The env options a hyperparameter file sets: applied to the zoo's envs by a wrapper, resolved
by ``gearshift train`` (the file's for the whole action, none for a residual learner), and a
policy that decides every k steps evaluated on the shift it was trained on."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import gearshift_env  # noqa: F401
from agents.config import TrainConfig, zoo_env_kwargs, zoo_transform
from agents.evaluate import EveryK
from agents.zoo import EnvOptions


def test_the_wrapper_sets_and_checks_the_options():
    env = EnvOptions(gym.make("Gearshift-v0"), decision_every=5, reward="shaped", gamma=0.99)
    u = env.unwrapped
    assert (u.decision_every, u.reward, u.gamma) == (5, "shaped", 0.99)
    env.reset(seed=0)
    assert u._phi < 0.0  # the shaped reward's potential is set at the reset
    steps = 0
    while True:
        _, _, terminated, truncated, info = env.step(np.zeros(3, np.float32))
        steps += 1
        if terminated or truncated:
            break
    assert info["time"] == pytest.approx(5 * steps * u.dt)
    for bad, match in (
        ({"decision_every": 0}, "decision_every"),
        ({"reward": "nice"}, "invalid reward"),
        ({"gamma": 2.0}, "invalid gamma"),
        ({"dt": 0.001}, "unknown env options"),
    ):
        with pytest.raises(ValueError, match=match):
            EnvOptions(gym.make("Gearshift-v0"), **bad)


def test_train_takes_the_files_options_for_the_whole_action_only():
    whole = TrainConfig(algo="ppo")
    assert whole.env_options == zoo_env_kwargs("ppo") and "decision_every" in whole.env_options
    assert whole.transform == zoo_transform("ppo") is None  # the env's own (ranked) reward
    over = TrainConfig(algo="ppo", env_kwargs={"decision_every": 10})
    assert over.env_options["decision_every"] == 10
    residual = TrainConfig(algo="ppo", residual="heuristic")
    assert residual.env_options == {} and residual.transform == "scaled"
    assert TrainConfig(algo="ppo", reward_transform=None).transform is None
    with pytest.raises(ValueError, match="reward_transform"):
        TrainConfig(algo="ppo", reward_transform="log")


def test_a_k_step_policy_in_the_one_step_env_makes_the_k_step_shift():
    rng = np.random.default_rng(0)
    weights = rng.normal(0.0, 0.3, (3, 26))

    def decide(obs):
        return np.tanh(weights @ obs)

    for every in (5, 10):
        coarse = gym.make("Gearshift-v0", decision_every=every)
        obs, info = coarse.reset(seed=0)
        while True:
            obs, _, terminated, _, info = coarse.step(decide(obs).astype(np.float32))
            if terminated:
                break
        fine = gym.make("Gearshift-v0")
        policy = EveryK(decide, every, fine)
        for _ in range(2):  # a second shift starts a new ramp
            obs2, info2 = fine.reset(seed=0)
            while True:
                obs2, _, terminated, _, info2 = fine.step(policy(obs2, info2))
                if terminated:
                    break
            assert info2["shift"]["J"] == pytest.approx(info["shift"]["J"], rel=1e-9)
            assert info2["time"] == pytest.approx(info["time"])
            np.testing.assert_allclose(obs2, obs, rtol=1e-6, atol=1e-6)
