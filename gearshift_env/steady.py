"""Steady operating points: the computed start and target states of a scenario.

A shift starts and ends stationary ([P] eq. 28, xdot(t0) = xdot(tf) = 0) with u_wg = 0 and
P_gen = 0 (charge sustaining). For a given engine speed and engaged gear, Newton's method on the
model's own dynamics finds p_im, p_em, omega_tc, the net shaft twist and the fuel u_mf that make
every derivative zero. In contact the smooth switch kappa is never exactly 0, so the backlash is
placed just past the contact, where its creep kappa * (k/b) * twist is below ``CREEP_TOL``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import state as S
from .model.driveline import kappa, road_load
from .model.engine import engine, power_limit
from .model.params import Params
from .model.phases import PHASES, Phase, rhs
from .model.scenario import Scenario
from .ops import FLOAT

CREEP_TOL = 1e-9  # rad/s, largest backlash creep accepted as "stationary" in contact
_UNKNOWN_SCALE = np.array([1e5, 1e5, 1e4, 50.0, 0.1])  # p_im, p_em, w_tc, u_mf, net twist
_RESIDUAL_SCALE = np.array([1e5, 1e5, 1e4, 1.0, 0.1])  # dp_im, dp_em, dw_tc, dw_e, dw_w


@dataclass(frozen=True, slots=True)
class SteadyState:
    """A stationary point: state z (10 components, fuel quadrature 0) and the controls."""

    z: np.ndarray
    u: np.ndarray
    max_rate: float  # largest |dz/dt| of the physical states at (z, u), SI units


def contact_offset(net_twist: float, p: Params, sc: Scenario) -> float:
    """Backlash position in contact: past +beta/2 until the creep is below ``CREEP_TOL``."""
    beta = sc.beta(p)
    rate = abs(net_twist) * p.driveline.k_ds / p.driveline.b_ds
    lo, hi = 0.0, beta
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        creep = kappa(beta / 2.0 + mid, beta, p.backlash, FLOAT) * rate
        lo, hi = (lo, mid) if creep <= CREEP_TOL else (mid, hi)
    return beta / 2.0 + hi


def steady_state(w_e: float, phase: Phase, p: Params, sc: Scenario) -> SteadyState:
    """Stationary point at engine speed ``w_e`` in the gear of ``phase`` (TORQUE or ACCEL).

    Raises ``ValueError`` if Newton fails or the point breaks the smoke or power limits.
    """
    spec = PHASES[phase]
    i_g = sc.i_g1 if spec.gear == 1 else sc.i_g2
    w_w = w_e / (i_g * p.driveline.i_fd)
    m_load = road_load(w_w, p, sc, FLOAT)
    if not m_load > 0:
        raise ValueError(
            f"scenario {sc}: road load {m_load:.0f} N m <= 0; an up-shift here starts in "
            "traction (grade must exceed -c_r)"
        )
    guess = np.array([1.5e5, 1.5e5, 7000.0, 50.0, m_load / p.driveline.k_ds])
    theta_bl = contact_offset(guess[4], p, sc)

    def state(v: np.ndarray) -> list[float]:
        z = [0.0] * S.N_Z
        z[S.W_E], z[S.P_IM], z[S.P_EM], z[S.W_TC] = w_e, v[0], v[1], v[2]
        z[S.W_TR] = w_e / i_g
        z[S.TH_BL] = theta_bl
        z[S.TH_TW] = theta_bl + v[4]
        z[S.W_W] = w_w
        return z

    def residual(v: np.ndarray) -> np.ndarray:
        try:
            d = rhs(spec, state(v), [v[3], 0.0, 0.0], p, sc, FLOAT)
        except (ValueError, OverflowError, ZeroDivisionError, TypeError):
            return np.full(5, np.nan)  # outside the model's domain
        r = np.array([d[S.P_IM], d[S.P_EM], d[S.W_TC], d[S.W_E], d[S.W_W]])
        return r / _RESIDUAL_SCALE

    v = guess
    for _ in range(50):
        r = residual(v)
        if np.max(np.abs(r)) < 1e-13:
            break
        jac = np.empty((5, 5))
        for j in range(5):
            dv = np.zeros(5)
            dv[j] = 1e-7 * _UNKNOWN_SCALE[j]
            jac[:, j] = (residual(v + dv) - residual(v - dv)) / (2 * dv[j])
        if not np.all(np.isfinite(jac)):
            break
        step = np.linalg.solve(jac, -r)
        v = v + step
        if not np.all(np.isfinite(v)):
            break
        theta_bl = contact_offset(v[4], p, sc)
    z = np.array(state(v))
    u = np.array([v[3], 0.0, 0.0])
    if not (np.all(np.isfinite(z)) and np.max(np.abs(residual(v))) < 1e-8):
        raise ValueError(
            f"scenario {sc}: no steady state found at w_e = {w_e:.2f} rad/s in "
            f"the {spec.label} phase (beyond the engine's power or smoke limit?)"
        )
    d = np.array(rhs(spec, z.tolist(), u.tolist(), p, sc, FLOAT))
    max_rate = float(np.max(np.abs(d[: S.N_X - 1])))  # E_gen rate is P_gen = 0
    out = engine(z[S.W_E], z[S.P_IM], z[S.P_EM], z[S.W_TC], u[0], 0.0, p.engine, FLOAT)
    if not 0.0 <= u[0] <= p.limits.u_mf[1] or out.phi > 1.0 / p.engine.lambda_min + 1e-9:
        raise ValueError(
            f"scenario {sc}: the steady state at {w_e:.1f} rad/s needs u_mf = {u[0]:.1f} "
            f"mg/cycle (phi = {out.phi:.3f}), beyond the fuel or smoke limit"
        )
    if out.p_e > power_limit(w_e, p.limits, FLOAT):
        raise ValueError(
            f"scenario {sc}: the steady state needs {out.p_e / 1e3:.0f} kW, "
            "beyond the engine power limit"
        )
    return SteadyState(z=z, u=u, max_rate=max_rate)


@dataclass(frozen=True, slots=True)
class Boundary:
    """Start and target of a shift, both computed."""

    start: SteadyState
    target: SteadyState


def shift_boundary(p: Params, sc: Scenario) -> Boundary:
    """Start (old gear, omega_e0) and target (new gear, omega_e0 i_g2/i_g1) steady states."""
    return Boundary(
        start=steady_state(sc.w_e0, Phase.TORQUE, p, sc),
        target=steady_state(sc.w_e_final(), Phase.ACCEL, p, sc),
    )
