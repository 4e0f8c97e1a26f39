"""What a solve of the default scenario costs, by transcription and Hessian, in one run.

Paths, each solved by the solve ladder (``baselines.ocp.solve_robust``) from the heuristic
guess, on the same machine in the same run:

* ``whole``: the previous path, CasADi's derivatives of the whole NLP compiled as one C file
  (the exact Hessian throughout);
* ``blocks-exact``, ``blocks-convex`` (the default) and ``blocks-gauss-newton``: derivatives
  assembled from per-interval blocks, the descent with that Hessian, then the exact polish.

Reported per path and problem: status, objective, iterations, solve time, time an iteration,
the split of that time into function evaluations (by function) and the rest (IPOPT and its
linear solver, MUMPS), whether the optimum is verified; and the cold build of the block
libraries (an empty cache, in a fresh process). ``--linear-solvers`` adds the default
problem solved with other MUMPS orderings and pivot tolerances and with SPRAL.

    OMP_NUM_THREADS=1 python benchmarks/ocp_solve.py [--paths ...] [--problems ...]
        [--linear-solvers] [--out results/benchmarks/ocp_solve.json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from baselines.ocp import OcpOptions, ShiftOcp, heuristic_guess, solve_robust
from baselines.ocp.nlp import NlpResult
from gearshift_env.infra.files import write_json
from gearshift_env.infra.machine import cpu_model, versions

PATHS = {
    "whole": {"transcription": "whole"},
    "blocks-exact": {"hessian": "exact"},
    "blocks-convex": {"hessian": "convex"},
    "blocks-gauss-newton": {"hessian": "gauss-newton"},
}
PROBLEMS = ("min-time", "min-jerk", "min-jerk-fuel")
LINEAR_SOLVERS = {
    "mumps (defaults)": {},
    "mumps, AMD ordering": {"ipopt.mumps_pivot_order": 0},
    "mumps, METIS ordering": {"ipopt.mumps_pivot_order": 5},
    "mumps, pivot tolerance 0.01": {"ipopt.mumps_pivtol": 0.01},
    "mumps, pivot tolerance 1e-8": {"ipopt.mumps_pivtol": 1e-8},
    "spral": {"ipopt.linear_solver": "spral"},
}


class _Timed(ShiftOcp):
    """A ShiftOcp that adds up the solver's timings over the ladder's solves."""

    totals: dict[str, float]

    def solve(self, *args: Any, **kwargs: Any) -> Any:
        sol = super().solve(*args, **kwargs)
        res: NlpResult = self.last
        for key, value in res.timings.items():
            self.totals[key] = self.totals.get(key, 0.0) + value
        return sol


def solve_once(problem: str, path: str, ipopt: dict[str, Any] | None = None) -> dict[str, Any]:
    """The ladder on one problem along one path, from the heuristic guess."""
    t0 = time.perf_counter()
    options = OcpOptions(problem=problem, ipopt=tuple((ipopt or {}).items()), **PATHS[path])
    ocp = _Timed(options=options)
    ocp.totals = {}
    build = time.perf_counter() - t0
    x0 = heuristic_guess(ocp)
    t0 = time.perf_counter()
    sol = solve_robust(ocp, guess=x0)
    wall = time.perf_counter() - t0
    iterations = int(sol.meta["total_iterations"])
    functions = {
        k: v for k, v in ocp.totals.items() if k.startswith("nlp_") and v > 0 and k != "nlp_"
    }
    evals = sum(functions.values())
    return {
        "problem": problem,
        "path": path,
        "status": sol.stats.status,
        "objective": sol.objective,
        "verified": sol.stats.verified,
        "iterations": iterations,
        "solve_s": wall,
        "ms_per_iteration": 1e3 * wall / max(1, iterations),
        "function_ms_per_iteration": {
            k: round(1e3 * v / max(1, iterations), 2) for k, v in functions.items()
        },
        "rest_ms_per_iteration": 1e3 * (wall - evals) / max(1, iterations),
        "build_s": build,
        "rungs": sol.meta["attempts"],
    }


def cold_build() -> dict[str, Any]:
    """The block libraries built from an empty cache, in a fresh process (wall time)."""
    code = (
        "import time; t=time.perf_counter(); from baselines.ocp import ShiftOcp; ShiftOcp(); "
        "print(time.perf_counter()-t)"
    )
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "GEARSHIFT_CACHE": tmp}
        t0 = time.perf_counter()
        out = subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
        )
        wall = time.perf_counter() - t0
    return {"wall_s": wall, "build_s": float(out.stdout.strip().splitlines()[-1])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--paths", nargs="+", default=list(PATHS), choices=list(PATHS))
    ap.add_argument("--problems", nargs="+", default=list(PROBLEMS), choices=PROBLEMS)
    ap.add_argument("--linear-solvers", action="store_true")
    ap.add_argument("--no-cold", action="store_true", help="skip the cold build")
    ap.add_argument("--out", default="results/benchmarks/ocp_solve.json")
    args = ap.parse_args()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    result: dict[str, Any] = {
        "cpu": cpu_model(),
        "threads": os.environ.get("OMP_NUM_THREADS", "all cores"),
        "versions": versions(),
        "solves": [],
    }
    if not args.no_cold:
        result["cold_build"] = cold_build()
        print(f"cold build of the block libraries: {result['cold_build']}", flush=True)
    for path in args.paths:
        for problem in args.problems:
            row = solve_once(problem, path)
            result["solves"].append(row)
            print(json.dumps({k: v for k, v in row.items() if k != "rungs"}), flush=True)
            write_json(out, result, indent=1)
    if args.linear_solvers:
        result["linear_solvers"] = []
        env_spral = {"OMP_CANCELLATION": "TRUE", "OMP_PROC_BIND": "TRUE"}
        for name, opts in LINEAR_SOLVERS.items():
            if "spral" in name:
                os.environ.update(env_spral)  # SPRAL refuses to start without them
            row = solve_once("min-jerk-fuel", "blocks-convex", opts)
            row["linear_solver"] = name
            result["linear_solvers"].append(row)
            print(json.dumps({k: v for k, v in row.items() if k != "rungs"}), flush=True)
            write_json(out, result, indent=1)
    write_json(out, result, indent=1)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
