"""A pool of optima over the training range: the teacher of the learned agents.

The points: the first ``n`` scenarios of ``GearshiftRandom-v0``'s training pool, then the
feasible corners and face centres of its ranges (``env.RANDOM_RANGES``); never a scenario of
the evaluation protocol (``agents.protocol``). Each point's optimum is that of the J* problem
(``baselines.jstar.jstar_options``).

Continuation: the points form a tree, the minimum spanning tree of their coordinates in the
unit cube of the ranges, rooted at the default shift (whose optimum is the shipped J*). Each
point is solved warm-started from its parent's kept optimum (``solves.cached_solve(warm=...)``)
and, unless told not to, once from the heuristic guess (``jstar.single_path_jstar``; told
not to, a cached one still counts); the lower of the two that lies in the pool's mode is
kept. The mode: the lash closes at the traverse's last node, as it does in the default's
optimum (``baselines.ocp.closure``), so that interpolating between optima never mixes a shift
that closes the lash early with one that closes it late. A point with no optimum in the mode
is recorded and left out.

Each kept optimum is replayed in its env (``baselines.tvlqr.TvlqrPolicy``): the nominal states
and actions per env step and the TVLQR gains around them (``pool_data.TEACHER``), in one entry
per point of the pool folder's ``Store`` (checked, keyed by what determines it), written by the
worker that solved it; the solves are cached apart (``solutions``), so an interrupted build
resumes and a pool's folder holds only what a learner needs (``agents.pool_data`` reads it).
The tree's layers (the points at one depth) are solved in parallel on Ray (``infra.sweep``).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from baselines.jstar import jstar, jstar_options, single_path_jstar
from baselines.ocp import ShiftOcp, Solution, load_solution, save_solution
from baselines.ocp.closure import closure_node
from baselines.ocp.ladder import EXACT, WARM_START
from baselines.solves import cached_solution, cached_solve, default_cache
from gearshift_env.env import RANDOM_RANGES
from gearshift_env.infra import sweep
from gearshift_env.infra.codekey import ROOT as CHECKOUT
from gearshift_env.infra.codekey import code_digest
from gearshift_env.infra.files import Store
from gearshift_env.infra.messages import first_line
from gearshift_env.model.params import Params
from gearshift_env.model.phases import Phase
from gearshift_env.model.scenario import Scenario, scenario_numbers
from gearshift_env.steady import shift_boundary
from gearshift_env.vector import training_pool

from .pool_data import ENTRY, FIELDS, entry_key, optimum_key, read_summary, unit
from .pool_replay import parent_replay_guess, teacher_arrays
from .protocol import scenarios as protocol_scenarios

ROOT = "default"  # the tree's root: the paper's shift, its optimum the shipped J*
N_TRAINING = 128  # training-pool draws in the default pool
SHIPPED_JSTAR = CHECKOUT / "results" / "jstar"


def default_solutions() -> Path:
    """Where a build caches its solves unless told (beside the other cached optima)."""

    return default_cache() / "pool"


def pool_points(n: int = N_TRAINING, params: Params | None = None) -> list[tuple[str, Scenario]]:
    """The pool's points, named ``train-K`` (the training pool's K-th draw), ``corner-K``
    (bit j of K: field j of ``FIELDS`` at its upper bound, else its lower) and
    ``face-FIELD-lo|hi`` (that field at a bound, the others at their centres); corners and
    faces without a steady start or target are left out, and so is any evaluation scenario."""

    p = params or Params()
    base = Scenario()
    lo: dict[str, Any] = {k: r[0] for k, r in RANDOM_RANGES.items()}
    hi: dict[str, Any] = {k: r[1] for k, r in RANDOM_RANGES.items()}
    mid: dict[str, Any] = {k: 0.5 * (lo[k] + hi[k]) for k in FIELDS}
    points = [(f"train-{k}", sc) for k, sc in enumerate(training_pool(n) if n else [])]
    for k in range(2 ** len(FIELDS)):
        bits: dict[str, Any] = {f: (hi if k >> j & 1 else lo)[f] for j, f in enumerate(FIELDS)}
        points.append((f"corner-{k}", dataclasses.replace(base, **bits)))
    for f in FIELDS:
        for side, bound in (("lo", lo), ("hi", hi)):
            points.append((f"face-{f}-{side}", dataclasses.replace(base, **{**mid, f: bound[f]})))
    evaluation = {tuple(scenario_numbers(sc)) for _, sc in protocol_scenarios("all")}
    kept = []
    for name, sc in points:
        if tuple(scenario_numbers(sc)) in evaluation:
            continue
        try:
            shift_boundary(p, sc)
        except ValueError:
            continue
        kept.append((name, sc))
    return kept


def continuation_tree(points: list[tuple[str, Scenario]]) -> dict[str, str]:
    """Each point's parent: the minimum spanning tree over the points' ``unit`` coordinates
    (Prim's, from the default shift ``ROOT``)."""
    names = [ROOT] + [n for n, _ in points]
    coords = np.array([unit(Scenario())] + [unit(sc) for _, sc in points])
    inside = np.zeros(len(names), bool)
    inside[0] = True
    dist = np.linalg.norm(coords - coords[0], axis=1)
    via = np.zeros(len(names), np.int64)
    parent: dict[str, str] = {}
    for _ in range(len(names) - 1):
        k = int(np.argmin(np.where(inside, np.inf, dist)))
        inside[k] = True
        parent[names[k]] = names[via[k]]
        closer = np.linalg.norm(coords - coords[k], axis=1) < dist
        via[closer & ~inside] = k
        dist = np.minimum(dist, np.linalg.norm(coords - coords[k], axis=1))
    return parent


def layers(parent: dict[str, str]) -> list[list[str]]:
    """The tree's points by depth (the root's children first)."""
    depth: dict[str, int] = {ROOT: 0}

    def of(name: str) -> int:
        if name not in depth:
            depth[name] = of(parent[name]) + 1
        return depth[name]

    out: dict[int, list[str]] = {}
    for name in parent:
        out.setdefault(of(name), []).append(name)
    return [out[d] for d in sorted(out)]


# -- one point -------------------------------------------------------------------------------
def _entry_name(name: str, scenario: Scenario) -> str:
    return f"{ENTRY}-{name}-{entry_key(scenario)}.npz"


def _kept_name(name: str, scenario: Scenario) -> str:
    """The solutions' entry of the optimum a point kept."""
    return f"kept-{name}-{optimum_key(scenario)}.npz"


def in_mode(sol: Solution) -> bool:
    """Whether a solved optimum closes the lash at the traverse's last node (the pool's mode)."""

    if not sol.stats.success:
        return False
    last = next(len(p.t) - 1 for p in sol.phases if p.phase == Phase.BACKLASH)
    return closure_node(sol) == last


def in_mode_ocp(ocp: ShiftOcp, like: Solution) -> ShiftOcp:
    """``ocp`` with the pool's mode imposed: the lash open before the traverse's last node and
    closed there (``ShiftOcp(closure_rows=True)``, ``closure`` that node of ``like``'s grid)."""

    closed = ShiftOcp(ocp.params, ocp.scenario, ocp.options, ocp.schedule, closure_rows=True)
    closed.closure = next(len(p.t) - 1 for p in like.phases if p.phase == Phase.BACKLASH)
    return closed


def solve_in_mode(ocp: ShiftOcp, start: Solution) -> Solution:
    """The optimum of ``in_mode_ocp`` from an optimum ``start`` that closes the lash earlier:
    warm-started at it, else descending from its point (as ``baselines.ocp.closure`` solves
    each node)."""

    closed = in_mode_ocp(ocp, start)
    out = closed.solve(warm=start, extra={**EXACT, **WARM_START})
    if not out.stats.success:
        closed.solve(start.raw["x"], extra={"hessian": ocp.options.hessian})
        out = closed.solve(warm=closed.last, extra={**EXACT, **WARM_START})
    return out


@dataclass(frozen=True)
class Task:
    """One point to solve: its name and scenario, its parent's, the pool folder (its entries),
    the folder of the cached solves, and the neighbours it is also continued from."""

    name: str
    scenario: Scenario
    parent: str
    parent_scenario: Scenario
    folder: str
    solutions: str
    cold: bool = True
    via: tuple[tuple[str, Scenario], ...] = ()  # neighbours to continue from too (smoothing)


def kept_solution(solutions: str | Path, name: str, scenario: Scenario) -> Solution | None:
    """The optimum a point's entry kept (the root's: the shipped J*), None before it is solved."""
    if name == ROOT:
        return jstar(Scenario(), SHIPPED_JSTAR, solve=False)
    return Store(Path(solutions)).load(
        _kept_name(name, scenario), load_solution, optimum_key(scenario)
    )


def solve_point(task: Task) -> dict[str, Any]:
    """Solve one point (continuation from its parent, the cold start), keep the better optimum
    in the mode, replay it, compute its gains and write its entry; the entry's summary. A point
    whose entry exists is read, not solved again."""
    store = Store(Path(task.folder))
    entry = _entry_name(task.name, task.scenario)
    key = entry_key(task.scenario)
    found = store.load(entry, read_summary, key=key)
    if found is not None and _done(found, task):
        return found
    with store.lock(entry):
        found = store.load(entry, read_summary, key=key)
        if found is not None and _done(found, task):
            return found
        return _solve_and_store(task, store, entry, key, found)


def _done(summary: dict[str, Any], task: Task) -> bool:
    """Whether a stored entry answers the task (a continuation-only entry does not answer a
    task with the cold start: the entry is made again, its continuation read from the cache)."""
    tried = summary["tried"]
    return (not task.cold or "cold" in tried) and all(_via(n) in tried for n, _ in task.via)


_FROM = "from "  # the kind of a point's continuation from a neighbour other than its parent


def _via(neighbour: str) -> str:
    """The kind of a point's continuation from a neighbour other than its parent."""
    return _FROM + neighbour


def neighbour_of(kind: str) -> str | None:
    """The neighbour a tried solve's kind was continued from (``_via``); None for the others."""
    return kind[len(_FROM) :] if kind.startswith(_FROM) else None


def _continued(task: Task, ocp: ShiftOcp, before: dict[str, Any] | None) -> tuple[Solution, str]:
    """The continuation's optimum (cached, else solved from the parent) and its start: the
    problem with the pool's mode imposed (``in_mode_ocp``), so the continuation stays in it."""

    solutions = Path(task.solutions)
    for name in (f"continued-in-mode-{task.name}", f"continued-{task.name}"):  # (an earlier
        found = cached_solution(None, task.scenario, ocp.options, solutions, name)  # build's)
        if found is not None:
            return found, (before or {}).get("continued_from", "cached")
    return _continue_from(task, ocp, task.parent, task.parent_scenario, "continued-in-mode")


def _continue_from(
    task: Task, ocp: ShiftOcp, source: str, scenario: Scenario, prefix: str
) -> tuple[Solution, str]:
    """Solve the point in the mode from a solved point ``source`` (cached): its TVLQR's replay
    in this scenario as the start (``parent_replay_guess``), its kept optimum as the warm start."""

    solutions, name = Path(task.solutions), f"{prefix}-{task.name}"
    found = cached_solution(None, task.scenario, ocp.options, solutions, name)
    if found is not None:
        return found, "cached"
    warm = kept_solution(solutions, source, scenario)
    if warm is None:
        raise RuntimeError(f"{task.name}: {source} has no kept optimum")
    guess, start = parent_replay_guess(ocp, _teacher_of(task.folder, source, scenario, warm))
    closed = in_mode_ocp(ocp, warm)
    return cached_solve(closed, solutions, warm=warm, guess=guess, name=name), start


def _solve_and_store(
    task: Task, store: Store, entry: str, key: str, before: dict[str, Any] | None
) -> dict[str, Any]:
    solutions, optimum = Path(task.solutions), optimum_key(task.scenario)
    t0 = time.perf_counter()
    ocp = ShiftOcp(None, task.scenario, jstar_options())
    continued, start = _continued(task, ocp, before)
    candidates = {"continued": continued}
    for neighbour, scenario in task.via:
        prefix = f"from-{neighbour}-in-mode"
        candidates[_via(neighbour)] = _continue_from(task, ocp, neighbour, scenario, prefix)[0]
    cold = single_path_jstar(task.scenario, None, solutions, solve=task.cold)  # else cached
    if cold is not None:
        candidates["cold"] = cold
    for kind, sol in list(candidates.items()):
        if sol.stats.success and not in_mode(sol):  # that start's optimum closes early
            name = f"{kind}-in-mode-{task.name}-{optimum}.npz"
            make = functools.partial(_save_in_mode, ocp, sol)
            made = Store(solutions).get(name, make, load_solution, optimum)
            candidates[f"{kind}, in the mode"] = made
    seconds = time.perf_counter() - t0 + (before or {}).get("wall_time", 0.0)  # both passes
    tried = {
        k: {
            "objective": float(s.objective),
            "success": bool(s.stats.success),
            "closure_node": closure_node(s) if s.stats.success else None,
            "in_mode": in_mode(s),
            "iterations": int(s.meta.get("total_iterations", s.stats.iterations)),
            "solve_time": float(s.meta.get("total_solve_time", s.stats.solve_time)),
        }
        for k, s in candidates.items()
    }
    good = {k: s for k, s in candidates.items() if tried[k]["in_mode"]}
    summary: dict[str, Any] = {
        "code": code_digest("agents.pool"),
        "name": task.name,
        "parent": task.parent,
        "scenario": dataclasses.asdict(task.scenario),
        "tried": tried,
        "continued_from": start,
        "wall_time": seconds,
        "kept": None,
    }
    if good:
        kind = min(good, key=lambda k: good[k].objective)
        sol = good[kind]
        summary.update(teacher_arrays(sol, task.scenario))
        summary["kept"] = kind
        summary["objective"] = float(sol.objective)
        kept = Store(solutions)
        name = _kept_name(task.name, task.scenario)
        with kept.lock(name):
            kept.put(name, lambda p: save_solution(sol, p), key=optimum)
    store.put_with(entry, lambda f: _dump(f, summary), key=key)
    return {k: v for k, v in summary.items() if not isinstance(v, np.ndarray)}


def _save_in_mode(ocp: ShiftOcp, start: Solution, path: Path) -> None:
    save_solution(solve_in_mode(ocp, start), path)


def _teacher_of(
    folder: str | Path, name: str, scenario: Scenario, sol: Solution
) -> dict[str, np.ndarray]:
    """A solved point's nominal and gains: its entry's (the root's: computed from ``sol``)."""
    if name == ROOT:
        return teacher_arrays(sol, scenario)
    path = Store(Path(folder)).check(_entry_name(name, scenario))
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in ("x", "action", "gains")}


def _dump(f: Any, summary: dict[str, Any]) -> None:
    arrays: dict[str, Any] = {k: v for k, v in summary.items() if isinstance(v, np.ndarray)}
    meta = {k: v for k, v in summary.items() if not isinstance(v, np.ndarray)}
    np.savez_compressed(f, meta=np.array(json.dumps(meta)), **arrays)


# -- the build -------------------------------------------------------------------------------
def build_pool(
    folder: str | Path,
    points: list[tuple[str, Scenario]] | None = None,
    solutions: str | Path | None = None,
    cold: bool = True,
    smooth: int = 0,
    address: str | None = None,
    cpus: int | None = None,
    progress: Callable[[str], None] = print,
) -> list[dict[str, Any]]:
    """Solve every point of ``points`` (default ``pool_points()``) on Ray (what is stored is
    reused): the continuation layer by layer, then (``cold``) every point's cold start at once,
    then ``smooth`` rounds of ``smoothing``; each point's entry made again with the lowest
    optimum in the mode; every point's summary, in tree order. A point whose parent kept no
    optimum is continued from its nearest ancestor that did."""
    named = dict(points if points is not None else pool_points())
    parent = continuation_tree(list(named.items()))
    named[ROOT] = Scenario()
    cache = str(solutions if solutions is not None else default_solutions())
    rows: dict[str, dict[str, Any]] = {}
    t0 = time.perf_counter()

    def source(name: str) -> str:
        up = parent[name]
        while up != ROOT and rows.get(up, {}).get("kept") is None:
            up = parent[up]
        return up

    def task(name: str, with_cold: bool, via: tuple[str, ...] = ()) -> Task:
        up = source(name)
        around = tuple((n, named[n]) for n in via)
        return Task(name, named[name], up, named[up], str(folder), cache, with_cold, around)

    def run(stage: str, tasks: list[Task]) -> None:
        for done, out in enumerate(_run(tasks, address, cpus), start=1):
            rows[out.item.name] = _row(out)
            progress(
                f"[{time.perf_counter() - t0:.0f} s] {stage}, {done}/{len(tasks)}: "
                + _line(rows[out.item.name], out.item)
            )

    # the continuation layer by layer, then the cold starts, which depend on nothing, at once
    for depth, names in enumerate(layers(parent), start=1):
        run(f"layer {depth}", [task(n, False) for n in names])
    everyone = [n for layer in layers(parent) for n in layer]
    if cold:
        run("cold starts", [task(n, True) for n in everyone])
    for r in range(1, smooth + 1):
        again = smoothing(rows, named)
        run(f"smoothing {r}", [task(n, cold, via) for n, via in again.items()])
    return [rows[name] for name in everyone]


SMOOTH_NEIGHBOURS = 4  # the nearest points a point is compared with
SMOOTH_RATIO = 2.0 / 3.0  # a neighbour's J* below this share of a point's: continue from it


def smoothing(
    rows: dict[str, dict[str, Any]], named: dict[str, Scenario]
) -> dict[str, tuple[str, ...]]:
    """The points to continue again, each with every neighbour to continue from (those its
    entry tried, and the new one): a point whose ``SMOOTH_NEIGHBOURS`` nearest (in the unit
    cube) hold an optimum below ``SMOOTH_RATIO`` of its J* is continued from the lowest of
    them that is not itself continued again this round (so each round reads fixed optima) nor
    its parent, as it was from its parent, so that neighbouring optima come to lie in one
    basin."""
    kept = [n for n, r in rows.items() if r.get("kept") is not None and n != ROOT]
    if len(kept) <= SMOOTH_NEIGHBOURS:
        return {}
    coords = np.array([unit(named[n]) for n in kept])
    cost = np.array([rows[n]["objective"] for n in kept])
    d = np.linalg.norm(coords[:, None] - coords[None], axis=2)
    np.fill_diagonal(d, np.inf)
    near = np.argsort(d, axis=1)[:, :SMOOTH_NEIGHBOURS]
    lowest = cost[near].min(axis=1)
    rough = lowest < SMOOTH_RATIO * cost  # a source is not one (its optimum stays this round)
    again = {}
    for i in np.flatnonzero(rough):
        sources = [j for j in near[i] if not rough[j] and cost[j] < SMOOTH_RATIO * cost[i]]
        tried = tuple(n for k in rows[kept[i]]["tried"] if (n := neighbour_of(k)) is not None)
        if sources:
            low = kept[min(sources, key=lambda j: cost[j])]
            if low not in tried and low != rows[kept[i]].get("parent"):  # (as continued)
                again[kept[i]] = (*tried, low)
    return again


def _row(out: sweep.Outcome) -> dict[str, Any]:
    """A solved point's summary; a failed one's error."""
    if out.error is None:
        assert out.result is not None
        return out.result
    item = out.item
    return {
        "name": item.name,
        "parent": item.parent,
        "kept": None,
        "error": first_line(out.error),
    }


def _line(row: dict[str, Any], task: Task) -> str:
    """A point's progress line."""
    via = f" (and {', '.join(n for n, _ in task.via)})" if task.via else ""
    if row.get("kept"):
        return f"{task.name} from {task.parent}{via}: J* {row['objective']:.4g} ({row['kept']})"
    why = row.get("error") or "no optimum in the mode"
    return f"{task.name} from {task.parent}{via}: left out ({why})"


def stored_rows(folder: str | Path) -> list[dict[str, Any]]:
    """The summaries of the entries a pool folder holds (checked), by name."""
    store = Store(Path(folder))
    rows = [read_summary(store.check(p.name)) for p in Path(folder).glob(f"{ENTRY}-*.npz")]
    return sorted(rows, key=lambda r: r["name"])


def _run(tasks: list[Task], address: str | None, cpus: int | None) -> Iterable[sweep.Outcome]:
    """``solve_point`` of every task: on Ray (``infra.sweep``), or in this process where one CPU
    is asked for (or Ray is not installed)."""
    if address is not None or (cpus != 1 and sweep.available()):
        yield from sweep.run(solve_point, tasks, address=address, cpus=cpus)
        return
    for task in tasks:
        try:
            yield sweep.Outcome(task, solve_point(task))
        except Exception as exc:  # reported as a failed point, as a failed Ray task is
            yield sweep.Outcome(task, None, exc)


__all__ = [
    "N_TRAINING",
    "ROOT",
    "Task",
    "build_pool",
    "continuation_tree",
    "default_solutions",
    "in_mode",
    "layers",
    "neighbour_of",
    "pool_points",
    "smoothing",
    "solve_point",
    "stored_rows",
]
