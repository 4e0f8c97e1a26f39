"""The paper's multi-phase gearshift OCPs (eq. 30): direct multiple shooting, RK4, IPOPT.

The transcription reads the same phase table, dynamics, integrator, step-size rule, actuator
limits, path constraints, boundary conditions and cost as the simulator and the env:

* every shooting interval is ``model.integrate.rk4_interval`` with first-order-hold controls and
  ``model.integrate.substeps`` RK4 substeps, exactly the env's step (on the fixed schedule the
  shooting grid is the env's step grid, so a replay of the controls is the env's own rollout);
* the applied control at the end of an interval obeys what ``model.actuators.limit_controls``
  enforces in the env (smoke and power caps and the two rate limits, from the interval's start
  state), so the env's limiter leaves an OCP control unchanged;
* ``model.constraints.path_constraints`` <= 0 at every node, the phase-end ``Condition`` s of
  the table as equalities / inequalities, ``model.phases.enter`` as the phase linkage;
* the objective is ``model.cost.running_cost`` summed over the intervals.

Decision variables are scaled to O(1). Each phase's interval map is one SX ``Function`` mapped
over its intervals inside an MX graph (fast construction, see numerics-and-benchmarks.md 3.1).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from gearshift_env.casadi_ops import CASADI
from gearshift_env.model import state as S
from gearshift_env.model.actuators import fuel_limit_residuals, rate_room
from gearshift_env.model.constraints import path_constraints
from gearshift_env.model.cost import MIN_JERK, MIN_TIME, Weights, running_cost
from gearshift_env.model.integrate import H_LASH, H_MAX, rk4_interval, substeps
from gearshift_env.model.params import Params, validate
from gearshift_env.model.phases import PHASES, Phase, enter, rhs
from gearshift_env.model.scenario import Scenario, validate_scenario
from gearshift_env.simulator import Schedule
from gearshift_env.steady import shift_boundary

PROBLEMS = ("min-time", "min-jerk", "min-jerk-fuel")

Z_SCALE = np.array([100.0, 1e5, 1e5, 1e4, 10.0, 0.01, 0.01, 10.0, 1e4, 1e-3])
U_SCALE = np.array([100.0, 1.0, 1e5])


@dataclass(frozen=True, slots=True, kw_only=True)
class OcpOptions:
    """How to pose and solve one of the problems of eq. (30)."""

    problem: str = "min-jerk"
    delta: float | None = None  # fuel weight [1/g] of min-jerk-fuel (default: Weights().fuel)
    dt: float = 0.004  # s, shooting interval on the fixed schedule (= the env's step)
    intervals: tuple[int, int, int, int] = (70, 75, 60, 100)  # per phase, min-time problem
    max_durations: tuple[float, float, float, float] = (0.7, 0.3, 0.3, 1.0)  # s, min-time
    h_max: float = H_MAX
    h_lash: float = H_LASH
    tol: float = 1e-8
    max_iter: int = 400
    ipopt: tuple[tuple[str, Any], ...] = ()  # extra IPOPT options

    def __post_init__(self) -> None:
        if self.problem not in PROBLEMS:
            raise ValueError(f"invalid problem = {self.problem!r}: one of {PROBLEMS}")
        if self.delta is not None and not self.delta >= 0:
            raise ValueError(f"invalid delta = {self.delta!r}: must be >= 0")
        if not 0 < self.dt <= 0.05:
            raise ValueError(f"invalid dt = {self.dt!r}: must be in (0, 0.05] s")

    def weights(self) -> Weights:
        """The cost weights of the problem (the env's cost with the other terms at zero)."""
        if self.problem == "min-time":
            return MIN_TIME
        if self.problem == "min-jerk":
            return MIN_JERK
        w = Weights()
        return w if self.delta is None else dataclasses.replace(w, fuel=self.delta)

    def schedule(self, base: Schedule | None = None) -> Schedule:
        """The timing mode of the problem."""
        base = base or Schedule()
        return dataclasses.replace(base, mode="event" if self.problem == "min-time" else "fixed")


@dataclass(slots=True)
class SolverStats:
    """What IPOPT reported, and the violation recomputed from the returned point."""

    status: str
    success: bool
    iterations: int
    solve_time: float  # s, wall time of the solve
    build_time: float  # s, construction of the NLP and the solver
    objective: float
    max_violation: float  # max over constraints and bounds, recomputed, unscaled units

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
    """An OCP solution as data."""

    phases: list[PhaseTrajectory]
    stats: SolverStats
    params: Params
    scenario: Scenario
    options: OcpOptions
    objective: float
    meta: dict[str, Any] = field(default_factory=dict)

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


class ShiftOcp:
    """The NLP of one problem for one scenario, built once and solvable from several guesses."""

    def __init__(
        self,
        params: Params | None = None,
        scenario: Scenario | None = None,
        options: OcpOptions | None = None,
        schedule: Schedule | None = None,
    ) -> None:
        t0 = time.perf_counter()
        self.params = validate(params or Params())
        self.scenario = validate_scenario(scenario or Scenario())
        self.options = options or OcpOptions()
        self.schedule = self.options.schedule(schedule)
        self.weights = self.options.weights()
        self.boundary = shift_boundary(self.params, self.scenario)
        self._build()
        self.build_time = time.perf_counter() - t0

    # -- construction --------------------------------------------------------------------
    def _grid(self) -> tuple[list[int], list[ca.MX | float]]:
        """Intervals and duration of each phase (fixed, or decision variables)."""
        o, sch = self.options, self.schedule
        if sch.mode == "fixed":
            counts = [max(1, round(d / o.dt)) for d in sch.durations]
            for d, n in zip(sch.durations, counts, strict=True):
                if abs(n * o.dt - d) > 1e-9:
                    raise ValueError(f"phase duration {d} s is not a multiple of dt = {o.dt} s")
            return counts, list(sch.durations)
        self.T = ca.MX.sym("T", len(PHASES))
        return list(o.intervals), [self.T[k] for k in range(len(PHASES))]

    def _interval_fn(self, spec: Any, n_sub: int) -> ca.Function:
        z, ua, ub, h = (
            ca.SX.sym("z", S.N_Z),
            ca.SX.sym("u_a", S.N_U),
            ca.SX.sym("u_b", S.N_U),
            ca.SX.sym("h"),
        )
        z_end, jerk = rk4_interval(spec, z, ua, ub, h, n_sub, self.params, self.scenario, CASADI)
        cost = running_cost(jerk, z_end[S.M_FUEL] - z[S.M_FUEL], h, self.weights)
        return ca.Function(
            f"interval_{spec.phase.name.lower()}",
            [z, ua, ub, h],
            [z_end, jerk, cost],
            ["z", "u_a", "u_b", "h"],
            ["z_end", "jerk", "cost"],
        )

    def _node_fn(self, spec: Any) -> ca.Function:
        """Path constraints, the actuator limits between two nodes, the phase-end residuals."""
        p, sc = self.params, self.scenario
        z, u, u_next, h = (
            ca.SX.sym("z", S.N_Z),
            ca.SX.sym("u", S.N_U),
            ca.SX.sym("u_next", S.N_U),
            ca.SX.sym("h"),
        )
        g_path = ca.vertcat(*path_constraints(z, u, p, sc, CASADI))
        lim, dt = p.limits, self.options.dt
        fuel_scales = (10.0, 10.0, 1e4, 1e4, 1e4)  # mg/cycle, mg/cycle, W x3
        g_fuel = [
            r / k
            for r, k in zip(
                fuel_limit_residuals(u_next[S.U_MF], z, p, CASADI), fuel_scales, strict=True
            )
        ]
        wg_room, gen_room = rate_room(z, h, p)
        d_wg = u_next[S.U_WG] - u[S.U_WG]
        d_gen = u_next[S.P_GEN] - u[S.P_GEN]
        wg_scale, gen_scale = lim.c_wg * dt, lim.c_gen * 100.0 * dt
        g_act = ca.vertcat(
            *g_fuel,
            (d_wg - wg_room) / wg_scale,
            (-d_wg - wg_room) / wg_scale,
            (d_gen - gen_room) / gen_scale,
            (-d_gen - gen_room) / gen_scale,
        )
        return ca.Function(
            f"node_{spec.phase.name.lower()}",
            [z, u, u_next, h],
            [g_path, g_act],
            ["z", "u", "u_next", "h"],
            ["g_path", "g_act"],
        )

    def _end_fn(self, spec: Any) -> ca.Function:
        z, u = ca.SX.sym("z", S.N_Z), ca.SX.sym("u", S.N_U)
        zdot = rhs(spec, z, u, self.params, self.scenario, CASADI)
        res = [
            c.residual(z, u, zdot, self.params, self.scenario, CASADI) / c.tol
            for c in spec.end_conditions
        ]
        return ca.Function(f"end_{spec.phase.name.lower()}", [z, u], [ca.vertcat(*res)])

    def _build(self) -> None:
        o = self.options
        counts, durations = self._grid()
        self.counts = counts
        w: list[ca.MX] = []  # decision variables (scaled)
        g: list[ca.MX] = []
        lbg: list[float] = []
        ubg: list[float] = []
        self._g_kinds: list[tuple[str, int]] = []
        objective: ca.MX = ca.MX(0)
        z_s = ca.DM(Z_SCALE)
        u_s = ca.DM(U_SCALE)
        lim = self.params.limits
        u_lo = np.array([lim.u_mf[0], lim.u_wg[0], lim.p_gen[0]]) / U_SCALE
        u_hi = np.array([lim.u_mf[1], lim.u_wg[1], lim.p_gen[1]]) / U_SCALE
        lbw: list[np.ndarray] = []
        ubw: list[np.ndarray] = []
        self._Z: list[ca.MX] = []
        self._U: list[ca.MX] = []
        self._jerk: list[ca.MX] = []
        self._cost: list[ca.MX] = []
        prev_z_end: ca.MX | None = None
        prev_u_end: ca.MX | None = None

        def add(expr: ca.MX, lo: float | np.ndarray, hi: float | np.ndarray, kind: str) -> None:
            n = expr.numel()
            g.append(ca.vec(expr))
            lbg.extend(np.broadcast_to(lo, (n,)).tolist())
            ubg.extend(np.broadcast_to(hi, (n,)).tolist())
            self._g_kinds.append((kind, n))

        for spec, n, dur in zip(PHASES, counts, durations, strict=True):
            Zs = ca.MX.sym(f"Z{spec.phase}", S.N_Z, n + 1)
            Us = ca.MX.sym(f"U{spec.phase}", S.N_U, n + 1)
            w += [ca.vec(Zs), ca.vec(Us)]
            lbw += [np.full(S.N_Z * (n + 1), -np.inf), np.tile(u_lo, n + 1)]
            ubw += [np.full(S.N_Z * (n + 1), np.inf), np.tile(u_hi, n + 1)]
            Z = ca.repmat(z_s, 1, n + 1) * Zs
            U = ca.repmat(u_s, 1, n + 1) * Us
            self._Z.append(Z)
            self._U.append(U)
            h = dur / n
            # RK4 substeps from the longest interval the phase may have (its duration is a
            # decision variable of the min-time problem)
            h_bound = o.max_durations[spec.phase] / n if self.schedule.mode == "event" else h
            n_sub = substeps(spec, float(h_bound), o.h_max, o.h_lash)
            F = self._interval_fn(spec, n_sub).map(n)
            hs = ca.repmat(h if isinstance(h, ca.MX) else ca.MX(h), 1, n)
            z_end, jerk, cost = F(Z[:, :n], U[:, :n], U[:, 1:], hs)
            add((z_end - Z[:, 1:]) / ca.repmat(z_s, 1, n), 0.0, 0.0, f"{spec.label}: shooting")
            node = self._node_fn(spec).map(n)
            g_path, g_act = node(Z[:, :n], U[:, :n], U[:, 1:], hs)
            add(g_path, -np.inf, 0.0, f"{spec.label}: path")
            add(g_act, -np.inf, 0.0, f"{spec.label}: actuators")
            self._jerk.append(ca.sum2(jerk))
            self._cost.append(ca.sum2(cost))
            objective = objective + ca.sum2(cost)
            if prev_z_end is None or prev_u_end is None:  # the computed steady start, eq. (28)
                start = self.boundary.start
                add(Zs[:, 0] - start.z / Z_SCALE, 0.0, 0.0, "start state")
                add(Us[:, 0] - start.u / U_SCALE, 0.0, 0.0, "start controls")
            else:  # phase linkage with the state map of the phase start
                mapped = enter(spec, prev_z_end, self.params, self.scenario, CASADI)
                add((Z[:, 0] - mapped) / z_s, 0.0, 0.0, f"{spec.label}: linkage")
                add((U[:, 0] - prev_u_end) / u_s, 0.0, 0.0, f"{spec.label}: control linkage")
            res = self._end_fn(spec)(Z[:, n], U[:, n])
            for k, cond in enumerate(spec.end_conditions):
                hi = 0.0 if cond.kind == "eq" else np.inf
                add(res[k], 0.0, hi, f"{spec.label}: {cond.name}")
            prev_z_end, prev_u_end = Z[:, n], U[:, n]
        assert prev_z_end is not None and prev_u_end is not None
        g_end = ca.vertcat(
            *path_constraints(prev_z_end, prev_u_end, self.params, self.scenario, CASADI)
        )
        add(g_end, -np.inf, 0.0, "final node: path")
        if self.schedule.mode == "event":
            w.append(self.T)
            sch = self.schedule
            lo_t = np.array(sch.min_durations, dtype=float)
            hi_t = np.array(o.max_durations, dtype=float)
            lo_t[Phase.SYNC] = hi_t[Phase.SYNC] = sch.min_durations[Phase.SYNC]
            lbw.append(lo_t)
            ubw.append(hi_t)
        self._w = ca.vertcat(*w)
        self._lbw, self._ubw = np.concatenate(lbw), np.concatenate(ubw)
        self._g = ca.vertcat(*g)
        self._lbg, self._ubg = np.array(lbg), np.array(ubg)
        self._objective = objective
        opts = {
            "ipopt.tol": o.tol,
            "ipopt.constr_viol_tol": 1e-9,
            "ipopt.max_iter": o.max_iter,
            "ipopt.print_level": 0,
            "print_time": False,
            "ipopt.sb": "yes",
            **dict(o.ipopt),
        }
        self.nlp = {"x": self._w, "f": self._objective, "g": self._g}
        self.solver_options = opts
        self.solver = ca.nlpsol("gearshift_ocp", "ipopt", self.nlp, opts)
        self._outputs = ca.Function(
            "outputs",
            [self._w],
            [
                ca.vertcat(*[ca.vec(z) for z in self._Z]),
                ca.vertcat(*[ca.vec(u) for u in self._U]),
                ca.vertcat(*self._jerk),
                ca.vertcat(*self._cost),
                self.T if self.schedule.mode == "event" else ca.DM.zeros(1),
            ],
        )
        self._g_fn = ca.Function("g", [self._w], [self._g])

    # -- guesses -------------------------------------------------------------------------
    def guess_from_trajectory(
        self, times: np.ndarray, z: np.ndarray, u: np.ndarray, phases: np.ndarray
    ) -> np.ndarray:
        """Scaled initial guess interpolated from a simulated trajectory (nodes of each phase)."""
        parts = []
        for spec, n in zip(PHASES, self.counts, strict=True):
            mask = phases == spec.phase
            tp, zp, up = times[mask], z[mask], u[mask]
            if len(tp) < 2:
                raise ValueError(f"the guess trajectory never enters the {spec.label} phase")
            grid = np.linspace(tp[0], tp[-1], n + 1)
            zi = np.stack([np.interp(grid, tp, zp[:, i]) for i in range(S.N_Z)])
            ui = np.stack([np.interp(grid, tp, up[:, i]) for i in range(S.N_U)])
            parts += [
                (zi / Z_SCALE[:, None]).ravel(order="F"),
                (ui / U_SCALE[:, None]).ravel(order="F"),
            ]
        if self.schedule.mode == "event":
            parts.append(np.array([np.ptp(times[phases == s.phase]) for s in PHASES]))
        return np.concatenate(parts)

    # -- solving -------------------------------------------------------------------------
    def solve(
        self,
        guess: np.ndarray,
        lam_g: np.ndarray | None = None,
        lam_x: np.ndarray | None = None,
        warm: bool = False,
    ) -> Solution:
        """Solve from a scaled guess; the result always carries IPOPT's status."""
        args: dict[str, Any] = dict(
            x0=guess, lbx=self._lbw, ubx=self._ubw, lbg=self._lbg, ubg=self._ubg
        )
        if warm and lam_g is not None and lam_x is not None:
            args.update(lam_g0=lam_g, lam_x0=lam_x)
        t0 = time.perf_counter()
        res = self.solver(**args)
        solve_time = time.perf_counter() - t0
        st = self.solver.stats()
        x = np.asarray(res["x"]).ravel()
        self.last = {
            "x": x,
            "lam_g": np.asarray(res["lam_g"]).ravel(),
            "lam_x": np.asarray(res["lam_x"]).ravel(),
        }
        stats = SolverStats(
            status=str(st.get("return_status", "unknown")),
            success=bool(st.get("success", False)),
            iterations=int(st.get("iter_count", -1)),
            solve_time=solve_time,
            build_time=self.build_time,
            objective=float(res["f"]),
            max_violation=self.max_violation(x),
        )
        return self._solution(x, stats)

    def evaluate(self, x: np.ndarray) -> tuple[float, dict[str, np.ndarray]]:
        """Objective and the constraint rows grouped by kind (residuals above their bounds)."""
        gx = np.asarray(self._g_fn(x)).ravel()
        viol = np.maximum(np.maximum(gx - self._ubg, self._lbg - gx), 0.0)
        rows, i = {}, 0
        for kind, n in self._g_kinds:
            rows[kind] = viol[i : i + n]
            i += n
        f = float(ca.Function("f", [self._w], [self._objective])(x))
        return f, rows

    def max_violation(self, x: np.ndarray) -> float:
        """Largest violation of the constraints and bounds at x, recomputed (scaled rows)."""
        gx = np.asarray(self._g_fn(x)).ravel()
        viol_g = np.maximum(np.maximum(gx - self._ubg, self._lbg - gx), 0.0)
        viol_x = np.maximum(np.maximum(x - self._ubw, self._lbw - x), 0.0)
        return float(max(viol_g.max(initial=0.0), viol_x.max(initial=0.0)))

    def _solution(self, x: np.ndarray, stats: SolverStats) -> Solution:
        z_all, u_all, jerk, cost, durations = (np.asarray(v).ravel() for v in self._outputs(x))
        if self.schedule.mode == "fixed":
            durations = np.array(self.schedule.durations, dtype=float)
        phases, iz, iu, t0 = [], 0, 0, 0.0
        for k, (spec, n) in enumerate(zip(PHASES, self.counts, strict=True)):
            z = z_all[iz : iz + S.N_Z * (n + 1)].reshape(n + 1, S.N_Z)
            u = u_all[iu : iu + S.N_U * (n + 1)].reshape(n + 1, S.N_U)
            iz += S.N_Z * (n + 1)
            iu += S.N_U * (n + 1)
            t = t0 + np.linspace(0.0, durations[k], n + 1)
            fuel = float(z[-1, S.M_FUEL] - z[0, S.M_FUEL])
            phases.append(
                PhaseTrajectory(spec.phase, t, z, u, float(jerk[k]), fuel, float(cost[k]))
            )
            t0 = float(t[-1])
        return Solution(
            phases=phases,
            stats=stats,
            params=self.params,
            scenario=self.scenario,
            options=self.options,
            objective=stats.objective,
        )


def simulate_heuristic(
    params: Params,
    scenario: Scenario,
    schedule: Schedule,
    dt: float,
    actions: list[list[float]] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t, z, u, phase) of a shift driven by the heuristic controller (or by given physical
    commands). Each phase's samples span it whole: its end state before the state map of the
    next phase is included."""
    from gearshift_env.simulator import Simulator

    from .heuristic import HeuristicController

    sim = Simulator(params, scenario, schedule, dt=dt)
    ctl = HeuristicController(params, scenario, schedule)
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
FORMAT_VERSION = 1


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


def save_solution(sol: Solution, path: str) -> None:
    """Write a solution as ``.npz``: arrays ``t{k}``, ``z{k}``, ``u{k}`` per phase k, and
    ``meta`` (JSON: format and package version, params, scenario, options, solver statistics,
    per-phase jerk/fuel/cost and the objective split). Written atomically."""
    import json
    import os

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
    tmp = f"{path}.tmp.npz"
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, path)


def load_solution(path: str) -> Solution:
    """Read a file written by ``save_solution``."""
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
    opts: dict[str, Any] = {
        k: tuple(v) if isinstance(v, list) else v for k, v in meta["options"].items()
    }
    opts["ipopt"] = tuple(tuple(x) for x in opts.get("ipopt", ()))
    sc: dict[str, Any] = dict(meta["scenario"])
    return Solution(
        phases=phases,
        stats=SolverStats(**meta["stats"]),
        params=_params_from_dict(meta["params"]),
        scenario=Scenario(**sc),
        options=OcpOptions(**opts),
        objective=meta["objective"],
    )


# -- robust solving --------------------------------------------------------------------------
def heuristic_guess(ocp: ShiftOcp) -> np.ndarray:
    """Initial guess of an OCP from a simulation of the heuristic controller."""
    t, z, u, ph = simulate_heuristic(ocp.params, ocp.scenario, ocp.schedule, ocp.options.dt)
    return ocp.guess_from_trajectory(t, z, u, ph)


WARM_START = {
    "ipopt.warm_start_init_point": "yes",
    "ipopt.warm_start_bound_push": 1e-9,
    "ipopt.warm_start_mult_bound_push": 1e-9,
    "ipopt.mu_init": 1e-5,
}


def solve_robust(ocp: ShiftOcp, guess: np.ndarray | None = None, seed: int = 0) -> Solution:
    """Solve with a bounded retry ladder; the returned solution says what was tried.

    Rungs: the guess with IPOPT's adaptive barrier update (on the default scenario it reached a
    lower optimum in fewer iterations than the monotone one); a primal-dual warm restart from
    where that stopped (an "acceptable" or iteration-limited end is usually close); the guess
    with the monotone update, and its warm restart; the guess perturbed by 1 % (the rung that
    recovers most failures in practice, numerics-and-benchmarks.md 4.4). The first
    ``Solve_Succeeded`` with a recomputed violation <= 1e-6 is returned; otherwise the last
    attempt, whose status says it failed.
    """
    x0 = heuristic_guess(ocp) if guess is None else guess
    rng = np.random.default_rng(seed)
    attempts = []
    adaptive = {"ipopt.mu_strategy": "adaptive"}
    rungs: list[tuple[str, np.ndarray | None, dict[str, Any]]] = [
        ("guess, mu_strategy=adaptive", x0, adaptive),
        ("warm restart", None, WARM_START),
        ("guess, monotone mu", x0, {}),
        ("warm restart", None, WARM_START),
        ("perturbed 1e-2, adaptive", x0 * (1 + 1e-2 * rng.standard_normal(x0.shape)), adaptive),
    ]
    sol = None
    for name, x, extra in rungs:
        solver = ocp.solver
        if extra:
            ocp.solver = ca.nlpsol(
                "gearshift_ocp_retry", "ipopt", ocp.nlp, {**ocp.solver_options, **extra}
            )
        try:
            if x is None:  # warm restart from the previous rung's end point and multipliers
                last = ocp.last
                sol = ocp.solve(last["x"], lam_g=last["lam_g"], lam_x=last["lam_x"], warm=True)
            else:
                sol = ocp.solve(x)
        finally:
            ocp.solver = solver
        attempts.append(
            {
                "rung": name,
                "status": sol.stats.status,
                "iterations": sol.stats.iterations,
                "solve_time": sol.stats.solve_time,
            }
        )
        if sol.stats.status == "Solve_Succeeded" and sol.stats.max_violation <= 1e-6:
            break
    assert sol is not None
    sol.meta["attempts"] = attempts
    return sol
