"""Fixed-step RK4 over one control interval, with the jerk of eq. (24) accumulated.

Controls are first-order-hold: linear from ``u_a`` to ``u_b`` over the interval, so that the
applied controls are continuous and the jerk d(alpha_tr)/dt is finite. The jerk integral is the
squared slope of alpha_tr = d omega_tr/dt between RK4 nodes, summed: sum (d alpha)^2 / h, a
first-order quadrature of eq. (24) that the env and the OCP share exactly.
"""

from __future__ import annotations

from typing import Any

from . import state as S
from .params import Params
from .phases import PhaseSpec, rhs
from .scenario import Scenario

H_MAX = 0.002  # s, RK4 substep of the smooth phases
H_LASH = 0.0005  # s, RK4 substep of the backlash traverse


def substeps(spec: PhaseSpec, length: float, h_max: float = H_MAX, h_lash: float = H_LASH) -> int:
    """Number of RK4 substeps for a stretch of a phase (the step-size rule of env and OCP).

    h_max = 2 ms keeps h |lambda| <= 0.6 for the genset and driveline eigenvalues (params.md
    4.3: |lambda| <= 275 1/s). Crossing the lash, theta_bl hits the contact edge at up to
    ~5 rad/s, where kappa falls from 1 to 0 within ~1e-3 rad: the local eigenvalue
    (dkappa/dtheta) * drive reaches ~3e3 1/s, and at h = 2 ms RK4 lands on a false, deeply
    penetrated contact (numerics-and-benchmarks.md 4.4). h_lash = 0.5 ms is converged there.
    """
    h = min(h_max, h_lash) if spec.crosses_lash else h_max
    return max(1, -int(-(length / h - 1e-9) // 1))  # ceil without math


def _axpy(ops: Any, z: Any, h: Any, k: Any) -> Any:
    return ops.stack([z[i] + h * k[i] for i in range(S.N_Z)])


def _lerp(ops: Any, u_a: Any, u_b: Any, s: float) -> Any:
    return ops.stack([u_a[i] + s * (u_b[i] - u_a[i]) for i in range(S.N_U)])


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

    4 n + 1 evaluations of the phase dynamics: the first stage of each substep gives alpha_tr at
    that node, one extra evaluation gives it at the end.
    """
    h = duration / n
    jerk = 0.0
    alpha_prev = None
    u1 = u_a
    for j in range(n):
        u0 = u1
        um = _lerp(ops, u_a, u_b, (j + 0.5) / n)
        u1 = _lerp(ops, u_a, u_b, (j + 1) / n) if j + 1 < n else u_b
        k1 = rhs(spec, z, u0, p, sc, ops)
        if alpha_prev is not None:
            jerk = jerk + (k1[S.W_TR] - alpha_prev) ** 2 / h
        alpha_prev = k1[S.W_TR]
        k2 = rhs(spec, _axpy(ops, z, h / 2, k1), um, p, sc, ops)
        k3 = rhs(spec, _axpy(ops, z, h / 2, k2), um, p, sc, ops)
        k4 = rhs(spec, _axpy(ops, z, h, k3), u1, p, sc, ops)
        z = ops.stack(
            [z[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) for i in range(S.N_Z)]
        )
    alpha_end = rhs(spec, z, u_b, p, sc, ops)[S.W_TR]
    jerk = jerk + (alpha_end - alpha_prev) ** 2 / h
    return z, jerk
