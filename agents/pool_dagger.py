"""DAgger on the residual of the pool's base policy (Ross et al., 2011, on a residual: Silver et
al., 2018).

The pool's points are split (seeded) into training and validation points. At a training point
the base is the TVLQR around the nominal interpolated from the *other* training points
(``agents.interpolated``): the error it makes there is the one it makes at a scenario the pool
does not hold. The expert is the point's own TVLQR (its optimum's nominal and gains). The
action applied is ``clip(base + reach * r, -1, 1)``, where ``r`` is the learner's residual in
[-1, 1]^3 (``agents.dagger.Learner`` on the env's observation and the base's action), and the
label of a visited state is the residual that turns the base's action into the expert's,
``clip((expert - base) / reach, -1, 1)``.

Each round rolls out every training point once under the mixture (the expert's actions for the
whole shift with probability ``beta``, halved per round, else the learner's), with smooth
exploration noise on top (an Ornstein-Uhlenbeck process of correlation time ``noise_tau``: the
jerk term punishes white noise as a control that jumps every step), adds the visited states to
the data set, and refits the learner to all of it: the labels' mean squared error plus
``smooth`` times the mean squared change of the residual between consecutive steps of a
rollout (a penalty on action changes). After each refit the learner drives every validation
point (base from the training points, no noise) and its mean gap to the points' J* is the
round's score; the best round's learner is the result. No evaluation scenario is touched.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import gearshift_env  # noqa: F401  (registers the ids)
from baselines.tvlqr import state_of
from gearshift_env.infra.files import write_json
from gearshift_env.infra.manifest import check

from .config import PoolDaggerConfig
from .dagger import Learner, load_learner, save_learner
from .interpolated import Interpolated, Interpolator, PoolPolicy, interpolate
from .pool_data import Pool, is_pool, load_pool

RUN_FILE = "pool_dagger.json"  # the configuration, the split, the rounds, the pool's folder


def split(pool: Pool, share: float, seed: int) -> tuple[list[int], list[int]]:
    """Training and validation indices of the pool's points (at least one of each)."""
    order = np.random.default_rng(seed).permutation(len(pool))
    n_val = min(max(1, round(share * len(pool))), len(pool) - 1)
    return sorted(order[n_val:].tolist()), sorted(order[:n_val].tolist())


def filter_share(dt: float, tau: float) -> float:
    """The share of the way to its target a first-order filter of time constant ``tau`` moves
    in one step of ``dt`` (1 for ``tau = 0``)."""
    return 1.0 if tau == 0.0 else float(1.0 - np.exp(-dt / tau))


def own_expert(pool: Pool, i: int) -> Interpolated:
    """Point ``i``'s own TVLQR: its optimum's nominal and gains."""
    return Interpolated(pool.x[i], pool.action[i], pool.gains[i].astype(np.float64))


class Residual:
    """The learner's residual on a base, one shift at a time: the learner's output is the
    target a first-order filter moves the applied residual toward (``alpha`` of the way per
    step; 1: no filter), so that the learner's step-to-step errors do not become jerk. The
    learner sees the env's observation, the base's action and the applied residual."""

    def __init__(self, learner: Learner | None, reach: float, alpha: float = 1.0) -> None:
        self.learner, self.reach, self.alpha = learner, reach, alpha
        self.now = np.zeros(3)

    def start(self) -> None:
        """A new shift: the applied residual back to zero."""
        self.now = np.zeros(3)

    def inputs(self, obs: np.ndarray, base: np.ndarray) -> np.ndarray:
        return np.concatenate([obs, base, self.now]).astype(np.float32)

    def act(self, base: np.ndarray, inputs: np.ndarray) -> np.ndarray:
        """The action: the base plus the applied residual after this step's filter update."""
        target = np.zeros(3) if self.learner is None else self.learner.act(inputs)
        self.now = self.now + self.alpha * (target - self.now)
        return np.clip(base + self.reach * self.now, -1.0, 1.0).astype(np.float32)


def rollout(
    env: gym.Env,
    base: Interpolated,
    expert: Interpolated | None,
    residual: Residual,
    expert_acts: bool,
    noise: tuple[float, float],
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """One shift: the expert's actions (``expert_acts``) or the residual's on the base, plus OU
    noise ``noise = (sd, step correlation)``; the learner's inputs and the expert's labels at
    every visited state (none without an expert), and the shift's summary."""
    obs, info = env.reset(seed=0)
    residual.start()
    sd, rho = noise
    eps = np.zeros(3)
    inputs, labels = [], []
    k = 0
    while True:
        x = state_of(info)
        b = base.label(k, x)
        o = residual.inputs(obs, b)
        inputs.append(o)
        e = expert.label(k, x) if expert is not None else None
        if e is not None:
            labels.append(np.clip((e - b) / residual.reach, -1.0, 1.0))
        if expert_acts and e is not None:
            a, residual.now = e, labels[-1]  # the residual the expert's action amounts to
        else:
            a = residual.act(b, o)
        if sd > 0:
            eps = rho * eps + sd * np.sqrt(1.0 - rho**2) * rng.normal(size=3)
            a = np.clip(a + eps, -1.0, 1.0)
        obs, _, terminated, truncated, info = env.step(np.asarray(a, np.float32))
        k += 1
        if terminated or truncated:
            return np.array(inputs), np.array(labels), dict(info["shift"])


def fit(
    learner: Learner, data: list[tuple[np.ndarray, np.ndarray]], config: PoolDaggerConfig
) -> None:
    """Refit to every rollout's (inputs, labels): ``updates`` Adam steps on minibatches of
    ``batch`` steps (drawn from those with a predecessor in their rollout): the labels' mean
    squared error plus ``smooth`` times the mean squared change of the residual from the
    predecessor."""
    obs = np.concatenate([o for o, _ in data])
    learner.mean.copy_(torch.as_tensor(obs.mean(axis=0), dtype=torch.float32))
    learner.std.copy_(torch.as_tensor(obs.std(axis=0) + 1e-6, dtype=torch.float32))
    x = torch.as_tensor(obs, dtype=torch.float32)
    y = torch.as_tensor(np.concatenate([lab for _, lab in data]), dtype=torch.float32)
    ends = np.cumsum([len(o) for o, _ in data])
    has_before = np.ones(len(obs), bool)
    has_before[np.r_[0, ends[:-1]]] = False  # no change is counted across two rollouts
    follow = np.flatnonzero(has_before)
    gen = torch.Generator().manual_seed(config.seed)
    opt = torch.optim.Adam(learner.parameters(), lr=config.learning_rate)
    for _ in range(config.updates):
        b = torch.as_tensor(follow)[torch.randint(len(follow), (config.batch,), generator=gen)]
        opt.zero_grad()
        r = learner(x[b])
        loss = torch.mean((r - y[b]) ** 2)
        if config.smooth > 0:
            loss = loss + config.smooth * torch.mean((r - learner(x[b - 1])) ** 2)
        loss.backward()
        opt.step()


def imitation_loss(learner: Learner | None, data: list[tuple[np.ndarray, np.ndarray]]) -> float:
    """Mean squared error of the residual against the labels (zero residual: no learner)."""
    obs = np.concatenate([o for o, _ in data])
    labels = np.concatenate([lab for _, lab in data])
    if learner is None:
        return float(np.mean(labels**2))
    with torch.no_grad():
        pred = learner(torch.as_tensor(obs, dtype=torch.float32)).numpy()
    return float(np.mean((pred - labels) ** 2))


def _env(pool: Pool, i: int) -> gym.Env:
    return gym.make("Gearshift-v0", scenario=dataclasses.asdict(pool.scenarios[i]))


def pool_dagger(
    pool: Pool,
    config: PoolDaggerConfig,
    progress: Callable[[dict[str, Any]], None] = lambda row: None,
) -> tuple[Learner, list[dict[str, Any]], dict[str, list[str]]]:
    """Run DAgger; the best round's learner (by the validation points' mean gap, among the
    rounds that complete every validation shift), a row per round (round -1: the base alone),
    and the split's point names."""
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    train, val = split(pool, config.validation, config.seed)
    training = pool.without(train)
    envs = {i: _env(pool, i) for i in train + val}
    probe: Any = envs[train[0]]
    learner = Learner(probe.observation_space.shape[0] + 6, config.hidden)
    rho = float(np.exp(-probe.unwrapped.dt / config.noise_tau))
    alpha = filter_share(probe.unwrapped.dt, config.residual_tau)
    bases = {
        i: interpolate(pool.without([j for j in train if j != i]), pool.scenarios[i]) for i in train
    }
    bases.update({i: interpolate(training, pool.scenarios[i]) for i in val})

    def validate(residual: Residual) -> dict[str, Any]:
        data, gaps, done = [], [], []
        for i in val:
            o, lab, shift = rollout(
                envs[i], bases[i], own_expert(pool, i), residual, False, (0.0, 0.0), rng
            )
            gaps.append(shift["J"] / pool.objective[i] - 1.0)
            done.append(shift["success"])
            data.append((o, lab))
        return {
            "val_mean_gap": float(np.mean(gaps)),
            "val_success": float(np.mean(done)),
            "val_loss": imitation_loss(residual.learner, data),
        }

    history: list[dict[str, Any]] = [
        {"round": -1, "samples": 0, **validate(Residual(None, config.reach, alpha))}
    ]
    progress(history[0])
    best: tuple[tuple[float, float], dict[str, Any]] | None = None
    data: list[tuple[np.ndarray, np.ndarray]] = []
    beta = config.beta
    for r in range(config.rounds):
        residual = Residual(learner if r > 0 else None, config.reach, alpha)
        new = len(data)
        for i in train:
            expert_acts = r == 0 or rng.random() < beta
            o, lab, _ = rollout(
                envs[i],
                bases[i],
                own_expert(pool, i),
                residual,
                expert_acts,
                (config.noise, rho),
                rng,
            )
            data.append((o, lab))
        before = imitation_loss(learner, data[new:])
        fit(learner, data, config)
        row = {
            "round": r,
            "beta": beta,
            "samples": int(sum(len(o) for o, _ in data)),
            "loss_new_before": before,  # on the round's new states, before and after the refit
            "loss_new_after": imitation_loss(learner, data[new:]),
            **validate(Residual(learner, config.reach, alpha)),
        }
        history.append(row)
        progress(row)
        score = (-row["val_success"], row["val_mean_gap"])
        if best is None or score < best[0]:
            best = (score, {k: v.clone() for k, v in learner.state_dict().items()})
        beta *= 0.5
    assert best is not None
    learner.load_state_dict(best[1])
    names = {"train": [pool.names[i] for i in train], "validation": [pool.names[i] for i in val]}
    return learner, history, names


class PoolResidualPolicy:
    """The pool's base plus the learner's residual in one ``GearshiftEnv`` (``policy(obs,
    info)``, once per step)."""

    def __init__(
        self, env: Any, pool: Pool | Interpolator, learner: Learner, reach: float, alpha: float
    ) -> None:

        self.base = PoolPolicy(env, pool)
        self.residual = Residual(learner, reach, alpha)

    def __call__(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        if info["time"] == 0.0:
            self.residual.start()
        b = self.base(info)
        return self.residual.act(b, self.residual.inputs(obs, b))


def save_run(
    folder: str | Path,
    learner: Learner,
    config: PoolDaggerConfig,
    pool_folder: str | Path,
    history: list[dict[str, Any]],
    names: dict[str, list[str]],
    wall_time: float = math.nan,
) -> Path:
    """The learner (``agents.dagger.save_learner``), the run's record (its pool named relative
    to the folder) and a run card (wall time, env steps of the training rollouts, the
    configuration; as ``gearshift train``'s) into ``folder``."""
    out = Path(folder)
    save_learner(learner, config, out)
    record = {
        "config": dataclasses.asdict(config),
        "pool": os.path.relpath(Path(pool_folder).resolve(), out.resolve()),
        "split": names,
        "rounds": history,
    }
    write_json(out / RUN_FILE, record)
    card = {
        "command": "gearshift pool-dagger",
        "wall_time_s": wall_time,
        "timesteps_done": history[-1]["samples"],
        "config": record["config"],
    }
    write_json(out / "run_card.json", card)
    return out


def is_run(folder: str | Path) -> bool:
    """Whether ``folder`` holds a pool-DAgger learner."""
    return (Path(folder) / RUN_FILE).is_file()


def load_run(folder: str | Path) -> tuple[Learner, Pool, PoolDaggerConfig]:
    """The learner of a run folder, the pool it was trained on and the run's configuration."""
    record = json.loads(check(Path(folder) / RUN_FILE).read_text())
    pool_folder = Path(folder) / record["pool"]
    if not is_pool(pool_folder):
        raise FileNotFoundError(f"{folder}: its pool {pool_folder} is not there")
    config = dict(record["config"])
    config["hidden"] = tuple(config["hidden"])
    return load_learner(folder), load_pool(pool_folder), PoolDaggerConfig(**config)
