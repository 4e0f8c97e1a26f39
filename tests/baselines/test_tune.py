"""The heuristic's gains tuned by CMA-ES, and the torque phase that unwinds the shaft."""

from __future__ import annotations

import dataclasses
import json

import gymnasium as gym
import numpy as np
import pytest

import gearshift_env  # noqa: F401
from baselines.heuristic import Gains, HeuristicPolicy, run_episode
from baselines.tune import Cma, load_gains, save_gains, tune
from gearshift_env.vector import training_pool


def _ellipsoid(x: np.ndarray) -> float:
    rot = np.linalg.qr(np.random.default_rng(3).standard_normal((len(x), len(x))))[0]
    return float(np.sum(10.0 ** np.arange(len(x)) * (rot @ (x - 1.0)) ** 2))


def test_cma_minimises_a_rotated_ill_conditioned_ellipsoid():
    cma = Cma(np.zeros(6), 0.5, seed=1)
    for _ in range(300):
        points = cma.ask()
        cma.tell(points, [_ellipsoid(x) for x in points])
    assert _ellipsoid(cma.mean) < 1e-8  # condition number 1e5, rotated: the covariance learns it


def test_a_restored_search_continues_exactly_as_the_uninterrupted_one():
    a = Cma(np.zeros(4), 0.5, seed=2)
    for _ in range(5):
        points = a.ask()
        a.tell(points, [_ellipsoid(x) for x in points])
    b = Cma(np.zeros(4), 0.5, seed=2)
    b.restore(json.loads(json.dumps(a.state())))  # through JSON, as on disk
    np.testing.assert_array_equal(a.ask(), b.ask())
    np.testing.assert_array_equal(a.mean, b.mean)


def test_tuning_lowers_the_cost_and_an_interrupted_search_resumes(tmp_path):
    out = tmp_path / "tuned.json"
    lines: list[str] = []
    tune(out, generations=2, n_scenarios=2, log=lines.append)
    meta = json.loads(out.read_text())["meta"]
    assert meta["mean_log_J"] <= meta["mean_log_J_start"] and meta["generations"] == 2
    state = json.loads(out.with_name("tuned.state.json").read_text())
    tune(out, generations=3, n_scenarios=2, log=lines.append)
    resumed = json.loads(out.with_name("tuned.state.json").read_text())
    assert resumed["history"][:2] == state["history"] and len(resumed["history"]) == 3
    assert any(line.startswith("resumed at generation 2") for line in lines)
    gains, meta = load_gains(out), json.loads(out.read_text())["meta"]  # the resumed search's
    env = gym.make("Gearshift-v0")
    first = {"scenario": training_pool(2, 7)[0]}
    summary = run_episode(env, HeuristicPolicy(env, gains), options=first)
    assert summary["J"] == pytest.approx(meta["J"][0], rel=1e-12) and meta["generations"] == 3
    with pytest.raises(ValueError, match="other settings"):
        tune(out, generations=3, n_scenarios=2, pool_seed=8)


def test_a_gains_file_with_unknown_names_is_refused(tmp_path):
    save_gains(Gains(boost=0.5), tmp_path / "g.json")
    assert load_gains(tmp_path / "g.json") == Gains(boost=0.5)
    data = json.loads((tmp_path / "g.json").read_text())
    data["gains"]["kp_synch"] = 1.0
    (tmp_path / "g.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match="unknown gains"):
        load_gains(tmp_path / "g.json")
    with pytest.raises(ValueError, match="hold_fraction"):
        Gains(hold_fraction=1.0)  # the torque phase would have no time left to unwind
    with pytest.raises(ValueError, match="kp_sync"):
        Gains(kp_sync=float("nan"))
    (tmp_path / "g.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="not a gains file"):
        load_gains(tmp_path / "g.json")


def test_the_unwinding_torque_phase_lets_the_transmission_disengage_without_ringing():
    """The torque ramp leaves the shaft twisted by the road load when the gear comes out: the
    free transmission (0.2 kg m^2) rings on the shaft, and the synchronisation phase's jerk is
    most of the shift's. Planning the twist to the free transmission's drag reaction removes
    that at the same zero genset torque at the phase end."""
    env = gym.make("Gearshift-v0")
    ramp = run_episode(env, HeuristicPolicy(env))
    gains = dataclasses.replace(Gains(), unwind=True, precompensate=0.0)  # the unwinding alone
    unwind = run_episode(env, HeuristicPolicy(env, gains))
    assert unwind["success"] and abs(unwind["residuals"]["torque.M_gs"]) < 20.0  # its tolerance
    sync = "synchronisation"
    assert unwind["phases"][sync]["jerk"] < 0.02 * ramp["phases"][sync]["jerk"]


def test_a_gains_file_is_a_policy_of_the_evaluation_protocol(tmp_path, jstar_folder):
    from agents.evaluate import evaluate, load_policy

    gains = Gains(unwind=True, precompensate=0.5)
    save_gains(gains, tmp_path / "my-gains.json")
    spec = load_policy(str(tmp_path / "my-gains.json"))
    result = evaluate(spec, "default", jstar_folder, out=tmp_path / "ev", plots=False, solve=False)
    (row,) = result["rows"]
    env = gym.make("Gearshift-v0")
    assert spec.name == "my-gains" and row["success"]
    assert row["J"] == pytest.approx(run_episode(env, HeuristicPolicy(env, gains))["J"], rel=1e-12)
