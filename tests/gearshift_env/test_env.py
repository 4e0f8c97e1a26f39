"""The Gymnasium env: API checks, determinism, pickling, vector envs, robustness, bad input."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import gearshift_env  # noqa: F401
from baselines.heuristic import HeuristicPolicy, record_actions, run_episode
from gearshift_env.model.integrate import H_LASH, H_MAX
from gearshift_env.model.phases import PHASES
from tests.root import ROOT

ENV_IDS = ["Gearshift-v0", "GearshiftMinTime-v0", "GearshiftRandom-v0"]


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_gymnasium_check_env_without_warnings(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(env_id, render_mode="rgb_array")
        check_env(env.unwrapped)
        env.reset(seed=0)
        env.step(env.action_space.sample())  # passive checker on the first step
        frame = env.render()
        assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_sb3_check_env_without_warnings(env_id):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(gym.make(env_id), warn=True)


def test_subproc_vec_env_with_spawn():
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    # "module:id" makes each spawned worker import the package that registers the env
    vec = make_vec_env(
        "gearshift_env:Gearshift-v0",
        n_envs=2,
        seed=0,
        vec_env_cls=SubprocVecEnv,
        vec_env_kwargs={"start_method": "spawn"},
    )
    try:
        obs = vec.reset()
        assert obs.shape == (2, gym.make("Gearshift-v0").observation_space.shape[0])
        for _ in range(5):
            obs, rewards, _dones, infos = vec.step(np.zeros((2, 3), dtype=np.float32))
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rewards))
        assert infos[0]["phase"] == "torque"
    finally:
        vec.close()


def _rollout(env, actions, seed):
    out = []
    obs, info = env.reset(seed=seed)
    out.append((obs, 0.0, False, False, info["state"]))
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append((obs, r, term, trunc, info["state"]))
        if term or trunc:
            obs, info = env.reset()
            out.append((obs, 0.0, False, False, info["state"]))
    return out


def test_same_seed_same_trajectory_across_episodes():
    rng = np.random.default_rng(1)
    actions = rng.uniform(-0.2, 0.2, (300, 3)).astype(np.float32) + np.array([-0.3, -1, 0])
    a = _rollout(gym.make("GearshiftRandom-v0"), actions, seed=7)
    b = _rollout(gym.make("GearshiftRandom-v0"), actions, seed=7)
    assert len(a) == len(b) and len(a) > len(actions)  # at least one episode boundary
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x[0], y[0])
        assert x[1:4] == y[1:4] and x[4] == y[4]
    c = _rollout(gym.make("GearshiftRandom-v0"), actions[:1], seed=8)
    assert not np.array_equal(a[0][0], c[0][0])  # the randomised start depends on the seed


def test_pickled_copy_continues_identically():
    env = gym.make("Gearshift-v0")
    policy = HeuristicPolicy(env)
    _, info = env.reset(seed=0)
    for _ in range(260):  # into the synchronisation phase
        _, _, _, _, info = env.step(policy(info))
    clone = pickle.loads(pickle.dumps(env))
    info_clone = dict(info)
    for _ in range(60):
        a = policy(info)
        o1, r1, t1, tr1, info = env.step(a)
        o2, r2, t2, tr2, info_clone = clone.step(a)
        np.testing.assert_array_equal(o1, o2)
        assert (r1, t1, tr1) == (r2, t2, tr2)
        assert info["state"] == info_clone["state"]


def test_heuristic_completes_default_shift_through_every_phase():
    env = gym.make("Gearshift-v0")
    policy = HeuristicPolicy(env)
    _, info = env.reset(seed=0)
    labels, lash, half = [info["phase"]], [], None
    half = env.unwrapped.sim.scenario.beta(env.unwrapped.params) / 2
    while True:
        _, reward, term, trunc, info = env.step(policy(info))
        assert np.isfinite(reward)
        if info["phase"] != labels[-1]:
            labels.append(info["phase"])
        if info["phase"] == "backlash traverse":
            lash.append(info["state"]["theta_bl"] / half)
        if term or trunc:
            break
    shift = info["shift"]
    assert term and not trunc
    assert shift["success"], shift["reason"]
    assert labels == [spec.label for spec in PHASES]  # every phase, in order
    assert min(lash) < -0.5 and lash[-1] >= 0.99  # the lash is crossed in phase 3a
    assert shift["duration"] == pytest.approx(1.6)
    assert shift["J"] == pytest.approx(sum(p["cost"] for p in shift["phases"].values()))


@pytest.mark.parametrize("seed", range(6))
def test_heuristic_completes_randomised_shifts(seed):
    env = gym.make("GearshiftRandom-v0")
    shift = run_episode(env, HeuristicPolicy(env), seed=seed)
    assert shift["success"], (shift["reason"], env.unwrapped.sim.scenario)


def test_min_time_mode_ends_phases_on_events():
    env = gym.make("GearshiftMinTime-v0")
    shift = run_episode(env, HeuristicPolicy(env), seed=0)
    assert shift["success"] and shift["within_tolerance"], shift["reason"]
    durations = [shift["phases"][spec.label]["duration"] for spec in PHASES]
    assert durations[1] == pytest.approx(0.3)  # synchronisation is fixed in every problem
    assert durations[0] != pytest.approx(0.7)  # the torque phase ended on M_gs = 0
    assert abs(shift["residuals"]["torque.M_gs"]) < 1e-6  # located inside the substep
    assert shift["residuals"]["backlash.lash_closed"] >= -1e-9


def test_min_time_mode_truncates_at_the_time_limit():
    env = gym.make("GearshiftMinTime-v0", schedule={"t_max": 1.2})
    env.reset(seed=0)
    hold = env.unwrapped.sim.boundary.start.u
    from gearshift_env.observation import physical_to_action

    action = physical_to_action(hold, env.unwrapped.params)
    for _ in range(400):
        _, _, term, trunc, info = env.step(action)
        if term or trunc:
            break
    assert trunc and not term
    assert info["shift"]["reason"] == "not finished"


def test_step_halving_keeps_the_shift(params):
    """Replaying the same actions with half the RK4 substeps changes the end state by < 1e-3
    (scaled) and the totals by < 0.5 % (jerk), < 1e-4 (fuel)."""
    env = gym.make("Gearshift-v0")
    actions, info = record_actions(env, HeuristicPolicy(env), seed=0)
    # the reference simulator: a compiled kernel of other substeps would be compiled first
    fine = gym.make("Gearshift-v0", h_max=H_MAX / 2, h_lash=H_LASH / 2, backend="reference")
    fine.reset(seed=0)
    for a in actions:
        _, _, _, _, info_fine = fine.step(a)
    scale = np.array([1, 1e4, 1e4, 1e3, 1, 1e-2, 1e-2, 1, 1e3])
    z = np.array(list(info["state"].values()))
    z_fine = np.array(list(info_fine["state"].values()))
    assert np.max(np.abs(z - z_fine) / np.maximum(np.abs(z), scale)) < 1e-3
    s, f = info["shift"], info_fine["shift"]
    assert s["jerk"] == pytest.approx(f["jerk"], rel=0.005)
    assert s["fuel"] == pytest.approx(f["fuel"], rel=1e-4)
    assert s["J"] == pytest.approx(f["J"], rel=0.005)


def test_step_refinement_keeps_the_optimum_jerk():
    """The optimum (J* of the default shift, as shipped in results/jstar) replayed with a
    quarter of the RK4 substeps keeps its jerk to 1 %: the OCP does not exploit a quadrature
    error at the lash contact (the env's h_lash resolves it)."""

    from baselines.expert import OcpReplayPolicy
    from baselines.jstar import jstar

    optimum = jstar(None, ROOT / "results" / "jstar", solve=False)
    assert optimum is not None, "results/jstar is stale: gearshift refresh results/jstar"
    env_steps, quarter = (
        run_episode(
            gym.make("Gearshift-v0", h_max=H_MAX / k, h_lash=H_LASH / k, backend=backend),
            OcpReplayPolicy(optimum),
        )
        for k, backend in ((1, "auto"), (4, "reference"))
    )
    assert env_steps["success"] and quarter["success"]
    assert env_steps["jerk"] == pytest.approx(quarter["jerk"], rel=0.01)


ACTION = st.lists(st.floats(-3.0, 3.0, allow_nan=False), min_size=3, max_size=3)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    kind=st.sampled_from(["random", "bang", "saturate", "zero"]),
    seed=st.integers(0, 10**6),
    fixed=ACTION,
)
def test_any_action_sequence_keeps_observations_finite_and_in_space(kind, seed, fixed):
    env = gym.make("GearshiftRandom-v0")
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    for _ in range(500):
        if kind == "random":
            a = rng.uniform(-1.5, 1.5, 3)
        elif kind == "bang":
            a = rng.choice([-1.0, 1.0], 3)
        elif kind == "saturate":
            a = np.array(fixed)
        else:
            a = np.zeros(3)
        obs, reward, term, trunc, info = env.step(a.astype(np.float32))
        assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs)
        assert np.isfinite(reward) and info["cost"] >= 0.0
        assert all(np.isfinite(v) for v in info["state"].values())
        if term or trunc:
            assert "shift" in info
            break


def test_bad_actions_raise_and_leave_the_state_alone():
    env = gym.make("Gearshift-v0")
    env.reset(seed=0)
    before = env.unwrapped.sim.snapshot()
    for bad, match in (
        (np.array([np.nan, 0, 0]), "finite"),
        (np.array([0, np.inf, 0]), "finite"),
        (np.zeros(2), "shape"),
        (np.zeros((1, 3)), "shape"),
    ):
        with pytest.raises(ValueError, match=match):
            env.step(bad)
    assert env.unwrapped.sim.state == before


def test_out_of_range_actions_are_clipped():
    a, b = gym.make("Gearshift-v0"), gym.make("Gearshift-v0")
    a.reset(seed=0)
    b.reset(seed=0)
    oa = a.step(np.array([5.0, -7.0, 1.5], dtype=np.float32))
    ob = b.step(np.array([1.0, -1.0, 1.0], dtype=np.float32))
    np.testing.assert_array_equal(oa[0], ob[0])


def test_bad_env_arguments_raise():
    from gearshift_env.env import GearshiftEnv

    with pytest.raises(ValueError, match="render_mode"):
        GearshiftEnv(render_mode="human")
    with pytest.raises(ValueError, match="unknown weights"):
        gym.make("Gearshift-v0", weights={"speed": 1.0})
    with pytest.raises(ValueError, match="weight jerk"):
        gym.make("Gearshift-v0", weights={"jerk": -1.0})
    with pytest.raises(ValueError, match="dt"):
        gym.make("Gearshift-v0", dt=0.0)
    with pytest.raises(ValueError, match="schedule mode"):
        gym.make("Gearshift-v0", timing="sometimes")
    with pytest.raises(ValueError, match="unknown parameter"):
        gym.make("Gearshift-v0", params={"engine.nothing": 1.0})
    with pytest.raises(ValueError, match="unknown randomized"):
        gym.make("Gearshift-v0", randomize={"colour": (0, 1)})
    env = gym.make("Gearshift-v0")
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"bogus": 1})
    with pytest.raises(ValueError, match="i_g2"):
        env.reset(options={"scenario": {"i_g2": 7.0}})


def test_reset_option_scenario_changes_the_start():
    env = gym.make("Gearshift-v0")
    _, info = env.reset(seed=0, options={"scenario": {"m_veh": 35_000.0, "w_e0": 140.0}})
    assert info["state"]["w_e"] == pytest.approx(140.0)
    assert env.unwrapped.sim.scenario.m_veh == 35_000.0
    _, info = env.reset(seed=0)
    assert info["state"]["w_e"] == pytest.approx(146.6246256369727)


def test_limiters_are_enforced_and_reported():
    env = gym.make("Gearshift-v0")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([1.0, 1.0, 1.0], dtype=np.float32))
    lim = env.unwrapped.params.limits
    assert info["limited"] == {"u_mf": True, "u_wg": True, "P_gen": True}
    assert info["controls"]["u_mf"] < lim.u_mf[1]  # smoke limiter
    assert info["controls"]["u_wg"] == pytest.approx(lim.c_wg * 0.004)  # rate limits
    w_e = env.unwrapped.sim.boundary.start.z[0]
    assert info["controls"]["P_gen"] == pytest.approx(lim.c_gen * w_e * 0.004)
    _, _, _, _, info = env.step(np.array([-0.5, -1.0, 0.0], dtype=np.float32))
    assert info["limited"]["u_mf"] is False


def test_the_single_and_batched_envs_keep_their_recorded_trajectories():
    """Every recorded rollout (single env on both backends, the minimum-time env, each family,
    randomised scenarios, the batched env on random actions and replaying the heuristic's
    shift) is reproduced to 1e-12: the step's rules did not move (``tests/rollouts.py``)."""
    from tests.gearshift_env.rollouts import OUT, record

    ref = np.load(OUT)
    now = record()
    assert sorted(now) == sorted(ref.files)
    for key, value in now.items():
        np.testing.assert_allclose(value, ref[key], rtol=1e-12, atol=1e-12, err_msg=key)
