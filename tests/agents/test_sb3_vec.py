"""The SB3 adapter of the batched env: SB3's VecEnv semantics, and PPO/SAC train on it."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO, SAC
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

from agents.vec_env import GearshiftSb3VecEnv


def test_adapter_resets_in_the_step_that_ends_and_passes_the_terminal_observation():
    env = GearshiftSb3VecEnv(num_envs=4)
    env.seed(0)
    obs = env.reset()
    assert obs.shape == (4, 26) and obs.dtype == np.float32
    first = obs.copy()
    done_seen = 0
    for _ in range(180):  # constant commands: every shift misses M_gs = 0 after 175 steps
        obs, rewards, dones, infos = env.step(np.zeros((4, 3)))
        assert rewards.dtype == np.float32 and dones.dtype == bool
        for i in np.flatnonzero(dones):
            info = infos[i]
            assert info["terminal_observation"].shape == (26,)
            assert not np.array_equal(info["terminal_observation"], obs[i])
            np.testing.assert_array_equal(obs[i], first[i])  # the reset start
            assert info["shift"]["success"] is np.False_ and info["TimeLimit.truncated"] is False
            done_seen += 1
        assert all(infos[i] == {} for i in np.flatnonzero(~dones))
    assert done_seen >= 4
    assert env.get_attr("render_mode") == [None] * 4
    assert env.env_is_wrapped(VecMonitor) == [False] * 4


@pytest.mark.parametrize("algo", [PPO, SAC])
def test_sb3_trains_on_the_batched_env(algo):
    env = VecNormalize(VecMonitor(GearshiftSb3VecEnv(num_envs=8)), norm_reward=False)
    kwargs = (
        {"n_steps": 16, "batch_size": 64}
        if algo is PPO
        else {"learning_starts": 32, "batch_size": 32}
    )
    model = algo("MlpPolicy", env, seed=0, device="cpu", **kwargs)
    model.learn(total_timesteps=256)
    assert model.num_timesteps >= 256
    action, _ = model.predict(env.reset(), deterministic=True)
    assert action.shape == (8, 3)
