"""How the interpolated base's gap falls with the pool's size: the measure of how many optima
a base within a given gap would need.

A fixed seeded sample of the pool's training draws is the test set. For each size n, the base
is built from the corners, the face centres, the default and n of the other training draws (a
seeded subset, several draws of it), drives every test point, and is scored against the point's
own J* (``agents.interpolated.Interpolator``, the shipped options). The power laws of the
median and the mean gap in the base's points, fitted over the sizes, say how large a pool a
gap of +20 % would take.

    python benchmarks/base_density.py [--pool results/pool] [--test 30] [--draws 2]
        [--out results/benchmarks/base_density.json]
"""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any

import gymnasium as gym
import numpy as np

import gearshift_env  # noqa: F401  (registers the ids)
from agents.interpolated import Interpolator, run_base
from agents.pool_data import Pool, load_pool
from gearshift_env.infra.files import write_json
from gearshift_env.infra.machine import cpu_model

TARGET_GAP = 0.20


def scores(pool: Pool, test: list[int], base_points: list[int]) -> dict[str, float]:
    """The base from ``base_points`` driving each ``test`` point: success, median, mean gap."""
    base = Interpolator(pool.without(base_points))
    gaps, done = [], []
    for i in test:
        env = gym.make("Gearshift-v0", scenario=dataclasses.asdict(pool.scenarios[i]))
        shift = run_base(env, base)
        gaps.append(shift["J"] / pool.objective[i] - 1.0)
        done.append(bool(shift["success"]))
    return {
        "success": float(np.mean(done)),
        "median_gap": float(np.median(gaps)),
        "mean_gap": float(np.mean(gaps)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--pool", default="results/pool")
    ap.add_argument("--test", type=int, default=30, help="test points (training draws)")
    ap.add_argument("--draws", type=int, default=2, help="subsets per size")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    pool = load_pool(args.pool)
    rng = np.random.default_rng(0)
    draws = [i for i, n in enumerate(pool.names) if n.startswith("train-")]
    fixed = [i for i, n in enumerate(pool.names) if not n.startswith("train-")]
    test = sorted(rng.choice(draws, args.test, replace=False).tolist())
    rest = [i for i in draws if i not in test]
    sizes = sorted({len(rest) // 4, len(rest) // 2, 3 * len(rest) // 4, len(rest)})
    print(f"{len(test)} test points; {len(fixed)} fixed points (corners, faces, default)")
    print("  n  total  draw  success  median gap  mean gap")
    rows: list[dict[str, Any]] = []
    for n in sizes:
        for d in range(args.draws if n < len(rest) else 1):
            subset = np.random.default_rng(100 + d).choice(rest, n, replace=False).tolist()
            row: dict[str, Any] = {"n": n, "total": n + len(fixed), "draw": d}
            row |= scores(pool, test, fixed + subset)
            rows.append(row)
            print(
                f"{n:3d}  {row['total']:5d}  {d:4d}  {100 * row['success']:6.1f} %  "
                f"{100 * row['median_gap']:+9.0f} %  {100 * row['mean_gap']:+8.0f} %",
                flush=True,
            )
    total = np.array([r["total"] for r in rows], float)
    fits = {}
    for key in ("median_gap", "mean_gap"):
        slope, offset = np.polyfit(np.log(total), np.log([r[key] for r in rows]), 1)
        needed = float(np.exp((np.log(TARGET_GAP) - offset) / slope)) if slope < 0 else np.inf
        fits[key] = {"exponent": float(slope), "points_for_target": needed}
        print(
            f"{key.replace('_', ' ')} ~ points^{slope:.2f}: +{100 * TARGET_GAP:.0f} % at about "
            f"{needed:.0f} points (the pool: {len(pool)})"
        )
    if args.out:
        write_json(
            args.out,
            {
                "cpu": cpu_model(),
                "test": [pool.names[i] for i in test],
                "fixed": len(fixed),
                "rows": rows,
                "fits": fits,
                "target_gap": TARGET_GAP,
            },
        )


if __name__ == "__main__":
    main()
