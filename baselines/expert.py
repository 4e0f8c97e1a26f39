"""The OCP as the expert and the yardstick: cached optimal solves, J*(scenario) and policies.

* ``cached_solve``: ``solve_robust`` behind a folder of solution files named by a hash of what
  determines the answer (parameters, scenario, options, schedule, and the source of the model
  and of the transcription), so a sweep or a scoring run that is interrupted resumes without
  redoing finished solves, and a model change never serves a stale optimum.
* ``optimal_cost``: J*(scenario), the optimal episode cost under the env's default cost.
* ``OcpReplayPolicy``: replays a solution open loop in ``Gearshift-v0``.
* ``ShrinkingHorizonPolicy``: re-solves from the env's current state (closed loop).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from gearshift_env.infra.codekey import code_digest
from gearshift_env.infra.files import Store
from gearshift_env.model import state as S
from gearshift_env.model.cost import Weights
from gearshift_env.model.params import Params, validate
from gearshift_env.model.phases import PHASES, Phase, phase_of_label
from gearshift_env.model.scenario import Scenario, validate_scenario
from gearshift_env.model.schedule import DT, Schedule
from gearshift_env.observation import physical_to_action

from .codegen import cache_root
from .ocp import Grid, OcpOptions, ShiftOcp, Solution, load_solution, save_solution
from .ocp.closure import solve_searched as _solve_robust

RESCUE_MAX_ITER = 2000  # IPOPT iterations per rung of the J* rescue
# what an optimum depends on: the transcription and, through its imports, the model, the
# steady start and target, the heuristic guess (gearshift_env.infra.codekey finds the closure)
_TRANSCRIPTION = "baselines.ocp.closure"


def problem_key(
    params: Params,
    scenario: Scenario,
    options: OcpOptions,
    schedule: Schedule | None = None,
    **more: Any,
) -> str:
    """Hash of what poses a problem (the parameters, scenario, options and schedule) and the
    solver's version, with ``more`` entries: a key of anything determined by that problem."""
    spec = {
        "params": dataclasses.asdict(params),
        "scenario": dataclasses.asdict(scenario),
        "options": dataclasses.asdict(options),
        "schedule": dataclasses.asdict(schedule or Schedule()),
        "solver": solver_version(),
        **more,
    }
    return hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode()).hexdigest()[:24]


def solution_key(
    params: Params, scenario: Scenario, options: OcpOptions, schedule: Schedule | None = None
) -> str:
    """Hash of everything that determines an optimum (the solver's own options included, the
    solver's version, and the code of every module the transcription imports)."""
    return problem_key(params, scenario, options, schedule, source=code_digest(_TRANSCRIPTION))


def solver_version() -> str:
    """The solver that computes an optimum: CasADi's release, which ships IPOPT and MUMPS."""
    import casadi

    return f"casadi {casadi.__version__}"  # type: ignore[attr-defined]


def default_cache() -> Path:
    """Folder of cached solutions (under ``codegen.cache_root``)."""
    return cache_root() / "solutions"


def _entry(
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
    store, entry, _ = _entry(ocp.params, ocp.scenario, ocp.options, folder, name)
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
    store, entry, key = _entry(params, scenario, options, folder, name)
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
    store, entry, key = _entry(*args)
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
        store.put(entry, functools.partial(save_solution, sol), key=key)
    return sol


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
        _, entry, key = _entry(old.params, old.scenario, old.options, folder, name)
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


def optimal_cost(
    scenario: Scenario | None = None,
    params: Params | None = None,
    folder: str | Path | None = None,
) -> Solution:
    """J*(scenario): the jerk + fuel optimum under the env's default cost (``Weights()``), on
    the env's fixed schedule. Its ``objective`` is the best episode cost ``J`` an agent can
    reach in ``Gearshift-v0`` for the scenario; check ``stats.success`` before scoring with it.

    The procedure: ``solve_robust`` at the default iteration budget per rung; where that fails,
    the ladder once more at ``RESCUE_MAX_ITER`` per rung (near its optimum IPOPT creeps along a
    flat valley of the jerk + fuel problem, and a rung stopped at the default budget restarts
    the creep). Both solves are cached; the rescue's is returned where it ran.
    """
    sol = _jstar_stages(scenario, params, folder, solve=True)
    assert sol is not None
    return sol


def cached_optimal_cost(
    scenario: Scenario | None = None,
    params: Params | None = None,
    folder: str | Path | None = None,
) -> Solution | None:
    """``optimal_cost`` as far as it has been solved before, else None (nothing is solved)."""
    return _jstar_stages(scenario, params, folder, solve=False)


def jstar(
    scenario: Scenario | None = None,
    folder: str | Path | None = None,
    solve: bool = True,
    fallback: bool = False,
) -> Solution | None:
    """``optimal_cost``; without ``solve`` only a cached one (None if it is not cached). A
    damaged best-known J* is a ``DamagedYardstick``; with ``fallback`` the single-path J* is
    served instead, its ``meta["jstar_fallback"]`` saying why."""
    try:
        return _jstar_stages(scenario, None, folder, solve)
    except DamagedYardstick as exc:
        if not fallback:
            raise
        found = single_path_jstar(scenario, None, folder, solve)
        if found is not None:
            found.meta["jstar_fallback"] = str(exc)
        return found


BEST = "jstar-best"  # the entry of a multistart's best optimum (``baselines.multistart``)


def store_best(
    sol: Solution, params: Params | None, scenario: Scenario | None, folder: str | Path | None
) -> Solution:
    """Keep ``sol`` (a multistart's best, its certificate in ``meta``) as the scenario's J*
    unless a lower optimum is kept already: J* only moves down. Returns the one kept."""
    store, entry, key = _entry(params, scenario, jstar_options(), folder, BEST)
    with store.lock(entry):
        kept = store.load(entry, load_solution, key=key)
        if kept is not None and kept.stats.success and kept.objective < sol.objective * (1 - 1e-12):
            return kept
        store.put(entry, functools.partial(save_solution, sol), key=key)
    return sol


def _jstar_stages(
    scenario: Scenario | None, params: Params | None, folder: str | Path | None, solve: bool
) -> Solution | None:
    """J*: a multistart's best (``store_best``, its certificate describing it: the multistart
    counts the single-path optimum known before it as one of its starts) where a multistart
    ran, else the single-path optimum."""
    best = _best_entry(params, scenario, folder)
    if best is not None and best.stats.success:
        return best
    return single_path_jstar(scenario, params, folder, solve)


class DamagedYardstick(RuntimeError):
    """A multistart's best J* exists but cannot be used: scoring against another optimum
    would change every gap silently."""


def _best_entry(
    params: Params | None, scenario: Scenario | None, folder: str | Path | None
) -> Solution | None:
    """The multistart's best entry, checked; None where there is none. A damaged one is an
    error naming the file and its repair, and is left where it is (a read moves nothing)."""
    store, entry, key = _entry(params, scenario, jstar_options(), folder, BEST)
    path = store.path(entry)
    if not path.exists():
        return None
    try:
        return _read_checked(store, entry, key)
    except Exception:
        try:  # a read racing with the writer: checked again under the entry's lock
            with store.lock(entry):
                return _read_checked(store, entry, key)
        except Exception as exc:
            raise DamagedYardstick(
                f"the J* {path} is damaged ({_first_line(exc)}): restore it "
                f"(`git checkout -- {path}` for a shipped one) or solve it again "
                f"(`gearshift jstar --jstar-cache {path.parent}`)"
            ) from exc


def _read_checked(store: Store, entry: str, key: str) -> Solution:
    sol = load_solution(store.check(entry, key))
    sol.meta["cached"] = str(store.path(entry))
    return sol


def _first_line(exc: BaseException) -> str:
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0]


def single_path_jstar(
    scenario: Scenario | None, params: Params | None, folder: str | Path | None, solve: bool
) -> Solution | None:
    """The J* procedure from the heuristic guess alone (no multistart): the ladder at the
    default budget, then at ``RESCUE_MAX_ITER``; the first success, else the last stage
    reached (without ``solve``: the last one cached, nothing built or compiled)."""
    found = None
    for max_iter in (None, RESCUE_MAX_ITER):
        options = jstar_options(max_iter)
        cached = cached_solution(params, scenario, options, folder, "jstar")
        if cached is None and not solve:
            break
        found = cached or cached_solve(ShiftOcp(params, scenario, options), folder, name="jstar")
        if found.stats.success:
            break
    return found


def jstar_options(max_iter: int | None = None) -> OcpOptions:
    """The options of the J* problem: jerk + fuel at the env's fuel weight."""
    options = OcpOptions(problem="min-jerk-fuel", delta=Weights().fuel)
    return options if max_iter is None else dataclasses.replace(options, max_iter=max_iter)


def _jstar_ocp(
    scenario: Scenario | None, params: Params | None, max_iter: int | None = None
) -> ShiftOcp:
    return ShiftOcp(params, scenario, jstar_options(max_iter))


class OcpReplayPolicy:
    """Open-loop replay of a solution: the action at each env step is the solution's control at
    the step's end, interpolated on the OCP grid of the current phase (on the default grid and
    durations the grid is the env's step grid and the replay reproduces the OCP exactly)."""

    def __init__(self, sol: Solution, params: Params | None = None) -> None:
        self.params = params or sol.params
        self.first_phase = int(sol.phases[0].phase)
        self.plan = {int(p.phase): (p.t - p.t[0], p.u) for p in sol.phases}

    def control(self, phase: int, time_in_phase: float, dt: float = DT) -> np.ndarray:
        """The physical control [u_mf, u_wg, P_gen] commanded for the step ending at
        ``time_in_phase + dt`` (held at the phase's last node beyond its end)."""
        t, u = self.plan[phase]
        tau = min(time_in_phase + dt, float(t[-1]))
        return np.array([np.interp(tau, t, u[:, i]) for i in range(u.shape[1])])

    def __call__(self, info: dict[str, Any]) -> np.ndarray:
        """The env action (in [-1, 1]) from the env's ``info`` of the previous step."""
        u = self.control(phase_of_label(info["phase"]), float(info["time_in_phase"]))
        return np.asarray(physical_to_action(u, self.params), dtype=np.float32)


class ShrinkingHorizonPolicy(OcpReplayPolicy):
    """Closed loop: every ``every`` env steps (and at each phase start) re-solve the remaining
    shift from the env's current state, warm-started from the current plan, and follow the new
    plan. A re-solve is adopted when it succeeds or, stopped by its iteration limit, when its
    point is feasible to ``feasible_tol`` (scaled rows: a plan that meets the constraints from
    the measured state, if not yet optimal); otherwise the current plan is kept. ``self.log``
    records each re-solve's status, violation and whether it was adopted. Fixed durations only.
    """

    def __init__(
        self,
        sol: Solution,
        every: int = 25,
        max_iter: int = 100,
        feasible_tol: float = 1e-4,
        dt: float = DT,
    ) -> None:
        if sol.options.problem == "min-time":
            raise ValueError("the shrinking horizon needs fixed phase durations")
        super().__init__(sol)
        self.sol, self.every, self.max_iter, self.dt = sol, every, max_iter, dt
        self.feasible_tol = feasible_tol
        self.durations = {int(p.phase): p.duration for p in sol.phases}
        self.h = {int(p.phase): p.duration / (len(p.t) - 1) for p in sol.phases}
        self.steps = 0
        self.log: list[dict[str, Any]] = []
        self._last_phase = -1

    def __call__(self, info: dict[str, Any]) -> np.ndarray:
        phase, tau = phase_of_label(info["phase"]), float(info["time_in_phase"])
        if phase != self._last_phase or self.steps % self.every == 0:
            # the fuel state only offsets the fuel integral: its start value does not matter
            z = np.array([*(info["state"][k] for k in S.STATE_NAMES), 0.0])
            u = np.array([info["controls"][k] for k in S.CONTROL_NAMES])
            self._resolve(phase, tau, z, u)
            self._last_phase = phase
        self.steps += 1
        return super().__call__(info)

    def _resolve(self, phase: int, tau: float, z: np.ndarray, u: np.ndarray) -> None:
        remaining = self.durations[phase] - tau
        n_first = round(remaining / self.h[phase])
        if n_first < 2:
            return
        later = [s.phase for s in PHASES[phase + 1 :]]
        intervals = (n_first, *[round(self.durations[k] / self.h[k]) for k in later])
        durations = (n_first * self.h[phase], *[self.durations[k] for k in later])
        base = self.sol.options
        grid = Grid(
            intervals=intervals,
            max_durations=durations,
            first_phase=phase,
            h_max=base.grid.h_max,
            h_lash=base.grid.h_lash,
        )
        options = dataclasses.replace(
            base, grid=grid, durations=durations, compiled=False, max_iter=self.max_iter
        )
        ocp = ShiftOcp(self.sol.params, self.sol.scenario, options, start=(z, u))
        guess = ocp.guess_from_trajectory(*self._plan_trajectory(phase, tau, z, u))
        sol = ocp.solve(guess, extra={"ipopt.mu_strategy": "adaptive"})
        adopted = sol.stats.success or sol.stats.max_violation <= self.feasible_tol
        self.log.append(
            {
                "phase": Phase(phase).name,
                "time_in_phase": tau,
                "status": sol.stats.status,
                "max_violation": sol.stats.max_violation,
                "adopted": adopted,
                "iterations": sol.stats.iterations,
                "solve_time": sol.stats.solve_time,
            }
        )
        if adopted:
            for p in sol.phases:
                t = p.t - p.t[0]
                if int(p.phase) == phase:
                    t = t + tau  # the plan of the current phase is in time since its start
                self.plan[int(p.phase)] = (t, p.u)

    def _plan_trajectory(
        self, phase: int, tau: float, z: np.ndarray, u: np.ndarray
    ) -> tuple[np.ndarray, ...]:
        """The current plan from the current state on, as (t, z, u, phase) samples."""
        ts, zs, us, ph = [], [], [], []
        t0 = 0.0
        for p in self.sol.phases:
            k = int(p.phase)
            if k < phase:
                continue
            t_plan, u_plan = self.plan[k]
            t_sol = p.t - p.t[0]
            zp = np.stack([np.interp(t_plan, t_sol, p.z[:, i]) for i in range(p.z.shape[1])], 1)
            keep = t_plan >= tau - 1e-12 if k == phase else np.ones(len(t_plan), bool)
            tk, zk, uk = t_plan[keep], zp[keep], u_plan[keep]
            if k == phase:  # start from where the env is
                tk, zk, uk = np.r_[tau, tk], np.vstack([z, zk]), np.vstack([u, uk])
                tk = tk - tau
            ts.append(t0 + tk)
            zs.append(zk)
            us.append(uk)
            ph.append(np.full(len(tk), k))
            t0 = float(ts[-1][-1])
        return np.concatenate(ts), np.vstack(zs), np.vstack(us), np.concatenate(ph)
