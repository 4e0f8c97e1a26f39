"""The multi-phase NLP of ``nlp`` with its derivatives assembled from per-interval blocks.

IPOPT is handed the objective, the constraints, their derivatives and a Hessian of the
Lagrangian as functions of its own (``nlpsol``'s ``grad_f``, ``jac_g`` and ``hess_lag``), each
assembled from small compiled functions of one shooting interval mapped over a phase:

* ``value``: the interval's end state (the substeps chained with the env's arithmetic, to the
  bit), its node rows and its jerk (the sum of squares of its substeps' residuals);
* ``first``: the same with their Jacobians with respect to the interval's decision variables
  v = (z_k, u_k, u_k+1, T) only (never the parameters): forward sensitivities carried through
  the substeps, each substep one SX function; and the Gauss-Newton blocks J_r^T J_r, J_r^T r
  of the jerk residuals;
* ``second``: the exact Hessian of the interval's part of the Lagrangian with respect to v, by
  a forward pass of the sensitivities and a backward pass of the adjoints through the
  substeps (the second-order adjoint of the chain).

The objective is a sum of squares plus a part linear in the variables (``nlp.cost``), so the
Gauss-Newton Hessian lam_f 2 w J_r^T J_r is exact for the objective, positive semidefinite, and
drops only the constraints' curvature: ``hessian="gauss-newton"`` (one factorisation an
iteration, no inertia correction) or ``"exact"`` (the polish, and the local-minimum test).
Rows of a few variables (start, linkage, end, final) are small SX functions of their own.

A phase's functions are compiled once per model change (a few MB of C each, cached by its
hash), their maps OpenMP loops; without a compiler (``compiled=False``) CasADi's virtual
machine evaluates the same functions.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import casadi as ca
import numpy as np

from .config import HESSIANS
from .intervals import Buffered, Local, PhaseFunctions, clipped, compile_groups, triu
from .nlp import (
    ConstraintRows,
    MultiPhaseNlp,
    PhaseBlock,
    cost_coefficients,
    without_openmp_fallback_warnings,
)


class _Callback(ca.Callback):
    """A Function of the NLP evaluated in Python on CasADi's buffers (``eval_buffer``)."""

    def __init__(
        self,
        name: str,
        sp_in: Sequence[ca.Sparsity],
        sp_out: Sequence[ca.Sparsity],
        fn: Callable[..., Sequence[np.ndarray | float]],
    ) -> None:
        ca.Callback.__init__(self)
        self.sp_in, self.sp_out, self.fn = list(sp_in), list(sp_out), fn
        self.construct(name, {})

    def get_n_in(self) -> int:
        return len(self.sp_in)

    def get_n_out(self) -> int:
        return len(self.sp_out)

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return self.sp_in[i]

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return self.sp_out[i]

    def has_eval_buffer(self) -> bool:
        return True

    def eval_buffer(self, arg: Sequence[memoryview], res: Sequence[memoryview]) -> int:
        inputs = [np.frombuffer(a, dtype=np.float64) for a in arg]
        for out, value in zip(res, self.fn(*inputs), strict=True):
            if out is not None and len(out):
                np.frombuffer(out, dtype=np.float64)[:] = value
        return 0


class _Pattern:
    """A sparse matrix assembled from (row, col) triplets in pieces: the CSC sparsity and, per
    piece, where its values go (duplicates summed)."""

    def __init__(self, shape: tuple[int, int], pieces: Sequence[tuple[np.ndarray, np.ndarray]]):
        rows = np.concatenate([np.asarray(r, np.int64).ravel() for r, _ in pieces])
        cols = np.concatenate([np.asarray(c, np.int64).ravel() for _, c in pieces])
        keys = cols * shape[0] + rows
        unique, inverse = np.unique(keys, return_inverse=True)
        self.unique = len(unique) == len(keys)
        r, c = unique % shape[0], unique // shape[0]
        colind = np.concatenate([[0], np.cumsum(np.bincount(c, minlength=shape[1]))])
        self.sparsity = ca.Sparsity(shape[0], shape[1], colind.tolist(), r.tolist())
        self.nnz = len(unique)
        self.dest = inverse
        self.bounds = np.cumsum([0] + [np.size(r) for r, _ in pieces])

    def assemble(self, values: Sequence[np.ndarray]) -> np.ndarray:
        """The nonzeros of the matrix from each piece's values, in piece order."""
        vals = np.concatenate([np.ravel(v) for v in values])
        if self.unique:
            out = np.empty(self.nnz)
            out[self.dest] = vals
            return out
        return np.bincount(self.dest, weights=vals, minlength=self.nnz)


class BlockNlp(MultiPhaseNlp):
    """The NLP of a chain of phase blocks with block-assembled derivatives (module docstring);
    built once, solved for any parameters and bounds. ``solve(extra={"hessian": ...})`` picks
    the Hessian of a solve (default ``hessian``)."""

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
        hessian: str = "convex",
    ) -> None:
        if hessian not in HESSIANS:
            raise ValueError(f"invalid hessian {hessian!r}: one of {HESSIANS}")
        super().__init__(name, blocks, z_scale, u_scale, u_bounds, solver_options)
        self.default_hessian, self.n_p, self.compiled = hessian, n_p, compiled
        self.coefficients = cost_coefficients(cost, self.n_z, n_p)
        self._phases = [
            PhaseFunctions(b, n_p, self.z_scale, self.u_scale, f"{name}_{k}_{b.intervals}")
            for k, b in enumerate(self.blocks)
        ]
        self.libraries: list[str] = []  # the compiled ones, if compiled
        with without_openmp_fallback_warnings():
            maps = [ph.mapped("openmp" if compiled else "serial") for ph in self._phases]
        if compiled:
            groups = []
            for ph, (val, first, second) in zip(self._phases, maps, strict=True):
                groups += [(f"{ph.tag}_first", [val, first]), (f"{ph.tag}_second", [second])]
            loaded, self.libraries = compile_groups(groups)
            maps = [(a, b, c) for (a, b), (c,) in zip(loaded[::2], loaded[1::2], strict=True)]
        self._maps = [tuple(Buffered(f) for f in fns) for fns in maps]
        self._index()
        self._rows_and_locals(start, final)
        self._patterns()
        self._build_nlp()
        self._cache: dict[str, tuple[bytes, Any]] = {}
        self._weight_cache: dict[bytes, tuple[float, np.ndarray, float]] = {}

    # -- where everything sits ----------------------------------------------------------------
    def _index(self) -> None:
        """Per phase: the decision variables of every interval (nv x n) and of every node."""
        nz, nu = self.n_z, self.n_u
        self._v: list[np.ndarray] = []
        self._node_z: list[np.ndarray] = []  # (n + 1, nz)
        self._node_u: list[np.ndarray] = []  # (n + 1, nu)
        m = len(self.blocks)
        for k, lay in enumerate(self.layout):
            n = lay.n
            Z = lay.z.start + np.arange(nz)[None, :] + nz * np.arange(n + 1)[:, None]
            U = lay.u.start + np.arange(nu)[None, :] + nu * np.arange(n + 1)[:, None]
            T = np.full((n, 1), self.n_x - m + k)
            self._node_z.append(Z)
            self._node_u.append(U)
            self._v.append(np.hstack([Z[:-1], U[:-1], U[1:], T]).T)  # (nv, n)

    def _rows_and_locals(self, start: ca.Function, final: ca.Function | None) -> None:
        nz, nu = self.n_z, self.n_u
        zs, us = ca.DM(self.z_scale), ca.DM(self.u_scale)
        rows = ConstraintRows()
        p = ca.SX.sym("p", self.n_p)
        self._shoot: list[slice] = []
        self._path: list[slice] = []
        self._locals: list[Local] = []
        for k, (b, ph) in enumerate(zip(self.blocks, self._phases, strict=True)):
            n, Z, U = b.intervals, self._node_z[k], self._node_u[k]
            self._shoot.append(rows.add(nz * n, 0.0, 0.0, f"{b.name}: shooting"))
            self._path.append(rows.add(ph.nn * n, -np.inf, 0.0, f"{b.name}: path"))
            if k == 0:
                w = ca.SX.sym("w", nz + nu)
                z0, u0 = start(p)
                at = rows.add(nz, 0.0, 0.0, "start state")
                self._local(f"p{k}_start_z", at, Z[0], w[:nz], p, w[:nz] - z0 / zs)
                at = rows.add(nu, 0.0, 0.0, "start controls")
                self._local(f"p{k}_start_u", at, U[0], w[nz:], p, w[nz:] - u0 / us)
            else:
                w = ca.SX.sym("w", 2 * nz)
                z_prev = zs * w[nz:]
                z_in = z_prev if b.enter is None else b.enter(z_prev, p)
                at = rows.add(nz, 0.0, 0.0, f"{b.name}: linkage")
                cols = np.r_[Z[0], self._node_z[k - 1][-1]]
                self._local(f"p{k}_link", at, cols, w, p, (zs * w[:nz] - z_in) / zs)
                if b.continuous_controls:
                    w = ca.SX.sym("w", 2 * nu)
                    at = rows.add(nu, 0.0, 0.0, f"{b.name}: control linkage")
                    cols = np.r_[U[0], self._node_u[k - 1][-1]]
                    u_prev = us * w[nu:]
                    self._local(f"p{k}_link_u", at, cols, w, p, (us * w[:nu] - u_prev) / us)
            w = ca.SX.sym("w", nz + nu)
            zn, un = zs * w[:nz], us * w[nz:]
            if b.end is not None:
                r = b.end(zn, un, p)
                first = len(rows.lbg)
                for e, kind in enumerate(b.end_kinds):
                    rows.add(1, 0.0, 0.0 if kind == "eq" else np.inf, f"{b.name}: end {e}")
                at = slice(first, len(rows.lbg))
                self._local(f"p{k}_end", at, np.r_[Z[-1], U[-1]], w, p, r)
            if b.switch is not None and n > 1:  # at the nodes 1 .. n - 1
                nodes = range(1, n)
                w = ca.SX.sym("w", (nz + nu) * (n - 1))
                parts = ca.vertsplit(w, nz + nu)
                g = ca.vertcat(*[b.switch(zs * q[:nz], us * q[nz:], p) for q in parts])
                at = rows.add(n - 1, -np.inf, np.inf, f"{b.name}: closure")
                cols = np.concatenate([np.r_[Z[i], U[i]] for i in nodes])
                self._local(f"p{k}_closure", at, cols, w, p, g)
            if k + 1 == len(self.blocks) and final is not None:
                g = final(zn, un, p)
                at = rows.add(g.numel(), -np.inf, 0.0, "final node")
                self._local(f"p{k}_final", at, np.r_[Z[-1], U[-1]], w, p, g)
        self.lbg, self.ubg = np.array(rows.lbg), np.array(rows.ubg)
        self.rows = rows.kinds
        self.n_g = self.lbg.size

    def _local(self, name: str, rows: slice, cols: np.ndarray, w: Any, p: Any, g: Any) -> None:
        self._locals.append(Local.build(f"{self.name}_{name}", rows, cols, w, p, g))

    def _patterns(self) -> None:
        """The sparsity of the Jacobian and of both Hessians, and where each block goes."""
        nz = self.n_z
        jac: list[tuple[np.ndarray, np.ndarray]] = []
        gn: list[tuple[np.ndarray, np.ndarray]] = []
        for k, ph in enumerate(self._phases):
            n, V = ph.n, self._v[k]
            i = np.arange(n)
            zr, zc = ph.z_rc
            jac.append((self._shoot[k].start + zr[None, :] + nz * i[:, None], V[zc, :].T))
            Znext = self._node_z[k][1:]  # (n, nz)
            jac.append((self._shoot[k].start + np.arange(nz * n), Znext.ravel()))
            nr, nc = ph.node_rc
            jac.append((self._path[k].start + nr[None, :] + ph.nn * i[:, None], V[nc, :].T))
            tr, tc = ph.tri
            a, b = V[tr, :].T, V[tc, :].T
            gn.append((np.minimum(a, b), np.maximum(a, b)))
        exact, convex = list(gn), list(gn)
        for loc in self._locals:
            jr, jc = loc.jac_rc
            jac.append((loc.rows.start + jr, loc.cols[jc]))
            hr, hc = loc.hess_rc
            a, b = loc.cols[hr], loc.cols[hc]
            exact.append((np.minimum(a, b), np.maximum(a, b)))
            lr_, lc_ = triu(len(loc.cols))
            a, b = loc.cols[lr_], loc.cols[lc_]
            convex.append((np.minimum(a, b), np.maximum(a, b)))
        diag = np.arange(self.n_x)
        gn.append((diag, diag))
        self._jac = _Pattern((self.n_g, self.n_x), jac)
        self._gn = _Pattern((self.n_x, self.n_x), gn)
        self._gn_diag = self._gn.dest[-self.n_x :]
        self.damping = 0.0
        self._damp_mask = np.ones(self.n_x)
        self._exact = _Pattern((self.n_x, self.n_x), exact)
        self._convex = _Pattern((self.n_x, self.n_x), convex)

    # -- evaluation ---------------------------------------------------------------------------
    def _weights(self, p: np.ndarray) -> tuple[float, np.ndarray, float]:
        """The cost's (jerk weight, coefficients of the scaled state change, time weight)."""
        key = p.tobytes()
        if key not in self._weight_cache:
            w, cz, ct = self.coefficients(p)
            self._weight_cache[key] = (float(w), np.asarray(cz).ravel() * self.z_scale, float(ct))
        return self._weight_cache[key]

    def _gather(self, k: int, x: np.ndarray) -> np.ndarray:
        return x[self._v[k].T.ravel()]

    def _cached(self, kind: str, x: np.ndarray, p: np.ndarray, fn: Callable[[], Any]) -> Any:
        key = x.tobytes() + p.tobytes()
        hit = self._cache.get(kind)
        if hit is not None and hit[0] == key:
            return hit[1]
        value = fn()
        self._cache[kind] = (key, value)
        return value

    def _linear(self, x: np.ndarray, p: np.ndarray) -> tuple[float, np.ndarray]:
        """The objective's linear part and its gradient."""
        _, cz, ct = self._weights(p)
        f, grad = 0.0, np.zeros(self.n_x)
        m = len(self.blocks)
        for k in range(m):
            first, last = self._node_z[k][0], self._node_z[k][-1]
            f += float(cz @ (x[last] - x[first])) + ct * x[self.n_x - m + k]
            grad[last] += cz
            grad[first] -= cz
            grad[self.n_x - m + k] += ct
        return f, grad

    def _values(self, x: np.ndarray, p: np.ndarray) -> tuple[float, np.ndarray, list[float]]:
        """(objective, constraint rows, jerk of every phase) at x."""

        def compute() -> tuple[float, np.ndarray, list[float]]:
            g = np.empty(self.n_g)
            jerks = []
            for k in range(len(self._phases)):
                z_end, node, jerk = self._maps[k][0](self._gather(k, x), p)
                self._shooting_rows(k, x, z_end, g)
                g[self._path[k]] = node
                jerks.append(float(jerk.sum()))
            for loc in self._locals:
                g[loc.rows] = loc.values(x, p)
            w = self._weights(p)[0]
            return w * sum(jerks) + self._linear(x, p)[0], g, jerks

        return self._cached("values", x, p, compute)

    def _shooting_rows(self, k: int, x: np.ndarray, z_end: np.ndarray, g: np.ndarray) -> None:
        n, zs = self._phases[k].n, self.z_scale
        z_next = x[self._node_z[k][1:]]  # (n, nz), scaled
        g[self._shoot[k]] = ((z_end.reshape(n, self.n_z) - zs * z_next) / zs).ravel()

    def _first_order(self, x: np.ndarray, p: np.ndarray) -> tuple[Any, ...]:
        """(objective, rows, gradient, Jacobian nonzeros, GN Hessian blocks) at x."""

        def compute() -> tuple[Any, ...]:
            w = self._weights(p)[0]
            f_lin, grad = self._linear(x, p)
            g = np.empty(self.n_g)
            jac, gn, paths, jerk_total = [], [], [], 0.0
            for k, ph in enumerate(self._phases):
                z_end, jz, node, jn, jerk, G, gr, path = self._maps[k][1](self._gather(k, x), p)
                paths.append(path.copy())
                self._shooting_rows(k, x, z_end, g)
                g[self._path[k]] = node
                jac += [jz, -np.ones(self.n_z * ph.n), jn]
                gn.append(G.copy())
                jerk_total += float(jerk.sum())
                grad += np.bincount(self._v[k].T.ravel(), weights=2.0 * w * gr, minlength=self.n_x)
            for loc in self._locals:
                g[loc.rows] = loc.values(x, p)
                jac.append(loc.jacobian(x, p))
            return w * jerk_total + f_lin, g, grad, self._jac.assemble(jac), gn, paths

        return self._cached("first", x, p, compute)

    def _exact_hessian(
        self, x: np.ndarray, p: np.ndarray, lam_f: float, lam_g: np.ndarray
    ) -> np.ndarray:
        pieces = self._interval_hessians(x, p, lam_f, lam_g)
        pieces += [loc.hessian(x, p, lam_g) for loc in self._locals]
        return self._exact.assemble(pieces)

    def _interval_hessians(
        self, x: np.ndarray, p: np.ndarray, lam_f: float, lam_g: np.ndarray
    ) -> list[np.ndarray]:
        lr = lam_f * self._weights(p)[0]
        paths = self._first_order(x, p)[5]
        out = []
        for k in range(len(self._phases)):
            lam_z, lam_n = lam_g[self._shoot[k]], lam_g[self._path[k]]
            (H,) = self._maps[k][2](self._gather(k, x), p, paths[k], lam_z, lam_n, lr)
            out.append(H.copy())
        return out

    def _convex_hessian(
        self, x: np.ndarray, p: np.ndarray, lam_f: float, lam_g: np.ndarray
    ) -> np.ndarray:
        """The exact Hessian's blocks (each interval's, each row group's) with their negative
        eigenvalues set to zero: positive semidefinite, exact where the blocks are convex."""
        pieces = []
        for k, H in enumerate(self._interval_hessians(x, p, lam_f, lam_g)):
            tr, tc = self._phases[k].tri
            pieces.append(clipped(H.reshape(-1, len(tr)), tr, tc, self._phases[k].nv))
        for loc in self._locals:
            hr, hc = loc.hess_rc
            nl = len(loc.cols)
            dense = np.zeros((nl, nl))
            dense[hr, hc] = loc.hessian(x, p, lam_g)
            tr, tc = triu(nl)
            pieces.append(clipped(dense[tr, tc][None, :], tr, tc, nl))
        return self._convex.assemble(pieces)

    def _gn_hessian(self, x: np.ndarray, p: np.ndarray, lam_f: float) -> np.ndarray:
        w = self._weights(p)[0]
        gn = self._first_order(x, p)[4]
        H = 2.0 * lam_f * w * self._gn.assemble([*gn, np.zeros(self.n_x)])
        if self.damping:
            H[self._gn_diag] += lam_f * self.damping * self._damp_mask
        return H

    # -- the NLP for nlpsol ---------------------------------------------------------------------
    def _build_nlp(self) -> None:
        d = ca.Sparsity.dense
        sx, sp, s1 = d(self.n_x, 1), d(self.n_p, 1), d(1, 1)
        sg = d(self.n_g, 1)

        def fg(x: np.ndarray, p: np.ndarray) -> tuple[float, np.ndarray]:
            f, g, _ = self._values(x, p)
            return f, g

        def grad_f(x: np.ndarray, p: np.ndarray) -> tuple[float, np.ndarray]:
            first = self._first_order(x, p)
            return first[0], first[2]

        def jac_g(x: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            first = self._first_order(x, p)
            return first[1], first[3]

        def hess_gn(x: np.ndarray, p: np.ndarray, lf: np.ndarray, lg: np.ndarray) -> Any:
            return (self._gn_hessian(x, p, float(lf[0])),)

        def hess_exact(x: np.ndarray, p: np.ndarray, lf: np.ndarray, lg: np.ndarray) -> Any:
            return (self._exact_hessian(x, p, float(lf[0]), lg),)

        def hess_convex(x: np.ndarray, p: np.ndarray, lf: np.ndarray, lg: np.ndarray) -> Any:
            return (self._convex_hessian(x, p, float(lf[0]), lg),)

        self._callbacks = {
            "fg": _Callback(f"{self.name}_fg", [sx, sp], [s1, sg], fg),
            "grad_f": _Callback(f"{self.name}_grad_f", [sx, sp], [s1, sx], grad_f),
            "jac_g": _Callback(f"{self.name}_jac_g", [sx, sp], [sg, self._jac.sparsity], jac_g),
            "gauss-newton": _Callback(
                f"{self.name}_hess_gn", [sx, sp, s1, sg], [self._gn.sparsity], hess_gn
            ),
            "exact": _Callback(
                f"{self.name}_hess_exact", [sx, sp, s1, sg], [self._exact.sparsity], hess_exact
            ),
            "convex": _Callback(
                f"{self.name}_hess_convex", [sx, sp, s1, sg], [self._convex.sparsity], hess_convex
            ),
        }
        x, p = ca.MX.sym("x", self.n_x), ca.MX.sym("p", self.n_p)
        f, g = self._callbacks["fg"](x, p)
        self.nlp = {"x": x, "p": p, "f": f, "g": g}

    def solver_options(self, opts: dict[str, Any]) -> dict[str, Any]:
        """IPOPT's options with the block functions as its derivatives; ``opts["hessian"]``
        chooses the Hessian (default: the NLP's)."""
        opts = dict(opts)
        hessian = opts.pop("hessian", self.default_hessian)
        if hessian not in HESSIANS:
            raise ValueError(f"invalid hessian {hessian!r}: one of {HESSIANS}")
        return {
            **opts,
            "grad_f": self._callbacks["grad_f"],
            "jac_g": self._callbacks["jac_g"],
            "hess_lag": self._callbacks[hessian],
            "no_nlp_grad": True,
            "calc_lam_p": False,
            "calc_lam_x": False,
            "calc_f": False,
            "calc_g": False,
        }

    def constraints_at(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        return self._values(np.asarray(x, float), np.asarray(p, float))[1].copy()

    def objective_at(self, x: np.ndarray, p: np.ndarray) -> float:
        return float(self._values(np.asarray(x, float), np.asarray(p, float))[0])

    def gradient_at(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        return self._first_order(np.asarray(x, float), np.asarray(p, float))[2].copy()

    def jacobian_at(self, x: np.ndarray, p: np.ndarray) -> ca.DM:
        nz = self._first_order(np.asarray(x, float), np.asarray(p, float))[3]
        return ca.DM(self._jac.sparsity, nz)

    def hessian_at(
        self, x: np.ndarray, p: np.ndarray, lam_f: float, lam_g: np.ndarray, hessian: str
    ) -> ca.DM:
        """The upper triangle of the Hessian of the Lagrangian ``hessian`` at x."""
        x, p = np.asarray(x, float), np.asarray(p, float)
        if hessian == "exact":
            return ca.DM(self._exact.sparsity, self._exact_hessian(x, p, lam_f, lam_g))
        return ca.DM(self._gn.sparsity, self._gn_hessian(x, p, lam_f))

    def phase_costs(self, x: np.ndarray, p: np.ndarray) -> list[tuple[float, float]]:
        x, p = np.asarray(x, float), np.asarray(p, float)
        _, _, jerks = self._values(x, p)
        w, cz, ct = self._weights(p)
        m = len(self.blocks)
        out = []
        for k, jerk in enumerate(jerks):
            dz = x[self._node_z[k][-1]] - x[self._node_z[k][0]]
            out.append((jerk, w * jerk + float(cz @ dz) + ct * float(x[self.n_x - m + k])))
        return out
