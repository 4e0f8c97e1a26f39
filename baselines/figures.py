"""The paper's Figs. 4, 6-10 and Table 3 from solved optima: each a PNG and a CSV.

``Results`` holds the solutions behind the figures (``reproduce.solve_all`` solves them); each
writer draws one figure or table from it into a folder.
"""

from __future__ import annotations

import csv
import dataclasses
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gearshift_env.analysis import pyplot, save_figure
from gearshift_env.infra.files import atomic
from gearshift_env.model.cost import Weights
from gearshift_env.model.driveline import kappa
from gearshift_env.model.params import Params
from gearshift_env.model.phases import PHASES
from gearshift_env.ops import NUMPY

from .ocp import Solution
from .ocp.solution import solution_series
from .table3 import phase_balance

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
    penalised: Solution  # Table 3's jerk + fuel optimum at TABLE3_DELTA (``table3``)
    matched: tuple[float, Solution] | None  # (delta, optimum) at the paper's jerk change
    near: dict[str, Solution] = dataclasses.field(default_factory=dict)  # jerk-only, ~ best


# -- output helpers --------------------------------------------------------------------------
def _write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    with atomic(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for r in rows:
            w.writerow([f"{v:.10g}" if isinstance(v, float) else v for v in r])


def mark_phases(ax: Any, sol: Solution, color: str = "0.6") -> None:
    for p in sol.phases[:-1]:
        ax.axvline(p.t[-1], color=color, lw=0.7, ls=":")


def trajectory_csv(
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
    sweep = dict(r.fuel) | (dict([r.matched]) if r.matched else {})
    pts = [(0.0, r.min_jerk), *sorted(sweep.items())]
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


def table3_cells(a: Solution, b: Solution) -> list[tuple[str, float, float]]:
    """(phase, fuel change %, jerk change %) from ``a`` (jerk-only) to ``b`` (jerk + fuel),
    per phase and in total."""
    rows = [
        (PHASES[pa.phase].label, 100 * (pb.fuel / pa.fuel - 1), 100 * (pb.jerk / pa.jerk - 1))
        for pa, pb in zip(a.phases, b.phases, strict=True)
    ]
    return [*rows, ("total", 100 * (b.fuel / a.fuel - 1), 100 * (b.jerk / a.jerk - 1))]


TABLE3_COLUMNS = (
    "phase",
    "d_fuel_pct",
    "d_jerk_pct",
    "matched_d_fuel_pct",
    "matched_d_jerk_pct",
    "paper_d_fuel_pct",
    "paper_d_jerk_pct",
)


def write_table3(out: Path, r: Results) -> list[list[Any]]:
    """Table 3: fuel and jerk change [%] per phase from the jerk-only optimum to the jerk +
    fuel one, at delta = TABLE3_DELTA and at the delta of the paper's jerk change (NaN where
    it was not found), beside the paper's."""
    at_env = table3_cells(r.min_jerk, r.penalised)
    nan = [(label, math.nan, math.nan) for label, _, _ in at_env]
    at_match = table3_cells(r.min_jerk, r.matched[1]) if r.matched else nan
    rows = [
        [label, f, j, fm, jm, *PAPER_TABLE3[label]]
        for (label, f, j), (_, fm, jm) in zip(at_env, at_match, strict=True)
    ]
    _write_csv(out / "table3.csv", TABLE3_COLUMNS, rows)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8.5, 2.4))
    ax.axis("off")
    cells = [[row[0], *[f"{v:+.2f}" for v in row[1:]]] for row in rows]
    matched = f"{r.matched[0]:.3g}/g" if r.matched else "not found"
    ax.table(
        cells,
        colLabels=[
            "phase",
            f"d fuel % ({TABLE3_DELTA:g}/g)",
            "d jerk %",
            f"d fuel % ({matched})",
            "d jerk %",
            "paper d fuel %",
            "paper d jerk %",
        ],
        loc="center",
    )
    ax.set_title("Table 3: adding the fuel penalty to the best jerk-only optimum")
    save_figure(fig, out / "table3.png")
    return rows


def write_table3_phases(out: Path, r: Results) -> list[dict[str, Any]]:
    """Where the fuel goes, per phase (``table3.phase_balance``), in Table 3's optima and in
    the jerk-only optima near the best (``Results.near``): ``table3_phases.csv``."""

    named = {f"jerk-only {k}": s for k, s in r.near.items()} or {"jerk-only best": r.min_jerk}
    named[f"jerk + fuel (delta = {TABLE3_DELTA:g}/g)"] = r.penalised
    if r.matched:
        named[f"jerk + fuel (delta = {r.matched[0]:.4g}/g)"] = r.matched[1]
    rows = [
        {"optimum": name, "objective": sol.objective, **row}
        for name, sol in named.items()
        for row in phase_balance(sol)
    ]
    _write_csv(out / "table3_phases.csv", list(rows[0]), [list(row.values()) for row in rows])
    return rows


def fig8_energy(out: Path, r: Results) -> None:
    """Fig. 8: fuel used and electrical energy over time, with and without the fuel penalty."""
    plt = pyplot()
    named = {"min-jerk": r.min_jerk, "min-jerk-fuel": r.penalised}
    fig, axes = plt.subplots(2, 1, figsize=(6.5, 5), sharex=True)
    for label, sol in named.items():
        s = solution_series(sol)
        axes[0].plot(s["t"], s["m_fuel"] * 1e3, label=label)
        axes[1].plot(s["t"], s["E_gen"] / 1e3, label=label)
    mark_phases(axes[0], r.min_jerk)
    mark_phases(axes[1], r.min_jerk)
    axes[0].set(ylabel="fuel used [g]", title="Fig. 8: fuel and electrical energy")
    axes[1].set(ylabel="E_gen [kJ]", xlabel="t [s]")
    axes[0].legend()
    save_figure(fig, out / "fig8_energy.png")
    trajectory_csv(out / "fig8_energy.csv", named, ["t", "m_fuel", "E_gen"])


def fig9_transients(out: Path, r: Results) -> None:
    """Fig. 9: states and controls, with and without the fuel penalty."""
    plt = pyplot()
    named = {"min-jerk": r.min_jerk, "min-jerk-fuel": r.penalised}
    panels = ["w_e", "w_tr", "p_im", "theta_tw", "theta_bl", "w_w", "u_mf", "u_wg", "P_gen"]
    fig, axes = plt.subplots(3, 3, figsize=(11, 7.5), sharex=True)
    for label, sol in named.items():
        s = solution_series(sol)
        for ax, name in zip(axes.flat, panels, strict=True):
            ax.plot(s["t"], s[name], label=label, lw=1.0)
    for ax, name in zip(axes.flat, panels, strict=True):
        ax.set_title(name, fontsize=9)
        mark_phases(ax, r.min_jerk)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Fig. 9: optimal transients with and without the fuel penalty")
    save_figure(fig, out / "fig9_transients.png")
    trajectory_csv(out / "fig9_transients.csv", named, ["t", *panels])


def fig10_torques(out: Path, r: Results) -> None:
    """Fig. 10: driveshaft and genset torque, minimum time against low jerk."""
    plt = pyplot()
    named = {"min-time": r.min_time, "min-jerk": r.min_jerk}
    fig, axes = plt.subplots(2, 1, figsize=(6.5, 5), sharex=True)
    for (label, sol), color in zip(named.items(), ("C3", "C0"), strict=True):
        s = solution_series(sol)
        axes[0].plot(s["t"], s["M_ds"], label=label, color=color)
        axes[1].plot(s["t"], s["M_gs"], label=label, color=color)
        mark_phases(axes[0], sol, color)
        mark_phases(axes[1], sol, color)
    axes[0].set(ylabel="M_ds [N m]", title="Fig. 10: driveshaft and genset torque")
    axes[1].set(ylabel="M_gs [N m]", xlabel="t [s]")
    axes[0].legend()
    save_figure(fig, out / "fig10_torques.png")
    trajectory_csv(out / "fig10_torques.csv", named, ["t", "M_ds", "M_gs"])
