"""The multi-phase NLP of ``multiphase`` in stage-wise form, for a structure-exploiting solver.

``MultiPhaseNlp`` orders its variables phase by phase (all node states, all node controls, the
durations last) and couples every interval to the durations, which are global variables: IPOPT
solves that with a general sparse factorisation (MUMPS), the larger part of an iteration. The
same problem, ordered as an optimal-control problem, is a chain of stages, each linked only to
the next (``fatrop``'s form, solved by a Riccati recursion):

* stage s of an interval k of phase j: state ``x = (z_k, u_k, T)``, control ``v = u_{k+1}``,
  dynamics ``x+ = (interval_j(z_k, u_k, v, T_j / n_j), v, T)``, stage rows ``node_j`` (the
  first stage also the start state and controls);
* the last node of phase j: state ``(z_n, u_n, T)``, no control (controls are continuous
  across phases, else the next phase's first control), dynamics ``x+ = (enter_{j+1}(z_n),
  u_n, T)``, stage rows ``end_j``; the last node of the last phase carries ``end`` and
  ``final``.

The durations ``T`` ride along every stage as constant states (bounded, or fixed, like the
canonical ones). The blocks' functions are the same ``PhaseBlock`` functions as the canonical
NLP's, so the two are one problem; ``pack`` and ``bounds`` go through the canonical layout (a
stage vector is a selection of the canonical one), so guesses and durations are given the same
way. ``plugin="fatrop"`` solves it with fatrop (IPOPT's tolerance and iteration limit carried
over), ``plugin="ipopt"`` with IPOPT as a cross-check.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from .reference import GraphRows, WholeNlp

# IPOPT options that have a fatrop counterpart of the same meaning
_FATROP_OPTIONS = {
    "ipopt.tol": "fatrop.tol",
    "ipopt.max_iter": "fatrop.max_iter",
    "ipopt.mu_init": "fatrop.mu_init",
    "ipopt.bound_push": "fatrop.bound_push",
}


class StageNlp(WholeNlp):
    """``WholeNlp`` ordered stage by stage (see the module docstring)."""

    def __init__(self, *args: Any, plugin: str = "fatrop", **kwargs: Any) -> None:
        if plugin not in ("fatrop", "ipopt"):
            raise ValueError(f"invalid plugin {plugin!r}: fatrop or ipopt")
        self.plugin = plugin
        super().__init__(*args, **kwargs)

    def solver_options(self, opts: dict[str, Any]) -> dict[str, Any]:
        """fatrop: the stage structure, which rows are equalities, and the IPOPT options that
        have a fatrop counterpart; IPOPT: as given."""
        if self.plugin == "ipopt":
            return super().solver_options(opts)
        out: dict[str, Any] = {
            "structure_detection": "auto",
            "equality": [bool(lo == hi) for lo, hi in zip(self.lbg, self.ubg, strict=True)],
            "fatrop.print_level": 0 if opts.get("ipopt.print_level", 0) == 0 else 10,
            "print_time": opts.get("print_time", False),
            "expand": opts.get("expand", False),
            "show_eval_warnings": opts.get("show_eval_warnings", True),
        }
        out.update({_FATROP_OPTIONS[k]: v for k, v in opts.items() if k in _FATROP_OPTIONS})
        return out

    # -- construction --------------------------------------------------------------------
    def _build(self, start: ca.Function, final: ca.Function | None, parallel: str) -> None:
        self.p = ca.MX.sym("p", self.n_p)
        stages = self._stages()
        objective, jerks, costs, results = self._phase_maps(stages, parallel)
        w, rows = self._rows(stages, results, start, final)
        self.T = stages[0]["T"]
        self._assemble(w, rows, objective, jerks, costs)
        self.n_x = len(self._index)

    def _stages(self) -> list[dict[str, Any]]:
        """The stage variables (per stage: z, u, T scaled, and v or None), in stage order; where
        each entry sits in the canonical (phase-wise) vector, which pack and bounds go
        through. A phase's first node (k = 0, j > 0) is a stage of its own, linked to the
        previous phase's last node by the transition dynamics (the state map ``enter``)."""
        nz, nu, m = self.n_z, self.n_u, len(self.blocks)
        self._canon_lo, self._canon_hi = self.lbw.copy(), self.ubw.copy()
        t_at = self._canon_lo.size - m + np.arange(m)
        stages: list[dict[str, Any]] = []
        index: list[np.ndarray] = []
        for j, b in enumerate(self.blocks):
            lay, n = self.layout[j], b.intervals
            for k in range(n + 1):
                z_at = lay.z.start + k * nz + np.arange(nz)
                u_at = lay.u.start + k * nu + np.arange(nu)
                stage: dict[str, Any] = {
                    "phase": j,
                    "node": k,
                    "z": ca.MX.sym(f"z{j}_{k}", nz),
                    "u": ca.MX.sym(f"u{j}_{k}", nu),
                    "T": ca.MX.sym(f"T{j}_{k}", m),
                }
                index += [z_at, u_at, t_at]
                has_v = k < n or (j + 1 < m and not self.blocks[j + 1].continuous_controls)
                if k < n:
                    v_at = lay.u.start + (k + 1) * nu + np.arange(nu)
                elif has_v:
                    v_at = self.layout[j + 1].u.start + np.arange(nu)
                stage["v"] = ca.MX.sym(f"v{j}_{k}", nu) if has_v else None
                if has_v:
                    index.append(v_at)
                stages.append(stage)
        self._index = np.concatenate(index)
        self.lbw, self.ubw = self._canon_lo[self._index], self._canon_hi[self._index]
        return stages

    def _phase_maps(self, stages: list[dict[str, Any]], parallel: str) -> tuple[Any, ...]:
        """The mapped interval and node functions of each phase on the stage variables: the
        objective, each phase's jerk and cost, and (end states, node rows) by phase."""
        zs, us = ca.DM(self.z_scale), ca.DM(self.u_scale)
        first_of_phase = [i for i, st in enumerate(stages) if st["node"] == 0]
        results: dict[int, tuple[Any, Any]] = {}
        costs, jerks = [], []
        objective: ca.MX = ca.MX(0)
        for j, b in enumerate(self.blocks):
            n = b.intervals
            own = stages[first_of_phase[j] : first_of_phase[j] + n + 1]
            Z = ca.repmat(zs, 1, n) * ca.horzcat(*[st["z"] for st in own[:n]])
            U = ca.repmat(us, 1, n) * ca.horzcat(*[st["u"] for st in own[:n]])
            V = ca.repmat(us, 1, n) * ca.horzcat(*[st["v"] for st in own[:n]])
            hs = ca.horzcat(*[st["T"][j] / n for st in own[:n]])
            ps = ca.repmat(self.p, 1, n)
            res = self.intervals[j].map(n, parallel)(Z, U, V, hs, ps)
            node = b.node.map(n, parallel)(Z, U, V, hs, ps) if b.node is not None else None
            cost = ca.sum2(res[1])
            objective = objective + cost
            costs.append(cost)
            jerks.append(ca.sum2(res[2]))
            results[j] = (res[0], node)
        return objective, jerks, costs, results

    def _rows(
        self,
        stages: list[dict[str, Any]],
        results: dict[int, tuple[Any, Any]],
        start: ca.Function,
        final: ca.Function | None,
    ) -> tuple[list[ca.MX], GraphRows]:
        """The variables in stage order and the rows: each stage's dynamics to the next one
        first, then the start, the path rows, the end conditions and the final node."""
        zs, us = ca.DM(self.z_scale), ca.DM(self.u_scale)
        w: list[ca.MX] = []
        rows = GraphRows()
        add = rows.add_expr
        for i, st in enumerate(stages):
            j, k = st["phase"], st["node"]
            b, n = self.blocks[j], self.blocks[j].intervals
            w += [st["z"], st["u"], st["T"]] + ([st["v"]] if st["v"] is not None else [])
            z_phys, u_phys = zs * st["z"], us * st["u"]
            z_end, node = results[j]
            if i + 1 < len(stages):  # the dynamics to the next stage, first
                nxt = stages[i + 1]
                if k < n:
                    z_next = z_end[:, k]
                    u_next = us * st["v"]
                else:  # into the next phase
                    enter = self.blocks[j + 1].enter
                    z_next = z_phys if enter is None else enter(z_phys, self.p)
                    cont = self.blocks[j + 1].continuous_controls
                    u_next = u_phys if cont else us * st["v"]
                add(nxt["z"] - z_next / zs, 0.0, 0.0, f"{b.name}: shooting")
                add(nxt["u"] - u_next / us, 0.0, 0.0, f"{b.name}: controls")
                add(nxt["T"] - st["T"], 0.0, 0.0, "durations")
            if i == 0:
                z0, u0 = start(self.p)
                add(st["z"] - z0 / zs, 0.0, 0.0, "start state")
                add(st["u"] - u0 / us, 0.0, 0.0, "start controls")
            if k < n and node is not None:
                add(node[:, k], -np.inf, 0.0, f"{b.name}: path")
            if k == n:
                if b.end is not None:
                    r = b.end(z_phys, u_phys, self.p)
                    for e, kind in enumerate(b.end_kinds):
                        add(r[e], 0.0, 0.0 if kind == "eq" else np.inf, f"{b.name}: end {e}")
                if j + 1 == len(self.blocks) and final is not None:
                    add(final(z_phys, u_phys, self.p), -np.inf, 0.0, "final node")
        return w, rows

    # -- layout --------------------------------------------------------------------------
    def bounds(
        self, t_lo: Sequence[float] | np.ndarray, t_hi: Sequence[float] | np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Variable bounds with every stage's copy of the durations in [t_lo, t_hi]."""
        lo, hi = self._canon_lo.copy(), self._canon_hi.copy()
        m = len(self.blocks)
        lo[-m:], hi[-m:] = t_lo, t_hi
        return lo[self._index], hi[self._index]

    def pack(
        self, z: Sequence[np.ndarray], u: Sequence[np.ndarray], T: Sequence[float]
    ) -> np.ndarray:
        """The scaled stage vector of per-phase node states and controls (physical units)."""
        return super().pack(z, u, T)[self._index]

    def phase_vector(self, x: np.ndarray) -> np.ndarray:
        """The phase-wise vector of a stage vector (a stage's copies agree at a feasible
        point; the last copy is read)."""
        out = np.zeros(self._canon_lo.size)
        out[self._index] = x
        return out
