"""What one env step inside a phase computes, once for every backend that runs it.

``step_outputs`` composes, from the shared model functions, everything a step of ``dt`` that
stays inside phase k produces: the action map (``observation.command``), the limiters
(``actuators.limit_controls``), the RK4 substeps with first-order-hold controls
(``integrate.rk4_interval``, substep count of ``integrate.substeps``), the running cost
(``cost.running_cost``), the path constraints at the step end (``constraints.path_constraints``),
which controls a limiter changed (``actuators.limited_flags``), the phase's end-condition
residuals at the step end, the state map into the next phase (``phases.enter``) and the next
phase's residuals there (the shaped reward's potential, ``reward.potential``), the state checks
(``constraints.STATE_CHECKS``) and the observation (``observation.observation``) for both
outcomes of the step. Whether the phase ends, what the residuals cost and the bookkeeping are
``episode``'s rules.

Its consumers: the compiled C step (``kernel``: traced with CasADi symbols) and the JAX twin
(``gearshift_env.twin``: evaluated with ``jax.numpy``). Both read and write the row layouts
``IN`` and ``OUT`` below (float64).
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

from .model import state as S
from .model.actuators import limit_controls, limited_flags
from .model.constraints import STATE_CHECKS, path_constraints
from .model.cost import running_cost
from .model.integrate import rk4_interval, substeps
from .model.params import Params
from .model.phases import PHASES, PhaseSpec, enter, rhs
from .model.scenario import NUMERIC_FIELDS, Form, Scenario, scenario_of
from .observation import N_OBS, command, control_box, observation
from .ops import Ops

WEIGHT_FIELDS = ("jerk", "fuel", "time")
MAX_CONDITIONS = max(len(spec.end_conditions) for spec in PHASES)


def _layout(*sizes: tuple[str, int]) -> tuple[dict[str, slice], int]:
    out, k = {}, 0
    for name, n in sizes:
        out[name] = slice(k, k + n)
        k += n
    return out, k


IN, N_IN = _layout(
    ("z", S.N_Z),
    ("u", S.N_U),  # applied controls at the step start
    ("action", S.N_U),  # the env's action: the command for the step end in [-1, 1]^3
    ("t", 1),  # time of the shift at the step start [s]
    ("t_phase", 1),  # time in the phase at the step start [s]
    ("scenario", len(NUMERIC_FIELDS)),
    ("w", 3),  # weights jerk, fuel, time
    ("t_end", 1),  # end of the schedule [s] (the observation's time left)
)
N_DYNAMIC = IN["t_phase"].stop  # z, u, action, t, t_phase: what changes from step to step

OUT, N_OUT = _layout(
    ("z", S.N_Z),  # state at the step end (before any phase change)
    ("z_next", S.N_Z),  # the same state mapped into the next phase (phases.enter)
    ("u", S.N_U),  # applied controls at the step end
    ("jerk", 1),
    ("fuel", 1),  # kg
    ("cost", 1),  # running cost of the step
    ("violation", 1),  # sum of the positive parts of the scaled path constraints
    ("limited", S.N_U),  # 1.0 where a limiter changed the command
    ("residuals", MAX_CONDITIONS),  # end conditions of the phase at the step end (padded)
    ("residuals_next", MAX_CONDITIONS),  # the next phase's at z_next (the shaped reward's)
    ("margins", len(STATE_CHECKS)),  # > 0: the state check failed
    ("finite", 1),  # sum of the state and the jerk: NaN or inf when anything left the domain
    ("obs", N_OBS),  # observation after the step if the phase goes on
    ("obs_next", N_OBS),  # observation after the step if the next phase starts
)
OBS_ROWS = OUT["obs"].start  # the batch stores OUT[OBS_ROWS:] env by env (observation_rows)


def _entries(row: Any, part: slice) -> list[Any]:
    return [row[i] for i in range(part.start, part.stop)]


def _padded(
    spec: PhaseSpec, z: Any, u: Any, zdot: Any, params: Params, sc: Scenario, ops: Ops
) -> list[Any]:
    """The end-condition residuals of ``spec`` at (z, u), padded to ``MAX_CONDITIONS``."""
    residuals = [c.residual(z, u, zdot, params, sc, ops) for c in spec.end_conditions]
    return residuals + [0.0] * (MAX_CONDITIONS - len(residuals))


# what a step needs only where its phase ends (and the shaped reward's residuals every step):
# the JAX twin computes them only then (``end_parts``); the C kernel always (``step_outputs``)
END_PARTS = ("z_next", "residuals", "residuals_next", "obs_next")


def step_parts(
    k: int,
    row: Any,
    params: Params,
    dt: float,
    h_max: float,
    h_lash: float,
    form: Form,
    ops: Ops,
) -> tuple[dict[str, list[Any]], tuple[Any, ...]]:
    """One env step inside phase ``k`` from a row of ``IN`` (numbers or symbols): the entries
    of ``OUT`` but ``END_PARTS``, by name, and what ``end_parts`` needs of the step."""
    spec = PHASES[k]
    z, u0 = ops.stack(_entries(row, IN["z"])), ops.stack(_entries(row, IN["u"]))
    cmd = command(_entries(row, IN["action"]), control_box(params), ops)
    sc = scenario_of(_entries(row, IN["scenario"]), form)
    t, t_phase, t_end = row[IN["t"].start], row[IN["t_phase"].start], row[IN["t_end"].start]
    t_left = t_end - (t + dt)
    w = SimpleNamespace(**dict(zip(WEIGHT_FIELDS, _entries(row, IN["w"]), strict=True)))

    u1 = limit_controls(cmd, u0, z, dt, params, ops)
    z_end, jerk = rk4_interval(
        spec, z, u0, u1, dt, substeps(spec, dt, h_max, h_lash), params, sc, ops
    )
    fuel = z_end[S.M_FUEL] - z[S.M_FUEL]
    g = path_constraints(z_end, u1, params, sc, ops)
    finite = jerk
    for i in range(S.N_Z):
        finite = finite + z_end[i]
    parts = {
        "z": [z_end[i] for i in range(S.N_Z)],
        "u": [u1[i] for i in range(S.N_U)],
        "jerk": [jerk],
        "fuel": [fuel],
        "cost": [running_cost(jerk, fuel, dt, w)],
        "violation": [sum(ops.fmax(gi, 0.0) for gi in g)],
        "limited": list(limited_flags(cmd, u1, params, ops)),
        "margins": [margin(z_end, ops) for _, margin in STATE_CHECKS],
        "finite": [finite],
        "obs": observation(z_end, u1, k, t_phase + dt, t_left, sc, params, ops),
    }
    return parts, (z_end, u1, t_left, sc)


def end_parts(k: int, at: tuple[Any, ...], params: Params, ops: Ops) -> dict[str, list[Any]]:
    """The ``END_PARTS`` of a step of phase ``k`` ending at ``at`` (``step_parts``'): the
    phase's end-condition residuals, the state mapped into the next phase (``phases.enter``),
    the next phase's residuals there and the observation if the next phase starts."""
    z_end, u1, t_left, sc = at
    spec = PHASES[k]
    zdot = rhs(spec, z_end, u1, params, sc, ops)
    residuals = _padded(spec, z_end, u1, zdot, params, sc, ops)
    if k + 1 < len(PHASES):
        after = PHASES[k + 1]
        z_next = enter(after, z_end, params, sc, ops)
        zdot_next = rhs(after, z_next, u1, params, sc, ops)
        residuals_next = _padded(after, z_next, u1, zdot_next, params, sc, ops)
    else:
        z_next, residuals_next = z_end, [0.0] * MAX_CONDITIONS
    return {
        "z_next": [z_next[i] for i in range(S.N_Z)],
        "residuals": residuals,
        "residuals_next": residuals_next,
        "obs_next": observation(z_next, u1, k + 1, 0.0, t_left, sc, params, ops),
    }


def flatten(parts: dict[str, list[Any]]) -> list[Any]:
    """Entries by ``OUT`` name as one list in ``OUT``'s order."""
    out = [v for name in OUT for v in parts[name]]
    assert len(out) == N_OUT
    return out


def step_outputs(
    k: int,
    row: Any,
    params: Params,
    dt: float,
    h_max: float,
    h_lash: float,
    form: Form,
    ops: Ops,
) -> list[Any]:
    """One env step inside phase ``k`` from a row of ``IN`` (numbers or symbols): the ``N_OUT``
    entries of ``OUT``, in order, as a list of scalars of the backend of ``ops``."""
    parts, at = step_parts(k, row, params, dt, h_max, h_lash, form, ops)
    return flatten({**parts, **end_parts(k, at, params, ops)})
