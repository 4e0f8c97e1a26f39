"""``gearshift reproduce``: the paper's Figs. 4, 6-10 and Table 3, each as a PNG and a CSV.

All solves share the default grid's compiled NLP and are cached as solution files in a
solution folder (``solves.cached_solve``; default ``reproduce`` in the solution cache, the
multistart's starts in its ``starts``), so an interrupted run resumes where it stopped.
Sweeps are warm-started from their neighbouring point. Table 3's optima are written into
``<out>/optima`` (``baselines.table3``).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from gearshift_env.analysis import pyplot, save_figure
from gearshift_env.infra.files import write_json
from gearshift_env.model.scenario import Scenario, family_default
from gearshift_env.model.schedule import Schedule

from . import table3
from .expert import replay_cost
from .figures import (
    FUEL_WEIGHTS,
    TABLE3_COLUMNS,
    TABLE3_DELTA,
    TRADE_OFF,
    Results,
    fig4_kappa,
    fig6_trade_off,
    fig7_fuel_penalty,
    fig8_energy,
    fig9_transients,
    fig10_torques,
    mark_phases,
    trajectory_csv,
    write_table3,
    write_table3_phases,
)
from .jstar import is_jstar_problem, jstar, offer_jstar
from .ocp import OcpOptions, ShiftOcp, Solution
from .ocp.solution import solution_series
from .solves import cached_solve, default_cache


def _solver(
    folder: Path,
    log: Callable[[str], None],
    scenario: Scenario | None = None,
    jstar_folder: str | Path | None = None,
) -> Callable[..., Solution]:
    """``solve(name, options, warm=None)``: a cached, logged solve of ``scenario``; an optimum
    of J*'s problem is offered to the J* store of ``jstar_folder`` (``jstar.offer_jstar``)."""

    def solve(name: str, options: OcpOptions, warm: Solution | None = None) -> Solution:
        ocp = ShiftOcp(scenario=scenario, options=options)
        guess = ocp.guess_from_solution(warm) if warm is not None else None
        sol = cached_solve(ocp, folder, warm=warm, guess=guess, name=name)
        st = sol.stats
        where = "cached" if "cached" in sol.meta else f"{sol.meta.get('total_solve_time', 0):.1f} s"
        log(
            f"{name:>22}: {st.status}, {sol.meta.get('total_iterations', st.iterations)} it, "
            f"{where}, objective {sol.objective:.6g}, jerk {sol.jerk:.5g}, "
            f"fuel {sol.fuel * 1e3:.4f} g, T = {sum(sol.durations):.3f} s"
        )
        if is_jstar_problem(options):
            offer = offer_jstar(sol, jstar_folder, f"gearshift reproduce: {name}")
            if offer.moved:
                log(f"{'':>22}  a lower optimum of J*'s problem: {offer}")
        return sol

    return solve


def solve_all(
    log: Callable[[str], None] = print,
    jstar_folder: str | Path | None = None,
    starts: int = table3.JERK_STARTS,
    jobs: int | None = None,
    cache: str | Path | None = None,
) -> Results:
    """Solve (or load) every problem the figures need. Table 3's optima (``baselines.table3``):
    the jerk-only best of a multistart of ``starts`` starts (on ``jobs`` CPUs), the J* kept in
    ``jstar_folder`` (that of the default shift), the continuation from the one to the other
    and to the paper's trade. Every solve is cached in ``cache`` (default: ``reproduce`` in
    the solution cache)."""
    folder = Path(cache) if cache is not None else default_cache() / "reproduce"
    solve = _solver(folder, log, jstar_folder=jstar_folder)

    min_time = solve("min-time", OcpOptions(problem="min-time"))
    best_jf = jstar(None, jstar_folder, solve=False)
    ship = table3.shipped(table3.SHIPPED, table3.JERK_ONLY)  # (optimum, of the current code)
    starts_from = {"jstar": best_jf, "shipped": ship[0] if ship and not ship[1] else None}
    warm = {k: s for k, s in starts_from.items() if s is not None and s.stats.success}
    kept = ship[0] if ship and ship[1] else None
    best, candidates = table3.jerk_only_best(
        solve, folder / "starts", warm, starts, jobs, log, kept
    )
    first_min_jerk = candidates["heuristic"]  # the plan's first start: from the heuristic guess
    deltas = sorted({*FUEL_WEIGHTS, TABLE3_DELTA})
    min_jerk, fuel = table3.continuation(solve, best, deltas, log)
    near = table3.near_optima(candidates, min_jerk)
    penalised = fuel[TABLE3_DELTA]
    served = jstar(None, jstar_folder, solve=False)  # the sweep offered its point at 1/g
    if served is not None and served.stats.success and served.objective < penalised.objective:
        log(f"{'':>22}  Table 3's jerk + fuel optimum is J* ({served.objective:.6g})")
        penalised = served
    ship = table3.shipped(table3.SHIPPED, table3.MATCHED)
    matched = table3.rematched(solve, min_jerk, *ship) if ship else None
    matched = matched or table3.matched(solve, min_jerk, fuel)
    if matched is None:
        log(f"{'':>22}  the fuel sweep does not bracket the paper's jerk change")
    trade: list[tuple[float, Solution]] = []
    t_min, t_def = np.array(min_time.durations), np.array(Schedule().durations)
    prev = min_jerk
    for s in sorted(TRADE_OFF, reverse=True):
        durations = tuple(float(d) for d in t_min + s * (t_def - t_min))
        sol = solve(f"trade-off-{s:g}", OcpOptions(problem="min-jerk", durations=durations), prev)
        trade.append((s, sol))
        prev = sol if sol.stats.success else prev
    trade.sort(key=lambda item: item[0])
    return Results(min_time, min_jerk, fuel, trade, first_min_jerk, penalised, matched, near)


def reproduce(
    out: str | Path = "out/reproduce",
    log: Callable[[str], None] = print,
    jstar_folder: str | Path | None = None,
    starts: int = table3.JERK_STARTS,
    jobs: int | None = None,
    cache: str | Path | None = None,
) -> dict[str, Any]:
    """Solve everything and write every figure, table and a JSON summary into ``out``, and
    Table 3's optima into ``out/optima`` (where ``results/reproduce`` ships them)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    r = solve_all(log, jstar_folder, starts, jobs, cache)
    t_solve = time.perf_counter() - t0
    fig4_kappa(out, r.min_jerk.params)
    fig6_trade_off(out, r)
    fig7_fuel_penalty(out, r)
    rows = write_table3(out, r)
    write_table3_phases(out, r)
    fig8_energy(out, r)
    fig9_transients(out, r)
    fig10_torques(out, r)
    table3.keep(out / "optima", table3.JERK_ONLY, r.min_jerk)
    if r.matched:
        table3.keep(out / "optima", table3.MATCHED, r.matched[1])
    matched = f"delta = {r.matched[0]:.4g}/g" if r.matched else "not found"
    log(f"Table 3 (d fuel %, d jerk %): delta = {TABLE3_DELTA:g}/g | {matched} | paper")
    for row in rows:
        cells = " | ".join(f"{row[i]:+7.2f} {row[i + 1]:+7.2f}" for i in (1, 3, 5))
        log(f"  {row[0]:>20}: {cells}")
    every = [("min-time", r.min_time), ("min-jerk", r.min_jerk)]
    if r.first_min_jerk is not r.min_jerk:
        every.append(("min-jerk (from the heuristic guess)", r.first_min_jerk))
    every += [(f"fuel-{d:g}", s) for d, s in r.fuel.items()]
    if r.penalised is not r.fuel[TABLE3_DELTA]:
        every.append((f"fuel-{TABLE3_DELTA:g} (J*)", r.penalised))
    if r.matched:
        every.append(("fuel-matched", r.matched[1]))
    every += [(f"trade-off-{s:g}", sol) for s, sol in r.trade_off]
    summary = {
        "solves": {
            name: {
                "status": s.stats.status,
                "success": s.stats.success,
                "objective": s.objective,
                "jerk": s.jerk,
                "fuel_g": s.fuel * 1e3,
                "durations": s.durations,
                "max_violation": s.stats.max_violation,
                "iterations": s.meta.get("total_iterations", s.stats.iterations),
                "solve_time": s.meta.get("total_solve_time", s.stats.solve_time),
            }
            for name, s in every
        },
        "table3": [dict(zip(TABLE3_COLUMNS, row, strict=True)) for row in rows],
        "table3_optima": table3.describe(r.min_jerk, r.penalised, r.matched),
        "solve_wall_time": t_solve,
        "wall_time": time.perf_counter() - t0,
    }
    write_json(out / "summary.json", summary)
    failed = [n for n, s in every if not s.stats.success]
    if failed:
        log(f"NOT SOLVED: {failed} (their figure points are left out; see summary.json)")
    log(f"wrote {out} in {summary['wall_time']:.0f} s")
    return summary


# -- the other shift families ---------------------------------------------------------------
FAMILY_PANELS = ("w_e", "sync", "lash", "M_ds", "M_gs", "P_gen")


def _family_series(sol: Solution) -> dict[str, np.ndarray]:
    s = solution_series(sol)
    sc, p = sol.scenario, sol.params
    s["sync"] = s["w_e"] - sc.i_g2 * s["w_tr"]  # zero at engagement
    s["lash"] = s["theta_bl"] / (sc.beta(p) / 2.0)  # in units of beta/2
    return s


def reproduce_family(
    family: str,
    out: str | Path | None = None,
    log: Callable[[str], None] = print,
    jstar_folder: str | Path | None = None,
) -> dict[str, Any]:
    """A shift family's three optimal shifts (min time, min jerk, min jerk + fuel) of its default
    scenario: one figure of their trajectories (min time against min jerk), a CSV, each replayed
    in the env, and a JSON summary into ``out`` (resumable, as ``reproduce``); the jerk + fuel
    optimum is offered to the J* store of ``jstar_folder``."""
    out = Path(out or f"out/reproduce/{family}")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    scenario = family_default(family)
    solve = _solver(out / "solutions", log, scenario, jstar_folder)
    min_time = solve("min-time", OcpOptions(problem="min-time"))
    min_jerk = solve("min-jerk", OcpOptions(problem="min-jerk"))
    fuel = solve("min-jerk-fuel", OcpOptions(problem="min-jerk-fuel"), min_jerk)
    named = {"min-time": min_time, "min-jerk": min_jerk, "min-jerk-fuel": fuel}
    plt = pyplot()
    fig, axes = plt.subplots(3, 2, figsize=(10, 8), sharex=True)
    units = {
        "w_e": "engine speed [rad/s]",
        "sync": "w_e - i_g2 w_tr [rad/s]",
        "lash": "theta_bl [beta/2]",
        "M_ds": "driveshaft torque [N m]",
        "M_gs": "genset torque [N m]",
        "P_gen": "generator power [W]",
    }
    for (label, sol), color in zip(named.items(), ("C3", "C0", "C2"), strict=True):
        if not sol.stats.success:
            continue
        s = _family_series(sol)
        for ax, name in zip(axes.flat, FAMILY_PANELS, strict=True):
            ax.plot(s["t"], s[name], label=label, color=color, lw=1.0)
            mark_phases(ax, sol, color)
    for ax, name in zip(axes.flat, FAMILY_PANELS, strict=True):
        ax.set_ylabel(units[name], fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"{family}: {scenario.i_g1:g} -> {scenario.i_g2:g}, grade {scenario.grade:g} rad")
    save_figure(fig, out / f"{family}.png")
    trajectory_csv(out / f"{family}.csv", named, ["t", *FAMILY_PANELS], _family_series)
    summary = {
        "family": family,
        "scenario": dataclasses.asdict(scenario),
        "solves": {
            label: {
                "status": sol.stats.status,
                "success": sol.stats.success,
                "objective": sol.objective,
                "jerk": sol.jerk,
                "fuel_g": sol.fuel * 1e3,
                "durations": sol.durations,
                "replay": replay_cost(sol) if sol.stats.success and label != "min-time" else None,
                "solve_time": sol.meta.get("total_solve_time", sol.stats.solve_time),
            }
            for label, sol in named.items()
        },
        "wall_time": time.perf_counter() - t0,
    }
    write_json(out / "summary.json", summary)
    failed = [n for n, s in named.items() if not s.stats.success]
    if failed:
        log(f"NOT SOLVED: {failed} (left out of the figure; see summary.json)")
    log(f"wrote {out} in {summary['wall_time']:.0f} s")
    return summary
