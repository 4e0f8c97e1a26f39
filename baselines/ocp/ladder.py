"""The solve ladder: a descent with a convex Hessian, an exact-Hessian polish that verifies the
optimum, and bounded retries; every rung recorded.

Rungs: a primal-dual warm start from ``warm`` (a solution of the same NLP for nearby
parameters) polished with the exact Hessian; from a guess, the descent (``options.hessian``,
default the exact Hessian's blocks made convex, at IPOPT's own objective scale of the guess:
a far guess asks less precision first) and then the polish (warm-started, the exact Hessian,
the fixed objective scale ``options.scale``); then the same from the guess with IPOPT's
adaptive barrier update; then from the guess perturbed by 1 % (docs/numerics.md). The first
``Solve_Succeeded`` with a recomputed violation <= 1e-6 at the fixed scale is returned,
otherwise the last attempt, whose status says that it failed.

An optimum is *verified* as a local minimum when the last ``VERIFY_LAST`` iterations of its
exact-Hessian solve needed no regularisation of the Hessian: IPOPT's inertia test of the KKT
matrix passed unaided, so the Hessian of the Lagrangian is positive definite on the null space
of the active constraints there.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .guess import heuristic_guess
from .nlp import NlpResult
from .problem import ShiftOcp
from .solution import Solution

WARM_START = {
    "ipopt.warm_start_init_point": "yes",
    "ipopt.warm_start_bound_push": 1e-9,
    "ipopt.warm_start_mult_bound_push": 1e-9,
    "ipopt.mu_init": 1e-5,
}
ADAPTIVE = {"ipopt.mu_strategy": "adaptive"}
EXACT = {"hessian": "exact"}
VERIFY_LAST = 3  # exact-Hessian iterations at the end that must need no regularisation


def verified(res: NlpResult) -> bool:
    """Whether the last iterations of an exact-Hessian solve passed the inertia test."""
    reg = res.regularisation[-VERIFY_LAST:]
    return len(reg) == VERIFY_LAST and all(r == 0.0 for r in reg)


class _Attempts:
    """The rungs tried, in order, as plain data."""

    def __init__(self) -> None:
        self.rows: list[dict[str, Any]] = []

    def add(self, name: str, sol: Solution) -> Solution:
        self.rows.append(
            {
                "rung": name,
                "status": sol.stats.status,
                "iterations": sol.stats.iterations,
                "solve_time": sol.stats.solve_time,
                "objective": sol.objective,
            }
        )
        return sol


def _polish(ocp: ShiftOcp, log: _Attempts, name: str, warm: Solution | NlpResult) -> Solution:
    """The exact-Hessian solve warm-started at ``warm``, at the fixed objective scale."""
    sol = log.add(name, ocp.solve(warm=warm, extra={**EXACT, **WARM_START}))
    sol.stats.verified = sol.stats.success and verified(ocp.last)
    return sol


def _descend(
    ocp: ShiftOcp, log: _Attempts, name: str, x0: np.ndarray, extra: dict[str, Any]
) -> Solution:
    """The descent from x0 (the options' Hessian, the guess's own objective scale where that
    is looser), then the polish."""
    descent = {"hessian": ocp.options.hessian, **extra}
    loose = ocp.start_scale(x0) < ocp.options.scale
    sol = log.add(f"{name} ({ocp.options.hessian})", ocp.solve(x0, extra=descent, loose=loose))
    if not sol.stats.success and ocp.last.max_violation > 1e-3:
        return sol
    return _polish(ocp, log, f"{name}: polished (exact)", ocp.last)


def solve_robust(
    ocp: ShiftOcp,
    guess: np.ndarray | None = None,
    warm: Solution | None = None,
    seed: int = 0,
) -> Solution:
    """Solve with the bounded ladder of the module docstring; the returned solution says what
    was tried (``meta["attempts"]``) and whether it is verified (``stats.verified``)."""
    log = _Attempts()
    sol: Solution | None = None
    if warm is not None:
        start = warm if guess is None else None
        if start is not None:
            sol = _polish(ocp, log, "warm start from a neighbouring solution", start)
        else:
            sol = log.add(
                "warm start from a neighbouring solution",
                ocp.solve(guess, warm=warm, extra={**EXACT, **WARM_START}),
            )
            sol.stats.verified = sol.stats.success and verified(ocp.last)
    if sol is None or not sol.stats.success:
        x0 = guess
        if x0 is None:
            x0 = ocp.guess_from_solution(warm) if warm is not None else heuristic_guess(ocp)
        rng = np.random.default_rng(seed)
        rungs: list[tuple[str, np.ndarray, dict[str, Any]]] = [
            ("guess", x0, {}),
            ("guess, mu_strategy=adaptive", x0, ADAPTIVE),
            ("perturbed 1e-2", x0 * (1 + 1e-2 * rng.standard_normal(x0.shape)), {}),
        ]
        for name, start_x, extra in rungs:
            sol = _descend(ocp, log, name, start_x, extra)
            if sol.stats.success:
                break
    assert sol is not None
    sol.meta["attempts"] = log.rows  # stats are the last IPOPT call's; these are all of them
    sol.meta["total_iterations"] = sum(a["iterations"] for a in log.rows)
    sol.meta["total_solve_time"] = sum(a["solve_time"] for a in log.rows)
    return sol
