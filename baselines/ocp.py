"""The paper's multi-phase gearshift OCPs (eq. 30): direct multiple shooting, RK4, IPOPT.

The transcription (``baselines.multiphase``) is fed the same phase table, dynamics, integrator,
step-size rule, actuator limits, path constraints, boundary conditions and cost as the simulator
and the env:

* every shooting interval is ``model.integrate.rk4_interval`` with first-order-hold controls and
  the env's RK4 substeps (each substep a call of one compiled ``rk4_substep``); on the default
  grid at the default durations each interval is one env step (4 ms), so a replay of the
  controls is the env's own rollout;
* the applied control at the end of an interval obeys what ``model.actuators.limit_controls``
  enforces in the env (smoke and power caps and the two rate limits, from the interval's start
  state), so the env's limiter leaves an OCP control unchanged;
* ``model.constraints.path_constraints`` <= 0 at every node, the phase-end ``Condition`` s of
  the table (scaled by their tolerances), ``model.phases.enter`` as the phase linkage;
* the objective is ``model.cost.running_cost`` summed over the intervals.

One NLP per grid serves all three problems and every scenario: the cost weights, the scenario
(gear pair, start speed, mass, grade, backlash size) and the computed steady start are NLP
parameters, and the phase durations are decision variables that the fixed-duration problems pin
by their bounds. Compiled once (``baselines.codegen``), it is reused by every solve.
"""

from __future__ import annotations

import dataclasses
import math
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import casadi as ca
import numpy as np

from gearshift_env.casadi_ops import CASADI
from gearshift_env.files import write_with
from gearshift_env.model import state as S
from gearshift_env.model.actuators import fuel_limit_residuals, rate_room
from gearshift_env.model.constraints import path_constraints
from gearshift_env.model.cost import MIN_JERK, MIN_TIME, Weights, running_cost
from gearshift_env.model.integrate import (
    H_LASH,
    H_MAX,
    rk4_chain,
    rk4_substep,
    substeps,
)
from gearshift_env.model.params import Params, validate
from gearshift_env.model.phases import PHASES, Phase, PhaseSpec, enter, rhs
from gearshift_env.model.scenario import (
    NUMERIC_FIELDS,
    Form,
    Scenario,
    scenario_numbers,
    scenario_of,
    validate_scenario,
)
from gearshift_env.model.schedule import DT, Schedule
from gearshift_env.steady import shift_boundary

from .multiphase import MultiPhaseNlp, NlpResult, PhaseBlock, Progress
from .stages import StageNlp

if TYPE_CHECKING:
    from .heuristic import Gains

PROBLEMS = ("min-time", "min-jerk", "min-jerk-fuel")
SOLVERS = ("ipopt", "fatrop", "ipopt-stages")
# The objective scale IPOPT works with, the same from every start. IPOPT's own (gradient-based)
# factor is one of the start: 0.0028 from the heuristic guess of a jerk problem, 1 from a warm
# start near an optimum, so that the same tolerance stopped the default min-jerk solve at cost
# 15.04 (dual infeasibility 2.3e-3 in cost units) and held its jerk + fuel continuation to
# 1e-5, where it crept for hundreds of iterations. At 0.03 (dual infeasibility <= 3.3e-4) the
# polish takes the default min-jerk optimum on to 14.89 in 55 iterations and the jerk + fuel
# problem converges in 15 (README, Optimal control); the minimum-time problem keeps the
# factor 1 that its guess gives it.
OBJECTIVE_SCALE = {"min-time": 1.0, "min-jerk": 0.03, "min-jerk-fuel": 0.03}

Z_SCALE = np.array([100.0, 1e5, 1e5, 1e4, 10.0, 0.01, 0.01, 10.0, 1e4, 1e-3])
U_SCALE = np.array([100.0, 1.0, 1e5])

# the NLP parameter vector: cost weights, scenario numbers, start state and controls
WEIGHT_PARAMS = ("jerk", "fuel", "time")
SCENARIO_PARAMS = NUMERIC_FIELDS
N_PARAMS = len(WEIGHT_PARAMS) + len(SCENARIO_PARAMS) + S.N_Z + S.N_U


@dataclass(frozen=True, slots=True, kw_only=True)
class Grid:
    """The shooting grid: intervals per phase and the longest durations the phases may take.

    The longest duration fixes each phase's RK4 substeps (the env's rule applied to its longest
    interval). From ``first_phase`` on (a shrinking-horizon re-solve starts mid-shift).
    """

    # default: the env's step grid over the schedule's fixed durations (175/75/50/100)
    intervals: tuple[int, ...] = tuple(round(d / DT) for d in Schedule().durations)
    max_durations: tuple[float, ...] = Schedule().durations  # s
    first_phase: int = Phase.TORQUE
    h_max: float = H_MAX
    h_lash: float = H_LASH

    def __post_init__(self) -> None:
        n = len(PHASES) - self.first_phase
        if not 0 <= self.first_phase < len(PHASES):
            raise ValueError(f"invalid grid first_phase = {self.first_phase!r}")
        if len(self.intervals) != n or any(not isinstance(k, int) or k < 1 for k in self.intervals):
            raise ValueError(f"invalid grid intervals = {self.intervals!r}: {n} integers >= 1")
        if len(self.max_durations) != n or not all(d > 0 for d in self.max_durations):
            raise ValueError(f"invalid grid max_durations = {self.max_durations!r}: {n} > 0")

    @property
    def specs(self) -> tuple[PhaseSpec, ...]:
        """The phases on the grid."""
        return PHASES[self.first_phase :]

    def substeps(self) -> tuple[int, ...]:
        """RK4 substeps per interval of each phase."""
        return tuple(
            substeps(s, d / n, self.h_max, self.h_lash)
            for s, d, n in zip(self.specs, self.max_durations, self.intervals, strict=True)
        )

    def refined(self, factor: int = 2) -> Grid:
        """The same grid with ``factor`` times the intervals (a mesh check)."""
        return dataclasses.replace(self, intervals=tuple(factor * k for k in self.intervals))

    def finer_substeps(self, factor: int = 2) -> Grid:
        """The same grid with the RK4 substeps ``factor`` times shorter (an integration check)."""
        return dataclasses.replace(self, h_max=self.h_max / factor, h_lash=self.h_lash / factor)


@dataclass(frozen=True, slots=True, kw_only=True)
class OcpOptions:
    """How to pose and solve one of the problems of eq. (30)."""

    problem: str = "min-jerk"
    delta: float | None = None  # fuel weight [1/g] of min-jerk-fuel (default: Weights().fuel)
    durations: tuple[float, ...] | None = None  # s, fixed durations (default: the schedule's)
    grid: Grid = field(default_factory=Grid)
    # IPOPT's tolerance on the scaled optimality error (the objective scaled by ``scale``).
    # Near the optimum the jerk problems creep along a flat valley under heavy Hessian
    # regularisation (negative curvature in the engine/generator split, README).
    tol: float = 1e-5
    # What IPOPT's objective is multiplied by, whatever the start (default: OBJECTIVE_SCALE of
    # the problem); ``tol`` on the scaled dual infeasibility is tol / objective_scale in units
    # of the cost per unit of a scaled variable.
    objective_scale: float | None = None
    max_iter: int = 400
    compiled: bool = True  # evaluate the NLP as compiled C (else CasADi's virtual machine)
    solver: str = "ipopt"  # ipopt (phase-wise NLP), fatrop or ipopt-stages (stage-wise NLP)
    ipopt: tuple[tuple[str, Any], ...] = ()  # extra IPOPT options

    def __post_init__(self) -> None:
        if self.solver not in SOLVERS:
            raise ValueError(f"invalid solver = {self.solver!r}: one of {SOLVERS}")
        if self.problem not in PROBLEMS:
            raise ValueError(f"invalid problem = {self.problem!r}: one of {PROBLEMS}")
        if self.delta is not None and not self.delta >= 0:
            raise ValueError(f"invalid delta = {self.delta!r}: must be >= 0")
        if self.durations is not None and not all(d > 0 for d in self.durations):
            raise ValueError(f"invalid durations = {self.durations!r}: must be > 0")
        scale = self.objective_scale
        if scale is not None and not (isinstance(scale, int | float) and 0 < scale < np.inf):
            raise ValueError(f"invalid objective_scale = {scale!r}: must be finite and > 0")

    @property
    def scale(self) -> float:
        """The objective scale IPOPT works with (``objective_scale`` or the problem's)."""
        return (
            OBJECTIVE_SCALE[self.problem] if self.objective_scale is None else self.objective_scale
        )

    def weights(self) -> Weights:
        """The cost weights of the problem (the env's cost with the other terms at zero)."""
        if self.problem == "min-time":
            return MIN_TIME
        if self.problem == "min-jerk":
            return MIN_JERK
        w = Weights()
        return w if self.delta is None else dataclasses.replace(w, fuel=self.delta)

    def schedule(self, base: Schedule | None = None) -> Schedule:
        """The env's timing mode of the problem."""
        base = base or Schedule()
        mode = "event" if self.problem == "min-time" else "fixed"
        if self.durations is not None and self.grid.first_phase == 0:
            base = dataclasses.replace(base, durations=tuple(self.durations))  # type: ignore[arg-type]
        return dataclasses.replace(base, mode=mode)


@dataclass(slots=True)
class SolverStats:
    """What IPOPT reported, and the violation recomputed from the returned point."""

    status: str
    success: bool  # Solve_Succeeded and violation <= 1e-6
    iterations: int
    solve_time: float  # s, wall time of the solve
    build_time: float  # s, construction (and compilation, if not cached) of the NLP
    objective: float
    max_violation: float  # max over constraint rows (scaled) and bounds, recomputed
    stationarity: float = float("nan")  # unscaled dual infeasibility, recomputed (cost units)

    def as_dict(self) -> dict[str, Any]:
        """Plain data."""
        return dataclasses.asdict(self)


@dataclass(slots=True)
class PhaseTrajectory:
    """One phase of a solution: node times, states and (first-order-hold) controls."""

    phase: Phase
    t: np.ndarray  # (N + 1,)
    z: np.ndarray  # (N + 1, N_Z)
    u: np.ndarray  # (N + 1, N_U)
    jerk: float
    fuel: float  # kg
    cost: float

    @property
    def duration(self) -> float:
        """Phase duration [s]."""
        return float(self.t[-1] - self.t[0])


@dataclass(slots=True)
class Solution:
    """An OCP solution as data (``raw``: the NLP point and multipliers, for warm starts)."""

    phases: list[PhaseTrajectory]
    stats: SolverStats
    params: Params
    scenario: Scenario
    options: OcpOptions
    objective: float
    meta: dict[str, Any] = field(default_factory=dict)
    raw: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def durations(self) -> list[float]:
        """Phase durations [s]."""
        return [p.duration for p in self.phases]

    @property
    def jerk(self) -> float:
        """Total jerk, eq. (24)."""
        return float(sum(p.jerk for p in self.phases))

    @property
    def fuel(self) -> float:
        """Total fuel mass [kg], eq. (26)."""
        return float(sum(p.fuel for p in self.phases))

    def controls(self) -> np.ndarray:
        """The applied controls at the end of every interval, in time order (for a replay)."""
        return np.concatenate([p.u[1:] for p in self.phases])


class _SymbolicWeights(NamedTuple):
    jerk: Any
    fuel: Any
    time: Any


def _symbolic(p: Any, form: Form) -> tuple[_SymbolicWeights, Scenario]:
    """Cost weights and scenario whose numbers are entries of the parameter vector."""
    nw = len(WEIGHT_PARAMS)
    w = _SymbolicWeights(*(p[i] for i in range(nw)))
    return w, scenario_of(p[nw:], form)


def parameter_vector(w: Weights, sc: Scenario, z0: Any, u0: Any) -> np.ndarray:
    """The NLP parameters of a problem: weights, scenario, start state and controls."""
    return np.concatenate(
        [
            [getattr(w, k) for k in WEIGHT_PARAMS],
            scenario_numbers(sc),
            np.asarray(z0, float),
            np.asarray(u0, float),
        ]
    )


# rows of the actuator limits, scaled: mg/cycle (smoke, peak), W (power curves), and the
# rate limits in units of one 4 ms step of the wastegate and of the generator at 100 rad/s
_FUEL_SCALES = (10.0, 10.0, 1e4, 1e4, 1e4)


def _interval(spec: PhaseSpec, n_sub: int, prm: Params, form: Form) -> ca.Function:
    """One shooting interval, ``rk4_interval`` with each substep a call of one SX function
    (``rk4_substep``): the C of the interval and of its derivatives holds one substep, not
    ``n_sub`` unrolled (the values are the same to the bit)."""
    name = spec.phase.name.lower()
    z, k1 = ca.SX.sym("z", S.N_Z), ca.SX.sym("k1", S.N_Z)
    ua, um, ue = (ca.SX.sym(s, S.N_U) for s in ("u_a", "u_m", "u_e"))
    h, p = ca.SX.sym("h"), ca.SX.sym("p", N_PARAMS)
    _, sc = _symbolic(p, form)
    step = ca.Function(
        f"substep_{name}",
        [z, k1, um, ue, h, p],
        list(rk4_substep(spec, z, k1, um, ue, h, prm, sc, CASADI)),
    )
    slope = ca.Function(f"slope_{name}", [z, ua, p], [rhs(spec, z, ua, prm, sc, CASADI)])
    Z, Ua, Ub = (ca.MX.sym(s, k) for s, k in (("z", S.N_Z), ("u_a", S.N_U), ("u_b", S.N_U)))
    H, P = ca.MX.sym("h"), ca.MX.sym("p", N_PARAMS)

    def substep(z: Any, k1: Any, u_mid: Any, u_end: Any, h: Any) -> tuple[Any, Any, Any]:
        z_end, f_end, jerk = step(z, k1, u_mid, u_end, h, P)
        return z_end, f_end, jerk

    z_end, jerk = rk4_chain(Z, Ua, Ub, H, n_sub, lambda z, u: slope(z, u, P), substep, CASADI)
    w, _ = _symbolic(P, form)
    fuel = z_end[S.M_FUEL] - Z[S.M_FUEL]
    return ca.Function(
        f"interval_{name}", [Z, Ua, Ub, H, P], [z_end, running_cost(jerk, fuel, H, w), jerk]
    )


def _phase_block(spec: PhaseSpec, n: int, n_sub: int, prm: Params, form: Form) -> PhaseBlock:
    """The multiple-shooting block of one phase, from the shared model functions."""
    z, ua, un = ca.SX.sym("z", S.N_Z), ca.SX.sym("u_a", S.N_U), ca.SX.sym("u_n", S.N_U)
    h, p = ca.SX.sym("h"), ca.SX.sym("p", N_PARAMS)
    _, sc = _symbolic(p, form)
    name = spec.phase.name.lower()
    interval = _interval(spec, n_sub, prm, form)
    lim = prm.limits
    g_fuel = [
        r / k
        for r, k in zip(fuel_limit_residuals(un[S.U_MF], z, prm, CASADI), _FUEL_SCALES, strict=True)
    ]
    wg_room, gen_room = rate_room(z, h, prm)
    d_wg, d_gen = un[S.U_WG] - ua[S.U_WG], un[S.P_GEN] - ua[S.P_GEN]
    wg_scale, gen_scale = lim.c_wg * DT, lim.c_gen * 100.0 * DT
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
    end = ca.Function(
        f"end_{name}",
        [z, ua, p],
        [ca.vertcat(*[c.residual(z, ua, zdot, prm, sc, CASADI) / c.tol for c in conditions])],
    )
    z_in = ca.Function(f"enter_{name}", [z, p], [enter(spec, z, prm, sc, CASADI)])
    return PhaseBlock(
        name=spec.label,
        intervals=n,
        interval=interval,
        node=node,
        end=end,
        end_kinds=tuple(c.kind_in(form) for c in conditions),
        enter=z_in,
        extras=("jerk",),
    )


_NLPS: dict[Any, MultiPhaseNlp] = {}


def shift_nlp(
    params: Params,
    grid: Grid,
    form: Form,
    compiled: bool,
    solver_options: dict[str, Any],
    solver: str = "ipopt",
) -> MultiPhaseNlp:
    """The NLP of a grid (built, and compiled, once per process and model): ordered phase by
    phase for IPOPT (``solver="ipopt"``), stage by stage for fatrop (``"fatrop"``, or
    ``"ipopt-stages"``: the stage-wise NLP solved by IPOPT, the cross-check)."""
    if solver not in SOLVERS:
        raise ValueError(f"invalid solver {solver!r}: one of {SOLVERS}")
    key = (params, grid, form, compiled, repr(sorted(solver_options.items())), solver)
    if key not in _NLPS:
        blocks = [
            _phase_block(spec, n, k, params, form)
            for spec, n, k in zip(grid.specs, grid.intervals, grid.substeps(), strict=True)
        ]
        p, z = ca.SX.sym("p", N_PARAMS), ca.SX.sym("z", S.N_Z)
        u = ca.SX.sym("u", S.N_U)
        i0 = len(WEIGHT_PARAMS) + len(SCENARIO_PARAMS)
        start = ca.Function("start", [p], [p[i0 : i0 + S.N_Z], p[i0 + S.N_Z :]])
        _, sc = _symbolic(p, form)
        final = ca.Function(
            "final", [z, u, p], [ca.vertcat(*path_constraints(z, u, params, sc, CASADI))]
        )
        lim = params.limits
        bounds = (
            np.array([lim.u_mf[0], lim.u_wg[0], lim.p_gen[0]]),
            np.array([lim.u_mf[1], lim.u_wg[1], lim.p_gen[1]]),
        )
        kind: Any = MultiPhaseNlp
        extra: dict[str, Any] = {}
        if solver != "ipopt":
            kind, extra = StageNlp, {"plugin": "fatrop" if solver == "fatrop" else "ipopt"}
        _NLPS[key] = kind(
            "gearshift_ocp" if solver == "ipopt" else "gearshift_ocp_stages",
            blocks,
            start,
            N_PARAMS,
            Z_SCALE,
            U_SCALE,
            bounds,
            final=final,
            compiled=compiled,
            solver_options=solver_options,
            **extra,
        )
    return _NLPS[key]


class ShiftOcp:
    """One problem of eq. (30) for one scenario: the grid's NLP with its parameters and bounds.

    ``start`` (z, u) replaces the computed steady start (a re-solve from a mid-shift state on a
    grid whose ``first_phase`` is the current phase). ``progress(iteration, objective,
    violation)`` hears from every solve every few iterations (``multiphase.PROGRESS_EVERY``).
    """

    def __init__(
        self,
        params: Params | None = None,
        scenario: Scenario | None = None,
        options: OcpOptions | None = None,
        schedule: Schedule | None = None,
        start: tuple[Any, Any] | None = None,
        progress: Progress | None = None,
    ) -> None:
        t0 = time.perf_counter()
        self.progress = progress
        self.params = validate(params or Params())
        self.scenario = validate_scenario(scenario or Scenario())
        self.options = o = options or OcpOptions()
        self.schedule = o.schedule(schedule)
        self.weights = o.weights()
        self.boundary = shift_boundary(self.params, self.scenario)
        grid = o.grid
        if start is None:
            if grid.first_phase != 0:
                raise ValueError("a grid that starts after the torque phase needs a start state")
            start = (self.boundary.start.z, self.boundary.start.u)
        self.p = parameter_vector(self.weights, self.scenario, *start)
        self.t_lo, self.t_hi = self._duration_bounds()
        solver_options = {
            "ipopt.tol": o.tol,
            "ipopt.constr_viol_tol": 1e-8,
            "ipopt.max_iter": o.max_iter,
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.sb": "yes",
            "show_eval_warnings": False,  # a NaN at a trial point is IPOPT's to handle
            **dict(o.ipopt),
        }
        self.nlp = shift_nlp(
            self.params, grid, self.scenario.form, o.compiled, solver_options, o.solver
        )
        self.build_time = time.perf_counter() - t0

    def _duration_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        o, sch, grid = self.options, self.schedule, self.options.grid
        hi = np.array(grid.max_durations, float)
        first = grid.first_phase
        if o.problem == "min-time":
            lo = np.array(sch.min_durations[first:], float)
            if first <= Phase.SYNC:  # the synchronisation time is fixed (eq. 30, problem 1)
                lo[Phase.SYNC - first] = hi[Phase.SYNC - first] = sch.min_durations[Phase.SYNC]
            lo = np.minimum(lo, hi)
            return lo, hi
        fixed = np.array(o.durations if o.durations is not None else sch.durations[first:], float)
        if fixed.shape != hi.shape or np.any(fixed > hi + 1e-12):
            raise ValueError(
                f"durations {tuple(fixed)} must be {len(hi)} values within the grid's "
                f"max_durations {grid.max_durations}"
            )
        return fixed, fixed.copy()

    @property
    def counts(self) -> tuple[int, ...]:
        """Shooting intervals per phase."""
        return self.options.grid.intervals

    # -- guesses -------------------------------------------------------------------------
    def guess_from_trajectory(
        self, times: np.ndarray, z: np.ndarray, u: np.ndarray, phases: np.ndarray
    ) -> np.ndarray:
        """Scaled initial guess interpolated from a simulated trajectory (nodes of each phase)."""
        zs, us, T = [], [], []
        for k, (spec, n) in enumerate(zip(self.options.grid.specs, self.counts, strict=True)):
            mask = phases == spec.phase
            tp, zp, up = times[mask], z[mask], u[mask]
            if len(tp) < 2:
                raise ValueError(f"the guess trajectory never enters the {spec.label} phase")
            grid = np.linspace(tp[0], tp[-1], n + 1)
            zs.append(np.stack([np.interp(grid, tp, zp[:, i]) for i in range(S.N_Z)], axis=1))
            us.append(np.stack([np.interp(grid, tp, up[:, i]) for i in range(S.N_U)], axis=1))
            T.append(float(np.clip(tp[-1] - tp[0], self.t_lo[k], self.t_hi[k])))
        return self.nlp.pack(zs, us, T)

    def guess_from_solution(self, sol: Solution) -> np.ndarray:
        """Scaled guess interpolated from another solution with the same phases (any grid)."""
        t = np.concatenate([p.t for p in sol.phases])
        z = np.concatenate([p.z for p in sol.phases])
        u = np.concatenate([p.u for p in sol.phases])
        ph = np.concatenate([np.full(len(p.t), int(p.phase)) for p in sol.phases])
        return self.guess_from_trajectory(t, z, u, ph)

    # -- solving -------------------------------------------------------------------------
    def solve(
        self,
        guess: np.ndarray | None = None,
        warm: Solution | NlpResult | None = None,
        extra: dict[str, Any] | None = None,
        loose: bool = False,
    ) -> Solution:
        """Solve from a scaled guess (default: the point of ``warm``), with the multipliers of
        ``warm`` (a solution of this NLP for other parameters or bounds) if given.

        IPOPT works with the objective times ``options.scale`` whatever the start; ``loose``
        leaves it IPOPT's own factor of the start instead (``start_scale``), which from a far
        guess asks less precision (a first pass, see ``solve_robust``)."""
        if isinstance(warm, Solution):
            warm = _as_result(warm)
        res = self.nlp.solve(
            guess,
            self.p,
            self.t_lo,
            self.t_hi,
            warm=warm,
            extra=extra,
            objective_scale=None if loose else self.options.scale,
            progress=self.progress,
        )
        self.last = res
        return self._solution(res)

    def start_scale(self, x: np.ndarray) -> float:
        """IPOPT's own objective scale from the start x (its gradient rule)."""
        return 1.0 / self.nlp.objective_scaling_factor(x, self.p, self.t_lo, self.t_hi, 1.0)

    def evaluate(self, x: np.ndarray) -> tuple[float, dict[str, np.ndarray]]:
        """Objective and the constraint rows' violations grouped by kind."""
        return self.nlp.objective_at(x, self.p), self.nlp.violations(x, self.p)

    def max_violation(self, x: np.ndarray) -> float:
        """Largest violation of the constraints and bounds at x, recomputed (scaled rows)."""
        return self.nlp.max_violation(x, self.p, *self.nlp.bounds(self.t_lo, self.t_hi))

    def reuse(self, sol: Solution) -> Solution | None:
        """``sol`` read on this NLP if the NLP is unchanged at its point, else None.

        Unchanged: the objective, the largest constraint violation and the stationarity,
        recomputed from the stored point and multipliers, equal the stored ones to 1e-9
        (relative). Then the stored optimum is one of this NLP too, with the statistics of the
        solve that found it (a refactor of the sources re-keys a cached optimum without moving
        it, see ``baselines.expert.refresh``).
        """
        if not sol.raw or sol.raw["x"].shape != self.nlp.lbw.shape:
            return None
        x, lam_g, lam_x = sol.raw["x"], sol.raw["lam_g"], sol.raw["lam_x"]
        now = (
            self.nlp.objective_at(x, self.p),
            self.max_violation(x),
            self.nlp.stationarity(x, self.p, lam_g, lam_x),
        )
        stored = (sol.objective, sol.stats.max_violation, sol.stats.stationarity)
        if not all(
            math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-300)
            for a, b in zip(now, stored, strict=True)
        ):
            return None
        again = self._solution(_as_result(sol))
        again.stats, again.meta = sol.stats, dict(sol.meta)
        return again

    def _solution(self, res: NlpResult) -> Solution:
        stats = SolverStats(
            status=res.status,
            success=res.status == "Solve_Succeeded" and res.max_violation <= 1e-6,
            iterations=res.iterations,
            solve_time=res.solve_time,
            build_time=self.build_time,
            objective=res.objective,
            max_violation=res.max_violation,
            stationarity=res.stationarity,
        )
        phases, t0 = [], 0.0
        for spec, ph in zip(self.options.grid.specs, self.nlp.unpack(res.x, self.p), strict=True):
            n = len(ph["z"]) - 1
            t = t0 + np.linspace(0.0, ph["duration"], n + 1)
            fuel = float(ph["z"][-1, S.M_FUEL] - ph["z"][0, S.M_FUEL])
            phases.append(
                PhaseTrajectory(spec.phase, t, ph["z"], ph["u"], ph["jerk"], fuel, ph["cost"])
            )
            t0 = float(t[-1])
        return Solution(
            phases=phases,
            stats=stats,
            params=self.params,
            scenario=self.scenario,
            options=self.options,
            objective=res.objective,
            raw={"x": res.x, "lam_g": res.lam_g, "lam_x": res.lam_x},
        )


def _as_result(sol: Solution) -> NlpResult:
    if not sol.raw:
        raise ValueError("the solution carries no NLP point to warm-start from")
    return NlpResult(
        x=sol.raw["x"],
        lam_g=sol.raw["lam_g"],
        lam_x=sol.raw["lam_x"],
        objective=sol.objective,
        status=sol.stats.status,
        success=sol.stats.success,
        iterations=sol.stats.iterations,
        solve_time=sol.stats.solve_time,
        max_violation=sol.stats.max_violation,
        stationarity=sol.stats.stationarity,
    )


def simulate_heuristic(
    params: Params,
    scenario: Scenario,
    schedule: Schedule,
    dt: float,
    actions: list[list[float]] | None = None,
    gains: Gains | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t, z, u, phase) of a shift driven by the heuristic controller (with ``gains``, default
    its own) or by given physical commands. Each phase's samples span it whole: its end state
    before the state map of the next phase is included."""
    from gearshift_env.simulator import Simulator

    from .heuristic import HeuristicController

    # The Python reference, not the compiled step: the two agree to ~1e-13, but IPOPT's path on
    # the jerk problems is that sensitive to its start (measured: min-jerk from the compiled
    # path's guess, 1e-13 away, took 367 iterations to a local optimum of 11.59 instead of 182
    # to 9.391), so the guess is pinned to one evaluation of the model.
    sim = Simulator(params, scenario, schedule, dt=dt, backend="reference")
    ctl = HeuristicController(params, scenario, schedule, gains)
    st = sim.state
    rows = [(0.0, int(st.phase), list(st.z), list(st.u))]
    k = 0
    while not st.done and st.t < schedule.t_max:
        cmd = (
            actions[k]
            if actions is not None
            else ctl.command(st.phase, st.t, st.t_phase, st.z, st.u, dt)
        )
        report = sim.step(cmd)
        k += 1
        ended = report.phases_ended
        ends = st.phase_end_states[len(st.phase_end_states) - len(ended) :]
        for phase, z_end in zip(ended, ends, strict=True):
            rows.append((st.t, int(phase), list(z_end), list(st.u)))
        if not st.done:
            rows.append((st.t, int(st.phase), list(st.z), list(st.u)))
        if actions is not None and k >= len(actions):
            break
    t = np.array([r[0] for r in rows])
    return (
        t,
        np.array([r[2] for r in rows]),
        np.array([r[3] for r in rows]),
        np.array([r[1] for r in rows]),
    )


# -- solutions as files ----------------------------------------------------------------------
FORMAT_VERSION = 2


def objective_split(sol: Solution) -> dict[str, dict[str, float]]:
    """The objective by phase and term (jerk, fuel, time), under the solution's weights."""
    w = sol.options.weights()
    out = {}
    for ph in sol.phases:
        out[PHASES[ph.phase].label] = {
            "jerk": w.jerk * ph.jerk,
            "fuel": w.fuel * 1e3 * ph.fuel,
            "time": w.time * ph.duration,
            "total": ph.cost,
        }
    return out


def _params_from_dict(d: dict[str, Any]) -> Params:
    from gearshift_env.model import params as P

    classes = {
        "engine": P.Engine,
        "generator": P.Generator,
        "driveline": P.Driveline,
        "vehicle": P.Vehicle,
        "backlash": P.Backlash,
        "limits": P.Limits,
    }
    kwargs = {}
    for name, cls in classes.items():
        fields = {k: tuple(v) if isinstance(v, list) else v for k, v in d[name].items()}
        kwargs[name] = cls(**fields)
    return validate(Params(**kwargs))


def save_solution(sol: Solution, path: str | Path) -> None:
    """Write a solution as ``.npz``: arrays ``t{k}``, ``z{k}``, ``u{k}`` per phase k, and
    ``meta`` (JSON: format and package version, params, scenario, options, solver statistics,
    per-phase jerk/fuel/cost and the objective split). Written atomically."""
    import json

    import gearshift_env

    meta = {
        "format": FORMAT_VERSION,
        "gearshift_version": gearshift_env.__version__,
        "casadi_version": getattr(ca, "__version__", "unknown"),
        "params": dataclasses.asdict(sol.params),
        "scenario": dataclasses.asdict(sol.scenario),
        "options": dataclasses.asdict(sol.options),
        "stats": sol.stats.as_dict(),
        "objective": sol.objective,
        "phases": [
            {"phase": int(p.phase), "jerk": p.jerk, "fuel": p.fuel, "cost": p.cost}
            for p in sol.phases
        ],
        "objective_split": objective_split(sol),
        **sol.meta,
    }
    arrays: dict[str, Any] = {"meta": np.array(json.dumps(meta))}
    for k, p in enumerate(sol.phases):
        arrays[f"t{k}"], arrays[f"z{k}"], arrays[f"u{k}"] = p.t, p.z, p.u
    for key, value in sol.raw.items():
        arrays[f"raw_{key}"] = value
    write_with(path, lambda f: np.savez_compressed(f, **arrays))  # any suffix, or none


def load_solution(path: str | Path) -> Solution:
    """Read a file written by ``save_solution``; ``ValueError`` naming the file if it is not
    a readable solution file."""
    try:
        return _load_solution(path)
    except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{path}: not a readable solution file ({exc})") from exc


def _load_solution(path: str | Path) -> Solution:
    import json

    with np.load(path, allow_pickle=False) as data:
        meta = json.loads(str(data["meta"]))
        if meta.get("format") != FORMAT_VERSION:
            raise ValueError(f"{path}: unsupported solution format {meta.get('format')!r}")
        phases = [
            PhaseTrajectory(
                Phase(m["phase"]),
                data[f"t{k}"],
                data[f"z{k}"],
                data[f"u{k}"],
                m["jerk"],
                m["fuel"],
                m["cost"],
            )
            for k, m in enumerate(meta["phases"])
        ]
        raw = {k[4:]: data[k] for k in data.files if k.startswith("raw_")}
    opts: dict[str, Any] = {
        k: tuple(v) if isinstance(v, list) else v for k, v in meta["options"].items()
    }
    opts["ipopt"] = tuple(tuple(x) for x in opts.get("ipopt", ()))
    grid: dict[str, Any] = {
        k: tuple(v) if isinstance(v, list) else v for k, v in opts["grid"].items()
    }
    opts["grid"] = Grid(**grid)
    sc: dict[str, Any] = dict(meta["scenario"])
    return Solution(
        phases=phases,
        stats=SolverStats(**meta["stats"]),
        params=_params_from_dict(meta["params"]),
        scenario=Scenario(**sc),
        options=OcpOptions(**opts),
        objective=meta["objective"],
        meta={
            k: meta[k]
            for k in (
                "attempts",
                "total_iterations",
                "total_solve_time",
                "refreshed_from",
                "rekeyed_from",
                "certificate",
            )
            if k in meta
        },
        raw=raw,
    )


# -- robust solving --------------------------------------------------------------------------
def heuristic_guess(ocp: ShiftOcp) -> np.ndarray:
    """Initial guess of an OCP from a simulation of the heuristic controller."""
    t, z, u, ph = simulate_heuristic(ocp.params, ocp.scenario, ocp.schedule, DT)
    return ocp.guess_from_trajectory(t, z, u, ph)


WARM_START = {
    "ipopt.warm_start_init_point": "yes",
    "ipopt.warm_start_bound_push": 1e-9,
    "ipopt.warm_start_mult_bound_push": 1e-9,
    "ipopt.mu_init": 1e-5,
}
ADAPTIVE = {"ipopt.mu_strategy": "adaptive"}


def solve_robust(
    ocp: ShiftOcp,
    guess: np.ndarray | None = None,
    warm: Solution | None = None,
    seed: int = 0,
    polish: bool = True,
) -> Solution:
    """Solve with a bounded retry ladder; the returned solution says what was tried.

    Rungs: a primal-dual warm start from ``warm`` (a solution of the same NLP for nearby
    parameters: the previous point of a sweep); for the jerk + fuel problem without one, the
    continuation from the jerk-only optimum (solved first, by this ladder, from ``guess``; the
    jerk + fuel step then starts at that optimum, not at ``guess``); the guess with IPOPT's
    adaptive barrier update; a primal-dual warm restart from where the previous rung stopped (an
    "acceptable" or iteration-limited end is usually close); the guess with the monotone update
    and its warm restart; the guess perturbed by 1 % (docs/numerics.md). A rung
    from a guess is a continuation in the precision: it solves at IPOPT's own objective scale of
    the guess and, where that is looser than ``options.scale``, polishes the result by a warm
    start at the fixed scale (from the guess directly at the fixed scale, IPOPT's path to the
    default min-jerk optimum ran 400 iterations without converging); ``polish=False`` stops at
    the guess's precision, for the start of a continuation that polishes anyway (the jerk-only
    base of the jerk + fuel problem: from the unpolished min-jerk point the default jerk + fuel
    problem converged in 15 iterations, against 55 + 36 through the polished one). The first
    ``Solve_Succeeded`` with a recomputed violation <= 1e-6 at the fixed scale is returned;
    otherwise the last attempt, whose status says that it failed.
    """
    attempts: list[dict[str, Any]] = []
    warm_x = guess  # the primal start of a warm rung: the caller's guess, else warm's own point
    if warm is None and ocp.options.problem == "min-jerk-fuel":
        jerk_only = ShiftOcp(
            ocp.params,
            ocp.scenario,
            dataclasses.replace(ocp.options, problem="min-jerk", delta=None),
            ocp.schedule,
            progress=ocp.progress,
        )
        base = solve_robust(jerk_only, guess=guess, seed=seed, polish=False)
        attempts += [
            {**a, "rung": f"continuation from min-jerk: {a['rung']}"} for a in base.meta["attempts"]
        ]
        if base.stats.success:  # continue from the jerk-only optimum, not from the guess
            warm, warm_x = base, None
    x0 = heuristic_guess(ocp) if guess is None and warm is None else guess
    rng = np.random.default_rng(seed)
    rungs: list[tuple[str, Any, dict[str, Any]]] = []
    if warm is not None:
        rungs.append(("warm start from a neighbouring solution", warm, WARM_START))
        rungs.append(("warm restart", "last", WARM_START))
    if x0 is None and warm is not None:
        x0 = ocp.guess_from_solution(warm)
    assert x0 is not None
    rungs += [
        ("guess, mu_strategy=adaptive", x0, ADAPTIVE),
        ("warm restart", "last", WARM_START),
        ("guess, monotone mu", x0, {}),
        ("warm restart", "last", WARM_START),
        ("perturbed 1e-2, adaptive", x0 * (1 + 1e-2 * rng.standard_normal(x0.shape)), ADAPTIVE),
    ]

    def attempt(name: str, sol: Solution) -> Solution:
        attempts.append(
            {
                "rung": name,
                "status": sol.stats.status,
                "iterations": sol.stats.iterations,
                "solve_time": sol.stats.solve_time,
                "objective": sol.objective,
            }
        )
        return sol

    sol = None
    for name, start, extra in rungs:
        if isinstance(start, str):
            sol = attempt(name, ocp.solve(warm=ocp.last, extra=extra))
        elif isinstance(start, Solution):
            sol = attempt(name, ocp.solve(warm_x, warm=start, extra=extra))
        elif ocp.start_scale(start) >= ocp.options.scale:  # its own scale is as precise
            sol = attempt(name, ocp.solve(start, extra=extra))
        else:
            sol = attempt(
                f"{name} (own objective scale)", ocp.solve(start, extra=extra, loose=True)
            )
            if sol.stats.success and polish:
                sol = attempt(f"{name}: polished", ocp.solve(warm=ocp.last, extra=WARM_START))
        if sol.stats.success:
            break
    assert sol is not None
    sol.meta["attempts"] = attempts  # stats are the last IPOPT call's; these are all of them
    sol.meta["total_iterations"] = sum(a["iterations"] for a in attempts)
    sol.meta["total_solve_time"] = sum(a["solve_time"] for a in attempts)
    return sol
