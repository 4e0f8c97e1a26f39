"""rl-zoo3's command line on the batched env, with this task's hyperparameter search space.

``python -m agents.zoo_batched`` takes every flag of ``python -m rl_zoo3.train`` and runs it
unchanged except in two places (``install``):

* **The training envs** of a Gearshift id are the natively batched env
  (``vec_env.GearshiftSb3VecEnv``, behind ``VecMonitor`` and rl-zoo3's own normalisation)
  instead of rl-zoo3's ``DummyVecEnv`` of single envs, with the options the file's
  ``agents.zoo.EnvOptions`` sets: the same shifts (the batched env is tested equal to the
  single env), in less time (docs/agents.md: 1.7 times PPO's decisions per second). Evaluation
  envs stay rl-zoo3's.
* **The search space** of ``-optimize`` (Optuna): rl-zoo3's samplers span ranges meant for any
  task (PPO batches of 4, rollouts of 4096 steps per env, 20 epochs), and on a 2-core machine
  most such trials run for hours; ``sample_ppo`` and ``sample_sac`` keep this task's ranges
  and add smooth exploration (gSDE) and the initial exploration noise, which price jerk.

::

    python -m agents.zoo_batched --algo ppo --env GearshiftRandom-v0 --gym-packages gearshift_env \
        --conf-file agents/hyperparams/ppo.yml -optimize --n-trials 12 -n 400000 \
        --n-evaluations 4 --eval-episodes 16 --sampler tpe --pruner median \
        --storage sqlite:///out/search/ppo.db --study-name ppo

The objective is rl-zoo3's: the mean evaluation return, here the env's ranked reward (a
completed shift ``-squash(J)`` in (-1, 0], a failed one below -1). A new study in
``--storage`` runs the file's PPO settings first (``file_trial``), so that a winner beats
them; a study resumes where it stopped. The run folders are rl-zoo3's (``gearshift
evaluate`` reads them).
"""

from __future__ import annotations

import os
import sys
import warnings
from typing import Any

from stable_baselines3.common.vec_env import VecEnvWrapper, VecMonitor

from .config import DEFAULTS
from .vec_env import GearshiftSb3VecEnv
from .zoo import LearningReward

__all__ = ["batched_env", "file_trial", "install", "main", "sample_ppo", "sample_sac"]


def sample_ppo(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """PPO's ranges: rollouts of 64 to 512 steps per env, batches of 128 to 1024, horizons of
    33 to 1000 decisions (a shift is 40 to 400), the initial exploration noise (std 0.05 to 1)
    and gSDE, the rest about the defaults."""
    from rl_zoo3.hyperparams_opt import convert_onpolicy_params

    n_steps_pow = trial.suggest_int("n_steps_pow", 6, 9)
    batch_size_pow = trial.suggest_int("batch_size_pow", 7, 10)
    one_minus_gamma = trial.suggest_float("one_minus_gamma", 0.001, 0.03, log=True)
    trial.set_user_attr("gamma", 1 - one_minus_gamma)
    trial.set_user_attr("n_steps", 2**n_steps_pow)
    trial.set_user_attr("batch_size", 2**batch_size_pow)
    params = convert_onpolicy_params(
        {
            "n_steps_pow": n_steps_pow,
            "batch_size_pow": batch_size_pow,
            "one_minus_gamma": one_minus_gamma,
            "one_minus_gae_lambda": trial.suggest_float(
                "one_minus_gae_lambda", 0.001, 0.1, log=True
            ),
            "learning_rate": trial.suggest_float("learning_rate", 5e-5, 2e-3, log=True),
            "ent_coef": trial.suggest_float("ent_coef", 1e-8, 1e-2, log=True),
            "clip_range": trial.suggest_categorical("clip_range", [0.1, 0.2, 0.3]),
            "n_epochs": trial.suggest_categorical("n_epochs", [5, 10, 20]),
            "max_grad_norm": trial.suggest_float("max_grad_norm", 0.3, 2.0),
            "net_arch": "small",  # replaced below
            "activation_fn": trial.suggest_categorical("activation_fn", ["tanh", "relu"]),
        }
    )
    width = trial.suggest_categorical("width", [64, 128, 256])  # two hidden layers each
    params["policy_kwargs"]["net_arch"] = {"pi": [width, width], "vf": [width, width]}
    params["policy_kwargs"]["log_std_init"] = trial.suggest_float("log_std_init", -3.0, 0.0)
    params["use_sde"] = trial.suggest_categorical("use_sde", [False, True])
    if params["use_sde"]:
        params["sde_sample_freq"] = trial.suggest_categorical("sde_sample_freq", [-1, 4, 16])
    return params


def sample_sac(trial: Any, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """SAC's ranges: batches of 128 to 1024, one to four gradient steps per env step of the
    batch, the horizons of ``sample_ppo``."""
    from rl_zoo3.hyperparams_opt import convert_offpolicy_params

    one_minus_gamma = trial.suggest_float("one_minus_gamma", 0.001, 0.03, log=True)
    batch_size_pow = trial.suggest_int("batch_size_pow", 7, 10)
    trial.set_user_attr("gamma", 1 - one_minus_gamma)
    trial.set_user_attr("batch_size", 2**batch_size_pow)
    return convert_offpolicy_params(
        {
            "one_minus_gamma": one_minus_gamma,
            "batch_size_pow": batch_size_pow,
            "learning_rate": trial.suggest_float("learning_rate", 1e-4, 2e-3, log=True),
            "train_freq": trial.suggest_int("train_freq", 1, 4),
            "tau": trial.suggest_float("tau", 0.002, 0.05, log=True),
            "net_arch": trial.suggest_categorical("net_arch", ["small", "medium", "big"]),
        }
    )


def file_trial(algo: str) -> dict[str, Any] | None:
    """The hyperparameter file's PPO settings as a trial of ``sample_ppo`` (None for SAC, whose
    file lies outside its space), so that a search starts from them and a winner is a setting
    that beats them."""
    if algo != "ppo":
        return None

    d = DEFAULTS["ppo"]
    (width,) = set(d["policy_kwargs"]["net_arch"])
    return {
        "n_steps_pow": int(d["n_steps"]).bit_length() - 1,
        "batch_size_pow": int(d["batch_size"]).bit_length() - 1,
        "one_minus_gamma": 1.0 - d["gamma"],
        "one_minus_gae_lambda": 1.0 - d["gae_lambda"],
        "learning_rate": d["learning_rate"],
        "ent_coef": max(d["ent_coef"], 1e-8),
        "clip_range": d["clip_range"],
        "n_epochs": d["n_epochs"],
        "max_grad_norm": d.get("max_grad_norm", 0.5),
        "activation_fn": "tanh",
        "width": width,
        "log_std_init": d["policy_kwargs"].get("log_std_init", 0.0),
        "use_sde": d["use_sde"],
    }


def enqueue_file_trial(argv: list[str]) -> None:
    """With ``-optimize --storage S --study-name N`` and a new study: the file's settings as its
    first trial (``file_trial``)."""
    import argparse

    import optuna

    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--algo")
    parser.add_argument("-optimize", "--optimize-hyperparameters", action="store_true")
    parser.add_argument("--storage")
    parser.add_argument("--study-name")
    args, _ = parser.parse_known_args(argv)
    trial = file_trial(args.algo)
    if not (args.optimize_hyperparameters and args.storage and args.study_name and trial):
        return
    study = optuna.create_study(
        storage=args.storage, study_name=args.study_name, load_if_exists=True, direction="maximize"
    )
    if not study.trials:
        study.enqueue_trial(trial)


def install() -> None:
    """Put this task's samplers in rl-zoo3's table (its experiment manager reads them there)
    and its training envs on the batched env."""
    from rl_zoo3 import exp_manager, hyperparams_opt

    for table in (hyperparams_opt.HYPERPARAMS_SAMPLER, exp_manager.HYPERPARAMS_SAMPLER):
        table.update({"ppo": sample_ppo, "sac": sample_sac})
    manager = exp_manager.ExperimentManager
    if getattr(manager.create_envs, "batched", False):
        return
    zoo_create = manager.create_envs

    def create_envs(self: Any, n_envs: int, eval_env: bool = False, no_log: bool = False) -> Any:
        env_id = self.env_name.gym_id
        if not env_id.startswith("Gearshift"):
            return zoo_create(self, n_envs, eval_env, no_log)
        if eval_env:  # rl-zoo3's, with the training env's wrapper layers (a VecMonitor in the
            # middle), which its normalisation sync walks in step
            env = zoo_create(self, n_envs, eval_env, no_log)
            layer: Any = env
            while isinstance(getattr(layer, "venv", None), VecEnvWrapper):
                layer = layer.venv
            if hasattr(layer, "venv"):
                with warnings.catch_warnings():  # its single envs have a Monitor already
                    warnings.simplefilter("ignore", UserWarning)
                    layer.venv = VecMonitor(layer.venv)
            return env
        venv = batched_env(env_id, n_envs, self.env_kwargs, self.env_wrapper)
        log_dir = None if no_log else self.save_path
        monitored = VecMonitor(venv, os.path.join(log_dir, "batched") if log_dir else None)
        monitored.seed(self.seed)
        return self._maybe_normalize(monitored, eval_env)

    create_envs.batched = True  # type: ignore[attr-defined]
    manager.create_envs = create_envs  # type: ignore[method-assign]


def batched_env(env_id: str, n_envs: int, env_kwargs: dict[str, Any], wrapper: Any) -> Any:
    """The batched env of ``n_envs`` shifts with the options the file's wrappers set on a single
    env (``agents.zoo.EnvOptions``; ``agents.zoo.LearningReward``'s transform)."""
    import gymnasium as gym

    probe = gym.make(env_id, **env_kwargs)
    wrapped = wrapper(probe) if wrapper is not None else probe
    transform, layer = None, wrapped
    while isinstance(layer, gym.Wrapper):
        if isinstance(layer, LearningReward):
            transform = layer.transform
        layer = layer.env
    u: Any = probe.unwrapped
    options = {"decision_every": u.decision_every, "gamma": u.gamma}
    if transform is None:
        options["reward"] = u.reward
    return GearshiftSb3VecEnv(
        env_id, n_envs, reward_transform=transform, **{**env_kwargs, **options}
    )


def main(argv: list[str] | None = None) -> None:
    """``python -m rl_zoo3.train`` on the batched env, with this task's search space."""
    from rl_zoo3.train import train

    install()
    if argv is not None:
        sys.argv = [sys.argv[0], *argv]
    enqueue_file_trial(sys.argv[1:])
    train()


if __name__ == "__main__":
    main()
