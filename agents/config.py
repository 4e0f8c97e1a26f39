"""The configuration of a training run, importable without the learners (the command line
reads its flags from it): the rl-zoo3 hyperparameter files' defaults, the residual learner's
constants, ``TrainConfig``."""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

import gearshift_env  # noqa: F401  (registers the envs)
from baselines.heuristic import Gains

HYPERPARAMS = Path(__file__).resolve().parent / "hyperparams"
ZOO_ENV = "GearshiftRandom-v0"  # the entry gearshift train reads (the training default)
# keys of a zoo entry that say how to build the run, not arguments of the algorithm
ZOO_KEYS = ("n_envs", "n_timesteps", "policy", "normalize", "env_wrapper", "env_kwargs", "callback")
REWARD_TRANSFORMS = (None, "symlog", "scaled")  # what a learner sees (agents.vec_env)
AUTO = "auto"  # reward_transform: the file's for the whole action, "scaled" for a residual
BASES = ("heuristic", "pool")  # what a residual learner corrects (agents.residual)
SCALE = 0.4  # default reach of the residual, in action-range units (the best agents; README)
EVERY = 10  # default env steps per residual decision


def zoo_entry(algo: str, env_id: str = ZOO_ENV) -> dict[str, Any]:
    """The hyperparameter file's entry for ``env_id`` (all of it, zoo keys too)."""
    path = HYPERPARAMS / f"{algo}.yml"
    if not path.is_file():
        raise ValueError(f"invalid algo = {algo!r}: no {path.name} in {HYPERPARAMS}")
    entries = yaml.safe_load(path.read_text())
    if env_id not in entries:
        raise ValueError(f"{path.name} has no entry for {env_id} (it has {sorted(entries)})")
    return dict(entries[env_id])


def wrapper_args(wrappers: Any, name: str) -> dict[str, Any] | None:
    """The arguments a zoo entry's ``env_wrapper`` list gives the wrapper ``name`` (``{}`` if
    it names it bare), or None if it does not name it."""
    for wrapper in wrappers or ():
        if wrapper == name:
            return {}
        if isinstance(wrapper, dict) and name in wrapper:
            return dict(wrapper[name] or {})
    return None


def wrapper_options(wrappers: Any) -> dict[str, Any]:
    """The options of the ``agents.zoo.EnvOptions`` in a zoo entry's ``env_wrapper`` list
    (empty if it names none)."""
    return wrapper_args(wrappers, "agents.zoo.EnvOptions") or {}


def zoo_env_kwargs(algo: str, env_id: str = ZOO_ENV) -> dict[str, Any]:
    """The env options the entry sets (its ``agents.zoo.EnvOptions`` wrapper)."""
    return wrapper_options(zoo_entry(algo, env_id).get("env_wrapper"))


def zoo_transform(algo: str, env_id: str = ZOO_ENV) -> str | None:
    """The reward transform of the entry's ``agents.zoo.LearningReward`` wrapper, or None (the
    learner sees the env's own reward)."""
    args = wrapper_args(zoo_entry(algo, env_id).get("env_wrapper"), "agents.zoo.LearningReward")
    return None if args is None else str(args.get("transform", "scaled"))


def algorithm_kwargs(algo: str, env_id: str = ZOO_ENV) -> dict[str, Any]:
    """The entry's arguments of the algorithm itself (what ``gearshift train`` passes to SB3)."""
    return {k: v for k, v in zoo_entry(algo, env_id).items() if k not in ZOO_KEYS}


def _check_env_id(env_id: str) -> None:
    """An env id Gymnasium knows (the project's are registered on import)."""
    import gymnasium as gym

    try:
        gym.spec(env_id)
    except gym.error.Error as exc:
        raise ValueError(f"unknown env id {env_id!r}: {exc}") from exc


def check_scale(scale: float) -> float:
    if not isinstance(scale, int | float) or not 0.0 < scale <= 2.0:
        raise ValueError(f"invalid residual scale = {scale!r}: in (0, 2]")
    return float(scale)


def check_like(name: str, value: Any, default: Any) -> None:
    """A hyperparameter of the default's kind: a number where a number is (an int where an
    int is, a positive one where the default is positive), a bool, a string, a mapping."""
    if isinstance(default, bool) or isinstance(value, bool):
        ok = isinstance(value, bool) and isinstance(default, bool)
    elif isinstance(default, int | float):
        kind = int if isinstance(default, int) else int | float
        ok = isinstance(value, kind) and (default <= 0 or value > 0)
    else:
        ok = isinstance(value, type(default))
    if not ok:
        raise ValueError(
            f"invalid hyperparameter {name} = {value!r}: of the kind of its default {default!r}"
        )
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"invalid hyperparameter {name} = {value!r}: a finite number")
    if name in _UNIT_INTERVAL and not 0.0 < value <= 1.0:
        raise ValueError(f"invalid hyperparameter {name} = {value!r}: in (0, 1]")


_UNIT_INTERVAL = ("gamma", "gae_lambda", "tau")  # discounts and mixing shares


def check_every(every: int) -> int:
    if not isinstance(every, int) or every < 1:
        raise ValueError(f"invalid residual decision interval = {every!r}: an int >= 1")
    return every


# Defaults for this task: the rl-zoo3 hyperparameter files agents/hyperparams/{ppo,sac}.yml
# (their reasons are written there), which rl-zoo3 itself can train from (agents.zoo).
DEFAULTS: dict[str, dict[str, Any]] = {algo: algorithm_kwargs(algo) for algo in ("ppo", "sac")}
# A residual learner (agents.residual) starts from shifts that complete, and decides every 10
# steps, so a shift is 40 decisions: PPO looks 100 decisions ahead and explores with std 0.37
# of the residual's reach (a sweep of reach, decision interval, exploration and gSDE at 0.6 to
# 1.5 M decisions; README, "Agents").
RESIDUAL_DEFAULTS: dict[str, dict[str, Any]] = {
    "ppo": {
        "gamma": 0.99,
        "policy_kwargs": {**DEFAULTS["ppo"]["policy_kwargs"], "log_std_init": -1.0},
    },
    "sac": {"gamma": 0.99},
}
NUM_ENVS = {algo: int(zoo_entry(algo)["n_envs"]) for algo in DEFAULTS}


@dataclass(frozen=True, slots=True, kw_only=True)
class TrainConfig:
    """One training run."""

    algo: str = "ppo"  # algorithm
    env_id: str = "GearshiftRandom-v0"  # env id
    # the env's keyword arguments, over the file's (a residual learner: over none)
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    num_envs: int | None = None  # batched envs (default: per algorithm, NUM_ENVS)
    timesteps: int = 1_000_000  # env steps (a residual learner's: decisions)
    seed: int = 0  # seed
    hyperparameters: dict[str, Any] = field(default_factory=dict)  # overrides of DEFAULTS
    checkpoint_every: int = 100_000  # env steps between checkpoints
    keep_checkpoints: int = 3  # the newest ones; older checkpoints are deleted
    # what the learner sees of the reward (the env keeps the true cost; agents.vec_env);
    # "auto": the file's (agents.zoo.LearningReward, or the env's own reward), for a residual
    # learner "scaled" (as the shipped residual agents learned)
    reward_transform: str | None = AUTO
    bc_dataset: str | None = None  # behaviour-clone from this dataset folder first
    bc_epochs: int = 1000  # epochs of behaviour cloning
    bc_log_std: float = -1.6  # PPO's exploration after BC: std 0.2 of the action range
    residual: str | None = None  # learn a correction of this base (heuristic; agents.residual)
    residual_gains: dict[str, Any] | None = None  # the heuristic base's gains (default: its own)
    residual_pool: str | None = None  # the pool base's folder (residual "pool"; agents.pool)
    residual_scale: float = SCALE  # the residual's reach, in action-range units
    residual_every: int = EVERY  # env steps per residual decision (ramped between)
    # PPO: the first timesteps learned with the actor frozen, so the critic learns the
    # starting policy's values before the policy moves (a fine-tuning's warm-up)
    critic_warmup: int = 0
    progress_bar: bool = True  # a progress bar

    def __post_init__(self) -> None:
        if self.algo not in DEFAULTS:
            raise ValueError(f"invalid algo = {self.algo!r}: one of {sorted(DEFAULTS)}")
        n = self.num_envs
        if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 1):
            raise ValueError(f"invalid num_envs = {self.num_envs!r}: an int >= 1")
        _check_env_id(self.env_id)
        if self.reward_transform not in (*REWARD_TRANSFORMS, AUTO):
            raise ValueError(
                f"invalid reward_transform = {self.reward_transform!r}: one of {REWARD_TRANSFORMS}"
            )
        for name in ("timesteps", "checkpoint_every", "keep_checkpoints"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) < 1:
                raise ValueError(f"invalid {name} = {getattr(self, name)!r}: an int >= 1")
        warmup = self.critic_warmup
        if isinstance(warmup, bool) or not isinstance(warmup, int) or warmup < 0:
            raise ValueError(f"invalid critic_warmup = {warmup!r}: an int >= 0")
        if warmup and self.algo != "ppo":
            raise ValueError("critic_warmup is PPO's (its actor and critic are apart)")
        if self.residual is not None:
            if self.residual not in BASES:
                raise ValueError(f"invalid residual = {self.residual!r}: one of {BASES}")
            if self.residual_gains is not None:
                if self.residual != "heuristic":
                    raise ValueError("residual_gains are the heuristic base's (residual heuristic)")
                Gains.from_dict(self.residual_gains)  # checks the names and values
            if (self.residual == "pool") != (self.residual_pool is not None):
                raise ValueError("residual pool and residual_pool (its folder) go together")
            check_scale(self.residual_scale)
            check_every(self.residual_every)
        unknown = set(self.hyperparameters) - set(DEFAULTS[self.algo])
        if unknown:
            raise ValueError(f"unknown {self.algo} hyperparameters {sorted(unknown)}")
        for name, value in self.hyperparameters.items():
            check_like(name, value, DEFAULTS[self.algo][name])

    @property
    def envs(self) -> int:
        return self.num_envs or NUM_ENVS[self.algo]

    @property
    def transform(self) -> str | None:
        """The reward transform used (``reward_transform`` with "auto" resolved)."""
        if self.reward_transform != AUTO:
            return self.reward_transform
        return "scaled" if self.residual is not None else zoo_transform(self.algo)

    @property
    def env_options(self) -> dict[str, Any]:
        """The env's keyword arguments used: the file's (none for a residual learner, which
        has its own decision interval) with ``env_kwargs`` over them."""
        base = {} if self.residual is not None else zoo_env_kwargs(self.algo)
        return {**base, **self.env_kwargs}

    def merged(self) -> dict[str, Any]:
        """The hyperparameters used: the defaults (a residual learner's) with the overrides; a
        deep copy (SB3 adds entries to the ``policy_kwargs`` it is given)."""
        residual = RESIDUAL_DEFAULTS[self.algo] if self.residual is not None else {}
        return copy.deepcopy({**DEFAULTS[self.algo], **residual, **self.hyperparameters})


@dataclass(frozen=True, slots=True, kw_only=True)
class DaggerConfig:
    """One DAgger run (agents.dagger)."""

    rounds: int = 6  # DAgger rounds
    episodes: int = 4  # rollouts per round
    beta: float = 1.0  # the expert's share in the first round (halved each round)
    noise: float = 0.01  # white action noise of the rollouts (share of the range)
    epochs: int = 300  # full-batch Adam steps per refit
    learning_rate: float = 1e-3  # learning rate of Adam
    hidden: tuple[int, ...] = (128, 128)  # the learner's hidden layers
    seed: int = 0  # seed of the rollouts and of the network's initial weights

    def __post_init__(self) -> None:
        if self.rounds < 1 or self.episodes < 1 or self.epochs < 1:
            raise ValueError("rounds, episodes and epochs must be >= 1")
        if not 0.0 <= self.beta <= 1.0 or self.noise < 0.0:
            raise ValueError(f"invalid beta = {self.beta} or noise = {self.noise}")


@dataclass(frozen=True)
class PoolDaggerConfig:
    """DAgger on the residual of the pool's base policy (agents.pool_dagger)."""

    rounds: int = 6  # DAgger rounds
    beta: float = 0.5  # the expert's share of the first round's rollouts (halved each round)
    reach: float = 0.25  # the residual's scale, in action-range units
    noise: float = 0.05  # the smooth exploration noise's standard deviation (range units)
    noise_tau: float = 0.04  # its correlation time [s] (an Ornstein-Uhlenbeck process)
    smooth: float = 1.0  # weight of the mean squared change of the residual from step to step
    residual_tau: float = 0.02  # the applied residual's filter time constant [s] (0: none)
    validation: float = 0.2  # share of the pool's points held out to choose the best round
    updates: int = 1000  # Adam steps per refit
    batch: int = 2048  # env steps per Adam step
    learning_rate: float = 1e-3  # learning rate of Adam
    hidden: tuple[int, ...] = (128, 128)  # the learner's hidden layers
    seed: int = 0  # seed of the split, the rollouts and the network's initial weights

    def __post_init__(self) -> None:
        if self.rounds < 1 or self.updates < 1 or self.batch < 1:
            raise ValueError("rounds, updates and batch must be >= 1")
        if not 0.0 <= self.beta <= 1.0 or self.noise < 0.0 or self.noise_tau <= 0.0:
            raise ValueError(f"invalid beta {self.beta}, noise {self.noise}, tau {self.noise_tau}")
        if not 0.0 < self.reach <= 2.0 or self.smooth < 0.0 or self.residual_tau < 0.0:
            raise ValueError(
                f"invalid reach {self.reach}, smooth {self.smooth} or tau {self.residual_tau}"
            )
        if not 0.0 < self.validation < 1.0:
            raise ValueError(f"invalid validation share {self.validation}: in (0, 1)")
