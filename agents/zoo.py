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

import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import yaml

from gearshift_env.decisions import check_every
from gearshift_env.infra.files import write_bytes, write_json, write_with
from gearshift_env.reward import check_gamma, check_reward

from .config import REWARD_TRANSFORMS, wrapper_options
from .saving import NORMALIZATION_FILE, load_normalization, save_normalization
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


class EnvOptions(gym.Wrapper):
    """Sets options of the env a hyperparameter file asks for (``reward``, ``decision_every``,
    ``gamma``), checked as the env checks them. A wrapper rather than the file's
    ``env_kwargs``: rl-zoo3 2.x builds its evaluation envs without the file's ``env_kwargs``,
    and a policy that decides every 5 steps would be evaluated deciding every step."""

    CHECKS: ClassVar[dict[str, Any]] = {
        "reward": check_reward,
        "decision_every": check_every,
        "gamma": check_gamma,
    }

    def __init__(self, env: gym.Env, **options: Any) -> None:
        unknown = set(options) - set(self.CHECKS)
        if unknown:
            raise ValueError(f"unknown env options {sorted(unknown)}; known: {sorted(self.CHECKS)}")
        super().__init__(env)
        for name, value in options.items():
            setattr(env.unwrapped, name, self.CHECKS[name](value))


class _ZooConfigLoader(yaml.SafeLoader):
    """Reads rl-zoo3's ``config.yml`` (an OrderedDict dumped with its Python tag) as data,
    constructing nothing but the pairs."""


_ZooConfigLoader.add_constructor(
    "tag:yaml.org,2002:python/object/apply:collections.OrderedDict",
    lambda loader, node: dict(loader.construct_sequence(node, deep=True)[0]),
)


@dataclass(frozen=True)
class ZooRun:
    """An rl-zoo3 log folder (``logs/ALGO/ENV_N``)."""

    algo: str
    model: Path  # ENV.zip
    normalization: Path | None  # ENV/vecnormalize.pkl
    env_options: dict[str, Any]  # the EnvOptions it trained with (its config.yml)


def zoo_run(path: Path) -> ZooRun | None:
    """The rl-zoo3 log folder at ``path`` (``ENV.zip`` and ``ENV/config.yml``), or None if
    ``path`` is not one."""
    if not path.is_dir():
        return None
    for config in path.glob("*/config.yml"):
        env_id = config.parent.name
        model = path / f"{env_id}.zip"
        if model.is_file():
            entry = yaml.load(config.read_text(), Loader=_ZooConfigLoader) or {}
            norm = config.parent / "vecnormalize.pkl"
            options = wrapper_options(entry.get("env_wrapper"))
            return ZooRun(path.parent.name, model, norm if norm.is_file() else None, options)
    return None


def import_run(folder: str | Path, out: str | Path) -> Path:
    """An rl-zoo3 log folder as a run folder of this project (what ``gearshift evaluate`` and
    ``results/agents`` read without a pickle): ``model.zip``, the observation statistics as
    ``vecnormalize.npz`` (the zoo's pickle loaded once, so the folder must be trusted), the
    learning curve, and a ``run_card.json`` of the algorithm, env options, seed, command,
    learner steps and wall time (the latest episode end of its Monitor files)."""
    import csv
    import json

    folder, out = Path(folder), Path(out)
    run = zoo_run(folder)
    if run is None:
        raise ValueError(f"{folder} is not an rl-zoo3 log folder (ENV.zip and ENV/config.yml)")
    out.mkdir(parents=True, exist_ok=True)
    write_bytes(out / "model.zip", run.model.read_bytes())
    if run.normalization is not None:
        stats = load_normalization(run.normalization, trust_pickle=True)
        write_with(out / NORMALIZATION_FILE, lambda f: save_normalization(stats, f))
    curve = folder / "learning_curve.csv"
    if curve.exists():
        write_bytes(out / curve.name, curve.read_bytes())
    env_id = run.model.stem
    args = yaml.load((folder / env_id / "args.yml").read_text(), Loader=_ZooConfigLoader) or {}
    with zipfile.ZipFile(run.model) as z:
        steps = int(json.loads(z.read("data"))["num_timesteps"])
    wall = 0.0
    for monitor in folder.glob("*monitor.csv"):
        with monitor.open() as f:
            next(f)  # the header line of the Monitor's JSON
            wall = max([wall, *(float(r["t"]) for r in csv.DictReader(f))])
    command = folder / env_id / "command.txt"
    card = {
        "config": {
            "algo": run.algo,
            "env_id": env_id,
            "env_kwargs": run.env_options,
            "seed": args.get("seed"),
            "reward_transform": None,
        },
        "source": "rl_zoo3",
        "command": command.read_text().split() if command.exists() else None,
        "status": "imported",
        "timesteps_done": steps,
        "wall_time_s": wall,
    }
    write_json(out / "run_card.json", card)
    return out


def main(argv: list[str] | None = None) -> None:
    """``python -m agents.zoo import LOGFOLDER OUT``: ``import_run``."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m agents.zoo", description=import_run.__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    imp = sub.add_parser("import", help="an rl-zoo3 log folder as a run folder (trusts it)")
    imp.add_argument("folder")
    imp.add_argument("out")
    args = parser.parse_args(argv)
    print(f"wrote {import_run(args.folder, args.out)}")


if __name__ == "__main__":
    main()
