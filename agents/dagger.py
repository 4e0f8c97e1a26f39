"""DAgger: a network that imitates an expert on the states it visits itself (Ross et al., 2011).

Each round rolls out a mixture (the expert's action with probability ``beta``, the learner's
otherwise, ``beta`` halving per round; white action noise ``noise`` on top, so that the states
spread around the expert's path), labels every visited state with the expert's action there
(``expert.label(k, x)``: ``baselines.tvlqr.TvlqrPolicy``, which labels any state of its shift in
microseconds), adds them to the data set and refits the network to all of it (mean squared
error of the action). At run time the learner is one forward pass per step.

Written here rather than taken from the ``imitation`` package: its release on the package index
(1.0.1) pins gymnasium 0.29 and stable-baselines3 2.2, below the gymnasium 1.x this project
needs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from baselines.tvlqr import state_of
from gearshift_env.infra.files import write_with
from gearshift_env.infra.manifest import check

from .config import DaggerConfig, PoolDaggerConfig


class Learner(torch.nn.Module):
    """An MLP from the env's observation (standardised by the data's statistics) to the
    action in [-1, 1] (tanh)."""

    mean: torch.Tensor
    std: torch.Tensor

    def __init__(self, n_obs: int, hidden: tuple[int, ...]) -> None:
        super().__init__()
        layers: list[torch.nn.Module] = []
        width = n_obs
        for h in hidden:
            layers += [torch.nn.Linear(width, h), torch.nn.Tanh()]
            width = h
        layers += [torch.nn.Linear(width, 3), torch.nn.Tanh()]
        self.net = torch.nn.Sequential(*layers)
        self.register_buffer("mean", torch.zeros(n_obs))
        self.register_buffer("std", torch.ones(n_obs))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net((obs - self.mean) / self.std)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The action for one observation (no gradient)."""
        with torch.no_grad():
            x = torch.as_tensor(np.asarray(obs, np.float32)[None])
            return self(x)[0].numpy().astype(np.float32)


def rollout(
    env: gym.Env, expert: Any, learner: Learner | None, beta: float, noise: float, rng: Any
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """One shift under the mixture; the visited observations, the expert's labels there, and
    the shift's summary."""
    obs, info = env.reset(seed=0)
    observations, labels = [], []
    k = 0
    while True:
        label = expert.label(k, state_of(info))
        use_expert = learner is None or rng.random() < beta
        a = label if use_expert else learner.act(obs)  # type: ignore[union-attr]
        a = np.clip(a + noise * rng.normal(size=3), -1.0, 1.0).astype(np.float32)
        observations.append(obs)
        labels.append(label)
        obs, _, terminated, truncated, info = env.step(a)
        k += 1
        if terminated or truncated:
            return np.array(observations), np.array(labels), info["shift"]


def imitation_loss(learner: Learner, obs: np.ndarray, labels: np.ndarray) -> float:
    """Mean squared error of the learner's actions against the labels."""
    with torch.no_grad():
        pred = learner(torch.as_tensor(obs, dtype=torch.float32))
        return float(torch.mean((pred - torch.as_tensor(labels, dtype=torch.float32)) ** 2))


def fit(learner: Learner, obs: np.ndarray, labels: np.ndarray, config: DaggerConfig) -> None:
    """Refit the learner to the whole data set (its standardisation too)."""
    learner.mean.copy_(torch.as_tensor(obs.mean(axis=0), dtype=torch.float32))
    learner.std.copy_(torch.as_tensor(obs.std(axis=0) + 1e-6, dtype=torch.float32))
    x = torch.as_tensor(obs, dtype=torch.float32)
    y = torch.as_tensor(labels, dtype=torch.float32)
    opt = torch.optim.Adam(learner.parameters(), lr=config.learning_rate)
    for _ in range(config.epochs):
        opt.zero_grad()
        loss = torch.mean((learner(x) - y) ** 2)
        loss.backward()
        opt.step()


def dagger(env: gym.Env, expert: Any, config: DaggerConfig) -> tuple[Learner, list[dict[str, Any]]]:
    """Run DAgger; return the learner and per round: the data set's size, the loss on the
    round's new (relabelled) states before and after the refit, and the learner's own shift
    (no noise, no expert) after it."""
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    shape = env.observation_space.shape
    assert shape is not None
    learner = Learner(shape[0], config.hidden)
    data_obs: list[np.ndarray] = []
    data_labels: list[np.ndarray] = []
    history: list[dict[str, Any]] = []
    beta = config.beta
    for r in range(config.rounds):
        new = [
            rollout(env, expert, learner if r > 0 else None, beta, config.noise, rng)[:2]
            for _ in range(config.episodes)
        ]
        obs_new = np.concatenate([o for o, _ in new])
        labels_new = np.concatenate([lab for _, lab in new])
        before = imitation_loss(learner, obs_new, labels_new)
        data_obs.append(obs_new)
        data_labels.append(labels_new)
        fit(learner, np.concatenate(data_obs), np.concatenate(data_labels), config)
        after = imitation_loss(learner, obs_new, labels_new)
        _, _, shift = rollout(env, expert, learner, 0.0, 0.0, rng)
        history.append(
            {
                "round": r,
                "beta": beta,
                "samples": int(sum(len(o) for o in data_obs)),
                "loss_new_before": before,
                "loss_new_after": after,
                "learner_J": float(shift["J"]),
                "learner_success": bool(shift["success"]),
            }
        )
        beta *= 0.5
    return learner, history


LEARNER_FILE = "learner.npz"  # the weights and the observation statistics, as arrays
RUN_FILE = "dagger.json"  # the configuration, the scenario and the rounds


def save_learner(
    learner: Learner, config: DaggerConfig | PoolDaggerConfig, folder: str | Path
) -> Path:
    """Write the learner's tensors as arrays (no pickle: loading it runs no code), atomically."""
    path = Path(folder) / LEARNER_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {k: v.detach().numpy() for k, v in learner.state_dict().items()}
    arrays["hidden"] = np.asarray(config.hidden, np.int64)
    write_with(path, lambda f: np.savez(f, **arrays))
    return path


def load_learner(folder: str | Path) -> Learner:
    """The learner ``save_learner`` wrote into ``folder``."""
    with np.load(check(Path(folder) / LEARNER_FILE), allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    hidden = tuple(int(h) for h in arrays.pop("hidden"))
    learner = Learner(int(arrays["mean"].shape[0]), hidden)
    learner.load_state_dict({k: torch.as_tensor(v) for k, v in arrays.items()})
    learner.eval()
    return learner


def is_run(folder: str | Path) -> bool:
    """Whether ``folder`` holds a DAgger learner."""
    return (Path(folder) / LEARNER_FILE).is_file() and (Path(folder) / RUN_FILE).is_file()
