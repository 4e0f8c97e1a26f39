"""The interpolated base policy's leave-one-out gap over the pool, by how it interpolates:
the states as they are or relative to their scenario, the number of neighbours in the fit,
and the share of TVLQR's gains applied (``agents.interpolated.Interpolator``). Each pool point
is driven by the base built from the other points and scored against the point's own J*.

    python benchmarks/base_variants.py [--pool results/pool]
        [--out results/benchmarks/base_variants.json]
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np

from agents.interpolated import leave_one_out
from agents.pool_data import load_pool
from gearshift_env.infra.files import write_json


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--pool", default="results/pool")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    pool = load_pool(args.pool)
    rows = []
    print(f"{len(pool)} pool points; the gap of each from the others")
    print("relative  k  feedback  success  median gap   mean gap")
    for relative, k, feedback in itertools.product((False, True), (1, 4, 12), (0.0, 0.3, 1.0)):
        loo = leave_one_out(pool, k=k, feedback=feedback, relative=relative)
        gaps = np.array([r["gap"] for r in loo])
        row = {
            "relative": relative,
            "k": k,
            "feedback": feedback,
            "success": float(np.mean([r["success"] for r in loo])),
            "median_gap": float(np.median(gaps)),
            "mean_gap": float(np.mean(gaps)),
        }
        rows.append(row)
        print(
            f"{relative!s:8s} {k:2d}  {feedback:8.1f}  {100 * row['success']:6.1f} %"
            f"  {100 * row['median_gap']:+9.0f} %  {100 * row['mean_gap']:+9.0f} %",
            flush=True,
        )
    if args.out:
        write_json(args.out, {"points": len(pool), "variants": rows})


if __name__ == "__main__":
    main()
