"""The env takes NumPy's numbers as Python's, refuses booleans and physically impossible
scenarios naming the field, and says when a step length sends it to the slower backend."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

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
        ({"weights": {"jerk": 1e308}}, r"invalid weight jerk = 1e\+308: 0 or in \[1e-12, 1e\+09\]"),
        ({"weights": {"failure": float("nan")}}, "invalid weight failure = nan"),
        ({"decision_every": 3_000_000}, "decision_every = 3000000: at most the shift's 400 steps"),
        ({"decision_every": 401}, "at most the shift's 400 steps"),
    ],
)
def test_weights_and_decision_rates_that_cannot_give_a_finite_shift_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        gym.make("Gearshift-v0", **kwargs)
    gym.make("Gearshift-v0", decision_every=400)  # one decision for the whole shift: allowed


# -- the input boundary as a property (issue: every keyword and scenario field) -------------
_NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 5e-324, 1e-300, 1e300, -1.0, 0.004, 0.5, 1.0, 3.0, 40000.0]),
    st.integers(-(10**12), 10**12),
    st.booleans(),
    st.text(max_size=3),
    st.none(),
)
_VALID = {  # a near-default value of each field and keyword
    "i_g1": st.floats(5.0, 7.0),
    "i_g2": st.floats(3.5, 5.0),
    "w_e0": st.floats(120.0, 170.0),
    "m_veh": st.floats(20_000.0, 60_000.0),
    "grade": st.floats(-0.02, 0.03),
    "backlash_deg": st.floats(1.0, 60.0),
}
_VALID_KEYWORDS = {
    "dt": st.sampled_from([0.004, 0.002, 0.008, 0.003]),
    "decision_every": st.integers(1, 20),
    "reward": st.sampled_from(["ranked", "shaped", "cost"]),
    "gamma": st.floats(0.9, 1.0),
    "weights": st.dictionaries(
        st.sampled_from(["jerk", "fuel", "time", "boundary", "path", "failure"]),
        st.floats(0.0, 1e3),
        max_size=2,
    ),
    "randomize": st.booleans(),
}
_HOSTILE = st.one_of(  # one field or keyword of a draw in two takes one of these
    _NUMBERS,
    st.sampled_from(["downshift", "coasting-upshift", "nope"]),
    st.dictionaries(st.sampled_from(["jerk", "fuel", "failure", "nope"]), _NUMBERS, max_size=2),
)


@st.composite
def _keywords(draw: st.DrawFn) -> dict:
    """Keywords near the defaults, and in every other draw one of them (or one scenario field,
    the family among them) replaced by a hostile value."""
    kwargs = draw(st.fixed_dictionaries({}, optional=_VALID_KEYWORDS))
    scenario = draw(st.fixed_dictionaries({}, optional=_VALID))
    if draw(st.booleans()):
        key = draw(st.sampled_from([*_VALID_KEYWORDS, *_VALID, "family", "scenario"]))
        value = draw(_HOSTILE)
        if key in _VALID or key == "family":
            scenario[key] = value
        else:
            kwargs[key] = value
    if scenario and "scenario" not in kwargs:
        kwargs["scenario"] = scenario
    return kwargs


_KEYWORDS = _keywords()


def _make_and_run(kwargs: dict) -> str:
    """A one-line ``ValueError`` from ``gym.make``, or up to 40 finite steps of zero action."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the reference step's warning at an odd dt
        try:
            env = gym.make("Gearshift-v0", **kwargs)
        except ValueError as exc:
            assert str(exc).strip() and "\n" not in str(exc).strip(), repr(exc)
            return "refused"
        obs, _ = env.reset(seed=0)
        assert np.all(np.isfinite(obs))
        for _ in range(40):
            obs, reward, terminated, truncated, _ = env.step(np.zeros(3, np.float32))
            assert np.all(np.isfinite(obs)) and np.isfinite(reward), (kwargs, obs, reward)
            if terminated or truncated:
                break
    return "ran"


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kwargs=_KEYWORDS)
def test_any_keywords_give_a_one_line_error_or_a_finite_episode(kwargs):
    event(_make_and_run(kwargs))


@pytest.mark.slow
@settings(max_examples=2000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kwargs=_KEYWORDS)
def test_two_thousand_keyword_draws_give_one_line_errors_or_finite_episodes(kwargs):
    event(_make_and_run(kwargs))
