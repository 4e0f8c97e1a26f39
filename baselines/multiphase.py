"""A multi-phase direct-multiple-shooting NLP, generic over the phases' dynamics and costs.

Each phase k has ``N_k`` shooting intervals of equal length ``h_k = T_k / N_k`` on its duration
``T_k`` (a decision variable, fixed by its bounds when the duration is given), states and
first-order-hold controls at the ``N_k + 1`` nodes, and supplies CasADi functions (SX inside):

* ``interval(z, u_a, u_b, h, p) -> (z_end, cost, *extras)``: one shooting interval;
* ``node(z, u, u_next, h, p) -> g`` (``g <= 0``): path and actuator rows at each interval start;
* ``end(z, u, p) -> r``: the phase-end conditions, ``r == 0`` (eq) or ``r >= 0`` (ge);
* ``enter(z, p) -> z``: the state map at the phase start (the linkage from the previous phase).

``p`` is a parameter vector of the NLP (weights, scenario, start state): one NLP, and one
compiled library, serves every value of it. The start ``(z, u)`` of the first phase comes from
``start(p)``; controls are continuous across phases unless a phase says otherwise. The objective
is the sum of the interval costs. Variables are scaled to O(1) by the given scales.

The NLP can be evaluated by CasADi's virtual machine or, after ``generate_dependencies``, as C
compiled once and cached by the hash of its source (``codegen.compiled_library``). In the C, a
phase's shooting intervals and node rows, and their derivatives, are OpenMP loops (CasADi's
``map(n, "openmp")``; threads: ``OMP_NUM_THREADS``, default one per core); CasADi's own build
evaluates them serially.
"""

from __future__ import annotations

import contextlib
import io
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from .codegen import compiled_library


@contextlib.contextmanager
def _without_openmp_fallback_warnings() -> Iterator[None]:
    """Drop CasADi's warning that its own build evaluates OpenMP maps serially (true, and
    irrelevant for maps that only go into generated C); pass every other message on, to the
    stream it was written to."""
    out, err = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            yield
    finally:
        for buf, stream in ((out, sys.stdout), (err, sys.stderr)):
            lines = buf.getvalue().splitlines(True)
            stream.write("".join(line for line in lines if "WITH_OPENMP" not in line))


# what a solve reports every few iterations: iteration, objective, largest constraint violation
Progress = Callable[[int, float, float], None]
PROGRESS_EVERY = 10  # iterations between two reports


class _IterationReport(ca.Callback):
    """IPOPT's iteration callback: every ``PROGRESS_EVERY`` iterations, the objective and the
    largest violation of the constraint rows go to ``report``."""

    def __init__(self, n_x: int, lbg: np.ndarray, ubg: np.ndarray, report: Progress) -> None:
        ca.Callback.__init__(self)
        self.n_x, self.lbg, self.ubg, self.report, self.calls = n_x, lbg, ubg, report, 0
        self.construct("iteration_report", {})

    def get_n_in(self) -> int:
        return int(ca.nlpsol_n_out())

    def get_n_out(self) -> int:
        return 1

    def get_name_in(self, i: int) -> str:
        return str(ca.nlpsol_out(i))

    def get_name_out(self, i: int) -> str:
        return "stop"

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        name = ca.nlpsol_out(i)
        sizes = {"f": 1, "x": self.n_x, "lam_x": self.n_x, "g": self.lbg.size}
        sizes["lam_g"] = self.lbg.size
        return ca.Sparsity.dense(sizes[name]) if name in sizes else ca.Sparsity(0, 0)

    def eval(self, arg: Sequence[Any]) -> list[int]:
        # the first call is at iteration 0, then one every PROGRESS_EVERY iterations
        g = np.asarray(arg[2]).ravel()
        viol = np.maximum(np.maximum(g - self.ubg, self.lbg - g), 0.0).max(initial=0.0)
        self.report(PROGRESS_EVERY * self.calls, float(arg[1]), float(viol))
        self.calls += 1
        return [0]


@dataclass
class ConstraintRows:
    """The constraint rows of an NLP as they are added: expressions, bounds, and the kind and
    count of each addition (``violations`` groups by kind)."""

    g: list[ca.MX] = field(default_factory=list)
    lbg: list[float] = field(default_factory=list)
    ubg: list[float] = field(default_factory=list)
    kinds: list[tuple[str, int]] = field(default_factory=list)

    def add(self, expr: ca.MX, lo: float, hi: float, kind: str) -> None:
        """Rows ``lo <= expr <= hi`` (an empty ``expr`` adds nothing)."""
        size = expr.numel()
        if size == 0:
            return
        self.g.append(ca.vec(expr))
        self.lbg.extend([lo] * size)
        self.ubg.extend([hi] * size)
        self.kinds.append((kind, size))


@dataclass(frozen=True)
class PhaseBlock:
    """One phase of a multi-phase OCP."""

    name: str
    intervals: int
    interval: ca.Function
    node: ca.Function | None = None
    end: ca.Function | None = None
    end_kinds: tuple[str, ...] = ()  # "eq" or "ge" per row of end
    enter: ca.Function | None = None
    continuous_controls: bool = True  # U at the phase start = U at the previous phase end
    extras: tuple[str, ...] = ()  # names of the interval's extra outputs, summed per phase


@dataclass(slots=True)
class NlpResult:
    """What IPOPT returned: the point, the multipliers, its status and statistics."""

    x: np.ndarray
    lam_g: np.ndarray
    lam_x: np.ndarray
    objective: float
    status: str
    success: bool  # IPOPT's own flag (True also for "Solved_To_Acceptable_Level")
    iterations: int
    solve_time: float
    max_violation: float  # recomputed from x: constraints and bounds
    # max |grad f + J^T lam_g + lam_x| recomputed at x: the dual infeasibility in units of the
    # objective per unit of a (scaled) variable, whatever scaling IPOPT worked with
    stationarity: float = float("nan")


@dataclass(frozen=True, slots=True)
class Layout:
    """Where one phase's variables sit in the decision vector."""

    z: slice
    u: slice
    n: int


class MultiPhaseNlp:
    """The NLP of a chain of phase blocks; built once, solved for any parameters and bounds."""

    plugin = "ipopt"  # the nlpsol plugin that solves it

    def solver_options(self, opts: dict[str, Any]) -> dict[str, Any]:
        """The options handed to ``nlpsol`` (IPOPT's own, as given)."""
        return opts

    def __init__(
        self,
        name: str,
        blocks: Sequence[PhaseBlock],
        start: ca.Function,
        n_p: int,
        z_scale: np.ndarray,
        u_scale: np.ndarray,
        u_bounds: tuple[np.ndarray, np.ndarray],
        final: ca.Function | None = None,
        compiled: bool = True,
        solver_options: dict[str, Any] | None = None,
    ) -> None:
        t0 = time.perf_counter()
        self.name, self.blocks = name, list(blocks)
        self.n_z, self.n_u, self.n_p = len(z_scale), len(u_scale), n_p
        self.z_scale, self.u_scale = np.asarray(z_scale, float), np.asarray(u_scale, float)
        self.options = dict(solver_options or {})
        self.library: str | None = None
        if compiled:  # the C evaluates the shooting intervals of a phase on OpenMP threads;
            # CasADi's own build evaluates the same maps serially (``violations``, ``unpack``)
            with _without_openmp_fallback_warnings():
                self._build(start, u_bounds, final, "openmp")
                vm = ca.nlpsol(name, self.plugin, self.nlp, self.solver_options(self.options))
            self.library = compiled_library(vm, name)  # a cold build says so as it starts
        else:
            self._build(start, u_bounds, final, "serial")
        self._solvers: dict[str, ca.Function] = {}
        self.build_time = time.perf_counter() - t0

    # -- construction --------------------------------------------------------------------
    def _phase_layout(
        self, u_bounds: tuple[np.ndarray, np.ndarray]
    ) -> tuple[list[Layout], np.ndarray, np.ndarray]:
        """Where each phase's node states and controls sit in the (phase-wise) decision
        vector, durations last, and the vector's bounds (the durations in [0, inf))."""
        nz, nu, m = self.n_z, self.n_u, len(self.blocks)
        u_lo, u_hi = (np.asarray(b, float) / self.u_scale for b in u_bounds)
        layout, lo, hi, offset = [], [], [], 0
        for b in self.blocks:
            n = b.intervals
            z_end, u_end = offset + nz * (n + 1), offset + (nz + nu) * (n + 1)
            layout.append(Layout(slice(offset, z_end), slice(z_end, u_end), n))
            lo += [np.full(nz * (n + 1), -np.inf), np.tile(u_lo, n + 1)]
            hi += [np.full(nz * (n + 1), np.inf), np.tile(u_hi, n + 1)]
            offset = u_end
        lo.append(np.zeros(m))
        hi.append(np.full(m, np.inf))
        return layout, np.concatenate(lo), np.concatenate(hi)

    def _build(
        self,
        start: ca.Function,
        u_bounds: tuple[np.ndarray, np.ndarray],
        final: ca.Function | None,
        parallel: str,
    ) -> None:
        nz, nu = self.n_z, self.n_u
        zs, us = ca.DM(self.z_scale), ca.DM(self.u_scale)
        self.p = ca.MX.sym("p", self.n_p)
        self.T = ca.MX.sym("T", len(self.blocks))
        w: list[ca.MX] = []
        rows = ConstraintRows()
        add = rows.add
        self.layout, self.lbw, self.ubw = self._phase_layout(u_bounds)
        outs_z, outs_u, costs, extras = [], [], [], []
        objective: ca.MX = ca.MX(0)
        prev: tuple[ca.MX, ca.MX] | None = None
        for k, b in enumerate(self.blocks):
            n = b.intervals
            Zs, Us = ca.MX.sym(f"Z{k}", nz, n + 1), ca.MX.sym(f"U{k}", nu, n + 1)
            w += [ca.vec(Zs), ca.vec(Us)]
            Z, U = ca.repmat(zs, 1, n + 1) * Zs, ca.repmat(us, 1, n + 1) * Us
            hs = ca.repmat(self.T[k] / n, 1, n)
            ps = ca.repmat(self.p, 1, n)
            res = b.interval.map(n, parallel)(Z[:, :n], U[:, :n], U[:, 1:], hs, ps)
            add((res[0] - Z[:, 1:]) / ca.repmat(zs, 1, n), 0.0, 0.0, f"{b.name}: shooting")
            if b.node is not None:
                add(
                    b.node.map(n, parallel)(Z[:, :n], U[:, :n], U[:, 1:], hs, ps),
                    -np.inf,
                    0.0,
                    f"{b.name}: path",
                )
            cost = ca.sum2(res[1])
            objective = objective + cost
            costs.append(cost)
            extras.append(ca.vertcat(*[ca.sum2(e) for e in res[2:]]) if b.extras else ca.MX())
            if prev is None:
                z0, u0 = start(self.p)
                add(Zs[:, 0] - z0 / zs, 0.0, 0.0, "start state")
                add(Us[:, 0] - u0 / us, 0.0, 0.0, "start controls")
            else:
                z_in = prev[0] if b.enter is None else b.enter(prev[0], self.p)
                add((Z[:, 0] - z_in) / zs, 0.0, 0.0, f"{b.name}: linkage")
                if b.continuous_controls:
                    add((U[:, 0] - prev[1]) / us, 0.0, 0.0, f"{b.name}: control linkage")
            if b.end is not None:
                r = b.end(Z[:, n], U[:, n], self.p)
                for i, kind in enumerate(b.end_kinds):
                    add(r[i], 0.0, 0.0 if kind == "eq" else np.inf, f"{b.name}: end {i}")
            prev = (Z[:, n], U[:, n])
            outs_z.append(ca.vec(Z))
            outs_u.append(ca.vec(U))
        assert prev is not None
        if final is not None:
            add(final(prev[0], prev[1], self.p), -np.inf, 0.0, "final node")
        w.append(self.T)  # bounded per solve (``bounds``)
        self._assemble(w, rows, objective, [*outs_z, *outs_u, ca.vertcat(*costs), *extras])

    def _assemble(
        self, w: list[ca.MX], rows: ConstraintRows, objective: ca.MX, outputs: list[ca.MX]
    ) -> None:
        """The NLP of the variables ``w``, the constraint rows and the objective, and the
        functions that evaluate it: constraints, objective, and ``outputs`` with the durations
        (``unpack``)."""
        self.x = ca.vertcat(*w)
        self.n_x = self.x.numel()
        self.g = ca.vertcat(*rows.g)
        self.lbg, self.ubg = np.array(rows.lbg), np.array(rows.ubg)
        self.rows = rows.kinds
        self.objective = objective
        self.nlp = {"x": self.x, "p": self.p, "f": objective, "g": self.g}
        self._g_fn = ca.Function("g", [self.x, self.p], [self.g])
        self._f_fn = ca.Function("f", [self.x, self.p], [objective])
        self._outputs = ca.Function("outputs", [self.x, self.p], [*outputs, self.T])

    # -- solving -------------------------------------------------------------------------
    def solver(self, extra: dict[str, Any] | None = None) -> ca.Function:
        """The IPOPT solver with the base options updated by ``extra`` (built once each)."""
        opts = {**self.options, **(extra or {})}
        key = repr(sorted(opts.items()))
        if key not in self._solvers:
            source = self.library if self.library is not None else self.nlp
            self._solvers[key] = ca.nlpsol(
                self.name, self.plugin, source, self.solver_options(opts)
            )
        return self._solvers[key]

    def bounds(
        self, t_lo: Sequence[float] | np.ndarray, t_hi: Sequence[float] | np.ndarray
    ) -> tuple[np.ndarray, ...]:
        """Variable bounds with the phase durations in [t_lo, t_hi] (equal: fixed)."""
        lbx, ubx = self.lbw.copy(), self.ubw.copy()
        lbx[-len(self.blocks) :], ubx[-len(self.blocks) :] = t_lo, t_hi
        return lbx, ubx

    def objective_scaling_factor(
        self,
        x0: np.ndarray,
        p: np.ndarray,
        t_lo: Sequence[float] | np.ndarray,
        t_hi: Sequence[float] | np.ndarray,
        scale: float,
        extra: dict[str, Any] | None = None,
    ) -> float:
        """IPOPT's ``obj_scaling_factor`` that makes the objective it sees ``scale`` times ours
        from any start x0 (durations in [t_lo, t_hi]).

        IPOPT's gradient-based scaling (its default) multiplies the objective by
        1 / max(1, |grad f(x0)|_inf / nlp_scaling_max_gradient), the gradient taken over the
        variables not fixed by their bounds (IPOPT takes fixed ones out): a factor of the
        start, so that a tolerance on the scaled dual infeasibility asks another precision of
        each start. The returned factor cancels it; the constraint rows keep their gradient
        scaling.
        """
        opts = {**self.options, **(extra or {})}
        if self.plugin != "ipopt":  # fatrop scales nothing: the factor is the scale
            return scale
        if opts.get("ipopt.nlp_scaling_method", "gradient-based") != "gradient-based":
            return scale
        lbx, ubx = self.bounds(t_lo, t_hi)
        grad = np.asarray(self.solver().get_function("nlp_grad_f")(x=x0, p=p)["grad_f_x"]).ravel()
        limit = float(opts.get("ipopt.nlp_scaling_max_gradient", 100.0))
        return scale * max(1.0, float(np.abs(grad[lbx != ubx]).max(initial=0.0)) / limit)

    def solve(
        self,
        x0: np.ndarray | None,
        p: np.ndarray,
        t_lo: Sequence[float] | np.ndarray,
        t_hi: Sequence[float] | np.ndarray,
        warm: NlpResult | None = None,
        extra: dict[str, Any] | None = None,
        objective_scale: float | None = None,
        progress: Progress | None = None,
    ) -> NlpResult:
        """Solve from x0 (default: ``warm.x``) with the multipliers of ``warm`` if given; the
        result carries IPOPT's status. With ``objective_scale``, IPOPT sees the objective times
        that factor whatever the start (``objective_scaling_factor``), so that its tolerance
        asks the same precision of every start. ``progress(iteration, objective, violation)``
        is called every ``PROGRESS_EVERY`` iterations (IPOPT only)."""
        lbx, ubx = self.bounds(t_lo, t_hi)
        if x0 is None:
            if warm is None:
                raise ValueError("solve needs x0 or a warm start")
            x0 = warm.x
        args: dict[str, Any] = dict(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=self.lbg, ubg=self.ubg)
        if warm is not None:
            args.update(lam_g0=warm.lam_g, lam_x0=warm.lam_x)
        report = None
        if progress is not None and self.plugin == "ipopt":
            report = _IterationReport(self.n_x, self.lbg, self.ubg, progress)
        if objective_scale is None and report is None:
            solver = self.solver(extra)
        else:  # one solver per start's factor: built on the spot (milliseconds), not cached
            opts = {**self.options, **(extra or {})}
            if objective_scale is not None:
                factor = self.objective_scaling_factor(x0, p, t_lo, t_hi, objective_scale, extra)
                opts["ipopt.obj_scaling_factor"] = factor
            if report is not None:
                opts.update(iteration_callback=report, iteration_callback_step=PROGRESS_EVERY)
            source = self.library if self.library is not None else self.nlp
            solver = ca.nlpsol(self.name, self.plugin, source, self.solver_options(opts))
        t0 = time.perf_counter()
        res = solver(**args)
        solve_time = time.perf_counter() - t0
        st = solver.stats()
        x = np.asarray(res["x"]).ravel()
        return NlpResult(
            x=x,
            lam_g=np.asarray(res["lam_g"]).ravel(),
            lam_x=np.asarray(res["lam_x"]).ravel(),
            objective=float(res["f"]),
            status=str(st.get("return_status", "unknown")),
            success=bool(st.get("success", False)),
            iterations=int(st.get("iter_count", -1)),
            solve_time=solve_time,
            max_violation=self.max_violation(x, p, lbx, ubx),
            stationarity=self.stationarity(x, p, res["lam_g"], res["lam_x"]),
        )

    # -- evaluation ----------------------------------------------------------------------
    def constraints_at(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The constraint rows g(x, p) (scaled units; bounds ``lbg``, ``ubg``)."""
        return np.asarray(self._g_fn(x, p)).ravel()

    def violations(self, x: np.ndarray, p: np.ndarray) -> dict[str, np.ndarray]:
        """The constraint rows' violations (>= 0, scaled units) grouped by kind."""
        gx = self.constraints_at(x, p)
        viol = np.maximum(np.maximum(gx - self.ubg, self.lbg - gx), 0.0)
        rows: dict[str, np.ndarray] = {}
        i = 0
        for kind, n in self.rows:
            rows[kind] = np.concatenate([rows.get(kind, np.zeros(0)), viol[i : i + n]])
            i += n
        return rows

    def max_violation(
        self, x: np.ndarray, p: np.ndarray, lbx: np.ndarray, ubx: np.ndarray
    ) -> float:
        """Largest violation of the constraints and bounds at x, recomputed (scaled rows)."""
        gx = self.constraints_at(x, p)
        viol_g = np.maximum(np.maximum(gx - self.ubg, self.lbg - gx), 0.0)
        viol_x = np.maximum(np.maximum(x - ubx, lbx - x), 0.0)
        return float(max(viol_g.max(initial=0.0), viol_x.max(initial=0.0)))

    def stationarity(self, x: np.ndarray, p: np.ndarray, lam_g: Any, lam_x: Any) -> float:
        """max |grad f + J^T lam_g + lam_x| at x: the unscaled dual infeasibility."""
        solver = self.solver()
        grad = np.asarray(solver.get_function("nlp_grad_f")(x=x, p=p)["grad_f_x"]).ravel()
        jac = solver.get_function("nlp_jac_g")(x=x, p=p)["jac_g_x"]
        residual = grad + np.asarray(jac.T @ ca.DM(lam_g)).ravel() + np.asarray(lam_x).ravel()
        return float(np.abs(residual).max(initial=0.0))

    def objective_at(self, x: np.ndarray, p: np.ndarray) -> float:
        """The objective at x."""
        return float(self._f_fn(x, p))

    def unpack(self, x: np.ndarray, p: np.ndarray) -> list[dict[str, Any]]:
        """Per phase: durations, node states and controls (physical units), cost and extras."""
        out = [np.asarray(v) for v in self._outputs(x, p)]
        m = len(self.blocks)
        zs, us, costs = out[:m], out[m : 2 * m], out[2 * m].ravel()
        extras, durations = out[2 * m + 1 : 3 * m + 1], out[3 * m + 1].ravel()
        phases = []
        for k, b in enumerate(self.blocks):
            n = b.intervals
            phases.append(
                {
                    "duration": float(durations[k]),
                    "z": zs[k].reshape(n + 1, self.n_z),
                    "u": us[k].reshape(n + 1, self.n_u),
                    "cost": float(costs[k]),
                    **{e: float(v) for e, v in zip(b.extras, extras[k].ravel(), strict=True)},
                }
            )
        return phases

    def pack(
        self, z: Sequence[np.ndarray], u: Sequence[np.ndarray], T: Sequence[float]
    ) -> np.ndarray:
        """The scaled decision vector of per-phase node states and controls (physical units)."""
        parts = []
        for zk, uk in zip(z, u, strict=True):
            parts += [(zk / self.z_scale).ravel(), (uk / self.u_scale).ravel()]
        return np.concatenate([*parts, np.asarray(T, float)])
