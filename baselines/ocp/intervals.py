"""The functions of one shooting interval of a phase, and their compiled maps over the phase.

Per phase (``PhaseFunctions``): ``value`` (the interval's end state by the env's arithmetic,
its node rows and jerk), ``first`` (the same with their Jacobians in the interval's decision
variables, by forward sensitivities through each substep, and the Gauss-Newton blocks of the
jerk residuals) and ``second`` (the exact Hessian of the interval's part of the Lagrangian, by
the second-order adjoint along ``first``'s stored path); rows of a few variables as ``Local``
functions; ``compiled`` generates and compiles them (``transcription`` assembles the NLP's
derivatives from them).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from baselines.codegen import cache_dir, cflags, compile_cached, pin_openmp_runtime
from gearshift_env.casadi_ops import CASADI
from gearshift_env.infra.files import build_folder
from gearshift_env.model.integrate import rk4_chain

from .nlp import PhaseBlock


def triu(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(row, col) of the upper triangle of an n x n matrix, column by column."""
    pairs = [(r, c) for c in range(n) for r in range(c + 1)]
    return np.array([r for r, _ in pairs]), np.array([c for _, c in pairs])


def _nonzeros(m: Any) -> Any:
    """The structural nonzeros of an SX matrix as a column."""
    return ca.vertcat(*m.nonzeros()) if m.nnz() else ca.SX(0, 1)


def clipped(tri: np.ndarray, rows: np.ndarray, cols: np.ndarray, n: int) -> np.ndarray:
    """Symmetric matrices given by their upper triangles (one per row of ``tri``) with their
    negative eigenvalues set to zero, as upper triangles again."""
    dense = np.zeros((tri.shape[0], n, n))
    dense[:, rows, cols] = tri
    dense[:, cols, rows] = tri
    w, v = np.linalg.eigh(dense)
    fixed = np.einsum("bij,bj,bkj->bik", v, np.maximum(w, 0.0), v)
    return fixed[:, rows, cols]


class Buffered:
    """A CasADi Function called on pre-bound contiguous float64 buffers (no DM copies)."""

    def __init__(self, fn: ca.Function) -> None:
        self.fn = fn
        self.buffer, self._eval = fn.buffer()
        self.args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.res = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        for i, a in enumerate(self.args):
            self.buffer.set_arg(i, memoryview(a))  # type: ignore[call-arg, arg-type]
        for i, r in enumerate(self.res):
            self.buffer.set_res(i, memoryview(r))  # type: ignore[call-arg, arg-type]

    def __call__(self, *inputs: Any) -> list[np.ndarray]:
        for a, x in zip(self.args, inputs, strict=True):
            a[:] = x
        self._eval()
        return self.res


@dataclass(frozen=True)
class Local:
    """Rows of a few variables: ``fn(w, p)`` with w = x[cols]; its Jacobian and Hessian."""

    rows: slice
    cols: np.ndarray
    fn: ca.Function
    jac: ca.Function  # (w, p) -> nonzeros of d fn / d w
    hess: ca.Function  # (w, p, lam) -> nonzeros of triu(d2 (lam^T fn) / d w2)
    jac_rc: tuple[np.ndarray, np.ndarray]  # (row, col) of jac's nonzeros, local
    hess_rc: tuple[np.ndarray, np.ndarray]

    @classmethod
    def build(cls, name: str, rows: slice, cols: np.ndarray, w: Any, p: Any, g: Any) -> Local:
        lam = ca.SX.sym("lam", g.numel())
        jac = ca.jacobian(g, w)
        hess = ca.triu(ca.hessian(ca.dot(lam, g), w)[0])
        return cls(
            rows,
            np.asarray(cols),
            ca.Function(name, [w, p], [g]),
            ca.Function(f"{name}_jac", [w, p], [_nonzeros(jac)]),
            ca.Function(f"{name}_hess", [w, p, lam], [_nonzeros(hess)]),
            tuple(np.array(v, np.int64) for v in jac.sparsity().get_triplet()),  # type: ignore[arg-type]
            tuple(np.array(v, np.int64) for v in hess.sparsity().get_triplet()),  # type: ignore[arg-type]
        )

    def values(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        return np.asarray(self.fn(x[self.cols], p)).ravel()

    def jacobian(self, x: np.ndarray, p: np.ndarray) -> np.ndarray:
        return np.asarray(self.jac(x[self.cols], p)).ravel()

    def hessian(self, x: np.ndarray, p: np.ndarray, lam_g: np.ndarray) -> np.ndarray:
        return np.asarray(self.hess(x[self.cols], p, lam_g[self.rows])).ravel()


class PhaseFunctions:
    """The interval functions of one phase (``value``, ``first``, ``second``, see the module
    docstring), built symbolically; ``mapped`` maps them over the phase's intervals."""

    def __init__(
        self, b: PhaseBlock, n_p: int, z_scale: np.ndarray, u_scale: np.ndarray, tag: str
    ) -> None:
        nz, nu = len(z_scale), len(u_scale)
        self.nz, self.nu, self.nv = nz, nu, nz + 2 * nu + 1
        self.n, self.m, self.tag = b.intervals, b.substeps, tag
        self.nn = 0 if b.node is None else b.node.numel_out(0)
        self.zs, self.us = ca.DM(z_scale), ca.DM(u_scale)
        self.tri = triu(self.nv)
        self._block = b
        self.n_p = n_p
        self.node_rc = self._node_functions()
        self.z_rc = self._end_state_pattern()
        sens, hess = self._substep_functions()
        self.value = self._value()
        self.first = self._first(sens)
        self.second = self._second(hess)

    # -- SX pieces -------------------------------------------------------------------------
    def _symbols(self) -> tuple[Any, ...]:
        nz, nu = self.nz, self.nu
        v, p = ca.SX.sym("v", self.nv), ca.SX.sym("p", self.n_p)
        zs, uas, ubs, T = v[:nz], v[nz : nz + nu], v[nz + nu : nz + 2 * nu], v[-1]
        return v, p, zs, uas, ubs, T

    def _node_functions(self) -> tuple[np.ndarray, np.ndarray]:
        v, p, zs, uas, ubs, T = self._symbols()
        b = self._block
        if b.node is None:
            g = ca.SX(0, 1)
        else:
            g = b.node(self.zs * zs, self.us * uas, self.us * ubs, T / self.n, p)
        lam = ca.SX.sym("lam", self.nn)
        jac = ca.jacobian(g, v)
        hess = ca.hessian(ca.dot(lam, g), v)[0]
        self.node_value = ca.Function(f"{self.tag}_node", [v, p], [g])
        self.node_jac = ca.Function(f"{self.tag}_node_jac", [v, p], [g, _nonzeros(jac)])
        r, c = self.tri
        self.node_hess = ca.Function(
            f"{self.tag}_node_hess",
            [v, p, lam],
            [ca.densify(ca.vertcat(*[hess[i, j] for i, j in zip(r, c, strict=True)]))],
        )
        return tuple(np.array(a, np.int64) for a in jac.sparsity().get_triplet())  # type: ignore[return-value]

    def _substep_expr(self, z: Any, uas: Any, ubs: Any, T: Any, c: Any, p: Any) -> tuple[Any, Any]:
        """One substep from the physical state z; c = (s_start, s_mid, s_end, h/T): where the
        substep lies in the interval (first-order-hold controls) and its length."""
        b = self._block
        ua, ub = self.us * uas, self.us * ubs
        u_s, u_m, u_e = (ua + c[i] * (ub - ua) for i in range(3))
        k1 = b.slope(z, u_s, p)
        z1, _, r = b.step(z, k1, u_m, u_e, T * c[3], p)
        return z1, r

    def _end_state_pattern(self) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) of the structural nonzeros of d z_end / d v (the substeps inlined)."""
        _, p, zs, uas, ubs, T = self._symbols()
        v = ca.vertcat(zs, uas, ubs, T)
        z = self.zs * zs
        for j in range(self.m):
            z, _ = self._substep_expr(z, uas, ubs, T, self._fractions(j), p)
        sp = ca.jacobian_sparsity(z, v)
        return tuple(np.array(a, np.int64) for a in sp.get_triplet())  # type: ignore[return-value]

    def _fractions(self, j: int) -> ca.DM:
        m, n = self.m, self.n
        return ca.DM([j / m, (j + 0.5) / m, (j + 1) / m, 1.0 / (n * m)])

    def _substep_functions(self) -> tuple[ca.Function, ca.Function]:
        """``sens``: (z, S, u_a, u_b, T, c, p) -> (z1, S1, triu(S_r^T S_r), S_r^T r, r^T r)
        with S = dz/dv; ``hess``: (z, S, u_a, u_b, T, c, p, mu1, lr) -> (mu, D^T H D) with H
        the Hessian of mu1^T z1 + lr r^T r in (z, u_a, u_b, T), D their sensitivity to v and
        mu its gradient in z (the adjoint of the substep's start)."""
        nz, nu, nv = self.nz, self.nu, self.nv
        z, S = ca.SX.sym("z", nz), ca.SX.sym("S", nz, nv)
        uas, ubs, T = ca.SX.sym("u_a", nu), ca.SX.sym("u_b", nu), ca.SX.sym("T")
        c, p = ca.SX.sym("c", 4), ca.SX.sym("p", self.n_p)
        z1, r = self._substep_expr(z, uas, ubs, T, c, p)
        w = ca.vertcat(z, uas, ubs, T)
        D = ca.vertcat(S, ca.horzcat(ca.SX.zeros(nv - nz, nz), ca.SX.eye(nv - nz)))
        A = ca.jacobian(ca.vertcat(z1, r), w)
        SD = ca.mtimes(A, D)
        S1, Sr = SD[:nz, :], SD[nz:, :]
        rows, cols = self.tri
        G = ca.mtimes(Sr.T, Sr)
        sens = ca.Function(
            f"{self.tag}_sens",
            [z, S, uas, ubs, T, c, p],
            [
                ca.densify(z1),
                ca.densify(S1),
                ca.densify(ca.vertcat(*[G[i, j] for i, j in zip(rows, cols, strict=True)])),
                ca.densify(ca.mtimes(Sr.T, r)),
                ca.densify(ca.dot(r, r)),
            ],
            {"cse": True},
        )
        mu1, lr = ca.SX.sym("mu1", nz), ca.SX.sym("lr")
        L = ca.dot(mu1, z1) + lr * ca.dot(r, r)
        H, grad = ca.hessian(L, w)
        H = ca.mtimes(D.T, ca.mtimes(H, D))
        hess = ca.Function(
            f"{self.tag}_hess",
            [z, S, uas, ubs, T, c, p, mu1, lr],
            [
                ca.densify(grad[:nz]),
                ca.densify(ca.vertcat(*[H[i, j] for i, j in zip(rows, cols, strict=True)])),
            ],
            {"cse": True},
        )
        return sens, hess

    # -- the interval functions (MX: chains of substep calls) ---------------------------------
    def _mx_symbols(self) -> tuple[Any, ...]:
        nz, nu = self.nz, self.nu
        v, p = ca.MX.sym("v", self.nv), ca.MX.sym("p", self.n_p)
        return v, p, v[:nz], v[nz : nz + nu], v[nz + nu : nz + 2 * nu], v[-1]

    def _value(self) -> ca.Function:
        """(v, p) -> (z_end, node rows, jerk): the env's arithmetic, to the bit."""
        b = self._block
        v, p, zs, uas, ubs, T = self._mx_symbols()

        def step(z: Any, k1: Any, u_mid: Any, u_end: Any, h: Any) -> tuple[Any, Any, Any]:
            z1, f1, r = b.step(z, k1, u_mid, u_end, h, p)
            return z1, f1, ca.vertsplit(r)

        z_end, jerk = rk4_chain(
            self.zs * zs,
            self.us * uas,
            self.us * ubs,
            T / self.n,
            self.m,
            lambda z, u: b.slope(z, u, p),
            step,
            CASADI,
        )
        return ca.Function(
            f"{self.tag}_value", [v, p], [z_end, self.node_value(v, p), jerk + 0.0 * T]
        )

    def _first(self, sens: ca.Function) -> ca.Function:
        """(v, p) -> (z_end, d(z_end/z_scale)/dv, node, d node/dv, jerk, GN blocks, path): the
        path is every substep's start state and sensitivity, for ``second``."""
        v, p, zs, uas, ubs, T = self._mx_symbols()
        z = self.zs * zs
        S = ca.MX(ca.horzcat(ca.diag(self.zs), ca.DM.zeros(self.nz, self.nv - self.nz)))
        G, g, jerk = ca.MX.zeros(len(self.tri[0])), ca.MX.zeros(self.nv), ca.MX(0)
        path = []
        for j in range(self.m):
            path += [ca.densify(z), ca.densify(ca.vec(S))]
            z, S, Gj, gj, jj = sens(z, S, uas, ubs, T, self._fractions(j), p)
            G, g, jerk = G + Gj, g + gj, jerk + jj
        Jz = ca.vec(S / ca.repmat(self.zs, 1, self.nv))
        rows, cols = self.z_rc
        node, node_jac = self.node_jac(v, p)
        return ca.Function(
            f"{self.tag}_first",
            [v, p],
            [
                z,
                Jz[[int(i) for i in rows + self.nz * cols]],
                node,
                node_jac,
                jerk,
                G,
                g,
                ca.vertcat(*path),
            ],
        )

    def _second(self, hess: ca.Function) -> ca.Function:
        """(v, p, path, lam_z, lam_node, lr) -> triu of the exact Hessian of the interval's
        part of the Lagrangian, lam_z^T z_end / z_scale + lam_node^T node + lr jerk, in v:
        the adjoints carried back through the substeps along ``first``'s path."""
        v, p = ca.MX.sym("v", self.nv), ca.MX.sym("p", self.n_p)
        nz, nu, nv = self.nz, self.nu, self.nv
        uas, ubs, T = v[nz : nz + nu], v[nz + nu : nz + 2 * nu], v[-1]
        per = nz + nz * nv
        path = ca.MX.sym("path", per * self.m)
        lam_z, lam_n, lr = ca.MX.sym("lam_z", nz), ca.MX.sym("lam_n", self.nn), ca.MX.sym("lr")
        mu = lam_z / self.zs
        H = self.node_hess(v, p, lam_n)
        for j in reversed(range(self.m)):
            zj = path[j * per : j * per + nz]
            Sj = ca.reshape(path[j * per + nz : (j + 1) * per], nz, nv)
            mu, Hj = hess(zj, Sj, uas, ubs, T, self._fractions(j), p, mu, lr)
            H = H + Hj
        return ca.Function(f"{self.tag}_second", [v, p, path, lam_z, lam_n, lr], [ca.densify(H)])

    def mapped(self, parallel: str) -> tuple[ca.Function, ca.Function, ca.Function]:
        """(value, first, second) mapped over the phase's intervals (p and lr shared)."""
        n = self.n
        return (
            self.value.map(f"{self.tag}_value_map", parallel, n, [1], []),
            self.first.map(f"{self.tag}_first_map", parallel, n, [1], []),
            self.second.map(f"{self.tag}_second_map", parallel, n, [1, 5], []),
        )


def compile_groups(
    functions: Sequence[tuple[str, Sequence[ca.Function]]],
) -> tuple[list[list[ca.Function]], list[str]]:
    """Each group of functions generated into one C file and compiled (cached by the C's hash,
    the files compiled side by side on the machine's cores); the groups loaded from the
    libraries, and the libraries."""
    folder = cache_dir()
    sources: list[tuple[str, Path]] = []
    with build_folder(folder) as tmp:
        for name, fns in functions:
            cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
            for fn in fns:
                cg.add(fn)
            cg.generate(str(tmp) + os.sep)
            sources.append((name, tmp / f"{name}.c"))
        workers = max(1, min(len(sources), os.cpu_count() or 1))
        with ThreadPoolExecutor(workers) as pool:
            libraries = list(
                pool.map(lambda s: compile_cached(s[1], s[0], cflags(), "nlp"), sources)
            )
    pin_openmp_runtime()
    loaded = [
        [ca.external(fn.name(), lib) for fn in fns]
        for (_, fns), lib in zip(functions, libraries, strict=True)
    ]
    return loaded, libraries
