"""The env's default reward ranks every completed shift above every failed one, over the
scenario ranges of every family: checked on the heuristic, a deliberately failing policy and
noisy or random ones; the returns are the closed forms ``gearshift_env.reward`` states. The
shaped reward's discounted return is the ranked one minus Phi(s_0), as potential-based shaping
promises (Phi = 0 at the episode's end)."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import gearshift_env  # noqa: F401
from baselines.heuristic import HeuristicPolicy
from gearshift_env.env import FAMILY_RANGES

IDS = {"upshift": "Gearshift-v0", "downshift": "GearshiftDown-v0",
       "coasting-upshift": "GearshiftCoasting-v0"}  # fmt: skip


def _episode(env, policy, seed):
    obs, info = env.reset(seed=seed)
    total, t_fail = 0.0, None
    while True:
        t_before = info["time"]
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        total += reward
        if terminated or truncated:
            if not info["shift"]["success"]:
                t_fail = t_before
            return total, info["shift"], t_fail


def _policies(env):
    heuristic = HeuristicPolicy(env)
    rng = np.random.default_rng(0)

    def noisy(scale):
        return lambda obs, info: np.clip(heuristic(info) + rng.normal(0, scale, 3), -1, 1)

    return {
        "heuristic": lambda obs, info: heuristic(info),
        "noisy 0.05": noisy(0.05),
        "noisy 0.3": noisy(0.3),
        "zero (fails)": lambda obs, info: np.zeros(3, np.float32),
        "random": lambda obs, info: rng.uniform(-1, 1, 3),
    }


@pytest.mark.parametrize("family", sorted(IDS))
def test_every_completed_shift_earns_more_than_every_failed_one(family):
    rng = np.random.default_rng(42)
    ranges = FAMILY_RANGES[family]
    completed, failed = [], []
    for k in range(4):  # the family's default, then scenarios drawn over its ranges
        scenario = {} if k == 0 else {f: float(rng.uniform(*r)) for f, r in ranges.items()}
        try:
            env = gym.make(IDS[family], scenario=scenario)
            env.reset(seed=0)
        except ValueError:  # a draw without a steady start: not a scenario of the family
            continue
        total_t = env.unwrapped.schedule.total
        for name, policy in _policies(env).items():
            ret, shift, t_fail = _episode(env, policy, seed=k)
            if shift["success"]:
                lg = np.log1p(shift["J"] / 100.0)
                assert ret == pytest.approx(-lg / (1.0 + lg), rel=1e-9, abs=1e-12), name
                completed.append(ret)
            else:
                assert ret == pytest.approx(-(1.0 + (total_t - t_fail) / total_t), rel=1e-9), name
                failed.append(ret)
    assert completed and failed  # neither side empty: the check is not vacuous
    assert max(failed) < -1.0 < min(completed)


def test_the_batched_env_pays_the_single_envs_rewards():
    single = gym.make("Gearshift-v0")
    heuristic = HeuristicPolicy(single)
    _, info = single.reset(seed=0)
    vec = gym.make_vec("Gearshift-v0", 2, vectorization_mode="vector_entry_point")
    vec.reset(seed=0)
    for _ in range(400):
        a = heuristic(info)
        _, r, term, _, info = single.step(a)
        _, rv, _, _, _ = vec.step(np.stack([a, np.zeros(3)]).astype(np.float32))
        assert rv[0] == pytest.approx(r, rel=1e-9, abs=1e-15)
        if term:
            break
    assert info["shift"]["success"]


def test_the_event_modes_time_limit_counts_as_failing():
    env = gym.make("GearshiftMinTime-v0", schedule={"t_max": 0.62})  # too short to finish
    heuristic = HeuristicPolicy(env)
    _, info = env.reset(seed=0)
    total, truncated = 0.0, False
    while not truncated:
        _, reward, terminated, truncated, info = env.step(heuristic(info))
        total += reward
        assert not terminated
    assert not info["shift"]["success"] and total < -1.0


def test_the_cost_reward_is_the_cost_and_bad_options_are_refused():
    env = gym.make("Gearshift-v0", reward="cost")
    heuristic = HeuristicPolicy(env)
    ret, shift, _ = _episode(env, lambda obs, info: heuristic(info), seed=0)
    assert ret == pytest.approx(-shift["J"], rel=1e-12)
    with pytest.raises(ValueError, match="invalid reward"):
        gym.make("Gearshift-v0", reward="shaped-by-hand")
    for gamma in (0.0, 1.5, float("nan"), True, "0.99"):
        with pytest.raises(ValueError, match="invalid gamma"):
            gym.make("Gearshift-v0", reward="shaped", gamma=gamma)


def _rewards(env, policy, seed):
    obs, info = env.reset(seed=seed)
    phi0, rewards = env.unwrapped._phi, []
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(obs, info))
        rewards.append(reward)
        if terminated or truncated:
            return np.array(rewards), phi0, info["shift"]


@pytest.mark.parametrize(
    ("every", "gamma", "backend"),
    [(1, 0.99, "compiled"), (5, 0.9, "compiled"), (1, 1.0, "reference")],
)
def test_the_shaped_return_is_the_ranked_one_minus_the_start_potential(every, gamma, backend):
    options = {"decision_every": every, "backend": backend}
    shaped = gym.make("Gearshift-v0", reward="shaped", gamma=gamma, **options)
    ranked = gym.make("Gearshift-v0", reward="ranked", **options)
    ends, twins = set(), _policies(ranked)  # the same draws in the same order
    for name, policy in _policies(shaped).items():
        r_shaped, phi0, shift = _rewards(shaped, policy, seed=3)
        r_ranked, _, shift_ranked = _rewards(ranked, twins[name], seed=3)
        assert shift["J"] == shift_ranked["J"]  # the same episode
        discount = gamma ** np.arange(len(r_shaped))
        assert phi0 < 0.0
        assert discount @ r_shaped == pytest.approx(discount @ r_ranked - phi0, rel=1e-9)
        assert not np.allclose(r_shaped, r_ranked)  # the shaping is not nothing step by step
        ends.add(shift["success"])
    assert ends == {True, False}  # completed and failed episodes both checked


def test_the_batched_env_pays_the_single_envs_shaped_rewards():
    single = gym.make("Gearshift-v0", reward="shaped", randomize=True)
    vec = gym.make_vec("Gearshift-v0", 3, vectorization_mode="vector_entry_point", reward="shaped")
    heuristic = HeuristicPolicy(single)
    _, info = single.reset(seed=0, options={"scenario": {}})
    vec.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(400):
        a = heuristic(info)
        _, r, term, _, info = single.step(a)
        batch = np.stack([a, rng.uniform(-1, 1, 3), np.zeros(3)]).astype(np.float32)
        _, rv, _, _, _ = vec.step(batch)
        assert rv[0] == pytest.approx(r, rel=1e-9, abs=1e-12)
        if term:
            break
    assert info["shift"]["success"]


@pytest.mark.parametrize("reward", ["ranked", "shaped", "cost"])
def test_the_checkers_are_silent_on_the_reward(reward):
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gym.make("Gearshift-v0", reward=reward).unwrapped, skip_render_check=True)
    sb3 = pytest.importorskip("stable_baselines3.common.env_checker")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3.check_env(gym.make("Gearshift-v0", reward=reward).unwrapped)
