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
    for j in range(n):
        u0 = _lerp(ops, u_a, u_b, j / n)
        um = _lerp(ops, u_a, u_b, (j + 0.5) / n)
        u1 = _lerp(ops, u_a, u_b, (j + 1) / n)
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
