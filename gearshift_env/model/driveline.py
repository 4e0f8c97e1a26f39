"""Driveline with a smooth backlash: [P] eqs. (7)-(23); the switch location: docs/model.md."""

from __future__ import annotations

from typing import Any

from .params import Backlash, Params
from .scenario import Scenario


def kappa(theta_bl: Any, beta: float, bl: Backlash, ops: Any) -> Any:
    """Smooth backlash switch, [P] eq. (11): ~1 inside the gap, ~0 in contact.

    ``bl.switch_at == "half"`` puts the tanh edges at +-beta/2, where the contacts are
    (assumption A1); ``"printed"`` keeps the +-beta of the printed equation.
    """
    edge = beta / 2.0 if bl.switch_at == "half" else beta
    window = 0.5 * ops.tanh(bl.psi1 * (theta_bl + edge)) - 0.5 * ops.tanh(
        bl.psi1 * (theta_bl - edge)
    )
    return ops.fmax(window, 0.0) ** bl.psi2


def road_load(w_w: Any, p: Params, sc: Scenario, ops: Any) -> Any:
    """Road load torque at the wheel [N m], [P] eq. (16) with the rolling term added and grade."""
    v = p.vehicle
    speed = w_w * v.r_w
    aero = 0.5 * v.rho_air * v.c_d * v.a_f * speed * speed
    grade = sc.m_veh * v.g * (v.c_r * ops.cos(sc.grade) + ops.sin(sc.grade))
    return v.r_w * (aero + grade)


def backlash_rate(
    theta_tw: Any, theta_bl: Any, dtheta_tw: Any, active: bool, beta: float, p: Params, ops: Any
) -> Any:
    """d theta_bl / dt: [P] eq. (10) when active (phases 1, 2, 3a), eq. (23) = 0 otherwise."""
    if not active:
        return 0.0 * theta_bl
    d = p.driveline
    k = kappa(theta_bl, beta, p.backlash, ops)
    return k * (dtheta_tw + d.k_ds / d.b_ds * (theta_tw - theta_bl))


def shaft_torque(theta_tw: Any, theta_bl: Any, dtheta_tw: Any, dtheta_bl: Any, p: Params) -> Any:
    """Driveshaft torque M_ds, [P] eq. (12)."""
    d = p.driveline
    return d.k_ds * (theta_tw - theta_bl) + d.b_ds * (dtheta_tw - dtheta_bl)
