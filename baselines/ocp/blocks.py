"""The shift's phases as blocks of the multi-phase NLP, from the shared model functions.

Each phase of the table (``model.phases.PHASES``) becomes a ``PhaseBlock`` whose functions are
the env's own: one RK4 substep (``model.integrate.rk4_substep``, with the env's first-order-hold
controls and substep count), the phase dynamics, the path constraints of eq. (29) and the
actuator limits the env enforces (``model.actuators``: smoke and power caps, both rate limits,
from the interval's start state, so that the env's limiter leaves an OCP control unchanged),
the phase-end conditions of eq. (28) scaled by their tolerances, and the state map at the
phase start. The cost is ``model.cost.running_cost``. The scenario, weights and start are
entries of the NLP's parameter vector (``config.N_PARAMS``).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from gearshift_env.casadi_ops import CASADI
from gearshift_env.model import state as S
from gearshift_env.model.actuators import fuel_limit_residuals, rate_room
from gearshift_env.model.constraints import path_constraints
from gearshift_env.model.cost import running_cost
from gearshift_env.model.integrate import rk4_substep
from gearshift_env.model.params import Params
from gearshift_env.model.phases import PhaseSpec, enter, rhs
from gearshift_env.model.scenario import Form

from .config import N_PARAMS, Grid, start_of, symbolic
from .nlp import PhaseBlock

# rows of the actuator limits, scaled: mg/cycle (smoke, peak), W (power curves), and the
# rate limits in units of one 4 ms step of the wastegate and of the generator at 100 rad/s
_FUEL_SCALES = (10.0, 10.0, 1e4, 1e4, 1e4)


def phase_block(
    spec: PhaseSpec,
    n: int,
    n_sub: int,
    prm: Params,
    form: Form,
    dt: float,
    closure_rows: bool = False,
) -> PhaseBlock:
    """The multiple-shooting block of one phase (``n`` intervals of ``n_sub`` substeps);
    ``closure_rows``: the lash's closure condition as a switch at the traverse's nodes; ``dt``:
    the grid's step, the rate rows' scale."""
    z, k1, ua, un = (
        ca.SX.sym(s, k) for s, k in (("z", S.N_Z), ("k1", S.N_Z), ("u_a", 3), ("u_n", 3))
    )
    um, ue, h, p = (
        ca.SX.sym("u_m", S.N_U),
        ca.SX.sym("u_e", S.N_U),
        ca.SX.sym("h"),
        ca.SX.sym("p", N_PARAMS),
    )
    _, sc = symbolic(p, form)
    name = spec.phase.name.lower()
    z1, f1, residuals = rk4_substep(spec, z, k1, um, ue, h, prm, sc, CASADI)
    step = ca.Function(f"step_{name}", [z, k1, um, ue, h, p], [z1, f1, ca.vertcat(*residuals)])
    slope = ca.Function(f"slope_{name}", [z, ua, p], [rhs(spec, z, ua, prm, sc, CASADI)])
    lim = prm.limits
    g_fuel = [
        r / k
        for r, k in zip(fuel_limit_residuals(un[S.U_MF], z, prm, CASADI), _FUEL_SCALES, strict=True)
    ]
    wg_room, gen_room = rate_room(z, h, prm)
    d_wg, d_gen = un[S.U_WG] - ua[S.U_WG], un[S.P_GEN] - ua[S.P_GEN]
    wg_scale, gen_scale = lim.c_wg * dt, lim.c_gen * 100.0 * dt
    node = ca.Function(
        f"node_{name}",
        [z, ua, un, h, p],
        [
            ca.vertcat(
                *path_constraints(z, ua, prm, sc, CASADI),
                *g_fuel,
                (d_wg - wg_room) / wg_scale,
                (-d_wg - wg_room) / wg_scale,
                (d_gen - gen_room) / gen_scale,
                (-d_gen - gen_room) / gen_scale,
            )
        ],
    )
    zdot = rhs(spec, z, ua, prm, sc, CASADI)
    conditions = [c for c in spec.end_conditions if not c.implied]
    switch = None
    if closure_rows and spec.crosses_lash:  # the traverse's one condition, at every node
        (lash,) = conditions
        switch = ca.Function(
            f"closed_{name}", [z, ua, p], [lash.residual(z, ua, zdot, prm, sc, CASADI) / lash.tol]
        )
    end = ca.Function(
        f"end_{name}",
        [z, ua, p],
        [ca.vertcat(*[c.residual(z, ua, zdot, prm, sc, CASADI) / c.tol for c in conditions])],
    )
    return PhaseBlock(
        name=spec.label,
        intervals=n,
        substeps=n_sub,
        step=step,
        slope=slope,
        node=node,
        end=end,
        end_kinds=tuple(c.kind_in(form) for c in conditions),
        enter=ca.Function(f"enter_{name}", [z, p], [enter(spec, z, prm, sc, CASADI)]),
        switch=switch,
    )


def shift_blocks(
    params: Params, grid: Grid, form: Form, closure_rows: bool = False
) -> list[PhaseBlock]:
    """The blocks of every phase on the grid."""
    return [
        phase_block(spec, n, k, params, form, grid.dt, closure_rows)
        for spec, n, k in zip(grid.specs, grid.intervals, grid.substeps(), strict=True)
    ]


def shift_functions(params: Params, form: Form) -> dict[str, ca.Function]:
    """The NLP-level functions: the start (from the parameters), the final node's path rows,
    the cost (``running_cost`` of a phase's jerk, state change and duration)."""
    p, z, u = ca.SX.sym("p", N_PARAMS), ca.SX.sym("z", S.N_Z), ca.SX.sym("u", S.N_U)
    w, sc = symbolic(p, form)
    jerk, dz, duration = ca.SX.sym("jerk"), ca.SX.sym("dz", S.N_Z), ca.SX.sym("duration")
    return {
        "start": ca.Function("start", [p], list(start_of(p))),
        "final": ca.Function(
            "final", [z, u, p], [ca.vertcat(*path_constraints(z, u, params, sc, CASADI))]
        ),
        "cost": ca.Function(
            "cost", [jerk, dz, duration, p], [running_cost(jerk, dz[S.M_FUEL], duration, w)]
        ),
    }


def control_bounds(params: Params) -> tuple[np.ndarray, np.ndarray]:
    """The box of the controls (physical units)."""
    lim = params.limits
    return (
        np.array([lim.u_mf[0], lim.u_wg[0], lim.p_gen[0]]),
        np.array([lim.u_mf[1], lim.u_wg[1], lim.p_gen[1]]),
    )


__all__ = ["control_bounds", "phase_block", "shift_blocks", "shift_functions"]
