"""One problem of eq. (30) for one scenario: its NLP, parameters, bounds and solves.

The NLP is built (and compiled) once per process and model (``shift_nlp``), from the shared
model functions (``blocks``); every scenario, problem and start reuses it with its own
parameter vector and bounds: the cost weights, the scenario (gear pair, start speed, mass,
grade, backlash size) and the computed steady start are NLP parameters, and the phase
durations are decision variables that the fixed-duration problems pin by their bounds.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np

from gearshift_env.model import state as S
from gearshift_env.model.params import Params, validate
from gearshift_env.model.phases import PHASES, Phase
from gearshift_env.model.scenario import Form, Scenario, validate_scenario
from gearshift_env.model.schedule import Schedule
from gearshift_env.steady import shift_boundary

from .blocks import control_bounds, shift_blocks, shift_functions
from .config import N_PARAMS, SOLVERS, U_SCALE, Z_SCALE, Grid, OcpOptions, parameter_vector
from .nlp import MultiPhaseNlp, NlpResult, Progress
from .reference import WholeNlp
from .solution import PhaseTrajectory, Solution, SolverStats
from .stages import StageNlp
from .transcription import BlockNlp

_NLPS: dict[Any, MultiPhaseNlp] = {}


def shift_nlp(
    params: Params,
    grid: Grid,
    form: Form,
    options: OcpOptions,
    solver_options: dict[str, Any],
    closure_rows: bool = False,
) -> MultiPhaseNlp:
    """The NLP of a grid, built (and compiled) once per process and model: the block
    transcription (``options.transcription == "blocks"``), or the whole-NLP reference ordered
    phase by phase for IPOPT, or stage by stage (``options.solver`` fatrop / ipopt-stages)."""
    kind, solver = options.transcription, options.solver
    if solver not in SOLVERS:
        raise ValueError(f"invalid solver {solver!r}: one of {SOLVERS}")
    key: tuple[Any, ...] = (params, grid, form, options.compiled, kind, solver, closure_rows)
    key += (repr(sorted(solver_options.items())),)
    if key not in _NLPS:
        blocks = shift_blocks(params, grid, form, closure_rows)
        fns = shift_functions(params, form)
        args = (N_PARAMS, Z_SCALE, U_SCALE, control_bounds(params), fns["cost"])
        common: dict[str, Any] = dict(
            final=fns["final"], compiled=options.compiled, solver_options=solver_options
        )
        nlp: MultiPhaseNlp
        if kind == "blocks":
            nlp = BlockNlp("gearshift_blocks", blocks, fns["start"], *args, **common)
        elif solver == "ipopt":
            nlp = WholeNlp("gearshift_ocp", blocks, fns["start"], *args, **common)
        else:
            plugin = "fatrop" if solver == "fatrop" else "ipopt"
            nlp = StageNlp(
                "gearshift_ocp_stages", blocks, fns["start"], *args, plugin=plugin, **common
            )
        _NLPS[key] = nlp
    return _NLPS[key]


def duration_bounds(o: OcpOptions, sch: Schedule) -> tuple[np.ndarray, np.ndarray]:
    """The phases' duration bounds of a problem: free between the schedule's minimum and the
    grid's maximum in the minimum-time problem (the synchronisation's fixed), else fixed."""
    grid = o.grid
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


def problem_numbers(
    params: Params, scenario: Scenario, options: OcpOptions, schedule: Schedule | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A problem's numbers from its steady start (no NLP built): the parameter vector and the
    duration bounds, as ``ShiftOcp`` poses them."""
    params, scenario = validate(params), validate_scenario(scenario)
    boundary = shift_boundary(params, scenario)
    p = parameter_vector(options.weights(), scenario, boundary.start.z, boundary.start.u)
    return (p, *duration_bounds(options, options.schedule(schedule)))


class ShiftOcp:
    """One problem of eq. (30) for one scenario: the grid's NLP with its parameters and bounds.

    ``start`` (z, u) replaces the computed steady start (a re-solve from a mid-shift state on a
    grid whose ``first_phase`` is the current phase). ``progress(iteration, objective,
    violation)`` hears from every solve every few iterations (``nlp.PROGRESS_EVERY``).
    ``closure``: the node of the lash traverse from which the lash is held closed and before
    which it is held open (``closure.search``), None to leave it free.
    """

    def __init__(
        self,
        params: Params | None = None,
        scenario: Scenario | None = None,
        options: OcpOptions | None = None,
        schedule: Schedule | None = None,
        start: tuple[Any, Any] | None = None,
        progress: Progress | None = None,
        closure_rows: bool = False,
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
        self.t_lo, self.t_hi = duration_bounds(o, self.schedule)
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
        self.nlp = shift_nlp(self.params, grid, self.scenario.form, o, solver_options, closure_rows)
        self.closure: int | None = None
        self.build_time = time.perf_counter() - t0

    @property
    def counts(self) -> tuple[int, ...]:
        """Shooting intervals per phase."""
        return self.options.grid.intervals

    def row_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The constraint rows' bounds, with the closure rows set by ``closure``."""
        return self.nlp.switch_bounds(self.closure)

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
        guess asks less precision (a first pass, see ``ladder.solve_robust``). ``extra`` may
        name the ``hessian`` of the solve (``transcription.HESSIANS``)."""
        if isinstance(warm, Solution):
            warm = as_result(warm)
        if warm is not None:
            warm = self._rows_of(warm)
        lbg, ubg = self.row_bounds()
        res = self.nlp.solve(
            guess,
            self.p,
            self.t_lo,
            self.t_hi,
            warm=warm,
            extra=extra,
            objective_scale=None if loose else self.options.scale,
            progress=self.progress,
            lbg=lbg,
            ubg=ubg,
        )
        self.last = res
        return self._solution(res)

    def _closure_slot(self) -> tuple[int, int]:
        """(first row, count) of the closure rows in this NLP, or where they would go (after
        the lash traverse's end rows)."""
        at, n = self.nlp.switch_rows()
        if n:
            return at, n
        label, row = PHASES[Phase.BACKLASH].label, 0
        for kind, k in self.nlp.rows:
            row += k
            if kind.startswith(f"{label}: end"):
                at = row
        return at, 0

    def _rows_of(self, warm: NlpResult) -> NlpResult:
        """``warm`` with multipliers for this NLP's rows: the closure rows' inserted as zero
        (a start from the NLP without them) or dropped (the other way)."""
        n_g = self.nlp.lbg.size
        if warm.lam_g.size == n_g:
            return warm
        at, n = self._closure_slot()
        lam = warm.lam_g
        if n and lam.size == n_g - n:
            lam = np.insert(lam, at, np.zeros(n))
        elif not n:
            extra = lam.size - n_g
            lam = np.delete(lam, np.arange(at, at + extra))
        if lam.size != n_g:
            raise ValueError("the warm start is a solution of another NLP")
        return dataclasses.replace(warm, lam_g=lam)

    def start_scale(self, x: np.ndarray) -> float:
        """IPOPT's own objective scale from the start x (its gradient rule)."""
        return 1.0 / self.nlp.objective_scaling_factor(x, self.p, self.t_lo, self.t_hi, 1.0)

    def evaluate(self, x: np.ndarray) -> tuple[float, dict[str, np.ndarray]]:
        """Objective and the constraint rows' violations grouped by kind."""
        return self.nlp.objective_at(x, self.p), self.nlp.violations(x, self.p)

    def max_violation(self, x: np.ndarray) -> float:
        """Largest violation of the constraints and bounds at x, recomputed (scaled rows)."""
        lbg, ubg = self.row_bounds()
        return self.nlp.max_violation(x, self.p, *self.nlp.bounds(self.t_lo, self.t_hi), lbg, ubg)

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
        if lam_g.shape != self.nlp.lbg.shape:
            return None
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
        again = self._solution(as_result(sol))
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


def as_result(sol: Solution) -> NlpResult:
    """The NLP point and multipliers of a solution, for a warm start."""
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


__all__ = ["PHASES", "ShiftOcp", "as_result", "shift_nlp"]
