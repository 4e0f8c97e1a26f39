"""Drawing a shift: speeds, torques, backlash position and phase boundaries (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .files import write_with
from .model import state as S
from .model.phases import PHASES, Phase, genset_out, rhs, shaft_torque_at
from .ops import FLOAT


def draw_shift(
    history: list[tuple[float, int, list[float], list[float]]],
    sim: Any,
    path: str | None = None,
) -> np.ndarray:
    """Render the recorded history as an RGB array (and save it to ``path`` if given)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.array([h[0] for h in history])
    phase = np.array([h[1] for h in history])
    z = np.array([h[2] for h in history])
    u = np.array([h[3] for h in history])
    sc, p = sim.scenario, sim.params
    torques = []
    for _, k, zk, uk in history:
        spec = PHASES[min(k, Phase.ACCEL)]
        zdot = rhs(spec, zk, uk, p, sc, FLOAT)
        torques.append((shaft_torque_at(spec, zk, zdot, p), genset_out(zk, uk, p, FLOAT)[1]))
    m_ds, m_gs = np.array(torques).T
    half = sc.beta(p) / 2.0
    fig, axes = plt.subplots(4, 1, figsize=(7.0, 8.0), sharex=True, dpi=80)
    ax = axes[0]
    ax.plot(t, z[:, S.W_E] * 30 / np.pi, label="engine")
    ax.plot(t, sc.i_g2 * z[:, S.W_TR] * 30 / np.pi, "--", label="i_g2 * transmission")
    ax.set_ylabel("speed [rpm]")
    ax.legend(loc="upper right", fontsize=7)
    ax = axes[1]
    ax.plot(t, m_ds / 1e3, label="M_ds [kN m]")
    ax.plot(t, m_gs / 1e2, label="M_gs [100 N m]")
    ax.set_ylabel("torque")
    ax.legend(loc="upper right", fontsize=7)
    ax = axes[2]
    ax.plot(t, z[:, S.TH_BL] / half, label="theta_bl / (beta/2)")
    ax.axhline(1.0, color="grey", lw=0.5)
    ax.axhline(-1.0, color="grey", lw=0.5)
    ax.set_ylabel("backlash [-]")
    ax = axes[3]
    ax.plot(t, u[:, S.U_MF], label="u_mf [mg/cycle]")
    ax.plot(t, u[:, S.P_GEN] / 1e3, label="P_gen [kW]")
    ax.plot(t, z[:, S.E_GEN] / 1e3, label="E_gen [kJ]")
    ax.set_ylabel("controls")
    ax.set_xlabel("time [s]")
    ax.legend(loc="upper right", fontsize=7)
    boundaries = t[1:][np.diff(phase) != 0]
    for a in axes:
        for tb in boundaries:
            a.axvline(tb, color="k", ls=":", lw=0.8)
        a.grid(alpha=0.3)
    fig.suptitle(f"up-shift {sc.i_g1:g} -> {sc.i_g2:g}, {sc.m_veh / 1e3:.0f} t", fontsize=9)
    fig.tight_layout()
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy()  # type: ignore[attr-defined]
    if path:  # written atomically; the format from the suffix, as savefig would
        fmt = Path(path).suffix.lstrip(".") or "png"
        write_with(path, lambda f: fig.savefig(f, format=fmt))
    plt.close(fig)
    return image
