"""rl-zoo3 support: the project's hyperparameter files, the reward wrapper they name, and a zoo
run scored by the evaluation protocol.

The defaults of ``gearshift train`` live in ``agents/hyperparams/{ppo,sac}.yml`` in rl-zoo3's
format, so that the standard tool trains the same from-scratch baseline::

    python -m rl_zoo3.train --algo ppo --env GearshiftRandom-v0 --gym-packages gearshift_env \\
        --conf-file agents/hyperparams/ppo.yml

and ``gearshift evaluate logs/ppo/GearshiftRandom-v0_1 --trust-pickle`` scores the run it writes
(rl-zoo3 pickles its ``vecnormalize.pkl``, and a pickle runs code: ``agents.saving``). The files
name ``LearningReward``: what the learner sees of the reward (``vec_env.learning_reward``, by
default the ``"scaled"`` cost); the env itself, ``info["shift"]["J"]`` and every evaluation keep
the true cost.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from .config import REWARD_TRANSFORMS
from .vec_env import learning_reward


class LearningReward(gym.Wrapper):
    """The learner's reward of one env: ``transform`` ("scaled" or "symlog") of the true step
    cost, a failed shift charged as ``vec_env.learning_reward`` charges it."""

    def __init__(self, env: gym.Env, transform: str = "scaled") -> None:
        if transform not in REWARD_TRANSFORMS or transform is None:
            raise ValueError(f"invalid transform = {transform!r}: 'scaled' or 'symlog'")
        super().__init__(env)
        self.transform = transform
        env.unwrapped.reward = "cost"  # type: ignore[attr-defined]  # what the transform reads

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        failed = bool((terminated or truncated) and not info["shift"]["success"])
        shaped = learning_reward(np.array([reward]), np.array([failed]), self.transform)
        return obs, float(shaped[0]), terminated, truncated, info


def zoo_run(path: Path) -> tuple[str, Path, Path | None] | None:
    """(algo, model file, VecNormalize file or None) of an rl-zoo3 log folder
    (``logs/ALGO/ENV_N``: ``ENV.zip`` and ``ENV/args.yml``), or None if ``path`` is not one."""
    if not path.is_dir():
        return None
    for args in path.glob("*/args.yml"):
        env_id = args.parent.name
        model = path / f"{env_id}.zip"
        if model.is_file():  # logs/ALGO/ENV_N; args.yml holds python tags, not read
            algo = path.parent.name
            norm = args.parent / "vecnormalize.pkl"
            return algo, model, norm if norm.is_file() else None
    return None
