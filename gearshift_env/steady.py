"""Steady operating points: the computed start and target states of a scenario.

A shift starts and ends stationary ([P] eq. 28, xdot(t0) = xdot(tf) = 0) with u_wg = 0 and
P_gen = 0 (charge sustaining). For a given engine speed and engaged gear, Newton's method on the
model's own dynamics finds p_im, p_em, omega_tc, the net shaft twist and the fuel u_mf that make
every derivative zero. In contact the smooth switch kappa is never exactly 0, so the backlash is
placed just past the contact on the drive side (+beta/2 in traction, -beta/2 coasting), where
its creep kappa * (k/b) * twist is below ``CREEP_TOL``. Coasting, the steady fuel is what holds
the engine's drag torque to the road's push (the engine braking on little fuel); a slope that
would need less than zero fuel is refused (it would need the generator braking at the start).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .model import state as S
from .model.driveline import kappa, road_load
from .model.engine import engine, power_limit
from .model.params import Params
from .model.phases import PHASES, Phase, PhaseSpec, rhs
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
    """Backlash position in contact: past the drive side's contact +-beta/2 until the creep is
    below ``CREEP_TOL``."""
    beta = sc.beta(p)
    rate = abs(net_twist) * p.driveline.k_ds / p.driveline.b_ds
    lo, hi = 0.0, beta
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        creep = kappa(beta / 2.0 + mid, beta, p.backlash, FLOAT) * rate
        lo, hi = (lo, mid) if creep <= CREEP_TOL else (mid, hi)
    return sc.drive * (beta / 2.0 + hi)


def _newton(
    w_e: float, spec: PhaseSpec, p: Params, sc: Scenario, free_grade: bool = False
) -> tuple[np.ndarray, float, float]:
    """Newton on the stationarity of the five rates at ``w_e`` in ``spec``'s gear.

    Unknowns p_im, p_em, omega_tc, the net twist and u_mf; with ``free_grade`` the grade
    instead of u_mf, the engine at zero fuel (its drag alone). Returns (z, u_mf or the grade,
    the largest scaled residual; nan where Newton left the model's domain).
    """
    i_g = sc.i_g1 if spec.gear == 1 else sc.i_g2
    w_w = w_e / (i_g * p.driveline.i_fd)
    m_load = road_load(w_w, p, sc, FLOAT)
    loaded, light = (1.5e5, 1.5e5, 7000.0, 50.0), (1.05e5, 1.1e5, 3000.0, 5.0)
    starts = [loaded, light] if sc.drive > 0 else [light, loaded]  # p_im, p_em, w_tc, u_mf
    scale = _UNKNOWN_SCALE if not free_grade else np.array([1e5, 1e5, 1e4, 0.01, 0.1])
    best: tuple[np.ndarray, float, float] | None = None
    for start in starts:
        fourth = sc.grade if free_grade else start[3]
        guess = np.array([*start[:3], fourth, m_load / p.driveline.k_ds])
        found = _newton_from(guess, scale, w_e, w_w, i_g, spec, p, sc, free_grade)
        if found[2] < 1e-8:
            return found
        best = found if best is None or not best[2] <= found[2] else best
    assert best is not None
    return best


def _newton_from(
    guess: np.ndarray,
    scale: np.ndarray,
    w_e: float,
    w_w: float,
    i_g: float,
    spec: PhaseSpec,
    p: Params,
    sc: Scenario,
    free_grade: bool,
) -> tuple[np.ndarray, float, float]:
    """``_newton`` from one guess of the unknowns."""
    theta_bl = contact_offset(guess[4], p, sc)

    def state(v: np.ndarray) -> list[float]:
        z = [0.0] * S.N_Z
        z[S.W_E], z[S.P_IM], z[S.P_EM], z[S.W_TC] = w_e, v[0], v[1], v[2]
        z[S.W_TR] = w_e / i_g
        z[S.TH_BL] = theta_bl
        z[S.TH_TW] = theta_bl + v[4]
        z[S.W_W] = w_w
        return z

    def inputs(v: np.ndarray) -> tuple[list[float], Scenario]:
        if free_grade:
            return [0.0, 0.0, 0.0], dataclasses.replace(sc, grade=float(v[3]))
        return [v[3], 0.0, 0.0], sc

    def residual(v: np.ndarray) -> np.ndarray:
        u, scv = inputs(v)
        try:
            with np.errstate(all="raise"):
                d = rhs(spec, state(v), u, p, scv, FLOAT)
        except (ValueError, OverflowError, ZeroDivisionError, TypeError, FloatingPointError):
            return np.full(5, np.nan)  # outside the model's domain (a Newton trial point)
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
            dv[j] = 1e-7 * scale[j]
            jac[:, j] = (residual(v + dv) - residual(v - dv)) / (2 * dv[j])
        if not np.all(np.isfinite(jac)):
            break
        v = v + np.linalg.solve(jac, -r)
        if not np.all(np.isfinite(v)):
            break
        theta_bl = contact_offset(v[4], p, sc)
    worst = float(np.max(np.abs(residual(v)))) if np.all(np.isfinite(v)) else float("nan")
    return np.array(state(v)), float(v[3]), worst


def steepest_coasting_grade(w_e: float, phase: Phase, p: Params, sc: Scenario) -> float:
    """The steepest downgrade [rad] on which the engine's drag at zero fuel holds ``w_e``."""
    _, grade, worst = _newton(w_e, PHASES[phase], p, sc, free_grade=True)
    if not worst < 1e-8:
        raise ValueError(f"scenario {sc}: no zero-fuel coasting point at {w_e:.1f} rad/s")
    return grade


def steady_state(w_e: float, phase: Phase, p: Params, sc: Scenario) -> SteadyState:
    """Stationary point at engine speed ``w_e`` in the gear of ``phase`` (TORQUE or ACCEL).

    Raises ``ValueError`` if the road load is on the wrong side for the scenario's family, if
    Newton fails or the point breaks the fuel, smoke or power limits.
    """
    spec = PHASES[phase]
    i_g = sc.i_g1 if spec.gear == 1 else sc.i_g2
    m_load = road_load(w_e / (i_g * p.driveline.i_fd), p, sc, FLOAT)
    if not sc.drive * m_load > 0:
        side = "traction (road load > 0)" if sc.drive > 0 else "coasting (road load < 0)"
        raise ValueError(
            f"invalid scenario grade = {sc.grade!r}: the {sc.family} family shifts in {side}, "
            f"but the road load at {w_e:.1f} rad/s in the {spec.label} phase is {m_load:.0f} N m"
        )
    z, fuel, worst = _newton(w_e, spec, p, sc)
    u = np.array([fuel, 0.0, 0.0])
    if sc.drive < 0 and not (worst < 1e-8 and fuel >= 0.0):
        steepest = steepest_coasting_grade(w_e, phase, p, sc)
        raise ValueError(
            f"invalid scenario grade = {sc.grade!r}: coasting at {w_e:.1f} rad/s in the "
            f"{spec.label} phase, the engine's drag at zero fuel holds the vehicle on downgrades "
            f"down to grade = {steepest:.4f} only (the model has no service brake)"
        )
    if not worst < 1e-8:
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
