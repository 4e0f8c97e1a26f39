"""Optimal solves as a cache: a solution file per problem, named by what determines it.

* ``cached_solve``: ``ocp.closure.solve_searched`` behind a folder of solution files named by
  what the solver sees (``ocp.digest.problem_digest``: the NLP's functions, the problem's
  numbers, the solver and its options), so a sweep or a scoring run that is interrupted
  resumes without redoing finished solves, a model change never serves a stale optimum, and a
  change of code that leaves the NLP as it was re-keys nothing.
* ``refresh``: brings a folder's stale files onto the current code (re-keyed or re-solved).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

import gearshift_env
from gearshift_env.infra.codekey import ROOT
from gearshift_env.infra.files import Store
from gearshift_env.model.params import Params, validate
from gearshift_env.model.scenario import Scenario, validate_scenario
from gearshift_env.model.schedule import Schedule

from .codegen import cache_root
from .ocp import Grid, OcpOptions, ShiftOcp, Solution, load_solution, save_solution
from .ocp.closure import solve_searched as _solve_robust
from .ocp.digest import PROCEDURE, problem_digest, solver_version


def problem_key(
    params: Params,
    scenario: Scenario,
    options: OcpOptions,
    schedule: Schedule | None = None,
    **more: Any,
) -> str:
    """Hash of what poses a problem (the parameters, scenario, options and schedule) and the
    solver's version, with ``more`` entries: a key of anything determined by that problem.
    The grid's ``dt`` enters only off the env's default step: the keys taken before the grid
    held it (the pool's entries) were taken at that step."""
    settings = dataclasses.asdict(options)
    if settings["grid"]["dt"] == Grid().dt:
        del settings["grid"]["dt"]
    spec = {
        "params": dataclasses.asdict(params),
        "scenario": dataclasses.asdict(scenario),
        "options": settings,
        "schedule": dataclasses.asdict(schedule or Schedule()),
        "solver": solver_version(),
        **more,
    }
    return hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode()).hexdigest()[:24]


def solution_key(
    params: Params, scenario: Scenario, options: OcpOptions, schedule: Schedule | None = None
) -> str:
    """The key of an optimum: what the solver sees (``ocp.digest.problem_digest``: the NLP's
    functions, the problem's numbers and bounds, the solver and its options, the procedure's
    version), not the code that posed it."""
    return problem_digest(params, scenario, options, schedule)


def default_cache() -> Path:
    """Folder of cached solutions (under ``codegen.cache_root``)."""
    return cache_root() / "solutions"


def store_entry(
    params: Params | None,
    scenario: Scenario | None,
    options: OcpOptions,
    folder: str | Path | None,
    name: str | None,
) -> tuple[Store, str, str]:
    """(store, entry name, key) of a problem, without building its NLP."""
    params, scenario = validate(params or Params()), validate_scenario(scenario or Scenario())
    key = solution_key(params, scenario, options, options.schedule())
    store = Store(Path(folder) if folder is not None else default_cache())
    return store, f"{name + '-' if name else ''}{key}.npz", key


def solution_path(ocp: ShiftOcp, folder: str | Path | None, name: str | None) -> Path:
    """Where ``cached_solve`` keeps the solution of ``ocp``."""
    store, entry, _ = store_entry(ocp.params, ocp.scenario, ocp.options, folder, name)
    return store.path(entry)


def cached_solution(
    params: Params | None,
    scenario: Scenario | None,
    options: OcpOptions,
    folder: str | Path | None = None,
    name: str | None = None,
) -> Solution | None:
    """The cached solution of a problem if there is an intact one, else None. Builds and
    compiles nothing; a corrupt entry is reported by its path and moved aside."""
    store, entry, key = store_entry(params, scenario, options, folder, name)
    sol = store.load(entry, load_solution, key=key)
    if sol is not None:
        sol.meta["cached"] = str(store.path(entry))
    return sol


def cached_solve(
    ocp: ShiftOcp,
    folder: str | Path | None = None,
    warm: Solution | None = None,
    guess: np.ndarray | None = None,
    name: str | None = None,
    refreshed_from: str | None = None,
) -> Solution:
    """``solve_robust`` unless this exact problem was solved before (then it is loaded).

    The solution is an entry of the folder's ``Store``: checked before it is loaded (a
    corrupt one is reported and re-solved); solved under the entry's lock, so that processes
    asking for the same optimum at once solve it once. Failed solves are stored too, with
    their status, so a resumed sweep does not repeat them; delete the file to retry. ``name``
    adds a readable prefix to the file name; ``refreshed_from`` names the stale file that
    ``warm`` was loaded from (``refresh``).
    """
    args = (ocp.params, ocp.scenario, ocp.options, folder, name)
    store, entry, key = store_entry(*args)
    found = cached_solution(*args)
    if found is not None:
        return found
    with store.lock(entry):
        found = cached_solution(*args)  # solved by another process meanwhile
        if found is not None:
            return found
        sol = _solve_robust(ocp, guess=guess, warm=warm)
        if refreshed_from is not None:
            sol.meta["refreshed_from"] = refreshed_from
        sol.meta["provenance"] = provenance(name, warm is not None)
        store.put(entry, functools.partial(save_solution, sol), key=key)
    return sol


def provenance(name: str | None, warm: bool) -> dict[str, Any]:
    """How an optimum was found, for its ``meta``: the solve's name (its start, for a
    multistart's), whether it was warm-started, the procedure's version, the package's version
    and the checkout's commit (where it is a git checkout), and when."""
    import subprocess
    import time

    try:
        commit = subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "--short=12", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return {
        "name": name or "",
        "warm": warm,
        "procedure": PROCEDURE,
        "gearshift": gearshift_env.__version__,
        "commit": commit,
        "solved": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def refresh(folder: str | Path) -> list[dict[str, Any]]:
    """Bring the stale solution files of ``folder`` (solved under other code of the model or
    the transcription) onto the current code.

    Where the current NLP is unchanged at a stale file's point (``ShiftOcp.reuse``: objective,
    violation and stationarity recomputed equal the stored ones), the optimum is re-keyed as it
    is, with the statistics of its solve (``rekeyed_from``). Otherwise it is re-solved from its
    own point and multipliers (``refreshed_from``): a changed problem costs the re-convergence
    from near an optimum instead of the J* procedure afresh, and keeps each optimum's basin;
    where the problem changed much, the warm start fails over to the rest of the retry ladder.
    The current file replaces the stale one. Returns one row per stale file.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"no solution folder {folder}")
    store = Store(folder)
    rows = []
    for path in sorted(folder.glob("*.npz")):
        name = path.stem.rpartition("-")[0] or None  # the key is hex: no "-" in it
        if store.has_record(path.name):
            old = store.load(path.name, load_solution)
            if old is None:  # reported and moved aside: nothing to refresh from
                continue
        else:  # a file written without the store (by hand, or before it): read as it is
            old = load_solution(path)
        _, entry, key = store_entry(old.params, old.scenario, old.options, folder, name)
        if entry == path.name:
            continue
        if not old.raw:
            raise ValueError(f"{path}: no NLP point to re-solve from; delete it to solve afresh")
        ocp = ShiftOcp(old.params, old.scenario, old.options)
        sol = ocp.reuse(old)
        rekeyed = sol is not None
        if sol is not None:
            sol.meta["rekeyed_from"] = path.name
            with store.lock(entry):
                store.put(entry, functools.partial(save_solution, sol), key=key)
        else:
            sol = cached_solve(ocp, folder, warm=old, name=name, refreshed_from=path.name)
        store.remove(path.name)
        rows.append(
            {
                "stale": path.name,
                "current": entry,
                "status": sol.stats.status,
                "rekeyed": rekeyed,
                "iterations": 0
                if rekeyed
                else sol.meta.get("total_iterations", sol.stats.iterations),
                "objective_before": old.objective,
                "objective": sol.objective,
            }
        )
    return rows
