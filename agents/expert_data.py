"""Expert data from the optimum: OCP demonstrations as a Minari dataset, behaviour cloning.

``record_demonstrations`` solves J* for each scenario (``baselines.jstar.jstar``,
cached) and replays its controls open loop in ``Gearshift-v0`` (``OcpReplayPolicy``: on the
default grid the replay is the optimum itself); an unsolved scenario is reported and left out.
``export_minari`` writes the episodes as the Minari dataset ``DATASET_ID`` (HDF5), with J*,
the solver's success and the scenario numbers in every step's ``infos`` and the solver status
of every episode in the dataset's description. ``behaviour_clone`` fits a PPO or SAC policy's
deterministic action to the expert's (mean squared error), as a warm start for RL.

Demonstration scenarios come from the training pool of ``GearshiftRandom-v0`` (``pool_seed``),
never from the evaluation protocol's held-out list.
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import gearshift_env  # noqa: F401  (registers the envs)
from baselines.expert import OcpReplayPolicy
from baselines.jstar import jstar
from gearshift_env.infra import sweep
from gearshift_env.model.scenario import NUMERIC_FIELDS, Scenario, scenario_numbers
from gearshift_env.vector import training_pool

DATASET_ID = "gearshift/optimal-v0"


@dataclass
class Demonstration:
    """One optimal shift replayed in the env."""

    scenario: Scenario
    jstar: float
    status: str
    observations: np.ndarray  # (T + 1, 26)
    actions: np.ndarray  # (T, 3)
    rewards: np.ndarray  # (T,)
    terminations: np.ndarray
    truncations: np.ndarray
    summary: dict[str, Any]


def demonstration_scenarios(n: int = 24, pool_seed: int = 0) -> list[Scenario]:
    """The first ``n`` scenarios of the training pool of ``GearshiftRandom-v0``."""
    return training_pool(n, pool_seed)


def _solve_jstar(item: tuple[Scenario, str | Path | None]) -> str:
    """A scenario's J* solved into its cache, as a sweep task; returns its status."""

    sol = jstar(item[0], item[1], True)
    return "not solved" if sol is None else sol.stats.status


def record_demonstrations(
    scenarios: list[Scenario],
    jstar_folder: str | Path | None = None,
    solve: bool = True,
    jobs: int | None = None,
    address: str | None = None,
    progress: Callable[[str], None] = lambda line: None,
) -> tuple[list[Demonstration], list[tuple[Scenario, str]]]:
    """Demonstrations of the scenarios whose J* solved, and (scenario, status) of the others
    (without ``solve``, a J* not cached yet counts as not solved). The J* not cached yet are
    solved first as Ray tasks (``gearshift_env.infra.sweep``: an embedded Ray with ``jobs`` CPUs, or
    the cluster at ``address``), where Ray is installed and ``jobs`` is not 1. ``progress`` is
    told each solve and each recorded scenario."""

    if solve and (address is not None or (jobs != 1 and sweep.available())):
        todo = [(sc, jstar_folder) for sc in scenarios if jstar(sc, jstar_folder, False) is None]
        # each J* is in its cache afterwards; the loop below reads it
        for k, _ in enumerate(sweep.run(_solve_jstar, todo, address=address, cpus=jobs), 1):
            progress(f"J* solved {k}/{len(todo)}")
    demos, failed = [], []
    for k, sc in enumerate(scenarios, 1):
        progress(f"recording {k}/{len(scenarios)}")
        sol = jstar(sc, jstar_folder, solve)
        if sol is None:
            failed.append((sc, "not solved yet"))
            continue
        if not sol.stats.success:
            failed.append((sc, sol.stats.status))
            continue
        env = gym.make("Gearshift-v0", scenario=sc)
        policy = OcpReplayPolicy(sol)
        obs, info = env.reset(seed=0)
        observations, actions, rewards, terms, truncs = [obs], [], [], [], []
        while True:
            a = policy(info)
            obs, r, term, trunc, info = env.step(a)
            observations.append(obs)
            actions.append(a)
            rewards.append(r)
            terms.append(term)
            truncs.append(trunc)
            if term or trunc:
                break
        demos.append(
            Demonstration(
                sc,
                float(sol.objective),
                sol.stats.status,
                np.array(observations, np.float32),
                np.array(actions, np.float32),
                np.array(rewards),
                np.array(terms),
                np.array(truncs),
                info["shift"],
            )
        )
    return demos, failed


def export_minari(demos: list[Demonstration], folder: str | Path) -> Any:
    """The demonstrations as the Minari dataset ``DATASET_ID`` under ``folder`` (HDF5)."""
    from minari import create_dataset_from_buffers
    from minari.data_collector import EpisodeBuffer

    buffers = []
    for k, d in enumerate(demos):
        steps = len(d.observations)
        infos = {
            "jstar": np.full(steps, d.jstar),
            "jstar_success": np.full(steps, d.status == "Solve_Succeeded"),
            **{
                f"scenario_{n}": np.full(steps, v)
                for n, v in zip(NUMERIC_FIELDS, scenario_numbers(d.scenario), strict=True)
            },
        }
        buffers.append(
            EpisodeBuffer(
                id=k,
                seed=0,
                observations=list(d.observations),
                actions=list(d.actions),
                rewards=list(d.rewards),
                terminations=list(d.terminations),
                truncations=list(d.truncations),
                infos=infos,
            )
        )
    statuses = {k: d.status for k, d in enumerate(demos)}
    description = (
        "Optimal up-shifts (J*, the jerk + fuel optimum of each scenario, replayed in "
        "Gearshift-v0 with the scenario's reset option). Per step: infos jstar, "
        "jstar_success, scenario_<field>. Solver status per episode: " + json.dumps(statuses)
    )
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(Path(folder).resolve())
    try:
        with warnings.catch_warnings():
            # Minari asks for a contact e-mail (the project has none) and an evaluation env
            # (the collection env is the evaluation env here)
            warnings.filterwarnings("ignore", ".*(author_email|eval_env)", UserWarning)
            return create_dataset_from_buffers(
                DATASET_ID,
                buffers,
                env=gym.make("Gearshift-v0"),
                algorithm_name="optimal control: CasADi multiple shooting + IPOPT",
                author="gearshift",
                code_permalink="baselines/expert.py, agents/expert_data.py",
                description=description,
                data_format="hdf5",
            )
    finally:
        if previous is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous


def load_minari(folder: str | Path) -> Any:
    """The dataset written by ``export_minari`` into ``folder``."""
    from minari import MinariDataset

    return MinariDataset(Path(folder) / DATASET_ID / "data")


def dataset_arrays(dataset: Any) -> tuple[np.ndarray, np.ndarray]:
    """(observations, actions) of every step: the observation before each action."""
    obs, act = [], []
    for ep in dataset.iterate_episodes():
        obs.append(np.asarray(ep.observations)[:-1])
        act.append(np.asarray(ep.actions))
    return np.concatenate(obs), np.concatenate(act)


def behaviour_clone(
    model: Any,
    observations: np.ndarray,
    actions: np.ndarray,
    epochs: int = 200,
    batch_size: int = 256,
    learning_rate: float = 1e-3,
    seed: int = 0,
) -> list[float]:
    """Fit the policy's deterministic action to ``actions`` (MSE; observations as the policy
    sees them, i.e. normalised). Returns the loss of each epoch."""
    import torch
    from stable_baselines3 import PPO, SAC

    policy = model.policy
    if isinstance(model, PPO):

        def mean_action(x: Any) -> Any:
            latent = policy.mlp_extractor.forward_actor(policy.extract_features(x))
            return policy.action_net(latent)

        params = [
            *policy.features_extractor.parameters(),
            *policy.mlp_extractor.policy_net.parameters(),
            *policy.action_net.parameters(),
        ]
        target = torch.as_tensor(np.clip(actions, -1.0, 1.0), dtype=torch.float32)
    elif isinstance(model, SAC):

        def mean_action(x: Any) -> Any:
            return policy.actor(x, deterministic=True)

        params = list(policy.actor.parameters())
        target = torch.as_tensor(np.clip(actions, -0.999, 0.999), dtype=torch.float32)
    else:
        raise TypeError(f"behaviour cloning supports PPO and SAC, not {type(model).__name__}")
    x = torch.as_tensor(observations, dtype=torch.float32)
    optimiser = torch.optim.Adam(params, lr=learning_rate)
    generator = torch.Generator().manual_seed(seed)
    losses = []
    for _ in range(epochs):
        order = torch.randperm(len(x), generator=generator)
        total = 0.0
        for start in range(0, len(x), batch_size):
            idx = order[start : start + batch_size]
            loss = torch.mean((mean_action(x[idx]) - target[idx]) ** 2)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            total += float(loss.detach()) * len(idx)
        losses.append(total / len(x))
    return losses
