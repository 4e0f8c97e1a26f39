"""Training and evaluation end to end at a tiny size: checkpoints, resume, the scorer."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.evaluate import N_HELD_OUT, evaluate, held_out_scenarios, load_policy
from agents.train import TrainConfig, train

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
    kept = sorted(p.name for p in (tmp_path / "checkpoints").glob("vecnormalize_*.pkl"))
    assert len(kept) == 3 and "vecnormalize_512.pkl" in kept  # the newest three
    model = cls.load(str(tmp_path / "model.zip"))
    if algo == "ppo":  # every rollout of 4 x 32 steps trained on once: 4 rollouts x 2 epochs
        assert model._n_updates == 512 // 128 * 2
    else:  # every step stored once (the buffer of the resumed run continues)
        buffer = tmp_path / "checkpoints" / "replay_buffer_512.pkl"
        model.load_replay_buffer(str(buffer))
        assert model.replay_buffer.size() * model.replay_buffer.n_envs == 512
    with pytest.raises(ValueError, match="another configuration"):
        train(dataclasses.replace(_config(algo, 512), seed=1), tmp_path)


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


def test_evaluation_scores_the_optimum_at_zero_and_orders_the_baselines(tmp_path):
    """The scorer on the default scenario: the OCP replay's gap is within 1 % of zero; the
    random policy scores worse than the heuristic, which scores worse than the optimum; a
    trained model file is scored through the same protocol."""
    gaps = {}
    for name in ("ocp-replay", "heuristic", "random"):
        result = evaluate(
            load_policy(name), "default", out=tmp_path / name, plots=name == "ocp-replay"
        )
        (row,) = result["rows"]
        assert row["jstar_status"] == "Solve_Succeeded"
        gaps[name] = row["gap"]
        assert (tmp_path / name / "results.csv").exists()
    assert abs(gaps["ocp-replay"]) < 0.01
    assert gaps["random"] > gaps["heuristic"] > gaps["ocp-replay"]
    assert (tmp_path / "ocp-replay" / "default.png").exists()
    summary = json.loads((tmp_path / "ocp-replay" / "summary.json").read_text())
    assert summary["protocol"] == "1" and summary["default"]["success_rate"] == 1.0
    train(_config("ppo", 128), tmp_path / "run")
    result = evaluate(load_policy(str(tmp_path / "run")), "default", out=tmp_path / "model")
    (row,) = result["rows"]
    assert row["success"] in (True, False) and math.isfinite(row["J"])
    split = sum(row[f"gap_{p}"] for p in ("torque", "sync", "backlash", "accel"))
    assert split == pytest.approx(row["gap"], rel=1e-9)  # the phases' parts sum to the gap
    assert np.isfinite(row["torque_oscillation"]) or not row["success"]


def test_demonstrations_go_through_minari_and_warm_start_training(tmp_path):
    """The default optimum replayed as a demonstration (it lands on J*), written and read
    back as a Minari dataset with J* per step, then behaviour cloning before PPO."""
    from agents.expert_data import dataset_arrays, export_minari, load_minari, record_demonstrations
    from gearshift_env.model.scenario import Scenario

    demos, failed = record_demonstrations([Scenario()])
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
