"""Path constraints of [P] eq. (29) that no actuator can enforce: g(z, u) <= 0, scaled.

The env reports the sum of the positive parts as ``info["cost"]``; the OCP imposes g <= 0.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from . import state as S
from .engine import power_limit
from .params import Params
from .phases import genset_out
from .scenario import Scenario

CONSTRAINT_NAMES: tuple[str, ...] = (
    "bsr_min",
    "bsr_max",
    "surge",
    "power",
    "smoke",
    "w_e_min",
    "w_e_max",
    "p_im_min",
    "p_im_max",
    "p_em_min",
    "p_em_max",
    "w_tc_min",
    "w_tc_max",
    "twist_min",
    "twist_max",
    "w_w_min",
    "w_w_max",
)


def path_constraints(z: Any, u: Any, p: Params, sc: Scenario, ops: Any) -> list[Any]:
    """The scaled constraint values g_i (feasible when <= 0), in ``CONSTRAINT_NAMES`` order."""
    lim, e = p.limits, p.engine
    out, _ = genset_out(z, u, p, ops)
    surge_line = e.surge[0] * out.m_c_corr + e.surge[1]
    net = z[S.TH_TW] - z[S.TH_BL]
    w_w0 = sc.w_w0(p)
    g = [
        (lim.bsr[0] - out.bsr) / 0.1,
        (out.bsr - lim.bsr[1]) / 0.1,
        (out.pi_c - surge_line) / 0.1,
        (out.p_e - power_limit(z[S.W_E], lim, ops)) / 1e4,
        (out.phi - 1.0 / e.lambda_min) / 0.05,
    ]
    for i, (lo, hi), scale in (
        (S.W_E, lim.w_e, 10.0),
        (S.P_IM, lim.p_im, 1e4),
        (S.P_EM, lim.p_em, 1e4),
        (S.W_TC, lim.w_tc, 500.0),
    ):
        g += [(lo - z[i]) / scale, (z[i] - hi) / scale]
    g += [(lim.theta_net[0] - net) / 0.05, (net - lim.theta_net[1]) / 0.05]
    g += [
        (lim.w_w_rel[0] * w_w0 - z[S.W_W]) / 0.1,
        (z[S.W_W] - lim.w_w_rel[1] * w_w0) / 0.1,
    ]
    return g


def _outside(x: Any, lo: float, hi: float, ops: Any) -> Any:
    return ops.fmax(lo - x, x - hi)


# Physical reasons to end a shift: (reason, margin(z, ops)); the shift fails where margin > 0.
STATE_CHECKS: tuple[tuple[str, Callable[[Any, Any], Any]], ...] = (
    ("stall: engine speed below 50 rad/s", lambda z, ops: 50.0 - z[S.W_E]),
    ("engine overspeed: above 300 rad/s", lambda z, ops: z[S.W_E] - 300.0),
    ("turbocharger speed out of range", lambda z, ops: _outside(z[S.W_TC], 100.0, 25e3, ops)),
    (
        "manifold pressure out of the model's range",
        lambda z, ops: ops.fmax(
            _outside(z[S.P_IM], 2e4, 8e5, ops), _outside(z[S.P_EM], 2e4, 8e5, ops)
        ),
    ),
    (
        "driveshaft overload: net twist beyond 1 rad",
        lambda z, ops: _outside(z[S.TH_TW] - z[S.TH_BL], -1.0, 1.0, ops),
    ),
)
