"""``gearshift train``, ``tune`` and ``demonstrations``: learning agents, tuning the heuristic,
recording optimal demonstrations."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from agents.config import DEFAULTS, TrainConfig
from agents.expert_data import demonstration_scenarios, export_minari, record_demonstrations
from agents.jaxrl.train import JaxRun
from agents.jaxrl.train import train as train_jax
from agents.selection import select_checkpoint
from baselines.tune import tune as tune_gains
from gearshift_cli.common import count, gains_file, json_object, stderr, writable
from gearshift_cli.options import Opt, add, values
from gearshift_env.infra import sweep

TRAIN = (
    Opt("algo", choices=sorted(DEFAULTS)),
    Opt("timesteps"),
    Opt("seed"),
    Opt("env_id", flag="--env"),
    Opt(
        "env_kwargs",
        parse=json_object,
        help='JSON keyword arguments of the env, e.g. \'{"reward": "shaped"}\'',
    ),
    Opt("num_envs"),
    Opt("checkpoint_every"),
    Opt("keep_checkpoints"),
    Opt(
        "reward_transform",
        choices=("auto", "symlog", "scaled", None),
        parse=lambda text: None if text == "none" else text,
        metavar="{auto,symlog,scaled,none}",
    ),
    Opt("hyperparameters", parse=json_object, help="JSON overrides of the defaults"),
    Opt("bc_dataset", flag="--bc"),
    Opt("bc_epochs"),
    Opt("residual"),
    Opt(
        "residual_gains",
        parse=gains_file,
        help="gains file of the heuristic base (gearshift tune; default: its own gains)",
    ),
    Opt("residual_pool", help="the pool base's folder (--residual pool; gearshift pool)"),
    Opt("residual_scale"),
    Opt("residual_every"),
    Opt("critic_warmup", help="PPO: timesteps with the actor frozen (the critic learns first)"),
    Opt("progress_bar", flag="--no-progress", help="no progress bar"),
)
TUNE = (
    Opt("generations", help="CMA-ES generations"),
    Opt("n_scenarios", help="training-pool scenarios"),
    Opt("pool_seed", help="seed of the training pool"),
    Opt("seed", help="seed of the search"),
)
DEMONSTRATE = (
    Opt("n", help="training-pool scenarios"),
    Opt("pool_seed", help="seed of the training pool"),
)
RECORD = (
    Opt("solve", flag="--no-solve", help="use only the J* cached so far"),
    Opt("jobs", parse=count(1), help="CPUs of the embedded Ray (default: all; 1: serial)"),
    Opt("address", help="Ray cluster: auto or HOST:PORT"),
)


def register(command: Any) -> None:
    p = command("train", "train PPO or SAC on the batched env (resumable)")
    add(p, TrainConfig, TRAIN)
    p.add_argument(
        "--seeds", type=int, nargs="+", default=None, help="several seeds at once, as Ray tasks"
    )
    p.add_argument("--address", default=None, help="Ray cluster for --seeds: auto or HOST:PORT")
    p.add_argument("--out", default=None, help="run folder (default runs/ALGO-seedS)")
    jax = p.add_argument_group("--backend jax: PPO or SAC on the JAX twin (the [jax] extra)")
    jax.add_argument(
        "--backend", choices=("sb3", "jax"), default="sb3", help="the learners' framework"
    )
    jax.add_argument("--minutes", type=float, default=None, help="training budget (default 110)")
    jax.add_argument("--env-steps", type=float, default=None, help="env-step budget")
    jax.add_argument(
        "--step",
        choices=("auto", "compiled", "twin"),
        default="auto",
        help="the env step the learner drives: the compiled C step inside the jitted program "
        "or the twin's JAX step (auto: compiled on a CPU)",
    )
    p.set_defaults(func=train)
    p = command("select", "make the best checkpoint on the pool's points a residual run's model")
    p.add_argument("run", help="a run folder of gearshift train --residual pool")
    p.add_argument(
        "--points", type=int, default=None, help="validation points of the pool (default 16)"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the points' sample")
    p.set_defaults(func=select)
    p = command("tune", "tune the heuristic's gains by CMA-ES (resumable)")
    p.add_argument("--out", default="out/tune/heuristic-tuned.json", help="gains file")
    add(p, tune_gains, TUNE)
    p.set_defaults(func=tune)
    p = command("demonstrations", "OCP demonstrations as a Minari dataset")
    add(p, demonstration_scenarios, DEMONSTRATE)
    p.add_argument("--out", default="out/expert", help="dataset folder")
    add(p, record_demonstrations, RECORD)
    p.set_defaults(func=demonstrations)


def train(args: argparse.Namespace) -> int:
    """Train PPO or SAC (resumes the run in --out if it has checkpoints)."""
    if args.backend == "jax":
        return _train_jax(args)
    for flag in ("minutes", "env_steps"):
        if getattr(args, flag) is not None:
            raise ValueError(f"--{flag.replace('_', '-')} is --backend jax's (SB3: --timesteps)")
    # lazy: the rl extra (torch, SB3): only this command needs it
    from agents.train import train

    config = TrainConfig(**values(args, TRAIN))
    command = ["gearshift", *sys.argv[1:]]
    if args.seeds is None:
        out = args.out or f"runs/{config.algo}-seed{config.seed}"
        writable(out, folder=True)
        path = train(config, out, command=command)
        return _report_run(Path(out), path)
    return _train_seeds(args, config, command)


# the fixed-schedule ids the JAX twin poses, as gym.make keywords of Gearshift-v0
_JAX_ENVS: dict[str, dict[str, Any]] = {
    "Gearshift-v0": {},
    "GearshiftRandom-v0": {"randomize": True},
    "GearshiftDown-v0": {"family": "downshift"},
    "GearshiftCoasting-v0": {"family": "coasting-upshift"},
}
_SB3_ONLY = (
    "timesteps",
    "num_envs",
    "checkpoint_every",
    "reward_transform",
    "bc_dataset",
    "residual",
    "residual_gains",
    "residual_pool",
    "critic_warmup",
)


def _train_jax(args: argparse.Namespace) -> int:
    """``--backend jax``: PPO or SAC on the JAX twin (``agents.jaxrl``)."""
    try:
        import jax  # noqa: F401
        import optax  # noqa: F401
    except ImportError:
        print(
            'gearshift: error: --backend jax needs the [jax] extra: pip install -e ".[jax]"',
            file=sys.stderr,
        )
        return 2

    given = {k: v for k, v in values(args, TRAIN).items() if k in _SB3_ONLY}
    defaults = {k: v for k, v in dataclasses.asdict(TrainConfig()).items() if k in _SB3_ONLY}
    changed = sorted(k for k, v in given.items() if v != defaults.get(k))
    if changed:
        raise ValueError(f"--backend jax does not take {', '.join(changed)} (SB3's options)")
    if args.env_id not in _JAX_ENVS:
        raise ValueError(f"--backend jax trains on {sorted(_JAX_ENVS)} (the fixed schedule)")
    env_kwargs = {**_JAX_ENVS[args.env_id], **(args.env_kwargs or {})}
    minutes = args.minutes if args.minutes is not None or args.env_steps else 110.0
    run = JaxRun(
        algo=args.algo,
        seed=args.seed,
        env_kwargs=env_kwargs,
        hyperparameters=args.hyperparameters or {},
        env_steps=args.env_steps,
        keep_checkpoints=args.keep_checkpoints,
        step=args.step,
        minutes=minutes,
    )
    if args.seeds is not None:
        raise ValueError("--backend jax runs one seed a process (two side by side on two cores)")
    out = Path(args.out or f"runs/jax-{run.algo}-seed{run.seed}")
    writable(out, folder=True)
    train_jax(run, out, command=["gearshift", *sys.argv[1:]], log=stderr)
    card = json.loads((out / "run_card.json").read_text())
    print(
        f"{card['status']}: {card.get('env_steps_done', 0) / 1e6:.1f} M env steps, "
        f"{card['wall_time_s'] / 60:.1f} min; {out}"
    )
    return 0 if card["status"] == "finished" else 130


def select(args: argparse.Namespace) -> int:
    """Score a residual run's kept checkpoints on the pool's points; the best becomes its model."""

    writable(args.run, folder=True)
    points = {} if args.points is None else {"points": args.points}
    select_checkpoint(args.run, seed=args.seed, progress=stderr, **points)
    return 0


def _report_run(out: Path, path: Any) -> int:
    card = json.loads((out / "run_card.json").read_text())
    print(f"{card['status']}: {card['timesteps_done']} steps, {card['wall_time_s']:.0f} s; {path}")
    return 0 if card["status"] == "finished" else 130


def _train_seeds(args: argparse.Namespace, config: Any, command: list[str]) -> int:
    """One Ray task per seed, one run folder each (``--out``/seedS, default runs/ALGO-seedS)."""
    # lazy: the rl extra (torch, SB3): only this command needs it
    from agents.train import train_task

    if len(set(args.seeds)) != len(args.seeds):
        raise ValueError(f"invalid --seeds {args.seeds}: each seed once")
    items = []
    for seed in args.seeds:
        out = f"{args.out}/seed{seed}" if args.out else f"runs/{config.algo}-seed{seed}"
        cfg = dataclasses.replace(config, seed=seed, progress_bar=False)
        items.append((cfg, out, command))
    tally = sweep.Tally(len(items))
    worst = 0
    for outcome in sweep.run(train_task, items, address=args.address, tally=tally):
        folder = Path(outcome.item[1])
        if outcome.error is not None:
            print(f"seed {outcome.item[0].seed} ({folder}) failed: {outcome.error}", flush=True)
            worst = 1
            continue
        print(f"seed {outcome.item[0].seed} ({folder}): ", end="")
        worst = max(worst, _report_run(folder, outcome.result))
        print(f"  {tally.done}/{tally.total} seeds done, {tally.retried} retried", flush=True)
    return worst


def tune(args: argparse.Namespace) -> int:
    """CMA-ES search of the heuristic's gains on training-pool scenarios (resumable)."""
    writable(args.out)
    tune_gains(args.out, **values(args, TUNE))
    print(f"wrote {args.out}")
    return 0


def demonstrations(args: argparse.Namespace) -> int:
    """Optimal demonstrations over training scenarios, as a Minari dataset."""

    writable(args.out, folder=True)
    scenarios = demonstration_scenarios(**values(args, DEMONSTRATE))
    demos, failed = record_demonstrations(scenarios, progress=stderr, **values(args, RECORD))
    for sc, status in failed:
        print(f"J* not solved ({status}), left out: {sc}")
    dataset = export_minari(demos, args.out)
    print(
        f"{dataset.total_episodes} optimal episodes, {dataset.total_steps} steps "
        f"({len(failed)} scenarios left out); wrote {args.out}"
    )
    return 0
