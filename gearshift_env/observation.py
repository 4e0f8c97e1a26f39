"""The observation and the action map of ``Gearshift-v0``, once for every backend.

``observation`` is evaluated with Python floats by the reference env and traced into the
compiled step (``kernel``), so both paths observe the same numbers; ``command`` maps an action
in [-1, 1]^3 to the commanded controls.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .model import state as S
from .model.params import Params
from .model.phases import PHASES, genset_out
from .model.scenario import Scenario

# Scaling of the physical states: (x - center) / scale (theta_bl in units of beta/2 instead).
CENTER = (150.0, 2.0e5, 2.0e5, 7500.0, 25.0, 0.0, 0.0, 10.0, 0.0)
SCALE = (100.0, 1.0e5, 1.0e5, 5000.0, 15.0, 0.1, 1.0, 5.0, 1.0e5)
OBS_LIMIT = 10.0
N_OBS = S.N_X + 1 + len(PHASES) + 2 + S.N_U + 7
M_GS_SCALE = 1000.0  # N m


def control_box(p: Params) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Lower and upper bounds of (u_mf, u_wg, P_gen), the range the actions map onto."""
    lim = p.limits
    return (lim.u_mf[0], lim.u_wg[0], lim.p_gen[0]), (lim.u_mf[1], lim.u_wg[1], lim.p_gen[1])


def command(action: Any, box: tuple[tuple[float, ...], tuple[float, ...]], ops: Any) -> list[Any]:
    """Commanded controls of an action: clipped to [-1, 1], mapped linearly onto the box.

    ``box``: ``control_box(p)``; ``action[i]`` is a number (``ops=FLOAT``) or an array over
    envs (``ops=NUMPY``).
    """
    (lo0, lo1, lo2), (hi0, hi1, hi2) = box
    fmin, fmax = ops.fmin, ops.fmax
    return [
        lo0 + 0.5 * (fmin(fmax(action[0], -1.0), 1.0) + 1.0) * (hi0 - lo0),
        lo1 + 0.5 * (fmin(fmax(action[1], -1.0), 1.0) + 1.0) * (hi1 - lo1),
        lo2 + 0.5 * (fmin(fmax(action[2], -1.0), 1.0) + 1.0) * (hi2 - lo2),
    ]


def action_of(u: Any, box: tuple[tuple[float, ...], tuple[float, ...]]) -> list[float]:
    """The action whose ``command`` is the physical control ``u`` (unclipped inverse map)."""
    lo, hi = box
    return [2.0 * (float(u[i]) - lo[i]) / (hi[i] - lo[i]) - 1.0 for i in range(S.N_U)]


def physical_to_action(u: Any, p: Params) -> np.ndarray:
    """Map physical controls to the env's action in [-1, 1]^3 (clipped, float32)."""
    return np.clip(action_of(u, control_box(p)), -1.0, 1.0).astype(np.float32)


def observation(
    z: Any,
    u: Any,
    phase: Any,
    t_phase: Any,
    t_left: Any,
    sc: Scenario,
    p: Params,
    ops: Any,
) -> list[Any]:
    """The 26 observation entries, clipped to +-OBS_LIMIT (see ``GearshiftEnv``).

    ``phase``: the phase index (an int, or a traced one in the JAX twin); ``t_phase``: time in
    the phase; ``t_left``: time to the end of the schedule (or to the time limit).
    """
    x = [(z[i] - CENTER[i]) / SCALE[i] for i in range(S.N_X)]
    x[S.TH_BL] = z[S.TH_BL] / (sc.beta(p) / 2.0)
    m_gs = genset_out(z, u, p, ops)[1] / M_GS_SCALE  # the torque the torque phase must zero
    if isinstance(phase, int):
        onehot = [1.0 if phase == k else 0.0 for k in range(len(PHASES))]
    else:  # a traced phase (the JAX twin)
        onehot = [ops.if_else(phase == k, 1.0, 0.0) for k in range(len(PHASES))]
    lo, hi = control_box(p)
    u_scaled = [2.0 * (u[i] - lo[i]) / (hi[i] - lo[i]) - 1.0 for i in range(S.N_U)]
    targets = [
        (sc.w_e_final() - CENTER[S.W_E]) / SCALE[S.W_E],
        (sc.w_w0(p) - CENTER[S.W_W]) / SCALE[S.W_W],
        sc.i_g1 / 5.0,
        sc.i_g2 / 5.0,
        sc.beta(p) / 0.05,
        sc.m_veh / 40_000.0 - 1.0,
        sc.grade / 0.05,
    ]
    obs = [*x, m_gs, *onehot, t_phase, t_left, *u_scaled, *targets]
    return [ops.fmin(ops.fmax(v, -OBS_LIMIT), OBS_LIMIT) for v in obs]
