"""Benchmark of the stage-wise NLP against the phase-wise one, in the same run.

One problem (default: min-time on the default scenario) from the heuristic guess, solved by
IPOPT + MUMPS on the phase-wise NLP (today's path), by IPOPT + MUMPS on the stage-wise NLP
(``baselines.stages``, the cross-check) and by fatrop on the stage-wise NLP. Reported per solver:
status, iterations, objective, wall time per iteration, and how an iteration splits into
derivative evaluations (Hessian of the Lagrangian, constraint Jacobian) and the rest (the
solver's own linear algebra). The libraries are built (or loaded) before the timing starts.

    python benchmarks/ocp_stages.py [--problem min-time] [--out results/benchmarks/ocp_stages.json]
"""

from __future__ import annotations

import argparse
import time
from typing import Any

from baselines.ocp import OcpOptions, ShiftOcp, heuristic_guess
from gearshift_env.infra.files import write_json
from gearshift_env.infra.machine import cpu_model

SOLVERS = ("ipopt", "ipopt-stages", "fatrop")


def run(problem: str, solver: str) -> dict[str, Any]:
    """One solve from the heuristic guess, with the solver's own timing split."""
    t0 = time.perf_counter()
    ocp = ShiftOcp(options=OcpOptions(problem=problem, solver=solver))
    build = time.perf_counter() - t0
    x0 = heuristic_guess(ocp)
    nlp = ocp.nlp
    lbx, ubx = nlp.bounds(ocp.t_lo, ocp.t_hi)
    solver_fn = nlp.solver()
    t0 = time.perf_counter()
    res = solver_fn(x0=x0, p=ocp.p, lbx=lbx, ubx=ubx, lbg=nlp.lbg, ubg=nlp.ubg)
    wall = time.perf_counter() - t0
    st = solver_fn.stats()
    iters = max(int(st.get("iter_count", 0)), 1)
    hess, jac = float(st.get("t_wall_nlp_hess_l", 0.0)), float(st.get("t_wall_nlp_jac_g", 0.0))
    return {
        "solver": solver,
        "status": str(st.get("return_status")),
        "success": bool(st.get("success")),
        "iterations": iters,
        "objective": float(res["f"]),
        "build_s": build,
        "wall_s": wall,
        "ms_per_iteration": 1e3 * wall / iters,
        "hess_ms_per_iteration": 1e3 * hess / iters,
        "jac_ms_per_iteration": 1e3 * jac / iters,
        "rest_ms_per_iteration": 1e3 * (wall - hess - jac) / iters,
        "variables": int(nlp.n_x),
        "constraints": len(nlp.lbg),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--problem", default="min-time")
    parser.add_argument("--solvers", nargs="*", default=list(SOLVERS), choices=SOLVERS)
    parser.add_argument("--out", default=None, help="JSON file")
    args = parser.parse_args(argv)
    rows = []
    for solver in args.solvers:
        row = run(args.problem, solver)
        rows.append(row)
        print(
            f"{solver:13s} {row['status']:>28s} {row['iterations']:4d} it  J {row['objective']:.6g}"
            f"  {row['ms_per_iteration']:7.1f} ms/it (Hessian {row['hess_ms_per_iteration']:.1f},"
            f" Jacobian {row['jac_ms_per_iteration']:.1f}, rest {row['rest_ms_per_iteration']:.1f})"
            f"  build {row['build_s']:.0f} s",
            flush=True,
        )
    result = {"cpu": cpu_model(), "problem": args.problem, "rows": rows}
    if args.out:
        write_json(args.out, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
