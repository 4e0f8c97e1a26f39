"""The env's trajectories on fixed inputs, recorded in ``data/rollouts.npz`` beside this file:
what a change of the step's code must keep to 1e-12 (``test_env.py`` replays them), with the
rewards as the cost's increments (``reward="cost"``). A change
that means to move them records them again: ``python -m tests.gearshift_env.rollouts``."""

from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

import gearshift_env  # noqa: F401

OUT = Path(__file__).resolve().parent / "data" / "rollouts.npz"


def single(env_id: str, seed: int, steps: int, **kwargs: object) -> dict[str, np.ndarray]:
    """A single env driven by seeded random actions (reset when an episode ends)."""
    env = gym.make(env_id, reward="cost", **kwargs)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    rows, rewards, ends, js = [obs], [], [], []
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
        rows.append(obs)
        rewards.append(r)
        ends.append(term or trunc)
        if term or trunc:
            js.append(info["shift"]["J"])
            obs, _ = env.reset()
            rows.append(obs)
    return {
        "obs": np.array(rows[::7], float),  # every 7th: the rewards hold every step
        "reward": np.array(rewards, float),
        "end": np.array(ends, bool),
        "J": np.array(js, float),
    }


def heuristic(env_id: str, **kwargs: object) -> dict[str, np.ndarray]:
    """A whole shift of the heuristic controller (every phase ended), and its actions."""
    from baselines.heuristic import HeuristicPolicy

    env = gym.make(env_id, reward="cost", **kwargs)
    policy = HeuristicPolicy(env)
    obs, info = env.reset(seed=0)
    rows, rewards, actions = [obs], [], []
    while True:
        a = policy(info)
        actions.append(a)
        obs, r, term, trunc, info = env.step(a)
        rows.append(obs)
        rewards.append(r)
        if term or trunc:
            break
    return {
        "obs": np.array(rows, float),
        "reward": np.array(rewards, float),
        "actions": np.array(actions, float),
        "J": np.array([info["shift"]["J"]]),
    }


def vector_replay(actions: np.ndarray, n: int) -> dict[str, np.ndarray]:
    """The batched env with every env replaying the same actions."""
    env = gym.make_vec("Gearshift-v0", n, vectorization_mode="vector_entry_point", reward="cost")
    obs, _ = env.reset(seed=0)
    rows, rewards = [obs], []
    for a in actions:
        obs, r, _term, _trunc, _info = env.step(np.tile(a, (n, 1)).astype(np.float32))
        rows.append(obs)
        rewards.append(r)
    return {"obs": np.array(rows, float), "reward": np.array(rewards, float)}


def vector(n: int, seed: int, steps: int, **kwargs: object) -> dict[str, np.ndarray]:
    """The batched env driven by seeded random actions."""
    env = gym.make_vec(
        "Gearshift-v0", n, vectorization_mode="vector_entry_point", reward="cost", **kwargs
    )
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    rows, rewards, ends = [obs], [], []
    for _ in range(steps):
        obs, r, term, trunc, _info = env.step(rng.uniform(-1, 1, (n, 3)).astype(np.float32))
        rows.append(obs)
        rewards.append(r)
        ends.append(term | trunc)
    return {
        "obs": np.array(rows[::7], float),
        "reward": np.array(rewards, float),
        "end": np.array(ends),
    }


def record() -> dict[str, np.ndarray]:
    shift = heuristic("Gearshift-v0")
    cases = {
        "heuristic": shift,
        "heuristic_reference": heuristic("Gearshift-v0", backend="reference"),
        "heuristic_min_time": heuristic("GearshiftMinTime-v0"),
        "vector_heuristic": vector_replay(shift["actions"], 3),
        "single": single("Gearshift-v0", 0, 900),
        "single_reference": single("Gearshift-v0", 1, 500, backend="reference"),
        "min_time": single("GearshiftMinTime-v0", 2, 600),
        "down": single("GearshiftDown-v0", 3, 600),
        "coasting": single("GearshiftCoasting-v0", 4, 600),
        "random": single("GearshiftRandom-v0", 5, 600),
        "vector": vector(6, 6, 500),
        "vector_random": vector(5, 7, 500, randomize=True, scenario_pool=8),
    }
    return {f"{case}.{key}": v for case, arrays in cases.items() for key, v in arrays.items()}


if __name__ == "__main__":
    data = record()
    if "--check" in sys.argv:
        ref = np.load(OUT)
        for k, v in data.items():
            worst = float(np.max(np.abs(v.astype(float) - ref[k].astype(float)), initial=0.0))
            print(f"{k:28s} {worst:.3e}")
    else:
        OUT.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(OUT, **data)
        print(f"wrote {OUT}")
