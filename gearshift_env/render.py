"""Drawing a shift: speeds, torques, backlash position and controls over named phase bands
(matplotlib, Agg); the title says how the shift ended and what it cost."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .analysis import pyplot, save_figure, series
from .model import state as S
from .model.phases import LABELS, Phase

_BAND_COLOURS = ("#f2f2f2", "#ffffff")


def phase_bands(axes: Any, t: np.ndarray, phase: np.ndarray, labels: bool = True) -> None:
    """Shade each phase's stretch of time on every axis, its name on the first (``labels``)."""
    edges = np.flatnonzero(np.diff(phase)) + 1
    starts, stops = np.r_[0, edges], np.r_[edges, len(t) - 1]
    for k, (a, b) in enumerate(zip(starts, stops, strict=True)):
        for ax in axes:
            ax.axvspan(t[a], t[b], color=_BAND_COLOURS[k % 2], zorder=0, lw=0)
        if labels:
            name = LABELS[min(int(phase[a]), Phase.ACCEL)].replace(" ", "\n")
            axes[0].text(
                (t[a] + t[b]) / 2,
                1.02,
                name,
                transform=axes[0].get_xaxis_transform(),
                ha="center",
                va="bottom",
                fontsize=6.5,
            )


def draw_shift(
    history: list[tuple[float, int, list[float], list[float]]],
    sim: Any,
    path: str | None = None,
) -> np.ndarray:
    """Render the recorded history as an RGB array (and save it to ``path`` if given)."""
    plt = pyplot()
    t = np.array([h[0] for h in history])
    phase = np.array([h[1] for h in history])
    z = np.array([h[2] for h in history])
    u = np.array([h[3] for h in history])
    sc, p = sim.scenario, sim.params
    named = series(t, phase, z, u, p, sc)
    m_ds, m_gs = named["M_ds"], named["M_gs"]
    half = sc.beta(p) / 2.0
    fig, axes = plt.subplots(5, 1, figsize=(7.0, 9.0), sharex=True, dpi=80)
    rpm = 30 / np.pi
    axes[0].plot(t, z[:, S.W_E] * rpm, label="engine ω_e")
    axes[0].plot(t, sc.i_g2 * z[:, S.W_TR] * rpm, "--", label="i_g2 · transmission ω_tr")
    axes[0].set_ylabel("speed [rpm]")
    axes[1].plot(t, m_ds / 1e3, label="driveshaft M_ds")
    axes[1].plot(t, m_gs / 1e3, label="genset M_gs")
    axes[1].set_ylabel("torque [kN m]")
    axes[2].plot(t, z[:, S.TH_BL] / half, label="θ_bl / (β/2)")
    for edge in (-1.0, 1.0):
        axes[2].axhline(edge, color="0.5", lw=0.6)
    axes[2].set_ylabel("lash position [-]")
    axes[3].plot(t, u[:, S.U_MF], label="fuel u_mf")
    axes[3].set_ylabel("fuel [mg/cycle]")
    axes[4].plot(t, u[:, S.P_GEN] / 1e3, label="generator P_gen")
    axes[4].set_ylabel("power [kW]")
    energy = axes[4].twinx()
    energy.plot(t, z[:, S.E_GEN] / 1e3, color="C2", ls=":", label="E_gen (right)")
    energy.set_ylabel("energy [kJ]")
    axes[4].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    energy.legend(loc="lower right", fontsize=7)
    phase_bands(axes, t, phase)
    summary = sim.summary()
    if sim.state.done and not summary["success"]:
        for ax in axes:
            ax.axvline(t[-1], color="red", lw=1.5)
        outcome = f"FAILED: {summary['reason']}"
        colour = "red"
    else:
        outcome, colour = summary["reason"], "black"
    fig.suptitle(
        f"{sc.family} {sc.i_g1:g} -> {sc.i_g2:g}, {sc.m_veh / 1e3:.0f} t: {outcome}, "
        f"J = {summary['J']:.4g}",
        fontsize=9,
        color=colour,
    )
    fig.tight_layout()
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy()
    if path:  # written atomically; the format from the suffix, as savefig would
        save_figure(fig, Path(path))
    else:
        plt.close(fig)
    return image
