"""Time-varying LQR around J*: the optimum where the shift runs on it, a correction where not."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import gearshift_env  # noqa: F401
from baselines.expert import OcpReplayPolicy
from baselines.jstar import jstar
from baselines.tvlqr import TvlqrPolicy, state_of
from tests.root import ROOT

SHIPPED = ROOT / "results" / "jstar"


@pytest.fixture(scope="module")
def setting():
    sol = jstar(None, SHIPPED, solve=False)
    assert sol is not None and sol.stats.success
    env = gym.make("Gearshift-v0")
    return env, sol, TvlqrPolicy(env, sol)


def _shift(env, policy, noise: float, seed: int) -> float:
    rng = np.random.default_rng(seed)
    _, info = env.reset(seed=0)
    if hasattr(policy, "reset"):
        policy.reset()
    while True:
        a = np.clip(policy(info) + noise * rng.normal(size=3), -1, 1).astype(np.float32)
        _, _, terminated, truncated, info = env.step(a)
        if terminated or truncated:
            assert info["shift"]["success"]
            return float(info["shift"]["J"])


def test_on_the_optimum_the_feedback_is_silent(setting):
    env, sol, policy = setting
    replayed = _shift(env, OcpReplayPolicy(sol), 0.0, 0)
    assert _shift(env, policy, 0.0, 0) == pytest.approx(replayed, rel=1e-12)
    assert replayed == pytest.approx(sol.objective, rel=1e-3)
    k = 37
    np.testing.assert_allclose(policy.label(k, policy.nominal.x[k]), policy.nominal.action[k])


def test_the_feedback_halves_the_cost_of_disturbed_shifts(setting):
    """Action noise of 1 % of the range each step: the median J of six shifts is far lower
    with the feedback than the open-loop replay's (measured 61.8 against 131.9)."""
    env, sol, policy = setting
    replay = np.median([_shift(env, OcpReplayPolicy(sol), 0.01, s) for s in range(6)])
    closed = np.median([_shift(env, policy, 0.01, s) for s in range(6)])
    assert closed < 0.7 * replay


def test_the_shifts_own_cost_steers_better_off_its_scenario(setting):
    """The default's TVLQR driving a vehicle 5 % heavier: with the shift's own cost as the
    stage cost the shift costs far less than with the uniform tracking cost (measured 19.7
    against 37.2; J* of the default 16.0); on the optimum both are silent."""
    import dataclasses

    from gearshift_env.model.scenario import Scenario

    env, sol, tracking = setting
    shift = TvlqrPolicy(env, sol, q=3.0, r=3.0, cost="shift")
    k = 120
    np.testing.assert_allclose(shift.label(k, shift.nominal.x[k]), shift.nominal.action[k])
    heavy = Scenario(m_veh=Scenario().m_veh * 1.05)
    other = gym.make("Gearshift-v0", scenario=dataclasses.asdict(heavy))
    costs = [_shift(other, policy, 0.0, 0) for policy in (tracking, shift)]
    assert costs[1] < 0.7 * costs[0]
    with pytest.raises(ValueError, match="cost"):
        TvlqrPolicy(env, sol, cost="jerk")  # type: ignore[arg-type]


def test_the_label_follows_the_state_and_bad_input_is_refused(setting):
    env, sol, policy = setting
    _, info = env.reset(seed=0)
    x = state_of(info)
    off = x.copy()
    off[0] += 5.0  # engine 5 rad/s too fast
    assert not np.allclose(policy.label(0, off), policy.label(0, x))
    with pytest.raises(ValueError, match="fixed schedule"):
        TvlqrPolicy(gym.make("GearshiftMinTime-v0"), sol)


def test_a_dagger_round_lowers_the_imitation_loss_on_relabelled_states(setting):
    """Two rounds on a tiny budget: each refit lowers the loss on the round's new states, the
    second round's states being the learner's own (relabelled by the expert)."""
    import torch

    from agents.config import DaggerConfig
    from agents.dagger import dagger

    torch.set_num_threads(1)
    env, _, expert = setting
    learner, history = dagger(env, expert, DaggerConfig(rounds=2, episodes=1, epochs=100))
    assert [h["round"] for h in history] == [0, 1] and history[1]["beta"] == 0.5
    for h in history:
        assert h["loss_new_after"] < h["loss_new_before"], h
    assert history[1]["samples"] > history[0]["samples"]
    obs, _ = env.reset(seed=0)
    assert learner.act(obs).shape == (3,) and np.all(np.abs(learner.act(obs)) <= 1.0)
    with pytest.raises(ValueError, match="beta"):
        DaggerConfig(beta=1.5)


def test_gearshift_dagger_writes_a_learner_that_the_protocol_scores(tmp_path, capsys):
    """``gearshift dagger`` on the shipped default J*: the learner is written as arrays (no
    pickle), read back to the same actions, and ``gearshift evaluate FOLDER`` scores it."""
    from agents.dagger import load_learner
    from agents.evaluate import evaluate, load_policy
    from gearshift_cli.main import main

    out = tmp_path / "dagger"
    args = ["dagger", "--rounds", "1", "--episodes", "1", "--epochs", "20", "--out", str(out)]
    assert main([*args, "--jstar-cache", str(SHIPPED)]) == 0
    assert "round 0:" in capsys.readouterr().out
    learner = load_learner(out)
    obs, _ = gym.make("Gearshift-v0").reset(seed=0)
    assert learner.act(obs).shape == (3,)
    spec = load_policy(str(out))
    result = evaluate(spec, "default", SHIPPED, tmp_path / "ev", plots=False, solve=False)
    assert result["rows"][0]["scenario"] == "default" and np.isfinite(result["rows"][0]["J"])
