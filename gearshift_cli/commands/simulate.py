"""``gearshift simulate``: one shift with the heuristic controller (or zero or held actions)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import gearshift_env  # noqa: F401  (registers the envs)
from baselines.heuristic import HeuristicPolicy, run_episode
from gearshift_cli.common import count, outcome, scenario_arg, writable
from gearshift_env.infra.files import write_json
from gearshift_env.observation import physical_to_action
from gearshift_env.render import draw_shift


def register(command: Any) -> None:
    p = command("simulate", "simulate one shift, write a plot and a JSON summary")
    p.add_argument(
        "--policy", choices=["heuristic", "hold", "zero"], default="heuristic", help="controller"
    )
    p.add_argument(
        "--timing",
        choices=["fixed", "event"],
        default="fixed",
        help="phase timing: fixed (the jerk problems) or event (min time, its own cost)",
    )
    p.add_argument(
        "--scenario",
        type=scenario_arg,
        default=None,
        help="overrides, e.g. 'm_veh=35000,grade=0.01' or a JSON object",
    )
    p.add_argument("--seed", type=count(0), default=0, help="reset seed")
    p.add_argument("--out", default="out/simulate", help="output folder")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Simulate one shift; write its plot and summary."""
    import gymnasium as gym
    import numpy as np

    writable(args.out, folder=True)
    env = gym.make(
        "Gearshift-v0", timing=args.timing, scenario=args.scenario or None, render_mode="rgb_array"
    )
    inner: Any = env.unwrapped
    if args.policy == "heuristic":
        policy: Any = HeuristicPolicy(env)
    elif args.policy == "zero":

        def policy(info: dict[str, Any]) -> np.ndarray:
            return np.zeros(3, dtype=np.float32)
    else:  # hold the start controls: the open-loop response of the untouched engine

        def policy(info: dict[str, Any]) -> np.ndarray:
            u = [inner.sim.boundary.start.u[i] for i in range(3)]
            return physical_to_action(u, inner.params)

    if args.timing == "event":
        print(
            "gearshift: --timing event runs the minimum-time problem's schedule and scores the "
            "min-time cost (time and path violations, no jerk): its J is not comparable with "
            "the fixed timing's"
        )
    summary = run_episode(env, policy, seed=args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    png = out / "shift.png"
    draw_shift(inner._history, inner.sim, path=str(png))
    summary["policy"] = args.policy
    summary["scenario"] = {
        k: getattr(inner.sim.scenario, k) for k in inner.sim.scenario.__dataclass_fields__
    }
    write_json(out / "summary.json", summary, default=float)
    print(f"{args.policy}: {outcome(summary)}")
    print(
        f"  duration {summary['duration']:.3f} s, jerk {summary['jerk']:.4g}, "
        f"fuel {summary['fuel'] * 1e3:.3f} g, J {summary['J']:.4g}"
    )
    print(f"wrote {png} and {out / 'summary.json'}")
    return 0
