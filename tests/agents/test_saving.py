"""A run's files are read without unpickling: the statistics round-trip as arrays, a model's
pickled entries are rebuilt rather than loaded, and a folder's pickle is refused unless trusted."""

from __future__ import annotations

import base64
import json
import pickle
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from agents.saving import (
    UntrustedPickle,
    load_model,
    load_normalization,
    save_normalization,
)

SHIPPED = Path(__file__).resolve().parents[2] / "results" / "agents" / "ppo-scaled-s0"


class _Payload:
    """Unpickling this writes a marker file: proof that a load ran code."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.write_text, (self.marker, "ran"))


def test_normalisation_round_trips_as_arrays(tmp_path):
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    venv = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")]), gamma=0.9)
    venv.reset()
    for _ in range(50):
        venv.step(np.array([[0.5]]))
    with open(tmp_path / "n.npz", "wb") as f:
        save_normalization(venv, f)
    stats = load_normalization(tmp_path / "n.npz")
    obs = np.random.default_rng(0).normal(size=(7, 3)).astype(np.float32)
    assert np.array_equal(stats.normalize_obs(obs), venv.normalize_obs(obs))
    fresh = stats.restore(VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")])))
    assert np.array_equal(fresh.normalize_obs(obs), venv.normalize_obs(obs)) and fresh.gamma == 0.9


def test_a_models_pickled_entries_are_rebuilt_not_loaded(tmp_path):
    from stable_baselines3 import PPO

    marker = tmp_path / "marker"
    model_file = tmp_path / "model.zip"
    with zipfile.ZipFile(SHIPPED / "model.zip") as src, zipfile.ZipFile(model_file, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "data":
                entries = json.loads(data)
                payload = base64.b64encode(pickle.dumps(_Payload(marker))).decode()
                for entry in entries.values():
                    if isinstance(entry, dict) and ":serialized:" in entry:
                        entry[":serialized:"] = payload
                data = json.dumps(entries).encode()
            dst.writestr(item, data)
    model = load_model(PPO, model_file)
    assert not marker.exists()
    reference = load_model(PPO, SHIPPED / "model.zip")
    obs = np.random.default_rng(1).normal(size=(5, 26)).astype(np.float32)
    assert np.array_equal(
        model.predict(obs, deterministic=True)[0], reference.predict(obs, deterministic=True)[0]
    )


def test_a_folders_pickle_is_refused_unless_trusted(tmp_path):
    from agents.evaluate import load_policy

    marker = tmp_path / "marker"
    run = tmp_path / "run"
    shutil.copytree(SHIPPED, run)
    (run / "vecnormalize.npz").unlink()
    (run / "vecnormalize.pkl").write_bytes(pickle.dumps(_Payload(marker)))
    with pytest.raises(UntrustedPickle, match=r"vecnormalize\.pkl.*--trust-pickle"):
        load_policy(str(run))
    assert not marker.exists()
    with pytest.raises(AttributeError):  # trusted: it is loaded, and it runs (what the flag says)
        load_policy(str(run), trust_pickle=True)
    assert marker.exists()
