"""Fixed-step RK4 over one control interval, with the jerk of eq. (24) accumulated.

Controls are first-order-hold: linear from ``u_a`` to ``u_b`` over the interval, so that the
applied controls are continuous and the jerk d(alpha_tr)/dt is finite. The jerk integral is
taken substep by substep: alpha_tr = d omega_tr/dt at the substep's two ends and at its
midpoint (the state there by cubic Hermite interpolation of the step) define a quadratic, whose
squared slope is integrated exactly, ((a1 - a0)^2 + 4/3 (a0 - 2 a_m + a1)^2) / h. The quadrature
is of fourth order; the env and the OCP share it exactly.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from . import state as S
from .params import Params
from .phases import PhaseSpec, rhs
from .scenario import Scenario

H_MAX = 0.002  # s, RK4 substep of the smooth phases
H_LASH = 0.00025  # s, RK4 substep of the backlash traverse


def substeps(spec: PhaseSpec, length: float, h_max: float = H_MAX, h_lash: float = H_LASH) -> int:
    """Number of RK4 substeps for a stretch of a phase (the step-size rule of env and OCP).

    h_max = 2 ms keeps h |lambda| <= 0.6 for the genset and driveline eigenvalues
    (|lambda| <= 275 1/s, docs/numerics.md). Crossing the lash, theta_bl hits the contact edge at
    up to ~5 rad/s, where kappa falls from 1 to 0 within ~1e-3 rad: the local eigenvalue
    (dkappa/dtheta) * drive reaches ~3e3 1/s, and at h = 2 ms RK4 lands on a false, deeply
    penetrated contact (docs/numerics.md). At h_lash = 0.5 ms a given shift is
    converged, but an optimum solved at that step is not (its J* is 4.8 % below the same controls
    replayed at finer steps: the OCP finds the step's error); h_lash = 0.25 ms.
    """
    h = min(h_max, h_lash) if spec.crosses_lash else h_max
    return max(1, -int(-(length / h - 1e-9) // 1))  # ceil without math


def _axpy(ops: Any, z: Any, h: Any, k: Any) -> Any:
    return ops.stack([z[i] + h * k[i] for i in range(S.N_Z)])


def _size(v: Any) -> int:
    """The number of entries of a vector of any backend (a list, an array, a CasADi matrix)."""
    return int(v.numel()) if hasattr(v, "numel") else len(v)


def _lerp(ops: Any, u_a: Any, u_b: Any, s: float) -> Any:
    return ops.stack([u_a[i] + s * (u_b[i] - u_a[i]) for i in range(_size(u_a))])


def _hermite_midpoint(ops: Any, z0: Any, f0: Any, z1: Any, f1: Any, h: Any) -> Any:
    """The state halfway through a step from its end values and slopes (cubic Hermite)."""
    return ops.stack([(z0[i] + z1[i]) / 2 + h / 8 * (f0[i] - f1[i]) for i in range(S.N_Z)])


_SQRT_4_3 = (4.0 / 3.0) ** 0.5


def jerk_residuals(a0: Any, a_mid: Any, a1: Any, h: Any, ops: Any) -> tuple[Any, Any]:
    """The jerk of eq. (24) over one substep as a sum of two squares: for the quadratic p
    through (0, a0), (h/2, a_mid), (h, a1), the integral of (dp/dt)^2 over [0, h] is
    r1^2 + r2^2 with r1 = (a1 - a0) / sqrt(h) and r2 = sqrt(4/3) (a0 - 2 a_mid + a1) / sqrt(h)
    (the residuals a Gauss-Newton Hessian of the OCP is built from)."""
    root = ops.sqrt(h)
    return (a1 - a0) / root, _SQRT_4_3 * (a0 - 2.0 * a_mid + a1) / root


def squared(residuals: Any) -> Any:
    """The jerk of one substep from its residuals: their sum of squares."""
    return sum(r * r for r in residuals)


def rk4_substep(
    spec: PhaseSpec,
    z: Any,
    k1: Any,
    u_mid: Any,
    u_end: Any,
    h: Any,
    p: Params,
    sc: Scenario,
    ops: Any,
) -> tuple[Any, Any, tuple[Any, Any]]:
    """One RK4 substep of length h from z, whose slope k1 = rhs(z) is given; return
    (z_end, slope at z_end, the jerk residuals of the substep, ``jerk_residuals``).

    Five evaluations of the phase dynamics: three RK4 stages, the slope at the end (the next
    substep's k1 and alpha_tr there) and one at the Hermite midpoint for the jerk.
    """
    k2 = rhs(spec, _axpy(ops, z, h / 2, k1), u_mid, p, sc, ops)
    k3 = rhs(spec, _axpy(ops, z, h / 2, k2), u_mid, p, sc, ops)
    k4 = rhs(spec, _axpy(ops, z, h, k3), u_end, p, sc, ops)
    z1 = ops.stack(
        [z[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) for i in range(S.N_Z)]
    )
    f1 = rhs(spec, z1, u_end, p, sc, ops)
    a_mid = rhs(spec, _hermite_midpoint(ops, z, k1, z1, f1, h), u_mid, p, sc, ops)[S.W_TR]
    return z1, f1, jerk_residuals(k1[S.W_TR], a_mid, f1[S.W_TR], h, ops)


def substep_controls(ops: Any, u_a: Any, u_b: Any, n: int, j: Any) -> tuple[Any, Any]:
    """The first-order-hold controls at the midpoint and the end of substep j of n (j an int,
    or a traced loop index of ``ops.loop``); the last substep ends exactly at ``u_b``."""
    if isinstance(j, int):
        u_end = _lerp(ops, u_a, u_b, (j + 1) / n) if j + 1 < n else u_b
    else:
        inner, early = j + 1 < n, _lerp(ops, u_a, u_b, (j + 1) / n)
        u_end = ops.stack([ops.if_else(inner, early[i], u_b[i]) for i in range(_size(u_a))])
    return _lerp(ops, u_a, u_b, (j + 0.5) / n), u_end


def rk4_chain(
    z: Any,
    u_a: Any,
    u_b: Any,
    duration: Any,
    n: int,
    slope: Callable[[Any, Any], Any],
    step: Callable[[Any, Any, Any, Any, Any], tuple[Any, Any, Any]],
    ops: Any,
) -> tuple[Any, Any]:
    """``n`` substeps ``step(z, k1, u_mid, u_end, h)`` from z with k1 = ``slope(z, u_a)``;
    return (z_end, jerk). ``rk4_interval`` with the substep given as a callable (the OCP passes
    one compiled function for all substeps); ``step`` returns the substep's jerk residuals."""
    h = duration / n

    def substep(j: Any, carry: tuple[Any, Any, Any]) -> tuple[Any, Any, Any]:
        z, k1, jerk = carry
        u_mid, u_end = substep_controls(ops, u_a, u_b, n, j)
        z, k1, residuals = step(z, k1, u_mid, u_end, h)
        return z, k1, jerk + squared(residuals)

    z, _, jerk = ops.loop(n, substep, (z, slope(z, u_a), 0.0))
    return z, jerk


def rk4_interval(
    spec: PhaseSpec,
    z: Any,
    u_a: Any,
    u_b: Any,
    duration: Any,
    n: int,
    p: Params,
    sc: Scenario,
    ops: Any,
) -> tuple[Any, Any]:
    """Integrate one phase over ``duration`` with ``n`` RK4 substeps; return (z_end, jerk).

    5 n + 1 evaluations of the phase dynamics: ``rk4_substep`` n times after the slope at the
    start (the first stage of the next substep gives alpha_tr and the slope at each inner node).
    """
    return rk4_chain(
        z,
        u_a,
        u_b,
        duration,
        n,
        lambda z, u: rhs(spec, z, u, p, sc, ops),
        lambda z, k1, u_mid, u_end, h: rk4_substep(spec, z, k1, u_mid, u_end, h, p, sc, ops),
        ops,
    )
