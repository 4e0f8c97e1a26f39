"""``gearshift reproduce``: the paper's Figs. 4, 6-10 and Table 3, each as a PNG and a CSV.

All solves share the default grid's compiled NLP and are cached as solution files under
``<out>/solutions`` (``expert.cached_solve``), so an interrupted run resumes where it stopped.
Sweeps are warm-started from their neighbouring point.
"""

from __future__ import annotations

import csv
import dataclasses
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gearshift_env.analysis import pyplot, save_figure, series
from gearshift_env.files import atomic, write_json
from gearshift_env.model.cost import Weights
from gearshift_env.model.driveline import kappa
from gearshift_env.model.params import Params
from gearshift_env.model.phases import PHASES
from gearshift_env.model.scenario import Scenario, family_default
from gearshift_env.model.schedule import Schedule
from gearshift_env.ops import NUMPY

from .expert import cached_solve
from .ocp import OcpOptions, ShiftOcp, Solution

# [P] Table 3: change [%] of fuel and jerk per phase when the fuel penalty is added (the
# paper's phases 1, 2, 3, 4 are the torque, synchronisation, 3a and 3b phases)
PAPER_TABLE3 = {
    "torque": (-3.2, 5.8),
    "synchronisation": (27.9, 16.0),
    "backlash traverse": (-2.6, 0.44),
    "acceleration": (-12.6, -0.52),
    "total": (-3.57, 0.29),
}
FUEL_WEIGHTS = (0.03, 0.1, 0.3, 1.0, 3.0, 10.0)  # delta [1/g] of Fig. 7
TABLE3_DELTA = Weights().fuel  # the env's default fuel weight: the highlighted point
TRADE_OFF = (0.1, 0.25, 0.5, 0.75)  # Fig. 6: durations min-time + s (default - min-time)


@dataclasses.dataclass
class Results:
    """The solutions behind the figures."""

    min_time: Solution
    min_jerk: Solution
    fuel: dict[float, Solution]  # delta -> min-jerk-fuel solution
    trade_off: list[tuple[float, Solution]]  # (s, min-jerk solution at interpolated durations)
    first_min_jerk: Solution  # the jerk-only solve from the heuristic guess


def _solver(
    folder: Path, log: Callable[[str], None], scenario: Scenario | None = None
) -> Callable[..., Solution]:
    """``solve(name, options, warm=None)``: a cached, logged solve of ``scenario``."""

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
        return sol

    return solve


def solve_all(out: Path, log: Callable[[str], None] = print) -> Results:
    """Solve (or load) every problem the figures need."""
    solve = _solver(out / "solutions", log)

    min_time = solve("min-time", OcpOptions(problem="min-time"))
    min_jerk = first_min_jerk = solve("min-jerk", OcpOptions(problem="min-jerk"))
    fuel: dict[float, Solution] = {}
    prev = min_jerk
    for delta in sorted({*FUEL_WEIGHTS, TABLE3_DELTA}):
        sol = solve(f"fuel-{delta:g}", OcpOptions(problem="min-jerk-fuel", delta=delta), prev)
        fuel[delta] = sol
        prev = sol if sol.stats.success else prev
    # back to delta = 0 from the penalised optimum of least jerk: the sweep can reach a lower
    # jerk-only local optimum than the solve from the heuristic guess; the lower one is the
    # reference
    solved = [d for d in fuel if fuel[d].stats.success]
    if solved:
        d = min(solved, key=lambda k: fuel[k].jerk)
        again = solve(f"min-jerk-from-fuel-{d:g}", OcpOptions(problem="min-jerk"), fuel[d])
        if again.stats.success and again.objective < min_jerk.objective:
            log(f"{'':>22}  the jerk-only reference is the solve back from delta = {d:g}")
            min_jerk = again
    trade: list[tuple[float, Solution]] = []
    t_min, t_def = np.array(min_time.durations), np.array(Schedule().durations)
    prev = min_jerk
    for s in sorted(TRADE_OFF, reverse=True):
        durations = tuple(float(d) for d in t_min + s * (t_def - t_min))
        sol = solve(f"trade-off-{s:g}", OcpOptions(problem="min-jerk", durations=durations), prev)
        trade.append((s, sol))
        prev = sol if sol.stats.success else prev
    trade.sort(key=lambda item: item[0])
    return Results(min_time, min_jerk, fuel, trade, first_min_jerk)


# -- output helpers --------------------------------------------------------------------------
def _write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    with atomic(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for r in rows:
            w.writerow([f"{v:.10g}" if isinstance(v, float) else v for v in r])


def _mark_phases(ax: Any, sol: Solution, color: str = "0.6") -> None:
    for p in sol.phases[:-1]:
        ax.axvline(p.t[-1], color=color, lw=0.7, ls=":")


def solution_series(sol: Solution) -> dict[str, np.ndarray]:
    """Node-wise trajectories of a solution with derived torques (physical units)."""
    t = np.concatenate([ph.t for ph in sol.phases])
    phase = np.concatenate([np.full(len(ph.t), int(ph.phase)) for ph in sol.phases])
    z = np.vstack([ph.z for ph in sol.phases])
    u = np.vstack([ph.u for ph in sol.phases])
    return series(t, phase, z, u, sol.params, sol.scenario)


def _trajectory_csv(
    path: Path,
    named: dict[str, Solution],
    columns: Sequence[str],
    series_of: Callable[[Solution], dict[str, np.ndarray]] = solution_series,
) -> None:
    rows = []
    for label, sol in named.items():
        s = series_of(sol)
        for k in range(len(s["t"])):
            rows.append(
                [label, PHASES[int(s["phase"][k])].label, *[float(s[c][k]) for c in columns]]
            )
    _write_csv(path, ["solution", "phase", *columns], rows)


# -- figures ---------------------------------------------------------------------------------
def fig4_kappa(out: Path, params: Params) -> None:
    """Fig. 4: kappa(theta_bl) for psi1 = 1000, beta = 20 deg and psi2 = 1 and 10."""
    plt = pyplot()
    beta = np.deg2rad(20.0)
    theta = np.linspace(-0.3, 0.3, 1201)
    curves = {
        psi2: kappa(theta, beta, dataclasses.replace(params.backlash, psi2=psi2), NUMPY)
        for psi2 in (1.0, 10.0)
    }
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for psi2, k in curves.items():
        ax.plot(theta, k, label=f"psi2 = {psi2:g}")
    for edge in (-beta / 2, beta / 2):
        ax.axvline(edge, color="0.6", lw=0.7, ls=":")
    ax.set(
        xlabel="theta_bl [rad]", ylabel="kappa [-]", title="Fig. 4: backlash switch, psi1 = 1000"
    )
    ax.legend(loc="upper left")
    # the two psi2 differ within a few mrad of the contact: an inset at +beta/2
    zoom = ax.inset_axes((0.62, 0.35, 0.35, 0.5))
    near = np.abs(theta - beta / 2) <= 0.008
    for k in curves.values():
        zoom.plot(theta[near] - beta / 2, k[near])
    zoom.axvline(0.0, color="0.6", lw=0.7, ls=":")
    zoom.set_xlabel("theta_bl - beta/2 [rad]", fontsize=7)
    zoom.tick_params(labelsize=6)
    zoom.set_title("at the contact", fontsize=7)
    save_figure(fig, out / "fig4_kappa.png")
    _write_csv(
        out / "fig4_kappa.csv",
        ["theta_bl_rad", "kappa_psi2_1", "kappa_psi2_10"],
        [[float(t), float(curves[1.0][i]), float(curves[10.0][i])] for i, t in enumerate(theta)],
    )


def fig6_trade_off(out: Path, r: Results) -> None:
    """Fig. 6: jerk against the gearshift duration."""
    plt = pyplot()
    points = [("min-time", 0.0, r.min_time)]
    points += [("min-jerk", s, sol) for s, sol in r.trade_off] + [("min-jerk", 1.0, r.min_jerk)]
    ok = [(n, s, sol) for n, s, sol in points if sol.stats.success]
    fig, ax = plt.subplots(figsize=(6, 3.8))
    ax.semilogy([sum(sol.durations) for *_, sol in ok], [sol.jerk for *_, sol in ok], "o-")
    ax.semilogy([sum(r.min_time.durations)], [r.min_time.jerk], "s", color="C3", label="min time")
    ax.set(
        xlabel="gearshift duration [s]",
        ylabel="jerk [(rad/s^3)^2 s]",
        title="Fig. 6: time-jerk trade-off",
    )
    ax.legend()
    save_figure(fig, out / "fig6_trade_off.png")
    _write_csv(
        out / "fig6_trade_off.csv",
        ["problem", "s", "T1", "T2", "T3a", "T3b", "duration", "jerk", "fuel_g", "status"],
        [
            [n, s, *sol.durations, sum(sol.durations), sol.jerk, sol.fuel * 1e3, sol.stats.status]
            for n, s, sol in points
        ],
    )


def fig7_fuel_penalty(out: Path, r: Results) -> None:
    """Fig. 7: fuel and jerk as the fuel penalty delta grows."""
    plt = pyplot()
    pts = [(0.0, r.min_jerk), *sorted(r.fuel.items())]
    ok = [(d, s) for d, s in pts if s.stats.success]
    fuel0, jerk0 = r.min_jerk.fuel, r.min_jerk.jerk
    fig, ax = plt.subplots(figsize=(6, 3.8))
    ax.plot(
        [100 * (s.jerk / jerk0 - 1) for _, s in ok],
        [100 * (s.fuel / fuel0 - 1) for _, s in ok],
        "o-",
    )
    for d, s in ok:
        ax.annotate(
            f"{d:g}",
            (100 * (s.jerk / jerk0 - 1), 100 * (s.fuel / fuel0 - 1)),
            textcoords="offset points",
            xytext=(4, 4),
            fontsize=8,
        )
    ax.set(
        xlabel="jerk change [%] (vs delta = 0)",
        ylabel="fuel change [%]",
        title="Fig. 7: increasing the fuel penalty delta [1/g]",
    )
    save_figure(fig, out / "fig7_fuel_penalty.png")
    _write_csv(
        out / "fig7_fuel_penalty.csv",
        ["delta_per_g", "fuel_g", "jerk", "d_fuel_pct", "d_jerk_pct", "objective", "status"],
        [
            [
                d,
                s.fuel * 1e3,
                s.jerk,
                100 * (s.fuel / fuel0 - 1),
                100 * (s.jerk / jerk0 - 1),
                s.objective,
                s.stats.status,
            ]
            for d, s in pts
        ],
    )


def table3(out: Path, r: Results) -> list[list[Any]]:
    """Table 3: fuel and jerk change [%] per phase, jerk-only -> jerk + fuel (delta = 1/g)."""
    a, b = r.min_jerk, r.fuel[TABLE3_DELTA]
    rows = []
    for pa, pb in zip(a.phases, b.phases, strict=True):
        label = PHASES[pa.phase].label
        rows.append(
            [
                label,
                100 * (pb.fuel / pa.fuel - 1),
                100 * (pb.jerk / pa.jerk - 1),
                *PAPER_TABLE3[label],
            ]
        )
    rows.append(
        ["total", 100 * (b.fuel / a.fuel - 1), 100 * (b.jerk / a.jerk - 1), *PAPER_TABLE3["total"]]
    )
    _write_csv(
        out / "table3.csv",
        ["phase", "d_fuel_pct", "d_jerk_pct", "paper_d_fuel_pct", "paper_d_jerk_pct"],
        rows,
    )
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 2.2))
    ax.axis("off")
    cells = [[r[0], *[f"{v:+.2f}" for v in r[1:]]] for r in rows]
    ax.table(
        cells,
        colLabels=["phase", "d fuel %", "d jerk %", "paper d fuel %", "paper d jerk %"],
        loc="center",
    )
    ax.set_title(f"Table 3: adding the fuel penalty (delta = {TABLE3_DELTA:g}/g)")
    save_figure(fig, out / "table3.png")
    return rows


def fig8_energy(out: Path, r: Results) -> None:
    """Fig. 8: fuel used and electrical energy over time, with and without the fuel penalty."""
    plt = pyplot()
    named = {"min-jerk": r.min_jerk, "min-jerk-fuel": r.fuel[TABLE3_DELTA]}
    fig, axes = plt.subplots(2, 1, figsize=(6.5, 5), sharex=True)
    for label, sol in named.items():
        s = solution_series(sol)
        axes[0].plot(s["t"], s["m_fuel"] * 1e3, label=label)
        axes[1].plot(s["t"], s["E_gen"] / 1e3, label=label)
    _mark_phases(axes[0], r.min_jerk)
    _mark_phases(axes[1], r.min_jerk)
    axes[0].set(ylabel="fuel used [g]", title="Fig. 8: fuel and electrical energy")
    axes[1].set(ylabel="E_gen [kJ]", xlabel="t [s]")
    axes[0].legend()
    save_figure(fig, out / "fig8_energy.png")
    _trajectory_csv(out / "fig8_energy.csv", named, ["t", "m_fuel", "E_gen"])


def fig9_transients(out: Path, r: Results) -> None:
    """Fig. 9: states and controls, with and without the fuel penalty."""
    plt = pyplot()
    named = {"min-jerk": r.min_jerk, "min-jerk-fuel": r.fuel[TABLE3_DELTA]}
    panels = ["w_e", "w_tr", "p_im", "theta_tw", "theta_bl", "w_w", "u_mf", "u_wg", "P_gen"]
    fig, axes = plt.subplots(3, 3, figsize=(11, 7.5), sharex=True)
    for label, sol in named.items():
        s = solution_series(sol)
        for ax, name in zip(axes.flat, panels, strict=True):
            ax.plot(s["t"], s[name], label=label, lw=1.0)
    for ax, name in zip(axes.flat, panels, strict=True):
        ax.set_title(name, fontsize=9)
        _mark_phases(ax, r.min_jerk)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Fig. 9: optimal transients with and without the fuel penalty")
    save_figure(fig, out / "fig9_transients.png")
    _trajectory_csv(out / "fig9_transients.csv", named, ["t", *panels])


def fig10_torques(out: Path, r: Results) -> None:
    """Fig. 10: driveshaft and genset torque, minimum time against low jerk."""
    plt = pyplot()
    named = {"min-time": r.min_time, "min-jerk": r.min_jerk}
    fig, axes = plt.subplots(2, 1, figsize=(6.5, 5), sharex=True)
    for (label, sol), color in zip(named.items(), ("C3", "C0"), strict=True):
        s = solution_series(sol)
        axes[0].plot(s["t"], s["M_ds"], label=label, color=color)
        axes[1].plot(s["t"], s["M_gs"], label=label, color=color)
        _mark_phases(axes[0], sol, color)
        _mark_phases(axes[1], sol, color)
    axes[0].set(ylabel="M_ds [N m]", title="Fig. 10: driveshaft and genset torque")
    axes[1].set(ylabel="M_gs [N m]", xlabel="t [s]")
    axes[0].legend()
    save_figure(fig, out / "fig10_torques.png")
    _trajectory_csv(out / "fig10_torques.csv", named, ["t", "M_ds", "M_gs"])


def reproduce(
    out: str | Path = "out/reproduce", log: Callable[[str], None] = print
) -> dict[str, Any]:
    """Solve everything and write every figure, table and a JSON summary into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    r = solve_all(out, log)
    t_solve = time.perf_counter() - t0
    fig4_kappa(out, r.min_jerk.params)
    fig6_trade_off(out, r)
    fig7_fuel_penalty(out, r)
    rows = table3(out, r)
    fig8_energy(out, r)
    fig9_transients(out, r)
    fig10_torques(out, r)
    log("Table 3 (ours vs [P]):  phase, d fuel %, d jerk % | paper d fuel %, d jerk %")
    for row in rows:
        log(f"  {row[0]:>20}: {row[1]:+7.2f} {row[2]:+7.2f} | {row[3]:+7.2f} {row[4]:+7.2f}")
    every = [("min-time", r.min_time), ("min-jerk", r.min_jerk)]
    if r.first_min_jerk is not r.min_jerk:
        every.append(("min-jerk (from the heuristic guess)", r.first_min_jerk))
    every += [(f"fuel-{d:g}", s) for d, s in r.fuel.items()]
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
        "table3": [
            dict(
                zip(
                    ["phase", "d_fuel_pct", "d_jerk_pct", "paper_d_fuel_pct", "paper_d_jerk_pct"],
                    row,
                    strict=True,
                )
            )
            for row in rows
        ],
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


def replay_cost(sol: Solution) -> dict[str, Any]:
    """The solution's controls replayed in its family's env: the env's J against the OCP's.

    For a solution on the env's fixed schedule (the jerk problems); the minimum-time optimum's
    phases end off the env's 4 ms grid, and its bang-bang controls do not replay open loop.
    """
    import gymnasium as gym

    import gearshift_env  # noqa: F401

    from .expert import OcpReplayPolicy

    if sol.options.problem == "min-time":
        raise ValueError("a minimum-time optimum does not replay on the env's step grid")
    env = gym.make("Gearshift-v0", scenario=sol.scenario, weights=sol.options.weights())
    policy = OcpReplayPolicy(sol)
    _, info = env.reset(seed=0)
    while True:
        _, _, terminated, truncated, info = env.step(policy(info))
        if terminated or truncated:
            break
    shift = info["shift"]
    return {
        "J_env": float(shift["J"]),
        "relative": float(shift["J"]) / sol.objective - 1.0,
        "success": bool(shift["success"]),
        "within_tolerance": bool(shift["within_tolerance"]),
    }


def reproduce_family(
    family: str, out: str | Path | None = None, log: Callable[[str], None] = print
) -> dict[str, Any]:
    """A shift family's three optimal shifts (min time, min jerk, min jerk + fuel) of its default
    scenario: one figure of their trajectories (min time against min jerk), a CSV, each replayed
    in the env, and a JSON summary into ``out`` (resumable, as ``reproduce``)."""
    out = Path(out or f"out/reproduce/{family}")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    scenario = family_default(family)
    solve = _solver(out / "solutions", log, scenario)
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
            _mark_phases(ax, sol, color)
    for ax, name in zip(axes.flat, FAMILY_PANELS, strict=True):
        ax.set_ylabel(units[name], fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"{family}: {scenario.i_g1:g} -> {scenario.i_g2:g}, grade {scenario.grade:g} rad")
    save_figure(fig, out / f"{family}.png")
    _trajectory_csv(out / f"{family}.csv", named, ["t", *FAMILY_PANELS], _family_series)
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
