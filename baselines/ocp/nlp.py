"""A multi-phase direct-multiple-shooting NLP: the phase blocks, the variable layout, solving.

Each phase k has ``N_k`` shooting intervals of equal length ``h_k = T_k / N_k`` on its duration
``T_k`` (a decision variable, fixed by its bounds when the duration is given), states and
first-order-hold controls at the ``N_k + 1`` nodes. A phase is given by CasADi functions (SX):

* ``step(z, k1, u_mid, u_end, h, p) -> (z_end, slope at z_end, residuals)``: one RK4 substep
  from z with slope k1; an interval is ``substeps`` of them (``model.integrate.rk4_chain``);
* ``slope(z, u, p) -> dz/dt``;
* ``node(z, u_a, u_b, h, p) -> g`` (``g <= 0``): path and actuator rows at each interval start;
* ``end(z, u, p) -> r``: the phase-end conditions, ``r == 0`` (eq) or ``r >= 0`` (ge);
* ``enter(z, p) -> z``: the state map at the phase start (the linkage from the previous phase).

The NLP-level functions: ``start(p) -> (z, u)`` of the first phase, ``final(z, u, p) <= 0`` at
the last node, and ``cost(jerk, dz, duration, p)``, linear in its first three arguments: the
objective is the cost of every phase with ``jerk`` the sum of squares of its substeps'
residuals, ``dz`` its state change from first to last node and ``duration`` its length.

``p`` is a parameter vector of the NLP (weights, scenario, start state): one NLP, and one
compiled library, serves every value of it. Controls are continuous across phases unless a
phase says otherwise. Variables are scaled to O(1) by the given scales and ordered phase by
phase (node states, node controls), the durations last.

Two transcriptions pose this one NLP: ``transcription.BlockNlp`` (the default: derivatives
assembled from per-interval blocks, a Gauss-Newton or exact Hessian) and
``reference.WholeNlp`` (CasADi's own derivatives of the whole NLP, the previous path).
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

# what a solve reports every few iterations: iteration, objective, largest constraint violation
Progress = Callable[[int, float, float], None]
PROGRESS_EVERY = 10  # iterations between two reports


@dataclass(frozen=True)
class PhaseBlock:
    """One phase of a multi-phase OCP (see the module docstring)."""

    name: str
    intervals: int
    substeps: int
    step: ca.Function
    slope: ca.Function
    node: ca.Function | None = None
    end: ca.Function | None = None
    end_kinds: tuple[str, ...] = ()  # "eq" or "ge" per row of end
    enter: ca.Function | None = None
    continuous_controls: bool = True  # U at the phase start = U at the previous phase end
    # a residual (z, u, p) -> scalar at the nodes 1 .. n - 1 whose sign a solve may prescribe
    # (rows "NAME: closure"): a discrete choice of the optimum made explicit
    switch: ca.Function | None = None

    def __post_init__(self) -> None:
        if self.intervals < 1 or self.substeps < 1:
            raise ValueError(f"phase {self.name}: intervals and substeps must be >= 1")
        n_end = 0 if self.end is None else self.end.numel_out(0)
        if len(self.end_kinds) != n_end or not set(self.end_kinds) <= {"eq", "ge"}:
            raise ValueError(f"phase {self.name}: one end kind ('eq' or 'ge') per end row")


@dataclass(slots=True)
class NlpResult:
    """What the solver returned: the point, the multipliers, its status and statistics."""

    x: np.ndarray
    lam_g: np.ndarray
    lam_x: np.ndarray
    objective: float
    status: str
    success: bool  # the solver's own flag (True also for "Solved_To_Acceptable_Level")
    iterations: int
    solve_time: float
    max_violation: float  # recomputed from x: constraints and bounds
    # max |grad f + J^T lam_g + lam_x| recomputed at x: the dual infeasibility in units of the
    # objective per unit of a (scaled) variable, whatever scaling the solver worked with
    stationarity: float = float("nan")
    # per iteration: IPOPT's Hessian regularisation (lg(rg)), 0 where none was needed
    regularisation: tuple[float, ...] = ()
    timings: dict[str, float] = field(default_factory=dict)  # s, by function, from stats()


@dataclass(frozen=True, slots=True)
class Layout:
    """Where one phase's variables sit in the decision vector."""

    z: slice
    u: slice
    n: int


@dataclass
class ConstraintRows:
    """Constraint rows as they are added: their count, bounds and kind (``violations``)."""

    lbg: list[float] = field(default_factory=list)
    ubg: list[float] = field(default_factory=list)
    kinds: list[tuple[str, int]] = field(default_factory=list)

    def add(self, size: int, lo: float, hi: float, kind: str) -> slice:
        """``size`` rows ``lo <= g <= hi``; returns where they sit."""
        start = len(self.lbg)
        if size:
            self.lbg.extend([lo] * size)
            self.ubg.extend([hi] * size)
            self.kinds.append((kind, size))
        return slice(start, start + size)


@contextlib.contextmanager
def without_openmp_fallback_warnings() -> Iterator[None]:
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


def phase_layout(
    blocks: Sequence[PhaseBlock], n_z: int, u_lo: np.ndarray, u_hi: np.ndarray
) -> tuple[list[Layout], np.ndarray, np.ndarray]:
    """Where each phase's node states and controls sit in the decision vector (phase by phase,
    the durations last) and the vector's bounds (scaled controls; durations in [0, inf))."""
    nu = len(u_lo)
    layout, lo, hi, offset = [], [], [], 0
    for b in blocks:
        n = b.intervals
        z_end, u_end = offset + n_z * (n + 1), offset + (n_z + nu) * (n + 1)
        layout.append(Layout(slice(offset, z_end), slice(z_end, u_end), n))
        lo += [np.full(n_z * (n + 1), -np.inf), np.tile(u_lo, n + 1)]
        hi += [np.full(n_z * (n + 1), np.inf), np.tile(u_hi, n + 1)]
        offset = u_end
    lo.append(np.zeros(len(blocks)))
    hi.append(np.full(len(blocks), np.inf))
    return layout, np.concatenate(lo), np.concatenate(hi)


class MultiPhaseNlp:
    """What both transcriptions share: the layout, bounds, guesses, solving and the checks
    recomputed from a returned point. A subclass builds ``nlp`` (the dict ``nlpsol`` takes),
    ``lbg``/``ubg``/``rows`` and the evaluation methods."""

    plugin = "ipopt"  # the nlpsol plugin that solves it
    name: str
    nlp: dict[str, Any] | str
    lbg: np.ndarray
    ubg: np.ndarray
    rows: list[tuple[str, int]]

    def __init__(
        self,
        name: str,
        blocks: Sequence[PhaseBlock],
        z_scale: np.ndarray,
        u_scale: np.ndarray,
        u_bounds: tuple[np.ndarray, np.ndarray],
        solver_options: dict[str, Any] | None = None,
    ) -> None:
        self.t0 = time.perf_counter()
        self.name, self.blocks = name, list(blocks)
        self.n_z, self.n_u = len(z_scale), len(u_scale)
        self.z_scale, self.u_scale = np.asarray(z_scale, float), np.asarray(u_scale, float)
        self.options = dict(solver_options or {})
        u_lo, u_hi = (np.asarray(b, float) / self.u_scale for b in u_bounds)
        self.layout, self.lbw, self.ubw = phase_layout(self.blocks, self.n_z, u_lo, u_hi)
        self.n_x = self.lbw.size
        self._solvers: dict[str, ca.Function] = {}

    # -- what a subclass provides ---------------------------------------------------------
    def nlp_source(self) -> Any:
        """What ``nlpsol`` is built from (the NLP dict, or a compiled library)."""
        return self.nlp

    def solver_options(self, opts: dict[str, Any]) -> dict[str, Any]:
        """The options handed to ``nlpsol`` for the solver options ``opts`` (a ``hessian``
        entry chooses the Hessian where the transcription offers a choice)."""
        return {k: v for k, v in opts.items() if k != "hessian"}

    def constraints_at(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The constraint rows g(x, p) (scaled units; bounds ``lbg``, ``ubg``)."""
        raise NotImplementedError

    def objective_at(self, x: np.ndarray, p: np.ndarray) -> float:
        """The objective at x."""
        raise NotImplementedError

    def gradient_at(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The objective's gradient at x."""
        raise NotImplementedError

    def jacobian_at(self, x: np.ndarray, p: np.ndarray) -> ca.DM:
        """The constraint Jacobian at x (sparse)."""
        raise NotImplementedError

    def phase_costs(self, x: np.ndarray, p: np.ndarray) -> list[tuple[float, float]]:
        """(jerk, cost) of every phase at x."""
        raise NotImplementedError

    # -- solving -------------------------------------------------------------------------
    def solver(self, extra: dict[str, Any] | None = None) -> ca.Function:
        """The solver with the base options updated by ``extra`` (built once each)."""
        opts = {**self.options, **(extra or {})}
        key = repr(sorted(opts.items()))
        if key not in self._solvers:
            self._solvers[key] = ca.nlpsol(
                self.name, self.plugin, self.nlp_source(), self.solver_options(opts)
            )
        return self._solvers[key]

    def bounds(
        self, t_lo: Sequence[float] | np.ndarray, t_hi: Sequence[float] | np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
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
        grad = self.gradient_at(x0, p)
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
        lbg: np.ndarray | None = None,
        ubg: np.ndarray | None = None,
    ) -> NlpResult:
        """Solve from x0 (default: ``warm.x``) with the multipliers of ``warm`` if given; the
        result carries the solver's status. With ``objective_scale``, IPOPT sees the objective
        times that factor whatever the start (``objective_scaling_factor``), so that its
        tolerance asks the same precision of every start. ``progress(iteration, objective,
        violation)`` is called every ``PROGRESS_EVERY`` iterations (IPOPT only). ``lbg``,
        ``ubg`` replace the rows' bounds."""
        lbx, ubx = self.bounds(t_lo, t_hi)
        lbg = self.lbg if lbg is None else lbg
        ubg = self.ubg if ubg is None else ubg
        if x0 is None:
            if warm is None:
                raise ValueError("solve needs x0 or a warm start")
            x0 = warm.x
        args: dict[str, Any] = dict(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        if warm is not None:
            args.update(lam_g0=warm.lam_g, lam_x0=warm.lam_x)
        report = None
        if progress is not None and self.plugin == "ipopt":
            report = _IterationReport(self.n_x, lbg, ubg, progress)
        if objective_scale is None and report is None:
            solver = self.solver(extra)
        else:  # one solver per start's factor: built on the spot (milliseconds), not cached
            opts = {**self.options, **(extra or {})}
            if objective_scale is not None:
                factor = self.objective_scaling_factor(x0, p, t_lo, t_hi, objective_scale, extra)
                opts["ipopt.obj_scaling_factor"] = factor
            if report is not None:
                opts.update(iteration_callback=report, iteration_callback_step=PROGRESS_EVERY)
            solver = ca.nlpsol(self.name, self.plugin, self.nlp_source(), self.solver_options(opts))
        t0 = time.perf_counter()
        res = solver(**args)
        solve_time = time.perf_counter() - t0
        st = solver.stats()
        x = np.asarray(res["x"]).ravel()
        lam_g, lam_x = np.asarray(res["lam_g"]).ravel(), np.asarray(res["lam_x"]).ravel()
        iters = st.get("iterations", {}) or {}
        return NlpResult(
            x=x,
            lam_g=lam_g,
            lam_x=lam_x,
            objective=self.objective_at(x, p),
            status=str(st.get("return_status", "unknown")),
            success=bool(st.get("success", False)),
            iterations=int(st.get("iter_count", -1)),
            solve_time=solve_time,
            max_violation=self.max_violation(x, p, lbx, ubx, lbg, ubg),
            stationarity=self.stationarity(x, p, lam_g, lam_x),
            regularisation=tuple(float(r) for r in iters.get("regularization_size", ())),
            timings={k[7:]: float(v) for k, v in st.items() if k.startswith("t_wall_")},
        )

    # -- evaluation ----------------------------------------------------------------------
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
        self,
        x: np.ndarray,
        p: np.ndarray,
        lbx: np.ndarray,
        ubx: np.ndarray,
        lbg: np.ndarray | None = None,
        ubg: np.ndarray | None = None,
    ) -> float:
        """Largest violation of the constraints and bounds at x, recomputed (scaled rows)."""
        gx = self.constraints_at(x, p)
        lbg = self.lbg if lbg is None else lbg
        ubg = self.ubg if ubg is None else ubg
        viol_g = np.maximum(np.maximum(gx - ubg, lbg - gx), 0.0)
        viol_x = np.maximum(np.maximum(x - ubx, lbx - x), 0.0)
        return float(max(viol_g.max(initial=0.0), viol_x.max(initial=0.0)))

    def stationarity(self, x: np.ndarray, p: np.ndarray, lam_g: Any, lam_x: Any) -> float:
        """max |grad f + J^T lam_g + lam_x| at x: the unscaled dual infeasibility."""
        jac = self.jacobian_at(x, p)
        residual = self.gradient_at(x, p) + np.asarray(jac.T @ ca.DM(lam_g)).ravel()
        return float(np.abs(residual + np.asarray(lam_x).ravel()).max(initial=0.0))

    def switch_rows(self) -> tuple[int, int]:
        """(first row, count) of the closure rows (a phase's ``switch`` at its nodes 1 .. n-1),
        (0, 0) if there are none."""
        at = 0
        for kind, n in self.rows:
            if kind.endswith(": closure"):
                return at, n
            at += n
        return 0, 0

    def switch_bounds(self, node: int | None) -> tuple[np.ndarray, np.ndarray]:
        """The rows' bounds with the switch negative before ``node`` and non-negative from it
        on (node n: negative at every inner node), free with None."""
        lbg, ubg = self.lbg.copy(), self.ubg.copy()
        at, n = self.switch_rows()
        if not n:
            if node is not None:
                raise ValueError("a closure node needs an NLP with closure rows")
            return lbg, ubg
        rows = slice(at, at + n)
        if node is None:
            lbg[rows], ubg[rows] = -np.inf, np.inf
            return lbg, ubg
        if not (isinstance(node, int | np.integer) and 1 <= node <= n + 1):
            raise ValueError(f"invalid closure node {node!r}: an integer in 1 .. {n + 1}")
        k = np.arange(1, n + 1)
        lbg[rows] = np.where(k >= node, 0.0, -np.inf)
        ubg[rows] = np.where(k >= node, np.inf, 0.0)
        return lbg, ubg

    def phase_vector(self, x: np.ndarray) -> np.ndarray:
        """x in the phase-wise layout (``layout``): x itself here."""
        return np.asarray(x, float)

    def unpack(self, x: np.ndarray, p: np.ndarray) -> list[dict[str, Any]]:
        """Per phase: duration, node states and controls (physical units), jerk and cost."""
        m = len(self.blocks)
        xp = self.phase_vector(x)
        durations = xp[-m:]
        out = []
        for k, (lay, (jerk, cost)) in enumerate(
            zip(self.layout, self.phase_costs(x, p), strict=True)
        ):
            z = xp[lay.z].reshape(lay.n + 1, self.n_z) * self.z_scale
            u = xp[lay.u].reshape(lay.n + 1, self.n_u) * self.u_scale
            out.append(
                {"duration": float(durations[k]), "z": z, "u": u, "cost": cost, "jerk": jerk}
            )
        return out

    def pack(
        self, z: Sequence[np.ndarray], u: Sequence[np.ndarray], T: Sequence[float]
    ) -> np.ndarray:
        """The scaled decision vector of per-phase node states and controls (physical units)."""
        parts = []
        for zk, uk in zip(z, u, strict=True):
            parts += [(zk / self.z_scale).ravel(), (uk / self.u_scale).ravel()]
        return np.concatenate([*parts, np.asarray(T, float)])


def cost_coefficients(cost: ca.Function, n_z: int, n_p: int) -> ca.Function:
    """(w_jerk, c_dz, c_duration)(p) of a cost linear in (jerk, dz, duration); ``ValueError``
    if it is not linear in them."""
    jerk, dz, dur, p = ca.SX.sym("jerk"), ca.SX.sym("dz", n_z), ca.SX.sym("d"), ca.SX.sym("p", n_p)
    a = ca.vertcat(jerk, dz, dur)
    grad = ca.gradient(cost(jerk, dz, dur, p), a)
    if ca.depends_on(grad, a):
        raise ValueError("the cost must be linear in (jerk, dz, duration)")
    return ca.Function("cost_coefficients", [p], [grad[0], grad[1 : 1 + n_z], grad[-1]])
