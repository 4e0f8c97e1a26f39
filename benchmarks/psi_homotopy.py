"""Does a homotopy on the backlash steepness psi1 help the J* problem?

Solves the default jerk + fuel problem (a) directly at the model's psi1 = 1000 by the solve
ladder from the heuristic guess, and (b) as a continuation: the ladder at psi1 = 100, its
optimum warm-started (the exact Hessian) at 300, that one at 1000. Each psi1 is a model of its
own (psi1 is a compiled constant), so each builds its own NLP libraries (cached). Reported:
objective, status, iterations and solve time of every stage and in total.

    OMP_NUM_THREADS=1 python benchmarks/psi_homotopy.py [--out results/benchmarks/psi_homotopy.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from typing import Any

from baselines.ocp import OcpOptions, ShiftOcp, solve_robust
from baselines.ocp.ladder import EXACT, WARM_START
from gearshift_env.infra.files import write_json
from gearshift_env.infra.machine import cpu_model
from gearshift_env.model.params import Params

STEPS = (100.0, 300.0, 1000.0)


def _ocp(psi1: float) -> ShiftOcp:
    p = Params()
    params = dataclasses.replace(p, backlash=dataclasses.replace(p.backlash, psi1=psi1))
    return ShiftOcp(params=params, options=OcpOptions(problem="min-jerk-fuel"))


def _row(name: str, sol: Any, seconds: float) -> dict[str, Any]:
    return {
        "stage": name,
        "status": sol.stats.status,
        "objective": sol.objective,
        "iterations": int(sol.meta.get("total_iterations", sol.stats.iterations)),
        "solve_s": seconds,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="results/benchmarks/psi_homotopy.json")
    args = ap.parse_args()
    for psi in STEPS:  # build (and compile) every model before the timing
        _ocp(psi)
    rows = []
    t0 = time.perf_counter()
    direct = solve_robust(_ocp(STEPS[-1]))
    rows.append(_row(f"direct, psi1 = {STEPS[-1]:g}", direct, time.perf_counter() - t0))
    prev = None
    for psi in STEPS:
        ocp = _ocp(psi)
        t0 = time.perf_counter()
        if prev is None:
            sol = solve_robust(ocp)
        else:
            sol = ocp.solve(warm=prev, extra={**EXACT, **WARM_START})
        rows.append(_row(f"homotopy, psi1 = {psi:g}", sol, time.perf_counter() - t0))
        prev = sol
    total = {
        "iterations": sum(r["iterations"] for r in rows[1:]),
        "solve_s": sum(r["solve_s"] for r in rows[1:]),
    }
    result = {"cpu": cpu_model(), "rows": rows, "homotopy_total": total}
    write_json(args.out, result, indent=1)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
