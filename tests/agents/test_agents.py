"""Training and evaluation end to end at a tiny size: checkpoints, resume, the scorer."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.evaluate import evaluate, load_policy
from agents.protocol import N_HELD_OUT, held_out_scenarios
from agents.report import table
from agents.train import TrainConfig, train
from gearshift_env.model.cost import Weights

TINY = {
    "ppo": {"n_steps": 32, "batch_size": 64, "n_epochs": 2},
    "sac": {"learning_starts": 64, "batch_size": 32, "buffer_size": 10_000},
}


def _config(algo: str, timesteps: int) -> TrainConfig:
    return TrainConfig(
        algo=algo,
        env_id="Gearshift-v0",
        num_envs=4,
        timesteps=timesteps,
        hyperparameters=TINY[algo],
        checkpoint_every=128,
        progress_bar=False,
    )


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_training_is_interrupted_then_resumed_without_losing_or_repeating_steps(
    algo, tmp_path, monkeypatch
):
    """An interrupt (as Ctrl-C) saves a checkpoint of the steps learned so far; the same
    command resumes from it and finishes with exactly the steps asked for, each learned once."""
    from stable_baselines3 import PPO, SAC

    from agents.saving import load_model, load_replay_buffer

    cls = {"ppo": PPO, "sac": SAC}[algo]
    original, calls = cls.train, {"n": 0}

    def interrupted_train(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == (3 if algo == "ppo" else 100):
            raise KeyboardInterrupt
        return original(self, *args, **kwargs)

    monkeypatch.setattr(cls, "train", interrupted_train)
    train(_config(algo, 512), tmp_path)
    card = json.loads((tmp_path / "run_card.json").read_text())
    assert card["status"] == "interrupted" and 0 < card["timesteps_done"] < 512
    monkeypatch.setattr(cls, "train", original)
    train(_config(algo, 512), tmp_path)
    card = json.loads((tmp_path / "run_card.json").read_text())
    assert card["status"] == "finished" and card["timesteps_done"] == 512
    assert card["sessions"] == 2 and card["wall_time_s"] > 0
    assert card["hyperparameters"]["batch_size"] == TINY[algo]["batch_size"]
    assert {"command", "versions", "config"} <= set(card)
    kept = sorted(p.name for p in (tmp_path / "checkpoints").glob("vecnormalize_*.npz"))
    assert len(kept) == 3 and "vecnormalize_512.npz" in kept  # the newest three
    assert not list(tmp_path.rglob("*.pkl"))  # no pickle in a run folder
    model = load_model(cls, tmp_path / "model.zip")
    if algo == "ppo":  # every rollout of 4 x 32 steps trained on once: 4 rollouts x 2 epochs
        assert model._n_updates == 512 // 128 * 2
    else:  # every step stored once (the buffer of the resumed run continues)
        load_replay_buffer(model.replay_buffer, tmp_path / "checkpoints" / "replay_buffer_512.npz")
        assert model.replay_buffer.size() * model.replay_buffer.n_envs == 512
    with pytest.raises(ValueError, match="another configuration"):
        train(dataclasses.replace(_config(algo, 512), seed=1), tmp_path)


def test_a_crash_while_learning_leaves_the_run_failed_with_its_error(tmp_path, monkeypatch):
    """Any error other than an interrupt (a full disk, a diverged learner) is a crash: the
    run card says ``failed`` with the error's first line, and no model is written."""
    from stable_baselines3 import PPO

    def full_disk(self, *args, **kwargs):
        raise OSError("No space left on device")

    monkeypatch.setattr(PPO, "train", full_disk)
    with pytest.raises(OSError):
        train(_config("ppo", 512), tmp_path)
    card = json.loads((tmp_path / "run_card.json").read_text())
    assert card["status"] == "failed" and card["error"] == "No space left on device"
    assert not (tmp_path / "model.zip").exists()


def test_bad_training_configurations_raise():
    with pytest.raises(ValueError, match="algo"):
        TrainConfig(algo="dqn")
    with pytest.raises(ValueError, match="hyperparameters"):
        TrainConfig(algo="ppo", hyperparameters={"buffer_size": 10})
    with pytest.raises(ValueError, match="timesteps"):
        TrainConfig(timesteps=0)


def test_held_out_scenarios_are_fixed_feasible_and_outside_the_training_pool():
    import gymnasium as gym

    a, b = held_out_scenarios(), held_out_scenarios()
    assert a == b and len(a) == N_HELD_OUT and len(set(a)) == N_HELD_OUT
    vec = gym.make_vec("GearshiftRandom-v0", 2, vectorization_mode="vector_entry_point").unwrapped
    pool = {tuple(row) for row in vec._pool["scenario"]}
    assert len(pool) == 1024
    for sc in a:
        assert (sc.i_g1, sc.i_g2, sc.w_e0, sc.m_veh, sc.grade, sc.backlash_deg) not in pool


def test_evaluation_scores_the_optimum_at_zero_and_orders_the_baselines(tmp_path, jstar_folder):
    """The scorer on the default scenario: the OCP replay's gap is within 1 % of zero; the
    random policy scores worse than the heuristic, which scores worse than the optimum; a
    trained model file is scored through the same protocol."""
    gaps = {}
    for name in ("ocp-replay", "heuristic", "random"):
        result = evaluate(
            load_policy(name),
            "default",
            jstar_folder=jstar_folder,
            out=tmp_path / name,
            plots=name == "ocp-replay",
        )
        (row,) = result["rows"]
        assert row["jstar_status"] == "Solve_Succeeded"
        gaps[name] = row["gap"]
        if name == "ocp-replay":  # each term lands on the optimum's, the misses near zero
            assert max(abs(row[f"gap_{k}"]) for k in ("jerk", "fuel", "time", "misses")) < 0.01
        if name == "heuristic":  # its misses are the conditions' penalties and the path's
            penalties = sum(v for k, v in row.items() if k.startswith("penalty_"))
            paid = penalties + Weights().path * row["path_violation"]
            assert row["gap_misses"] * row["jstar"] == pytest.approx(paid, rel=1e-6)
            assert penalties > 0 and math.isfinite(row["residual_sync.sync"])
        assert (tmp_path / name / "results.csv").exists()
    assert abs(gaps["ocp-replay"]) < 0.01
    assert gaps["random"] > gaps["heuristic"] > gaps["ocp-replay"]
    assert (tmp_path / "ocp-replay" / "default.png").exists()
    summary = json.loads((tmp_path / "ocp-replay" / "summary.json").read_text())
    assert summary["protocol"] == "1" and summary["default"]["success_rate"] == 1.0
    train(_config("ppo", 128), tmp_path / "run")
    result = evaluate(
        load_policy(str(tmp_path / "run")), "default", jstar_folder, out=tmp_path / "model"
    )
    (row,) = result["rows"]
    assert row["success"] in (True, False) and math.isfinite(row["J"])
    split = sum(row[f"gap_{p}"] for p in ("torque", "sync", "backlash", "accel"))
    assert split == pytest.approx(row["gap"], rel=1e-9)  # the phases' parts sum to the gap
    terms = sum(row[f"gap_{k}"] for k in ("jerk", "fuel", "time", "misses"))
    assert terms == pytest.approx(row["gap"], rel=1e-9)  # and so do the terms'
    assert np.isfinite(row["torque_oscillation"]) or not row["success"]


def test_demonstrations_go_through_minari_and_warm_start_training(tmp_path, jstar_folder):
    """The default optimum replayed as a demonstration (it lands on J*), written and read
    back as a Minari dataset with J* per step, then behaviour cloning before PPO."""
    from agents.expert_data import dataset_arrays, export_minari, load_minari, record_demonstrations
    from gearshift_env.model.scenario import Scenario

    demos, failed = record_demonstrations([Scenario()], jstar_folder)
    assert not failed and len(demos) == 1
    (demo,) = demos
    assert demo.summary["success"] and demo.summary["J"] == pytest.approx(demo.jstar, rel=0.01)
    export_minari(demos, tmp_path / "data")
    dataset = load_minari(tmp_path / "data")
    assert dataset.total_episodes == 1 and dataset.total_steps == len(demo.actions)
    episode = next(iter(dataset.iterate_episodes()))
    np.testing.assert_allclose(episode.infos["jstar"], demo.jstar)
    assert episode.infos["jstar_success"].all()
    obs, actions = dataset_arrays(dataset)
    np.testing.assert_array_equal(actions, demo.actions)
    np.testing.assert_array_equal(obs, demo.observations[:-1])
    config = dataclasses.replace(
        _config("ppo", 128), bc_dataset=str(tmp_path / "data"), bc_epochs=50
    )
    train(config, tmp_path / "run")
    card = json.loads((tmp_path / "run" / "run_card.json").read_text())
    assert (
        card["bc"]["steps"] == len(actions)
        and card["bc"]["loss_last"] < card["bc"]["loss_first"] / 10
    )


def test_residual_ramp_reaches_each_target_linearly():
    from agents.residual import Ramp

    ramp = Ramp(2, every=4)
    ramp.decide(np.array([[1.0, -1.0, 0.5], [2.0, 0.0, 0.0]]))  # clipped to [-1, 1]
    steps = [ramp.step() for _ in range(5)]
    assert np.allclose(steps[0][0], [0.25, -0.25, 0.125]) and np.allclose(steps[3][1], [1, 0, 0])
    assert np.allclose(steps[4], steps[3])  # held at the target until the next decision
    ramp.decide(np.zeros((2, 3)))
    assert np.allclose(ramp.step()[0], [0.75, -0.75, 0.375])
    ramp.clear(np.array([True, False]))
    assert np.allclose(ramp.now()[0], 0.0) and not np.allclose(ramp.now()[1], 0.0)
    with pytest.raises(ValueError, match="interval"):
        Ramp(1, every=0)


@pytest.mark.parametrize(
    "scenario", [None, {"m_veh": 32_000.0, "grade": 0.008, "backlash_deg": 35.0}]
)
def test_residual_agent_acts_alike_batched_and_in_the_single_env(scenario):
    """A residual of the observation, decided every 10 steps: the batched training env and the
    single-env policy of the evaluation give the same shift; residual zero is the heuristic."""
    import gymnasium as gym

    from agents.residual import ResidualPolicy, ResidualVecEnv
    from agents.vec_env import GearshiftSb3VecEnv
    from baselines.heuristic import HeuristicPolicy, run_episode

    kwargs = {} if scenario is None else {"scenario": scenario}
    weights = np.random.default_rng(1).normal(0.0, 0.05, (29, 3))

    def residual(obs):
        return np.tanh(obs @ weights)

    venv = ResidualVecEnv(GearshiftSb3VecEnv("Gearshift-v0", 2, **kwargs), 0.3, every=10)
    venv.seed(0)
    obs, ends, returns = venv.reset(), [], np.zeros(2)
    assert obs.shape == (2, 29) and venv.observation_space.shape == (29,)
    for _ in range(41):  # 400 steps: one shift per env, then the next ones start
        obs, rewards, dones, infos = venv.step(residual(obs))
        returns += rewards
        for i in np.flatnonzero(dones):
            ends.append((infos[i]["shift"]["J"], infos[i]["terminal_observation"], returns[i]))
            returns[i] = 0.0
    assert len(ends) == 2 and ends[0][1].shape == (29,)
    env = gym.make("Gearshift-v0", **kwargs)
    policy, (obs1, info) = ResidualPolicy(env, residual, 0.3, every=10), env.reset(seed=0)
    total, done = 0.0, False
    while not done:
        obs1, reward, terminated, truncated, info = env.step(policy(obs1, info))
        total -= reward
        done = terminated or truncated
    assert ends[0][0] == pytest.approx(info["shift"]["J"], rel=1e-12)
    assert -ends[0][2] == pytest.approx(total, rel=1e-5)  # the decisions' rewards (float32)
    heuristic = run_episode(gym.make("Gearshift-v0", **kwargs), HeuristicPolicy(env), seed=0)
    assert info["shift"]["J"] != pytest.approx(heuristic["J"], rel=1e-3)  # the residual acts
    zero = ResidualPolicy(env, lambda obs: np.zeros(3), 0.3, every=10)
    obs1, info = env.reset(seed=0)
    done = False
    while not done:
        obs1, _, terminated, truncated, info = env.step(zero(obs1, info))
        done = terminated or truncated
    assert info["shift"]["J"] == pytest.approx(heuristic["J"], rel=1e-12)


def test_a_residual_run_trains_and_is_evaluated_on_the_heuristic(tmp_path, jstar_folder):
    import gymnasium as gym

    from baselines.heuristic import Gains

    gains = Gains(unwind=True, sync_fuel=5.0)  # a base of other gains, as a tuned one
    config = dataclasses.replace(
        _config("ppo", 128),
        residual="heuristic",
        residual_scale=0.2,
        residual_every=8,
        residual_gains=dataclasses.asdict(gains),
    )
    train(config, tmp_path / "run")
    card = json.loads((tmp_path / "run" / "run_card.json").read_text())
    assert card["config"]["residual"] == "heuristic" and card["config"]["residual_every"] == 8
    assert Gains(**card["config"]["residual_gains"]) == gains
    policy = load_policy(str(tmp_path / "run")).make(gym.make("Gearshift-v0"), None)
    assert policy.base.gains == gains  # type: ignore[attr-defined]  # evaluated on that base
    result = evaluate(
        load_policy(str(tmp_path / "run")), "default", jstar_folder, out=tmp_path / "ev"
    )
    (row,) = result["rows"]
    assert row["success"] and math.isfinite(row["J"])  # the heuristic base completes the shift
    with pytest.raises(ValueError, match="residual"):
        TrainConfig(residual="pid")
    with pytest.raises(ValueError, match="scale"):
        TrainConfig(residual="heuristic", residual_scale=0.0)
    with pytest.raises(ValueError, match="kp_synch"):
        TrainConfig(residual="heuristic", residual_gains={"kp_synch": 1.0})


def test_a_residual_run_on_the_pool_base_learns_its_critic_first(tmp_path):
    """On the pool's base: the run card names the pool, the evaluated policy acts on that
    base, and during the critic's warm-up the actor (here its log std) does not move."""
    import gymnasium as gym
    from stable_baselines3 import PPO

    from agents.interpolated import PoolPolicy
    from agents.saving import load_model

    config = dataclasses.replace(
        _config("ppo", 128), residual="pool", residual_pool="results/pool", residual_scale=0.1
    )
    log_std = {}
    for warmup in (0, 10**6):
        folder = tmp_path / f"warmup-{warmup}"
        train(dataclasses.replace(config, critic_warmup=warmup), folder)
        log_std[warmup] = load_model(PPO, folder / "model.zip").policy.log_std.detach().numpy()
    card = json.loads((folder / "run_card.json").read_text())
    assert card["config"]["residual_pool"] == "results/pool"
    assert card["config"]["critic_warmup"] == 10**6
    init = config.merged()["policy_kwargs"]["log_std_init"]
    np.testing.assert_array_equal(log_std[10**6], init)  # frozen
    assert not np.allclose(log_std[0], init)  # learned
    policy = load_policy(str(folder)).make(gym.make("Gearshift-v0"), None)
    assert isinstance(policy.base, PoolPolicy)  # type: ignore[attr-defined]
    with pytest.raises(ValueError, match="residual_pool"):
        TrainConfig(residual="pool")
    with pytest.raises(ValueError, match="heuristic"):
        TrainConfig(residual="pool", residual_pool="results/pool", residual_gains={})
    with pytest.raises(ValueError, match="critic_warmup"):
        TrainConfig(algo="sac", critic_warmup=10)


def test_the_checkpoint_of_least_gap_on_the_pools_points_becomes_the_model(tmp_path):
    """``gearshift select``: every kept checkpoint of a residual run on the pool's base drives
    the sampled pool points (each with the base from the other points); the best one's model
    and normalisation become the run's, and the card records every score. A run on another
    base is refused."""
    from agents.pool_data import load_pool
    from agents.saving import complete_checkpoints
    from agents.selection import select_checkpoint, validation_points

    config = dataclasses.replace(
        _config("ppo", 384),
        residual="pool",
        residual_pool="results/pool",
        residual_scale=0.1,
        keep_checkpoints=5,
    )
    folder = tmp_path / "run"
    train(config, folder)
    steps = sorted(complete_checkpoints(folder))
    assert len(steps) >= 2
    record = select_checkpoint(folder, points=2, progress=lambda line: None)
    assert [r["timesteps"] for r in record["checkpoints"]] == steps
    best = min(record["checkpoints"], key=lambda r: (-r["success"], r["mean_gap"]))
    assert record["selected"] == best["timesteps"]
    chosen = folder / "checkpoints" / f"model_{best['timesteps']}.zip"
    assert (folder / "model.zip").read_bytes() == chosen.read_bytes()
    card = json.loads((folder / "run_card.json").read_text())
    assert card["selection"]["selected"] == best["timesteps"]
    assert len(card["selection"]["points"]) == 2
    pool = load_pool("results/pool")
    assert validation_points(pool, 2) == validation_points(pool, 2) != validation_points(pool, 2, 1)
    with pytest.raises(ValueError, match="validation points"):
        validation_points(pool, 0)
    other = tmp_path / "heuristic"
    train(dataclasses.replace(config, residual="heuristic", residual_pool=None), other)
    with pytest.raises(ValueError, match="not a residual run on the pool"):
        select_checkpoint(other)


def test_overview_gives_the_spread_of_an_agent_over_its_seeds(tmp_path):
    from agents.report import overview, summarise, write_csv

    for seed, (gap_default, gap_held) in enumerate([(0.5, 1.0), (1.5, 3.0)]):
        name = f"ppo-x-s{seed}"
        rows = [
            {"scenario": "default", "jstar": 10.0, "success": True, "J": 10 * (1 + gap_default)},
            {"scenario": "held-out-0", "jstar": 10.0, "success": True, "J": 0.0},
            {"scenario": "held-out-1", "jstar": math.nan, "success": True, "J": 0.0},
        ]
        for r, gap in zip(rows, (gap_default, gap_held, math.nan), strict=True):
            r["gap"] = gap
        (tmp_path / "ev" / name).mkdir(parents=True)
        (tmp_path / "ev" / name / "summary.json").write_text(json.dumps(summarise(name, rows)))
        write_csv(tmp_path / "ev" / name / "results.csv", rows)
        (tmp_path / "agents" / name).mkdir(parents=True)
        card = {"wall_time_s": 600.0 * (seed + 1), "timesteps_done": 2_000_000}
        (tmp_path / "agents" / name / "run_card.json").write_text(json.dumps(card))
    text = overview(tmp_path / "ev", tmp_path / "agents")
    assert "| ppo-x-s1 | 100 % | 25 | +150.0 % | 100 % | 1/2 | +300.0 % |" in text
    assert (
        "| ppo-x (2) | +100.0 ± 70.7 % | +200.0 ± 141.4 % | 100 % (lowest) "
        "| 10-20 min, 2.0 M learner steps |" in text
    )


def test_the_approaches_table_reads_as_multiples_of_jstar_over_seeds(tmp_path):
    from agents.report import approaches, multiple, summarise

    assert [multiple(g) for g in (0.0, 0.234, 45.2, 9499.0, math.nan)] == [
        "x1.00", "x1.23", "x46.2", "x9,500", "–",
    ]  # fmt: skip
    for seed, gap in enumerate([0.5, 1.5]):
        name = f"ppo-x-s{seed}"
        rows = [
            {
                "scenario": "default",
                "jstar": 10.0,
                "success": True,
                "J": 10 * (1 + gap),
                "gap": gap,
            },
            {"scenario": "held-out-0", "jstar": 10.0, "success": seed == 0, "J": 0.0, "gap": gap},
        ]
        (tmp_path / "ev" / name).mkdir(parents=True)
        (tmp_path / "ev" / name / "summary.json").write_text(json.dumps(summarise(name, rows)))
    (tmp_path / "ev" / "other").mkdir()
    (tmp_path / "ev" / "other" / "summary.json").write_text(json.dumps(summarise("other", rows)))
    text = approaches(tmp_path / "ev", tmp_path / "agents", (("ppo-x", "PPO"), ("none", "-")))
    assert text.splitlines()[2:] == [
        "| PPO | 2 | x1.50 (x2.00 ± 0.71) | x1.50 (x2.00 ± 0.71) | 0 % | – |"
    ]


def test_the_optimum_replayed_is_not_below_its_own_jstar(jstar_folder):
    """J*'s own controls replayed land a hair off J* (integration error, here below it): that
    is no lower optimum, and nothing says so."""
    result = evaluate(load_policy("ocp-replay"), "default", jstar_folder, plots=False, solve=False)
    (row,) = result["rows"]
    assert row["J"] == pytest.approx(row["jstar"], rel=1e-6) and row["J"] != row["jstar"]
    assert "below" not in row["note"] and not result["summary"]["default"]["below_jstar"]


def test_a_policy_below_jstar_is_named_and_a_best_known_jstar_is_marked(jstar_folder, monkeypatch):
    """A J* above what a policy scores is not the optimum: the row, the summary and the table
    say so; a J* without a multistart certificate is shown as best known."""
    import dataclasses

    import agents.evaluate as E

    real = E.optimum

    def inflated(scenario=None, folder=None, solve=True, fallback=False):
        sol = real(scenario, folder, solve, fallback)
        return dataclasses.replace(sol, objective=1e6, meta={})

    monkeypatch.setattr(E, "optimum", inflated)  # J* as the evaluation reads it
    result = evaluate(load_policy("heuristic"), "default", jstar_folder, plots=False, solve=False)
    (row,) = result["rows"]
    assert row["J"] < row["jstar"] == 1e6 and "below J*" in row["note"]
    assert result["summary"]["default"]["below_jstar"] == ["default"]
    assert not row["jstar_certified"]
    text = table(result["rows"], result["summary"])
    assert "BELOW J*: default" in text and "(best known)" in text


def test_a_model_is_scored_only_in_the_env_it_learned_in(tmp_path, capsys):
    """A model folder without its run card is refused (its decision rate is unknown: it
    scored J 980,726 at one decision a step instead of 8,469); a run card of another step
    length is refused when the policy is made for the evaluation's env; a decision rate of 0
    or 10.7 is refused, not read as 1 or 10."""
    import shutil

    import gymnasium as gym

    from tests.root import ROOT

    shipped = ROOT / "results" / "agents" / "ppo-scratch-s0"
    bare = tmp_path / "bare"
    bare.mkdir()
    for name in ("model.zip", "vecnormalize.npz"):
        shutil.copy(shipped / name, bare / name)
    with pytest.raises(ValueError, match="has no run_card.json"):
        load_policy(str(bare))
    card = json.loads((shipped / "run_card.json").read_text())
    env = gym.make("Gearshift-v0")
    for kwargs, message in (
        ({"decision_every": 10, "dt": 0.002}, "learned at dt = 0.002 s"),
        ({"decision_every": 0}, "invalid decision_every = 0"),
        ({"decision_every": 10.7}, "invalid decision_every = 10.7"),
    ):
        card["config"]["env_kwargs"] = kwargs
        (bare / "run_card.json").write_text(json.dumps(card))
        spec = load_policy(str(bare))
        with pytest.raises(ValueError, match=message):
            spec.make(env, None)
