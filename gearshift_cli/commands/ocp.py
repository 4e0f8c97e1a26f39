"""``gearshift solve``, ``reproduce`` and ``refresh``: the paper's optimal-control problems."""

from __future__ import annotations

import argparse
import time
from typing import Any

from baselines import reproduce as paper
from baselines import solves
from baselines.jstar import is_jstar_problem, offer_jstar
from baselines.ocp import ShiftOcp, save_solution
from baselines.ocp.closure import closure_node, solve_searched
from baselines.ocp.config import HESSIANS, PROBLEMS, TRANSCRIPTIONS, OcpOptions
from gearshift_cli.common import SHIPPED_JSTAR, scenario_arg, writable
from gearshift_cli.options import Opt, add, values
from gearshift_env.model.scenario import FAMILIES, scenario_from

SOLVE = (
    # the CLI's default is J*'s problem; OcpOptions' is the paper's first jerk problem
    Opt("problem", choices=PROBLEMS, default="min-jerk-fuel", help="the paper's problem"),
    Opt("delta"),
    Opt("compiled", flag="--no-compile", help="evaluate the NLP in CasADi's VM (no C compiler)"),
    Opt("hessian", choices=HESSIANS),
    Opt("transcription", choices=TRANSCRIPTIONS),
)


def register(command: Any) -> None:
    p = command("solve", "solve one of the paper's optimal control problems")
    add(p, OcpOptions, SOLVE)
    p.add_argument("--scenario", type=scenario_arg, default=None, help="as for simulate")
    p.add_argument("--out", default=None, help="write the solution (.npz)")
    p.add_argument(
        "--jstar-cache",
        default=None,
        help="J*'s folder: an optimum of J*'s problem below the J* served there becomes the "
        "scenario's J* (default the shipped results/jstar, else ~/.cache/gearshift/solutions)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no per-iteration progress")
    p.set_defaults(func=solve)
    p = command("reproduce", "the paper's Figs. 4, 6-10 and Table 3 (PNG + CSV; resumable)")
    p.add_argument(
        "--out",
        default=None,
        help="output folder (resumable; default out/reproduce, with --family out/reproduce/FAMILY)",
    )
    p.add_argument(
        "--family",
        choices=[f for f in FAMILIES if f != "upshift"],
        default=None,
        help="instead of the paper's figures: this family's min-time, min-jerk and "
        "min-jerk-fuel shifts, one figure (about 6 min)",
    )
    p.add_argument(
        "--starts",
        type=int,
        default=None,
        help="starts of Table 3's jerk-only multistart, besides the shipped optimum and J* "
        "(default baselines.table3.JERK_STARTS, 16)",
    )
    p.add_argument("--jobs", type=int, default=None, help="CPUs for the multistart (default all)")
    p.add_argument(
        "--jstar-cache",
        default=None,
        help="J*'s folder: Table 3's jerk + fuel side, and where a lower optimum of J*'s "
        "problem found on the way goes (default the shipped results/jstar)",
    )
    p.add_argument(
        "--cache",
        default=None,
        help="solution folder of every solve (default: reproduce in the solution cache)",
    )
    p.set_defaults(func=reproduce)
    p = command("refresh", "bring a solution folder's stale optima onto the current code")
    p.add_argument("folder", help="a solution folder, e.g. results/jstar")
    p.set_defaults(func=refresh)


def solve(args: argparse.Namespace) -> int:
    """Solve one of the paper's OCPs for a scenario and print a summary."""

    options = OcpOptions(**values(args, SOLVE))
    if args.out:
        writable(args.out)
    t0 = time.perf_counter()

    def progress(iteration: int, objective: float, violation: float) -> None:
        print(
            f"  iteration {iteration:4d}  objective {objective:12.6g}  violation {violation:8.1e}"
            f"  {time.perf_counter() - t0:6.1f} s",
            flush=True,
        )

    scenario = scenario_from(args.scenario or None)
    ocp = ShiftOcp(scenario=scenario, options=options, progress=None if args.quiet else progress)
    t0 = time.perf_counter()
    sol = solve_searched(ocp)
    st = sol.stats
    print(
        f"{options.problem}: status={st.status}, "
        f"iterations={sol.meta.get('total_iterations', st.iterations)}, "
        f"solve time={sol.meta.get('total_solve_time', st.solve_time):.1f} s "
        f"(build {st.build_time:.1f} s), max violation={st.max_violation:.2e}, "
        f"stationarity={st.stationarity:.1e} (objective scale {options.scale:g})"
    )
    for a in sol.meta.get("attempts", []):
        print(f"  {a['rung']}: {a['status']}, {a['iterations']} it, {a['solve_time']:.1f} s")
    node = closure_node(sol)
    print(
        "local minimum verified (no Hessian regularisation in the last iterations)"
        if st.verified
        else "not verified as a local minimum (the exact Hessian needed regularisation at the end)"
    )
    if node is not None and options.problem != "min-time":
        print(f"the lash closes at node {node} of the traverse")
    print(
        f"duration={sum(sol.durations):.3f} s {[round(d, 3) for d in sol.durations]}, "
        f"jerk={sol.jerk:.5g}, fuel={sol.fuel * 1e3:.4f} g, objective={sol.objective:.6g}"
    )
    if args.out:
        save_solution(sol, args.out)
        print(f"wrote {args.out}")
    if is_jstar_problem(options) and st.success:
        jstar = args.jstar_cache or (SHIPPED_JSTAR if SHIPPED_JSTAR.is_dir() else None)
        print(offer_jstar(sol, jstar, "gearshift solve"))
    return 0 if st.success else 1


def reproduce(args: argparse.Namespace) -> int:
    """Solve the paper's problems and write its figures and Table 3."""

    if args.out:
        writable(args.out, folder=True)
    for name in ("starts", "jobs"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            raise ValueError(f"invalid --{name} {getattr(args, name)}: must be >= 1")
    jstar = args.jstar_cache or (SHIPPED_JSTAR if SHIPPED_JSTAR.is_dir() else None)
    if args.family is not None:
        summary = paper.reproduce_family(args.family, args.out, jstar_folder=jstar)
    else:
        starts = {} if args.starts is None else {"starts": args.starts}
        out = args.out or "out/reproduce"
        summary = paper.reproduce(out, print, jstar, jobs=args.jobs, cache=args.cache, **starts)
    return 0 if all(s["success"] for s in summary["solves"].values()) else 1


def refresh(args: argparse.Namespace) -> int:
    """Bring the stale optima of a solution folder onto the current code (re-key or re-solve)."""

    rows = solves.refresh(args.folder)
    for r in rows:
        how = "re-keyed, unchanged" if r["rekeyed"] else f"re-solved, {r['iterations']} it"
        print(
            f"{r['stale']} -> {r['current']}: {r['status']}, {how}, "
            f"objective {r['objective_before']:.6g} -> {r['objective']:.6g}"
        )
    print(f"{len(rows)} stale solution(s) brought onto the current code in {args.folder}")
    return 0 if all(r["status"] == "Solve_Succeeded" for r in rows) else 1
