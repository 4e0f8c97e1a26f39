"""What an engine controller enforces on the commanded controls ([P] eq. 29).

The env applies, and the OCP constrains, the same map from a command to the applied control:
the wastegate and the generator torque are rate limited (|du_wg/dt| <= c_wg,
|dP_gen/dt| / omega_e <= c_gen) and the fuel is capped by the smoke limiter (phi <= 1/lambda_min)
and the engine power limit. Like a sampled controller, the caps are computed from the state at
the start of the control interval and hold for the control value at its end.
"""

from __future__ import annotations

from typing import Any

from . import state as S
from .engine import (
    engine_torque,
    indicated_work,
    indicated_work_slope,
    loss_work,
    peak_torque_ratio,
    power_limit,
    power_limit_curves,
    smoke_limit_fuel,
)
from .params import PI, Params


def _clip(v: Any, lo: Any, hi: Any, ops: Any) -> Any:
    return ops.fmin(ops.fmax(v, lo), hi)


def power_limit_fuel(z: Any, p: Params, ops: Any, iterations: int = 4) -> Any:
    """Largest u_mf [mg/cycle] with P_e <= P_e,max(omega_e) at the state z.

    W_ig(u) is a cubic, increasing and concave up to its peak; Newton from u = 0 approaches the
    root from below, so every iterate keeps P_e below the limit.
    """
    e = p.engine
    w_e = z[S.W_E]
    u_max = p.limits.u_mf[1]
    u_start = ops.fmin(u_max, peak_torque_ratio(e) * w_e)
    work_needed = 4.0 * PI * power_limit(w_e, p.limits, ops) / w_e + loss_work(
        w_e, z[S.P_IM], z[S.P_EM], e
    )
    u = 0.0 * w_e
    for _ in range(iterations):
        slope = indicated_work_slope(u, w_e, e)
        u = ops.fmax(u - (indicated_work(u, w_e, e) - work_needed) / slope, 0.0)
        u = ops.fmin(u, u_start)
    feasible_at_start = indicated_work(u_start, w_e, e) <= work_needed
    return ops.if_else(feasible_at_start, u_max, u)


def fuel_cap(z: Any, p: Params, ops: Any) -> Any:
    """min(smoke limiter, power limiter, u_max) at the state z [mg/cycle]."""
    smoke = smoke_limit_fuel(z[S.W_E], z[S.P_IM], p.engine, ops)
    return ops.fmin(ops.fmin(smoke, power_limit_fuel(z, p, ops)), p.limits.u_mf[1])


def fuel_limit_residuals(u_mf: Any, z: Any, p: Params, ops: Any) -> list[Any]:
    """``fuel_cap`` as smooth inequalities (all <= 0 iff u_mf <= fuel_cap), for the OCP.

    [u_mf - smoke limit (mg/cycle), u_mf - efficiency-peak fuel (mg/cycle), P_e - each power
    limit curve (W)]. Below the peak P_e rises with u_mf, so P_e <= every curve there is the
    root that ``power_limit_fuel`` finds.
    """
    e = p.engine
    w_e = z[S.W_E]
    p_e = engine_torque(u_mf, w_e, z[S.P_IM], z[S.P_EM], e) * w_e
    return [
        u_mf - smoke_limit_fuel(w_e, z[S.P_IM], e, ops),
        u_mf - peak_torque_ratio(e) * w_e,
        *[p_e - curve for curve in power_limit_curves(w_e, p.limits)],
    ]


def rate_room(z: Any, dt: Any, p: Params) -> tuple[Any, Any]:
    """How far u_wg and P_gen may move in dt: c_wg dt and c_gen omega_e dt ([P] eq. 29)."""
    lim = p.limits
    return lim.c_wg * dt, lim.c_gen * z[S.W_E] * dt


def limit_controls(u_cmd: Any, u_prev: Any, z: Any, dt: Any, p: Params, ops: Any) -> Any:
    """The applied control at the end of an interval of length dt, from the command."""
    lim = p.limits
    u_mf = _clip(u_cmd[S.U_MF], lim.u_mf[0], fuel_cap(z, p, ops), ops)
    dwg, dgen = rate_room(z, dt, p)
    u_wg = _clip(
        _clip(u_cmd[S.U_WG], u_prev[S.U_WG] - dwg, u_prev[S.U_WG] + dwg, ops),
        lim.u_wg[0],
        lim.u_wg[1],
        ops,
    )
    p_gen = _clip(
        _clip(u_cmd[S.P_GEN], u_prev[S.P_GEN] - dgen, u_prev[S.P_GEN] + dgen, ops),
        lim.p_gen[0],
        lim.p_gen[1],
        ops,
    )
    return ops.stack([u_mf, u_wg, p_gen])


def limited_flags(u_cmd: Any, u_applied: Any, p: Params, ops: Any) -> list[Any]:
    """Per control, 1.0 where a limiter changed the applied value from the boxed command."""
    lim = p.limits
    boxes = (lim.u_mf, lim.u_wg, lim.p_gen)
    flags = []
    for i, (lo, hi) in enumerate(boxes):
        change = _clip(u_cmd[i], lo, hi, ops) - u_applied[i]
        flags.append(ops.if_else(ops.fmax(change, -change) > 1e-9 * max(1.0, abs(hi)), 1.0, 0.0))
    return flags
