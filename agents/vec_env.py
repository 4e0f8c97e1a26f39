"""The batched ``Gearshift-v0`` as a stable-baselines3 ``VecEnv`` (PPO and SAC train on it).

SB3 resets an env in the step that ends its episode and passes the last observation in
``infos[i]["terminal_observation"]``: Gymnasium's SAME_STEP autoreset, which this adapter
requests from ``GearshiftVectorEnv``. ``infos`` are kept small (a per-env list of dicts each
step would cost more than the step): empty while an episode runs; at its end the terminal
observation, ``TimeLimit.truncated`` and the shift's KPIs (``"shift"``, whose ``J`` is the
episode's true cost). Wrap it in ``VecMonitor`` for episode returns and lengths, in
``VecNormalize`` for normalised observations.

``reward_transform="symlog"`` trains on sign(r) log(1 + |r|) of each step's reward: the same
reward where it is small (near the optimum, where the ranking of shifts is decided) and a
compressed one for the huge penalties of failed shifts, which would otherwise dominate the
learner's value scale. ``"scaled"`` keeps the ranking of costs instead: each step's cost
clipped at ``REWARD_CLIP``, an extra ``FAILURE_PENALTY`` when the shift fails (the env charges a
failure 100, less than a completed but poor shift costs, so a learner may prefer to fail early),
divided by ``REWARD_SCALE``. Both transform the true cost, so the env pays it (``reward="cost"``);
without a transform the learner gets the env's own reward (by default ``"ranked"``:
``gearshift_env.reward``). ``info["shift"]["J"]`` and every evaluation keep the true cost.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

import gearshift_env  # noqa: F401  (registers the envs)

from .config import REWARD_TRANSFORMS

FAILURE_PENALTY = 1e4  # "scaled": charged on top when a shift fails (true-cost units)
REWARD_CLIP = 1e4  # "scaled": the largest cost of one step (true-cost units)
REWARD_SCALE = 100.0  # "scaled": costs are divided by this


def learning_reward(rewards: np.ndarray, failed: np.ndarray, transform: str | None) -> np.ndarray:
    """What a learner sees of the env's rewards (``REWARD_TRANSFORMS``; ``failed`` marks the
    steps that end a shift in failure)."""
    if transform == "symlog":
        return symlog(rewards)
    if transform == "scaled":
        return (np.maximum(rewards, -REWARD_CLIP) - FAILURE_PENALTY * failed) / REWARD_SCALE
    return rewards


def symlog(r: np.ndarray) -> np.ndarray:
    """sign(r) log(1 + |r|): the identity near zero, logarithmic for the huge costs of wild
    shifts (an optimal shift costs ~0.04 per step, a gross boundary miss 1e3 to 1e6 at once)."""
    return np.sign(r) * np.log1p(np.abs(r))


class GearshiftSb3VecEnv(VecEnv):
    """``num_envs`` shifts of ``env_id`` stepped by one compiled call per step."""

    def __init__(
        self,
        env_id: str = "Gearshift-v0",
        num_envs: int = 8,
        reward_transform: str | None = None,
        **kwargs: Any,
    ) -> None:
        if reward_transform not in REWARD_TRANSFORMS:
            raise ValueError(f"invalid reward_transform {reward_transform!r}: {REWARD_TRANSFORMS}")
        self.reward_transform = reward_transform
        # a transform of the true cost: the env pays the cost
        if reward_transform is not None and kwargs.setdefault("reward", "cost") != "cost":
            raise ValueError(
                f"reward_transform {reward_transform!r} transforms the cost: reward='cost', "
                f"not {kwargs['reward']!r}"
            )
        self.venv = gym.make_vec(
            env_id,
            num_envs,
            vectorization_mode="vector_entry_point",
            autoreset_mode=AutoresetMode.SAME_STEP,
            **kwargs,
        ).unwrapped
        self.render_mode = None
        self._actions: np.ndarray | None = None
        self.info: dict[str, Any] = {}  # the batched env's info of the current observations
        super().__init__(
            num_envs, self.venv.single_observation_space, self.venv.single_action_space
        )

    def reset(self) -> np.ndarray:
        seed = self._seeds[0]
        obs, self.info = self.venv.reset(seed=seed)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        actions = self._actions.reshape(self.num_envs, -1)
        self._actions = None
        obs, rewards, terminated, truncated, info = self.venv.step(actions)
        self.info = info
        dones = terminated | truncated
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        if dones.any():
            final, shift = info["final_obs"], info["final_info"]["shift"]
            keys = [k for k in shift if not k.startswith("_")]
            for i in np.flatnonzero(dones):
                infos[i] = {
                    "terminal_observation": final[i],
                    "TimeLimit.truncated": bool(truncated[i] and not terminated[i]),
                    "shift": {k: shift[k][i] for k in keys},
                }
        failed = np.array(
            [bool(d and not infos[i]["shift"]["success"]) for i, d in enumerate(dones)]
        )
        rewards = learning_reward(rewards, failed, self.reward_transform)
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    # -- the VecEnv attribute protocol (one batched env stands for all) -----------------
    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self.venv, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise AttributeError("the batched env's attributes are shared: set them at construction")

    def env_method(
        self,
        method_name: str,
        *method_args: Any,
        indices: VecEnvIndices = None,
        **method_kwargs: Any,
    ) -> list[Any]:
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None for _ in range(self.num_envs)]
