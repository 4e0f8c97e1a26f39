"""Training throughput with a base policy: env-steps/s of the batched env alone, with the pool's
interpolated TVLQR base in arrays (``agents.interpolated.BatchedPoolPolicy``) and with the
heuristic controller called once per env per step (``agents.residual.BatchedHeuristic``), in
one run on one core, and the share of a step each base takes.

    python benchmarks/base_policy.py [--pool results/pool] [--envs 64] [--steps 2000]
        [--out results/benchmarks/base_policy.json]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

import gearshift_env  # noqa: F401
from agents.interpolated import BatchedPoolPolicy
from agents.pool_data import load_pool
from agents.residual import BatchedHeuristic
from baselines.tune import load_gains
from gearshift_env.infra.files import write_json
from gearshift_env.infra.machine import cpu_model


def _rate(venv: Any, act: Callable[[dict[str, Any]], np.ndarray], steps: int) -> float:
    """Env-steps/s of ``steps`` batched steps under ``act`` (best of three)."""
    best = 0.0
    for _ in range(3):
        _, info = venv.reset(seed=0)
        t0 = time.perf_counter()
        for _ in range(steps):
            _, _, _, _, info = venv.step(act(info))
        best = max(best, steps * venv.num_envs / (time.perf_counter() - t0))
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--pool", default="results/pool")
    ap.add_argument("--gains", default="results/heuristic/heuristic-tuned.json")
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    venv = gym.make_vec(
        "GearshiftRandom-v0", args.envs, vectorization_mode="vector_entry_point"
    ).unwrapped
    zero = np.zeros((args.envs, 3), np.float32)
    bases: dict[str, Callable[[dict[str, Any]], np.ndarray]] = {
        "env alone (zero actions)": lambda info: zero,
        "pool base, in arrays": BatchedPoolPolicy(venv, load_pool(args.pool)),
        "heuristic, per env in Python": BatchedHeuristic(venv, load_gains(args.gains)),
    }
    rates = {name: _rate(venv, act, args.steps) for name, act in bases.items()}
    alone = rates["env alone (zero actions)"]
    result = {
        "cpu": cpu_model(),
        "envs": args.envs,
        "steps": args.steps,
        "env_steps_per_s": rates,
        "ratio_to_env": {k: v / alone for k, v in rates.items()},
    }
    print(f"{cpu_model()}, {args.envs} envs, one thread")
    for name, rate in rates.items():
        print(f"  {name:32s} {rate:12,.0f} env-steps/s  ({rate / alone:.3f} of the env's)")
    if args.out:
        write_json(args.out, result)


if __name__ == "__main__":
    main()
