"""The decision rate: one action over k env steps is the k-step ramp of commands stepped one
by one, the same in the batched env, ending where the shift ends; bad values are refused."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import gearshift_env  # noqa: F401
from gearshift_env.decisions import decision_commands


def _actions(n, seed=0):
    return np.random.default_rng(seed).uniform(-1.2, 1.2, (n, 3))  # some beyond the box


@pytest.mark.parametrize("every", [5, 6])
def test_a_decision_is_its_ramp_of_commands(every):
    fine = gym.make("Gearshift-v0")
    coarse = gym.make("Gearshift-v0", decision_every=every)
    _, info = fine.reset(seed=0)
    coarse.reset(seed=0)
    previous = np.array([info["controls"][k] for k in info["controls"]])
    box = fine.unwrapped._box
    previous = np.clip(2 * (previous - np.array(box[0])) / (np.array(box[1]) - box[0]) - 1, -1, 1)
    for action in _actions(400 // every + 1).astype(np.float32):
        total, done = 0.0, False
        for command in decision_commands(previous, action, every):
            obs, r, term, trunc, fine_info = fine.step(command)
            total += r
            if term or trunc:
                done = True
                break
        previous = np.clip(action, -1, 1)
        obs_c, r_c, term_c, trunc_c, info_c = coarse.step(action)
        assert np.array_equal(obs, obs_c) and r_c == pytest.approx(total, rel=1e-12)
        assert (term_c or trunc_c) == done
        if done:
            assert info_c["shift"]["J"] == fine_info["shift"]["J"]
            return
    pytest.fail("the shift did not end")


def test_the_batched_env_decides_as_the_single_one():
    every, n = 6, 3
    vec = gym.make_vec("Gearshift-v0", n, vectorization_mode="vector_entry_point",
                       decision_every=every)  # fmt: skip
    singles = [gym.make("Gearshift-v0", decision_every=every) for _ in range(n)]
    vec.reset(seed=0)
    for env in singles:
        env.reset(seed=0)
    acts = [_actions(80, seed=i) for i in range(n)]
    acts[1][:] = 0.0  # fails at the end of the torque phase, inside a decision
    ended = np.zeros(n, bool)
    for k in range(80):
        _, rv, term, _, _ = vec.step(np.stack([a[k] for a in acts]).astype(np.float32))
        for i, env in enumerate(singles):
            if ended[i]:
                continue
            _, r, t, _, _ = env.step(acts[i][k].astype(np.float32))
            assert rv[i] == pytest.approx(r, rel=1e-9, abs=1e-15) and term[i] == t
            ended[i] = t
        if ended.all():
            break
    assert ended.all()


def test_bad_decision_intervals_are_refused_and_the_checkers_are_silent():
    for bad in (0, 2.5, True, -3):
        with pytest.raises(ValueError, match="decision_every"):
            gym.make("Gearshift-v0", decision_every=bad)
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gym.make("Gearshift-v0", decision_every=5).unwrapped, skip_render_check=True)
