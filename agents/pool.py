"""A pool of optima over the training range: the teacher of the learned agents.

The points: the first ``n`` scenarios of ``GearshiftRandom-v0``'s training pool, then the
feasible corners and face centres of its ranges (``env.RANDOM_RANGES``); never a scenario of
the evaluation protocol (``agents.protocol``). Each point's optimum is that of the J* problem
(``baselines.expert.jstar_options``).

Continuation: the points form a tree, the minimum spanning tree of their coordinates in the
unit cube of the ranges, rooted at the default shift (whose optimum is the shipped J*). Each
point is solved warm-started from its parent's kept optimum (``expert.cached_solve(warm=...)``)
and, unless told not to, once from the heuristic guess (``expert.single_path_jstar``); the
lower of the two that lies in the pool's mode is kept. The mode: the lash closes at the
traverse's last node, as it does in the default's optimum (``baselines.ocp.closure``), so that
interpolating between optima never mixes a shift that closes the lash early with one that
closes it late. A point with no optimum in the mode is recorded and left out.

Each kept optimum is replayed in its env (``baselines.tvlqr.TvlqrPolicy``): the nominal states
and actions per env step and the TVLQR gains around them, in one entry per point of the pool
folder's ``Store`` (checked, keyed by what determines it), written by the worker that solved
it; the solves are cached apart (``solutions``), so an interrupted build resumes and a pool's
folder holds only what a learner needs (``agents.pool_data`` reads it). The tree's layers (the
points at one depth) are solved in parallel on Ray (``infra.sweep``).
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

from baselines.expert import cached_solve, jstar, jstar_options, single_path_jstar
from baselines.ocp import ShiftOcp, Solution, load_solution, save_solution
from baselines.ocp.closure import closure_node
from gearshift_env.env import RANDOM_RANGES
from gearshift_env.infra import sweep
from gearshift_env.infra.codekey import ROOT as CHECKOUT
from gearshift_env.infra.codekey import code_digest
from gearshift_env.infra.files import Store
from gearshift_env.model.params import Params
from gearshift_env.model.scenario import Scenario, scenario_numbers
from gearshift_env.steady import shift_boundary

from .pool_data import ENTRY, FIELDS, entry_key, read_summary, unit
from .protocol import scenarios as protocol_scenarios

ROOT = "default"  # the tree's root: the paper's shift, its optimum the shipped J*
N_TRAINING = 128  # training-pool draws in the default pool
SHIPPED_JSTAR = CHECKOUT / "results" / "jstar"


def default_solutions() -> Path:
    """Where a build caches its solves unless told (beside the other cached optima)."""
    from baselines.expert import default_cache

    return default_cache() / "pool"


def pool_points(n: int = N_TRAINING, params: Params | None = None) -> list[tuple[str, Scenario]]:
    """The pool's points, named ``train-K`` (the training pool's K-th draw), ``corner-K``
    (bit j of K: field j of ``FIELDS`` at its upper bound, else its lower) and
    ``face-FIELD-lo|hi`` (that field at a bound, the others at their centres); corners and
    faces without a steady start or target are left out, and so is any evaluation scenario."""
    from gearshift_env.vector import training_pool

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
    return f"kept-{name}-{entry_key(scenario)}.npz"


def in_mode(sol: Solution) -> bool:
    """Whether a solved optimum closes the lash at the traverse's last node (the pool's mode)."""
    from gearshift_env.model.phases import Phase

    if not sol.stats.success:
        return False
    last = next(len(p.t) - 1 for p in sol.phases if p.phase == Phase.BACKLASH)
    return closure_node(sol) == last


def in_mode_ocp(ocp: ShiftOcp, like: Solution) -> ShiftOcp:
    """``ocp`` with the pool's mode imposed: the lash open before the traverse's last node and
    closed there (``ShiftOcp(closure_rows=True)``, ``closure`` that node of ``like``'s grid)."""
    from gearshift_env.model.phases import Phase

    closed = ShiftOcp(ocp.params, ocp.scenario, ocp.options, ocp.schedule, closure_rows=True)
    closed.closure = next(len(p.t) - 1 for p in like.phases if p.phase == Phase.BACKLASH)
    return closed


def solve_in_mode(ocp: ShiftOcp, start: Solution) -> Solution:
    """The optimum of ``in_mode_ocp`` from an optimum ``start`` that closes the lash earlier:
    warm-started at it, else descending from its point (as ``baselines.ocp.closure`` solves
    each node)."""
    from baselines.ocp.ladder import EXACT, WARM_START

    closed = in_mode_ocp(ocp, start)
    out = closed.solve(warm=start, extra={**EXACT, **WARM_START})
    if not out.stats.success:
        closed.solve(start.raw["x"], extra={"hessian": ocp.options.hessian})
        out = closed.solve(warm=closed.last, extra={**EXACT, **WARM_START})
    return out


@dataclass(frozen=True)
class Task:
    """One point to solve: its name and scenario, its parent's, the pool folder (its entries)
    and the folder of the cached solves."""

    name: str
    scenario: Scenario
    parent: str
    parent_scenario: Scenario
    folder: str
    solutions: str
    cold: bool = True


def kept_solution(solutions: str | Path, name: str, scenario: Scenario) -> Solution | None:
    """The optimum a point's entry kept (the root's: the shipped J*), None before it is solved."""
    if name == ROOT:
        return jstar(Scenario(), SHIPPED_JSTAR, solve=False)
    return Store(Path(solutions)).load(
        _kept_name(name, scenario), load_solution, entry_key(scenario)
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
    return not task.cold or "cold" in summary["tried"]


def _continued(task: Task, ocp: ShiftOcp, before: dict[str, Any] | None) -> tuple[Solution, str]:
    """The continuation's optimum (cached, else solved from the parent) and its start: the
    problem with the pool's mode imposed (``in_mode_ocp``), so the continuation stays in it."""
    from baselines.expert import cached_solution

    solutions, name = Path(task.solutions), f"continued-in-mode-{task.name}"
    found = cached_solution(None, task.scenario, ocp.options, solutions, name)
    if found is not None:
        return found, (before or {}).get("continued_from", "cached")
    old = cached_solution(None, task.scenario, ocp.options, solutions, f"continued-{task.name}")
    if old is not None:  # an earlier build's continuation of the free problem
        return old, (before or {}).get("continued_from", "cached")
    warm = kept_solution(solutions, task.parent, task.parent_scenario)
    if warm is None:
        raise RuntimeError(f"{task.name}: its parent {task.parent} has no kept optimum")
    guess, start = parent_replay_guess(
        ocp, _teacher_of(task.folder, task.parent, task.parent_scenario, warm)
    )
    closed = in_mode_ocp(ocp, warm)
    return cached_solve(closed, solutions, warm=warm, guess=guess, name=name), start


def _solve_and_store(
    task: Task, store: Store, entry: str, key: str, before: dict[str, Any] | None
) -> dict[str, Any]:
    solutions = Path(task.solutions)
    t0 = time.perf_counter()
    ocp = ShiftOcp(None, task.scenario, jstar_options())
    continued, start = _continued(task, ocp, before)
    candidates = {"continued": continued}
    if task.cold:
        cold = single_path_jstar(task.scenario, None, solutions, solve=True)
        if cold is not None:
            candidates["cold"] = cold
    for kind, sol in list(candidates.items()):
        if sol.stats.success and not in_mode(sol):  # that start's optimum closes early
            name = f"{kind}-in-mode-{task.name}-{key}.npz"
            make = functools.partial(_save_in_mode, ocp, sol)
            made = Store(solutions).get(name, make, load_solution, key)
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
        summary.update(_teacher_arrays(sol, task.scenario))
        summary["kept"] = kind
        summary["objective"] = float(sol.objective)
        kept = Store(solutions)
        name = _kept_name(task.name, task.scenario)
        with kept.lock(name):
            kept.put(name, lambda p: save_solution(sol, p), key=key)
    store.put_with(entry, lambda f: _dump(f, summary), key=key)
    return {k: v for k, v in summary.items() if not isinstance(v, np.ndarray)}


def _save_in_mode(ocp: ShiftOcp, start: Solution, path: Path) -> None:
    save_solution(solve_in_mode(ocp, start), path)


def _teacher_arrays(sol: Solution, scenario: Scenario) -> dict[str, Any]:
    """The optimum's replay in its env: the nominal, the TVLQR gains and the replay's J."""
    import gymnasium as gym

    import gearshift_env  # noqa: F401  (registers the ids)
    from baselines.tvlqr import TvlqrPolicy

    env = gym.make("Gearshift-v0", scenario=dataclasses.asdict(scenario))
    policy = TvlqrPolicy(env, sol)
    nominal = policy.nominal
    return {
        "phase": nominal.phase.astype(np.int64),
        "x": nominal.x,
        "action": nominal.action,
        "gains": policy.gains.astype(np.float32),  # half the size; far below their accuracy
        "replay_J": float(nominal.J),
    }


def _teacher_of(
    folder: str | Path, name: str, scenario: Scenario, sol: Solution
) -> dict[str, np.ndarray]:
    """A solved point's nominal and gains: its entry's (the root's: computed from ``sol``)."""
    if name == ROOT:
        return _teacher_arrays(sol, scenario)
    path = Store(Path(folder)).check(_entry_name(name, scenario))
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in ("x", "action", "gains")}


def parent_replay_guess(
    ocp: ShiftOcp, teacher: dict[str, np.ndarray]
) -> tuple[np.ndarray | None, str]:
    """The continuation's start: the parent's TVLQR (its nominal and gains; where that shift
    fails, its actions open loop) driving this point's scenario in the env, as a guess of this
    point's NLP. Unlike the parent's optimum itself, it obeys this scenario's dynamics (the
    lash size, the mass and the speeds move the states of every node), so the solve starts
    nearly feasible. None where neither shift completes (then the parent's optimum is the
    start); and which start it is."""
    gains = teacher["gains"].astype(np.float64)
    for name, k in (("parent's TVLQR", gains), ("parent's actions", np.zeros_like(gains))):
        t, phase, z, u, done = _drive(ocp.scenario, teacher["x"], teacher["action"], k)
        if done:
            return ocp.guess_from_trajectory(t, z, u, phase), name
    return None, "parent's optimum"


def _drive(
    scenario: Scenario, x: np.ndarray, action: np.ndarray, gains: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
    """TVLQR around (x, action) in the scenario's env: the samples (t, phase, z, u) of the
    shift and whether it completed."""
    import gymnasium as gym

    import gearshift_env  # noqa: F401  (registers the ids)
    from baselines.tvlqr import state_of
    from gearshift_env.model import state as S
    from gearshift_env.model.phases import phase_of_label

    env = gym.make("Gearshift-v0", scenario=dataclasses.asdict(scenario))
    _, info = env.reset(seed=0)
    t, phase, z, u, fuel, k, ended = [], [], [], [], 0.0, 0, False
    while True:
        t.append(info["time"])
        phase.append(phase_of_label(info["phase"]))
        z.append([info["state"][n] for n in S.STATE_NAMES] + [fuel])
        u.append([info["controls"][n] for n in S.CONTROL_NAMES])
        if ended:
            break
        j = min(k, len(action) - 1)
        a = np.clip(action[j] - gains[j] @ (state_of(info) - x[j]), -1.0, 1.0)
        _, _, terminated, truncated, info = env.step(a.astype(np.float32))
        fuel += info["fuel"]
        k += 1
        ended = terminated or truncated
    arrays = (np.array(t), np.array(phase), np.array(z), np.array(u))
    return (*arrays, bool(info["shift"]["success"]))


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
    address: str | None = None,
    cpus: int | None = None,
    progress: Callable[[str], None] = print,
) -> list[dict[str, Any]]:
    """Solve every point of ``points`` (default ``pool_points()``) on Ray (what is stored is
    reused): the continuation layer by layer, then (``cold``) every point's cold start at once,
    each point's entry made again with the better of the two; every point's summary, in tree
    order. A point whose parent kept no optimum is continued from its nearest ancestor that
    did."""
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

    def task(name: str, with_cold: bool) -> Task:
        up = source(name)
        return Task(name, named[name], up, named[up], str(folder), cache, with_cold)

    # the continuation layer by layer, then the cold starts, which depend on nothing, at once
    stages = [(f"layer {d}", names, False) for d, names in enumerate(layers(parent), start=1)]
    if cold:
        stages.append(("cold starts", [n for layer in layers(parent) for n in layer], True))
    for stage, names, with_cold in stages:
        done = 0
        for out in _run([task(n, with_cold) for n in names], address, cpus):
            name = out.item.name
            if out.error is not None:
                rows[name] = {
                    "name": name,
                    "parent": out.item.parent,
                    "kept": None,
                    "error": str(out.error).splitlines()[0],
                }
            else:
                assert out.result is not None
                rows[name] = out.result
            row, done = rows[name], done + 1
            progress(
                f"[{time.perf_counter() - t0:.0f} s] {stage}, {done}/{len(names)}: "
                f"{name} from {out.item.parent}: "
                + (
                    f"J* {row['objective']:.4g} ({row['kept']})"
                    if row.get("kept")
                    else f"left out ({row.get('error') or 'no optimum in the mode'})"
                )
            )
    return [rows[name] for layer in layers(parent) for name in layer]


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
    "pool_points",
    "solve_point",
    "stored_rows",
]
