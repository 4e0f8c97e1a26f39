"""``gearshift dagger``: DAgger on the TVLQR expert around a scenario's J* (``agents.dagger``)."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

from agents.config import DaggerConfig
from baselines.jstar import jstar
from baselines.tvlqr import TvlqrPolicy
from gearshift_cli.common import SHIPPED_JSTAR, scenario_arg, writable
from gearshift_cli.options import Opt, add, values
from gearshift_env.infra.files import write_json
from gearshift_env.model.scenario import scenario_from

OPTS = tuple(
    Opt(name) for name in ("rounds", "episodes", "beta", "noise", "epochs", "learning_rate", "seed")
)


def register(command: Any) -> None:

    p = command("dagger", "imitate the TVLQR expert around J* on the learner's own states (DAgger)")
    add(p, DaggerConfig, OPTS)
    p.add_argument("--scenario", type=scenario_arg, default=None, help="as for simulate")
    p.add_argument(
        "--jstar-cache",
        default=None,
        help="J* folder (default: the shipped results/jstar, else ~/.cache/gearshift/solutions)",
    )
    p.add_argument("--out", default="out/dagger", help="folder of the learner and its rounds")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """DAgger rounds on one scenario; the learner and the rounds written into ``--out``."""
    import gymnasium as gym

    # lazy: the rl extra (torch, SB3): only this command needs it
    from agents.dagger import RUN_FILE, dagger, save_learner

    config = DaggerConfig(**values(args, OPTS))
    writable(args.out, folder=True)
    scenario = scenario_from(args.scenario or None)
    folder = args.jstar_cache or (SHIPPED_JSTAR if SHIPPED_JSTAR.is_dir() else None)
    sol = jstar(scenario, folder, solve=False)
    if sol is None or not sol.stats.success:
        raise ValueError(f"no J* of this scenario in {folder}: gearshift jstar solves it")
    env = gym.make("Gearshift-v0", scenario=dataclasses.asdict(scenario))
    learner, history = dagger(env, TvlqrPolicy(env, sol), config)
    for h in history:
        print(
            f"round {h['round']}: {h['samples']} samples, loss {h['loss_new_before']:.3g} -> "
            f"{h['loss_new_after']:.3g}, learner J {h['learner_J']:.6g} "
            f"({'completed' if h['learner_success'] else 'failed'}; J* {sol.objective:.6g})"
        )
    out = Path(args.out)
    save_learner(learner, config, out)
    write_json(
        out / RUN_FILE,
        {
            "config": dataclasses.asdict(config),
            "scenario": dataclasses.asdict(scenario),
            "jstar": sol.objective,
            "rounds": history,
        },
    )
    print(f"wrote {out} (gearshift evaluate {out} scores the learner)")
    return 0
