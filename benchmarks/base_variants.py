"""The interpolated base policy's leave-one-out gap over the pool, by how it interpolates:
the states as they are or relative to their scenario, the number of neighbours in the fit,
the share of TVLQR's gains applied, the distance's weights on the coordinates (m_veh,
grade, backlash_deg, w_e0) and whether the end moves to the scenario's own target
(``agents.interpolated.Interpolator``). Each pool point
is driven by the base built from the other points and scored against the point's own J*.

    python benchmarks/base_variants.py [--pool results/pool] [--jobs 2]
        [--out results/benchmarks/base_variants.json]
"""

from __future__ import annotations

import argparse
import itertools
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from agents.interpolated import leave_one_out
from agents.pool_data import load_pool
from gearshift_env.infra.files import write_json
from gearshift_env.infra.machine import cpu_model

EQUAL = (1.0, 1.0, 1.0, 1.0)
WEIGHED = ((1.0, 1.5, 0.5, 2.0), (1.0, 1.5, 1.0, 1.5), (1.0, 2.0, 1.0, 1.0))
VARIANTS = [  # relative, k, feedback, metric, target
    *((*v, EQUAL, True) for v in itertools.product((False, True), (1, 4, 12), (0.0, 1.0))),
    *((True, 1, 1.0, m, True) for m in WEIGHED),
    (True, 1, 1.0, EQUAL, False),
]


def variant(
    pool_folder: str,
    relative: bool,
    k: int,
    feedback: float,
    metric: tuple[float, ...],
    target: bool,
) -> dict[str, Any]:
    """One variant's leave-one-out success and gaps."""
    pool = load_pool(pool_folder)
    options = {"k": k, "feedback": feedback, "relative": relative, "metric": metric}
    loo = leave_one_out(pool, **options, target=target)
    gaps = np.array([r["gap"] for r in loo])
    return {
        "relative": relative,
        "k": k,
        "feedback": feedback,
        "metric": list(metric),
        "target": target,
        "success": float(np.mean([r["success"] for r in loo])),
        "median_gap": float(np.median(gaps)),
        "mean_gap": float(np.mean(gaps)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--pool", default="results/pool")
    ap.add_argument("--jobs", type=int, default=1, help="variants run side by side")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    points = len(load_pool(args.pool))
    print(f"{points} pool points; the gap of each from the others")
    print("relative  k  feedback  metric              target  success  median gap   mean gap")
    with ProcessPoolExecutor(args.jobs) as ex:
        jobs = [ex.submit(variant, args.pool, *v) for v in VARIANTS]
        rows = []
        for job in jobs:
            row = job.result()
            rows.append(row)
            print(
                f"{row['relative']!s:8s} {row['k']:2d}  {row['feedback']:8.1f}  "
                f"{','.join(f'{m:g}' for m in row['metric']):18s}  {row['target']!s:6s}  "
                f"{100 * row['success']:6.1f} %  {100 * row['median_gap']:+9.0f} %  "
                f"{100 * row['mean_gap']:+9.0f} %",
                flush=True,
            )
    if args.out:
        write_json(args.out, {"cpu": cpu_model(), "points": points, "variants": rows})


if __name__ == "__main__":
    main()
