"""Overlay plots of an evaluated shift on the optimum of the same scenario, phase by phase."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from baselines.ocp.solution import solution_series
from gearshift_env.analysis import pyplot, save_figure, series
from gearshift_env.model.phases import LABELS

from .pool_data import FIELDS

PANELS = (
    ("w_e", "engine speed [rad/s]"),
    ("M_gs", "genset torque [N m]"),
    ("M_ds", "driveshaft torque [N m]"),
    ("theta_bl", "backlash [rad]"),
    ("u_mf", "fuel [mg/cycle]"),
    ("P_gen", "generator power [W]"),
    ("u_wg", "wastegate [-]"),
    ("w_w", "wheel speed [rad/s]"),
    ("m_fuel", "fuel used [kg]"),
)


def overlay(episode: Any, jstar: Any | None, path: Path, title: str) -> None:
    """The episode's trajectory (solid) over J*'s (dashed, when solved), the phase ends of the
    optimum dotted; one panel per quantity of ``PANELS``."""
    plt = pyplot()
    agent = series(episode.t, episode.phase, episode.z, episode.u, episode.params, episode.scenario)
    opt = solution_series(jstar) if jstar is not None else None
    fig, axes = plt.subplots(3, 3, figsize=(12, 8), sharex=True)
    for ax, (name, label) in zip(axes.flat, PANELS, strict=True):
        ax.plot(agent["t"], agent[name], lw=1.1, label="policy")
        if jstar is not None and opt is not None:
            ax.plot(opt["t"], opt[name], lw=1.0, ls="--", label="optimum (J*)")
            for p in jstar.phases[:-1]:
                ax.axvline(p.t[-1], color="0.6", lw=0.7, ls=":")
        ax.set_title(label, fontsize=9)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=8)
    phases = " / ".join(LABELS)
    fig.suptitle(f"{title}: the policy against the optimum ({phases})")
    save_figure(fig, path)


def pool_figure(pool: Any, loo: list[dict[str, Any]], path: Path) -> None:
    """The pool across the ranges: J* against each coordinate (``agents.pool_data.FIELDS``),
    and the interpolated base policy's gap at each point from the others (leave-one-out)."""
    import numpy as np

    plt = pyplot()
    gap = {r["name"]: 100 * r["gap"] for r in loo}
    fig, axes = plt.subplots(2, len(FIELDS), figsize=(13, 6), sharey="row")
    for j, name in enumerate(FIELDS):
        x = [getattr(sc, name) for sc in pool.scenarios]
        axes[0, j].scatter(x, pool.objective, s=10)
        axes[1, j].scatter(x, [gap.get(n, np.nan) for n in pool.names], s=10, color="C1")
        axes[1, j].set_xlabel(name)
    axes[0, 0].set_ylabel("J* (the point's optimum)")
    axes[1, 0].set_ylabel("base policy's gap [%], left out")
    for ax in axes[1]:
        ax.set_yscale("symlog", linthresh=10)
    fig.suptitle(f"The pool of optima: {len(pool)} points in one closure mode")
    save_figure(fig, path)
