"""The previous transcription, kept as the reference path: the whole NLP as one MX graph whose
derivatives (Jacobian, exact Lagrangian Hessian) CasADi generates itself.

The same ``PhaseBlock`` s pose the same problem as ``transcription.BlockNlp`` (a phase's
interval is ``model.integrate.rk4_chain`` over its substep, the objective each interval's
cost), so the two agree on the constraints, their Jacobian and the objective at every feasible
point (tested). Evaluated by CasADi's virtual machine or, compiled, as one C file of every
function IPOPT calls (``baselines.codegen.compiled_library``: about 52 MB of C for the shift,
6 minutes of one core at ``-O1``); a phase's shooting intervals are OpenMP maps in that C.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from baselines.codegen import compiled_library
from gearshift_env.casadi_ops import CASADI
from gearshift_env.model.integrate import rk4_chain

from .nlp import (
    ConstraintRows,
    MultiPhaseNlp,
    PhaseBlock,
    without_openmp_fallback_warnings,
)


def interval_function(b: PhaseBlock, cost: ca.Function, n_p: int) -> ca.Function:
    """(z, u_a, u_b, h, p) -> (z_end, cost, jerk): one shooting interval, a chain of calls of
    the phase's substep (the C holds one substep, not ``substeps`` unrolled)."""
    nz, nu = b.slope.numel_in(0), b.slope.numel_in(1)
    Z, Ua, Ub = ca.MX.sym("z", nz), ca.MX.sym("u_a", nu), ca.MX.sym("u_b", nu)
    H, P = ca.MX.sym("h"), ca.MX.sym("p", n_p)

    def step(z: Any, k1: Any, u_mid: Any, u_end: Any, h: Any) -> tuple[Any, Any, Any]:
        z1, f1, r = b.step(z, k1, u_mid, u_end, h, P)
        return z1, f1, ca.vertsplit(r)

    z_end, jerk = rk4_chain(Z, Ua, Ub, H, b.substeps, lambda z, u: b.slope(z, u, P), step, CASADI)
    jerk = jerk + 0.0 * H
    return ca.Function(
        f"interval_{b.name.replace(' ', '_')}",
        [Z, Ua, Ub, H, P],
        [z_end, cost(jerk, z_end - Z, H, P), jerk],
    )


class GraphRows(ConstraintRows):
    """Constraint rows given as MX expressions (collected for the NLP's ``g``)."""

    def __init__(self) -> None:
        super().__init__()
        self.g: list[ca.MX] = []

    def add_expr(self, expr: ca.MX, lo: float, hi: float, kind: str) -> None:
        """Rows ``lo <= expr <= hi`` (an empty ``expr`` adds nothing)."""
        if expr.numel():
            self.g.append(ca.vec(expr))
            self.add(expr.numel(), lo, hi, kind)


class WholeNlp(MultiPhaseNlp):
    """The NLP of a chain of phase blocks as one MX graph (module docstring)."""

    def __init__(
        self,
        name: str,
        blocks: Sequence[PhaseBlock],
        start: ca.Function,
        n_p: int,
        z_scale: np.ndarray,
        u_scale: np.ndarray,
        u_bounds: tuple[np.ndarray, np.ndarray],
        cost: ca.Function,
        final: ca.Function | None = None,
        compiled: bool = True,
        solver_options: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(name, blocks, z_scale, u_scale, u_bounds, solver_options)
        self.n_p = n_p
        self.library: str | None = None
        self.intervals = [interval_function(b, cost, n_p) for b in self.blocks]
        if compiled:  # the C evaluates the shooting intervals of a phase on OpenMP threads
            with without_openmp_fallback_warnings():
                self._build(start, final, "openmp")
                vm = ca.nlpsol(name, self.plugin, self.nlp, self.solver_options(self.options))
            self.library = compiled_library(vm, name)  # a cold build says so as it starts
            self._source: Any = self.library
        else:
            self._build(start, final, "serial")
            self._source = self.nlp

    # -- construction --------------------------------------------------------------------
    def _build(self, start: ca.Function, final: ca.Function | None, parallel: str) -> None:
        nz, nu = self.n_z, self.n_u
        zs, us = ca.DM(self.z_scale), ca.DM(self.u_scale)
        self.p = ca.MX.sym("p", self.n_p)
        self.T = ca.MX.sym("T", len(self.blocks))
        w: list[ca.MX] = []
        rows = GraphRows()
        add = rows.add_expr
        costs, jerks = [], []
        objective: ca.MX = ca.MX(0)
        prev: tuple[ca.MX, ca.MX] | None = None
        for k, (b, interval) in enumerate(zip(self.blocks, self.intervals, strict=True)):
            n = b.intervals
            Zs, Us = ca.MX.sym(f"Z{k}", nz, n + 1), ca.MX.sym(f"U{k}", nu, n + 1)
            w += [ca.vec(Zs), ca.vec(Us)]
            Z, U = ca.repmat(zs, 1, n + 1) * Zs, ca.repmat(us, 1, n + 1) * Us
            hs = ca.repmat(self.T[k] / n, 1, n)
            ps = ca.repmat(self.p, 1, n)
            res = interval.map(n, parallel)(Z[:, :n], U[:, :n], U[:, 1:], hs, ps)
            add((res[0] - Z[:, 1:]) / ca.repmat(zs, 1, n), 0.0, 0.0, f"{b.name}: shooting")
            if b.node is not None:
                node = b.node.map(n, parallel)(Z[:, :n], U[:, :n], U[:, 1:], hs, ps)
                add(node, -np.inf, 0.0, f"{b.name}: path")
            cost = ca.sum2(res[1])
            objective = objective + cost
            costs.append(cost)
            jerks.append(ca.sum2(res[2]))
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
            if b.switch is not None and n > 1:
                closed = b.switch.map(n - 1, parallel)(Z[:, 1:n], U[:, 1:n], ps[:, 1:n])
                add(closed, -np.inf, np.inf, f"{b.name}: closure")
            prev = (Z[:, n], U[:, n])
        assert prev is not None
        if final is not None:
            add(final(prev[0], prev[1], self.p), -np.inf, 0.0, "final node")
        w.append(self.T)  # bounded per solve (``bounds``)
        self._assemble(w, rows, objective, jerks, costs)

    def _assemble(
        self,
        w: list[ca.MX],
        rows: GraphRows,
        objective: ca.MX,
        jerks: list[ca.MX],
        costs: list[ca.MX],
    ) -> None:
        """The NLP of the variables ``w``, the rows and the objective, and the functions that
        evaluate it (with every phase's jerk and cost, for ``phase_costs``)."""
        self.x = ca.vertcat(*w)
        self.g = ca.vertcat(*rows.g)
        self.lbg, self.ubg = np.array(rows.lbg), np.array(rows.ubg)
        self.rows = rows.kinds
        self.nlp = {"x": self.x, "p": self.p, "f": objective, "g": self.g}
        self._g_fn = ca.Function("g", [self.x, self.p], [self.g])
        self._f_fn = ca.Function("f", [self.x, self.p], [objective])
        self._costs = ca.Function(
            "costs", [self.x, self.p], [ca.vertcat(*jerks), ca.vertcat(*costs)]
        )

    # -- evaluation ----------------------------------------------------------------------
    def nlp_source(self) -> Any:
        """What ``nlpsol`` is built from: the compiled library, else the MX graph."""
        return self._source

    def constraints_at(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        return np.asarray(self._g_fn(x, p)).ravel()

    def objective_at(self, x: np.ndarray, p: np.ndarray) -> float:
        return float(self._f_fn(x, p))

    def gradient_at(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        grad = self.solver().get_function("nlp_grad_f")(x=x, p=p)["grad_f_x"]
        return np.asarray(grad).ravel()

    def jacobian_at(self, x: np.ndarray, p: np.ndarray) -> ca.DM:
        return self.solver().get_function("nlp_jac_g")(x=x, p=p)["jac_g_x"]

    def phase_costs(self, x: np.ndarray, p: np.ndarray) -> list[tuple[float, float]]:
        jerks, costs = (np.asarray(v).ravel() for v in self._costs(x, p))
        return [(float(j), float(c)) for j, c in zip(jerks, costs, strict=True)]
