"""The env takes NumPy's numbers as Python's, refuses booleans and physically impossible
scenarios naming the field, and says when a step length sends it to the slower backend."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import gearshift_env  # noqa: F401


@pytest.mark.parametrize("mass", [np.int64(40000), np.float32(40000), 40000])
def test_numpy_scalars_are_numbers(mass):
    env = gym.make("Gearshift-v0", scenario={"m_veh": mass})
    env.reset(seed=0)
    assert env.unwrapped.sim.scenario.m_veh == 40000.0
    assert type(env.unwrapped.sim.scenario.m_veh) is float


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"m_veh": True}, "invalid scenario m_veh = True: must be a number"),
        ({"backlash_deg": 720}, r"invalid scenario backlash_deg = 720.0: must be in \[0.01, 90\]"),
        ({"backlash_deg": 5e-324}, r"backlash_deg = 5e-324: must be in \[0.01, 90\]"),
        ({"i_g2": 1e-300}, r"invalid scenario i_g2 = 1e-300: must be in \[0.1, 20\]"),
        ({"m_veh": 1e6}, r"invalid scenario m_veh = 1000000.0: must be in \[1000, 100000\]"),
        ({"w_e0": -1}, r"invalid scenario w_e0 = -1.0: must be in \(0, 300\]"),
    ],
)
def test_impossible_scenarios_are_refused_by_name(overrides, message):
    with pytest.raises(ValueError, match=message):
        gym.make("Gearshift-v0", scenario=overrides)


def test_a_numpy_step_length_is_taken_and_an_odd_one_warns_of_the_slower_backend(monkeypatch):
    import gearshift_env.simulator as simulator

    monkeypatch.setattr(simulator, "_WARNED", set())  # once per process: not yet in this one
    env = gym.make("Gearshift-v0", dt=np.float32(0.004))  # taken at its printed value
    assert env.unwrapped.sim.dt == 0.004 and env.unwrapped.sim.backend == "compiled"
    assert type(env.unwrapped.dt) is float and env.unwrapped.dt == 0.004  # what policies read
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        odd = gym.make("Gearshift-v0", dt=0.003)
    assert odd.unwrapped.sim.backend == "reference"
    assert any("reference step" in str(w.message) and "slower" in str(w.message) for w in seen)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"weights": {"jerk": 1e308}}, r"invalid weight jerk = 1e\+308: must be in \[0, 1e\+09\]"),
        ({"weights": {"failure": float("nan")}}, "invalid weight failure = nan"),
        ({"decision_every": 3_000_000}, "decision_every = 3000000: at most the shift's 400 steps"),
        ({"decision_every": 401}, "at most the shift's 400 steps"),
    ],
)
def test_weights_and_decision_rates_that_cannot_give_a_finite_shift_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        gym.make("Gearshift-v0", **kwargs)
    gym.make("Gearshift-v0", decision_every=400)  # one decision for the whole shift: allowed
