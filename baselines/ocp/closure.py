"""When the lash closes: a discrete choice of the optimum, searched instead of left to the start.

The backlash traverse has a fixed duration and one requirement, the lash closed at its end, so
an optimum may close it at any node and stay in contact, or close it at the last moment; the
two are separate local optima (on the default shift: closing at the last node J = 16.75, at
node 44 of 50 17.28, at node 38 23.98), and a start picks one by chance. The search solves the
problem with the closure imposed from node t_c on (open before: the rows ``"...: closure"``,
``nlp.MultiPhaseNlp.switch_bounds``) for each t_c of ``nodes``, each warm-started from its
neighbour, then the free problem from the best of them; the lowest successful optimum is kept,
with every node's outcome in ``meta["closure"]``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from gearshift_env.model.phases import PHASES, Phase, rhs
from gearshift_env.ops import FLOAT

from .ladder import EXACT, WARM_START, solve_robust, verified
from .problem import ShiftOcp
from .solution import Solution

# solve(node or None, warm) -> (objective, success, result): one solve of the search
Solve = Callable[[int | None, Any], tuple[float, bool, Any]]


def search(solve: Solve, start: Any, nodes: Sequence[int]) -> tuple[Any, list[dict[str, Any]]]:
    """Solve at every node of ``nodes`` (in the given order, each warm-started from the last
    success), then free from the best; the best success and a row per solve."""
    rows: list[dict[str, Any]] = []
    best: tuple[float, Any] | None = None
    warm = start
    for node in nodes:
        objective, success, res = solve(node, warm)
        rows.append({"node": int(node), "objective": float(objective), "success": success})
        rows[-1].update(getattr(res, "meta", {}).get("closure_solve", {}))
        if success:
            warm = res
            if best is None or objective < best[0]:
                best = (objective, res)
    if best is None:
        return start, rows
    objective, success, res = solve(None, best[1])
    rows.append({"node": None, "objective": float(objective), "success": success})
    rows[-1].update(getattr(res, "meta", {}).get("closure_solve", {}))
    if success and objective <= best[0] * (1 + 1e-9):
        return res, rows
    return best[1], rows


def closure_node(sol: Solution) -> int | None:
    """The first node of the lash traverse at which the lash is closed (None: never)."""

    spec = PHASES[Phase.BACKLASH]
    (lash,) = spec.end_conditions
    for ph in sol.phases:
        if ph.phase != Phase.BACKLASH:
            continue
        for k, (z, u) in enumerate(zip(ph.z, ph.u, strict=True)):
            zl, ul = [float(v) for v in z], [float(v) for v in u]
            zdot = rhs(spec, zl, ul, sol.params, sol.scenario, FLOAT)
            if lash.residual(zl, ul, zdot, sol.params, sol.scenario, FLOAT) >= 0:
                return k
    return None


def candidate_nodes(sol: Solution, stride: int = 0) -> list[int]:
    """The closure nodes to try from ``sol``: the traverse's last node (closing at the last
    moment) where ``sol`` closes earlier, then every ``stride``-th node back from it (0: none)."""
    n = next(len(p.t) - 1 for p in sol.phases if p.phase == Phase.BACKLASH)
    own = closure_node(sol)
    nodes = [n] if own is None or own < n else []
    if stride > 0:
        nodes += [k for k in range(n - stride, 0, -stride) if k != own]
    return nodes


def closure_search(ocp: ShiftOcp, sol: Solution, nodes: Sequence[int] | None = None) -> Solution:
    """The search of the module docstring from ``sol`` (a solution of ``ocp``); ``nodes``
    default: ``candidate_nodes(sol)``. Returns the lowest successful optimum found, ``sol``
    itself where none is lower; ``meta["closure"]`` records every solve."""
    if not sol.stats.success:
        return sol
    nodes = candidate_nodes(sol) if nodes is None else list(nodes)
    if not nodes:
        sol.meta["closure"] = []
        return sol
    closed = ShiftOcp(
        ocp.params,
        ocp.scenario,
        ocp.options,
        ocp.schedule,
        progress=ocp.progress,
        closure_rows=True,
    )

    def solve(node: int | None, warm: Solution) -> tuple[float, bool, Solution]:
        target = closed if node is not None else ocp
        target.closure = node
        out = target.solve(warm=warm, extra={**EXACT, **WARM_START})
        iterations, seconds = out.stats.iterations, out.stats.solve_time
        if not out.stats.success:  # the descent from the neighbour's point, then the polish
            first = target.solve(warm.raw["x"], extra={"hessian": ocp.options.hessian})
            out = target.solve(warm=target.last, extra={**EXACT, **WARM_START})
            iterations += first.stats.iterations + out.stats.iterations
            seconds += first.stats.solve_time + out.stats.solve_time
        out.stats.verified = out.stats.success and verified(target.last)
        out.meta["closure_solve"] = {
            "status": out.stats.status,
            "iterations": iterations,
            "solve_time": seconds,
        }
        return out.objective, out.stats.success, out

    best, rows = search(solve, sol, nodes)
    best.meta.pop("closure_solve", None)
    best.meta.update({k: v for k, v in sol.meta.items() if k not in best.meta})
    best.meta["closure"] = rows
    return best


def solve_searched(
    ocp: ShiftOcp,
    guess: Any = None,
    warm: Solution | None = None,
    seed: int = 0,
) -> Solution:
    """The procedure of an optimum: the solve ladder (``ladder.solve_robust``), then, where the
    phase durations are fixed (the jerk problems), the closure search from its optimum."""

    sol = solve_robust(ocp, guess=guess, warm=warm, seed=seed)
    if ocp.options.problem == "min-time" or not sol.stats.success:
        return sol
    found = closure_search(ocp, sol)
    attempts = sol.meta["attempts"] + [
        {
            "rung": f"closure from node {r['node']}" if r["node"] else "closure released",
            "status": r.get("status", "?"),
            "iterations": r.get("iterations", 0),
            "solve_time": r.get("solve_time", 0.0),
            "objective": r["objective"],
        }
        for r in found.meta.get("closure", [])
    ]
    found.meta["attempts"] = attempts
    found.meta["total_iterations"] = sum(a["iterations"] for a in attempts)
    found.meta["total_solve_time"] = sum(a["solve_time"] for a in attempts)
    return found


__all__ = ["candidate_nodes", "closure_node", "closure_search", "search", "solve_searched"]
