"""Benchmark of the OCPs: build and solve time and iterations per problem, against the naive
formulation of the same NLP (CasADi's virtual machine instead of compiled C) in the same run; a
mesh check (twice the shooting intervals, started from the coarse optimum, and the coarse grid
again from the fine optimum, which compares the grids at one local optimum; with
``--mesh-substeps`` also the same grid on half the RK4 step, warm-started from it); the spread
of the solve over starts a round-off away (the heuristic guess times 1 + 1e-9 N(0, 1),
``--spread K`` seeds); and the wall time of a whole ``gearshift reproduce``.

    python benchmarks/ocp_solve.py [--problems min-jerk ...] [--skip-naive] [--skip-mesh]
        [--naive-problems P ...] [--mesh-substeps] [--spread K] [--skip-reproduce]
        [--out results/benchmarks/ocp_solve.json]

Solves go through the retry ladder (``solve_robust``); times and iterations are the ladder's
totals. The compiled library is built (or loaded from the cache) before the timing starts; its
build time is reported separately.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from typing import Any

import casadi as ca
import numpy as np

from baselines.ocp import Grid, OcpOptions, ShiftOcp, Solution, heuristic_guess, solve_robust
from gearshift_env.files import write_json

PROBLEMS = ("min-time", "min-jerk", "min-jerk-fuel")


def _run(
    problem: str,
    compiled: bool,
    grid: Grid | None = None,
    start: Solution | None = None,
    noise_seed: int | None = None,
    warm: Solution | None = None,
) -> tuple[Solution, float]:
    """Solve from ``start`` interpolated onto the grid, from ``warm`` (primal-dual, a solution
    of an NLP of the same shape), or else from the heuristic guess (times 1 + 1e-9 N(0, 1) with
    a noise seed)."""
    t0 = time.perf_counter()
    options = OcpOptions(problem=problem, compiled=compiled, grid=grid or Grid())
    ocp = ShiftOcp(options=options)
    build = time.perf_counter() - t0
    guess = None
    if start is not None:
        guess = ocp.guess_from_solution(start)
    elif noise_seed is not None:
        x0 = heuristic_guess(ocp)
        guess = x0 * (1 + 1e-9 * np.random.default_rng(noise_seed).standard_normal(x0.shape))
    return solve_robust(ocp, guess=guess, warm=warm), build


def _rel_change(new: Solution, ref: Solution) -> float | None:
    """Relative change of the objective, or None unless both solves succeeded."""
    if not (new.stats.success and ref.stats.success):
        return None
    return new.objective / ref.objective - 1.0


def _row(sol: Solution, build: float) -> dict[str, Any]:
    return {
        "status": sol.stats.status,
        "success": sol.stats.success,
        "iterations": sol.meta.get("total_iterations", sol.stats.iterations),
        "solve_time": sol.meta.get("total_solve_time", sol.stats.solve_time),
        "build_time": build,
        "objective": sol.objective,
        "max_violation": sol.stats.max_violation,
        "stationarity": sol.stats.stationarity,
        "durations": sol.durations,
        "rungs": [a["rung"] for a in sol.meta.get("attempts", [])],
    }


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:+.3f} %"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--skip-naive", action="store_true")
    ap.add_argument(
        "--naive-problems", nargs="+", choices=PROBLEMS, default=None, help="naive only for these"
    )
    ap.add_argument("--skip-mesh", action="store_true")
    ap.add_argument("--mesh-substeps", action="store_true", help="also halve the RK4 steps")
    ap.add_argument("--problems", nargs="+", choices=PROBLEMS, default=list(PROBLEMS))
    ap.add_argument("--spread", type=int, default=0, help="solves from perturbed guesses")
    ap.add_argument("--skip-reproduce", action="store_true")
    ap.add_argument("--out", default="results/benchmarks/ocp_solve.json")
    args = ap.parse_args()
    result: dict[str, Any] = {
        "machine": {
            "python": platform.python_version(),
            "casadi": ca.__version__,
            "processor": platform.processor() or platform.machine(),
        },
        "problems": {},
    }
    for problem in args.problems:
        entry: dict[str, Any] = {}
        sol, build = _run(problem, compiled=True)
        entry["compiled"] = _row(sol, build)
        print(problem, "compiled:", json.dumps(entry["compiled"], default=float), flush=True)
        if args.spread:
            entry["spread"] = [
                _row(*_run(problem, compiled=True, noise_seed=k)) for k in range(args.spread)
            ]
        if not args.skip_naive and (args.naive_problems is None or problem in args.naive_problems):
            naive, build = _run(problem, compiled=False)
            entry["naive"] = _row(naive, build)
            entry["speedup"] = entry["naive"]["solve_time"] / entry["compiled"]["solve_time"]
            entry["speedup_per_iteration"] = (
                entry["naive"]["solve_time"] / entry["naive"]["iterations"]
            ) / (entry["compiled"]["solve_time"] / entry["compiled"]["iterations"])
        if not args.skip_mesh:
            # from the coarse optimum: the fine grid nests it (same substeps, FOH nodes kept)
            fine, build = _run(problem, compiled=True, grid=Grid().refined(2), start=sol)
            entry["mesh_x2"] = _row(fine, build)
            entry["mesh_rel_change"] = _rel_change(fine, sol)
            if fine.stats.success:
                # and back onto the coarse grid from the fine optimum: where the fine solve
                # found another local optimum, this compares the two grids at the same one
                back, build = _run(problem, compiled=True, start=fine)
                entry["mesh_back"] = _row(back, build)
                entry["mesh_rel_change_same_optimum"] = _rel_change(fine, back)
        if args.mesh_substeps:
            # the same control grid integrated with half the RK4 step (VM: no new library)
            half = Grid().finer_substeps(2)
            fine, build = _run(problem, compiled=False, grid=half, warm=sol)
            entry["substeps_x2"] = _row(fine, build)
            entry["substeps_rel_change"] = _rel_change(fine, sol)
        result["problems"][problem] = entry
        print(problem, json.dumps(entry, indent=1, default=float), flush=True)
        _write(args.out, result)  # after every problem: an interrupted run keeps what it measured
    if not args.skip_reproduce:
        from baselines.reproduce import reproduce

        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            summary = reproduce(tmp)
            result["reproduce"] = {
                "wall_time": time.perf_counter() - t0,
                "all_succeeded": all(s["success"] for s in summary["solves"].values()),
                "solves": len(summary["solves"]),
            }
    print(
        "| problem | status | iterations | solve [s] | naive solve [s] | speed-up | mesh x2 "
        "| mesh x2, same optimum |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for problem, e in result["problems"].items():
        c = e["compiled"]
        naive = e.get("naive", {})
        print(
            f"| {problem} | {c['status']} | {c['iterations']} | {c['solve_time']:.1f} | "
            f"{naive.get('solve_time', float('nan')):.1f} | {e.get('speedup', float('nan')):.1f}x"
            f" | {_pct(e.get('mesh_rel_change'))} | {_pct(e.get('mesh_rel_change_same_optimum'))} |"
        )
    for problem, e in result["problems"].items():
        if e.get("spread"):
            its = [r["iterations"] for r in e["spread"]]
            times = [r["solve_time"] for r in e["spread"]]
            objs = [r["objective"] for r in e["spread"]]
            ok = sum(r["success"] for r in e["spread"])
            print(
                f"{problem}, {len(its)} starts 1e-9 apart: {ok} solved, iterations "
                f"{min(its)}-{max(its)} (median {np.median(its):.0f}), solve "
                f"{min(times):.1f}-{max(times):.1f} s (median {np.median(times):.1f} s), "
                f"objective {min(objs):.5g}-{max(objs):.5g}"
            )
    if "reproduce" in result:
        print(f"gearshift reproduce: {result['reproduce']['wall_time']:.0f} s")
    _write(args.out, result)


def _write(out: str, result: dict[str, Any]) -> None:
    """Write the JSON atomically."""
    write_json(out, result, default=float)


if __name__ == "__main__":
    main()
