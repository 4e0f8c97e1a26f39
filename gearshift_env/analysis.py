"""Trajectories in physical units and the figure helpers shared by the baselines and the agents.

``series`` names the samples of a shift (an env rollout or an OCP solution) and derives the
driveshaft and genset torques from the model; ``pyplot`` gives matplotlib on the headless Agg
backend; ``save_figure`` writes a figure atomically.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .infra.files import write_with
from .model import state as S
from .model.params import Params
from .model.phases import PHASES, genset_out, rhs, shaft_torque_at
from .model.scenario import Scenario
from .ops import NUMPY


def series(
    t: np.ndarray, phase: np.ndarray, z: np.ndarray, u: np.ndarray, p: Params, sc: Scenario
) -> dict[str, np.ndarray]:
    """Named trajectories (physical units) of samples (t, phase, z, u), with the driveshaft
    torque M_ds (eq. 12) and the genset torque M_gs (eq. 5) derived from the model."""
    m_ds, m_gs = np.zeros(len(t)), np.zeros(len(t))
    for spec in PHASES:
        at = phase == spec.phase
        if at.any():
            zk, uk = z[at].T, u[at].T
            zdot = rhs(spec, zk, uk, p, sc, NUMPY)
            m_ds[at] = shaft_torque_at(spec, zk, zdot, p)
            m_gs[at] = genset_out(zk, uk, p, NUMPY)[1]
    out = {"t": np.asarray(t), "phase": np.asarray(phase), "M_ds": m_ds, "M_gs": m_gs}
    for i, name in enumerate(S.STATE_NAMES):
        out[name] = z[:, i]
    out["m_fuel"] = z[:, S.M_FUEL]
    for i, name in enumerate(S.CONTROL_NAMES):
        out[name] = u[:, i]
    return out


def save_figure(fig: Any, path: Path) -> None:
    """Write a figure atomically (the format from the suffix) and close it."""
    fmt = path.suffix.lstrip(".") or "png"  # the temporary's name says nothing of the format
    write_with(path, lambda f: fig.savefig(f, format=fmt, dpi=110, bbox_inches="tight"))
    import matplotlib.pyplot as plt

    plt.close(fig)


def pyplot() -> Any:
    """matplotlib.pyplot on the headless Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
