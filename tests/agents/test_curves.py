"""The learning curve of a training run: the episodes' success and J against env steps, written
as training goes, continued on resume, drawn."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.curves import CURVE, plot_curves, read_curve
from agents.shift_curve import ShiftCurve
from agents.vec_env import GearshiftSb3VecEnv


def _learn(folder, model=None, steps=4096):
    from stable_baselines3 import PPO

    if model is None:
        env = GearshiftSb3VecEnv("Gearshift-v0", 4, decision_every=5)  # 80 decisions a shift
        model = PPO("MlpPolicy", env, n_steps=128, batch_size=256, n_epochs=1, seed=0)
    curve = ShiftCurve(folder, every=1024)
    model.learn(steps, callback=curve, reset_num_timesteps=False)
    return model, curve


def test_the_curve_counts_the_training_episodes_and_resumes(tmp_path):
    model, curve = _learn(tmp_path)
    rows = read_curve(tmp_path / CURVE)
    assert [r["learner_steps"] for r in rows] == [1024.0, 2048.0, 3072.0, 4096.0]
    for r in rows:
        assert r["env_steps"] == 5 * r["learner_steps"]  # five env steps per decision
        assert 0.0 <= r["success_rate"] <= 1.0 and r["J_median"] > 0.0
    episodes = [r["episodes"] for r in rows]
    assert episodes == sorted(episodes) and episodes[-1] == curve.episodes > 0
    # at least one episode per env ended by the first report (80 decisions, 4 envs)
    assert episodes[0] >= 4
    kept = rows[:2]
    model.num_timesteps = 2048  # a run resumed from its checkpoint at 2048 steps
    _learn(tmp_path, model, steps=2048)
    again = read_curve(tmp_path / CURVE)
    same = [(r["learner_steps"], r["episodes"], r["J_median"]) for r in again[:2]]
    assert same == [(r["learner_steps"], r["episodes"], r["J_median"]) for r in kept]
    assert [r["learner_steps"] for r in again[2:]] == [3072.0, 4096.0]
    assert again[2]["episodes"] > kept[-1]["episodes"]
    plot_curves({"ppo": [tmp_path]}, tmp_path / "curve.png", title="test")
    assert (tmp_path / "curve.png").stat().st_size > 1000
    with pytest.raises(ValueError, match="every"):
        ShiftCurve(tmp_path, every=0)
    assert np.isfinite([r["J_median"] for r in again]).all()
