"""Benchmark B1/B2: the cost of one Gearshift-v0 step against Pendulum-v1 in the same process.

Both envs are stepped with pre-recorded actions (never ``action_space.sample()`` inside the
timed loop): Pendulum with uniform random torques, Gearshift-v0 with the heuristic controller's
action sequence of full shifts, so that every phase (and the finer substeps of the backlash
traverse) is timed in its real share. Best of ``--repeat`` runs; prints a table and a JSON line.

    python benchmarks/env_step.py [--steps 20000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import gymnasium as gym
import numpy as np

import gearshift_env
from baselines.heuristic import HeuristicPolicy, record_actions


def _time_steps(env: gym.Env, actions: np.ndarray, repeat: int, reset_every: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        env.reset(seed=0)
        t0 = time.perf_counter()
        for k, a in enumerate(actions):
            _, _, term, trunc, _ = env.step(a)
            if term or trunc or (k + 1) % reset_every == 0:
                env.reset(seed=0)
        best = min(best, (time.perf_counter() - t0) / len(actions))
    return best


def heuristic_actions() -> np.ndarray:
    """One full default shift driven by the heuristic controller."""
    env = gym.make("Gearshift-v0")
    actions, _ = record_actions(env, HeuristicPolicy(env), seed=0)
    return np.array(actions, dtype=np.float32)


def main() -> None:
    """Run the benchmark and print the results."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=20_000, help="Pendulum steps per run")
    parser.add_argument("--shifts", type=int, default=10, help="Gearshift shifts per run")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    pend_actions = rng.uniform(-2, 2, (args.steps, 1)).astype(np.float32)
    shift = heuristic_actions()
    gear_actions = np.tile(shift, (args.shifts, 1))
    rows = {}
    for label, make in (
        ("unwrapped", lambda i, **k: gym.make(i, **k).unwrapped),
        ("gym.make", lambda i, **k: gym.make(i, **k)),
    ):
        pend = _time_steps(make("Pendulum-v1"), pend_actions, args.repeat, 200)
        gear = _time_steps(make("Gearshift-v0"), gear_actions, args.repeat, len(shift))
        rows[label] = {"pendulum_us": pend * 1e6, "gearshift_us": gear * 1e6, "ratio": gear / pend}
    print(f"{'':10s} {'Pendulum-v1 [us]':>17s} {'Gearshift-v0 [us]':>18s} {'ratio':>7s}")
    for label, r in rows.items():
        print(f"{label:10s} {r['pendulum_us']:17.1f} {r['gearshift_us']:18.1f} {r['ratio']:7.1f}")
    print(
        json.dumps(
            {
                "benchmark": "env_step",
                "rows": rows,
                "steps_per_shift": len(shift),
                "python": platform.python_version(),
                "numpy": np.__version__,
                "gymnasium": gym.__version__,
                "gearshift": gearshift_env.__version__,
                "machine": platform.machine(),
                "processor": platform.processor(),
            }
        )
    )


if __name__ == "__main__":
    main()
