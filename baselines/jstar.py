"""J*(scenario), the yardstick: the optimal episode cost of ``Gearshift-v0``'s problem, served
through four functions (beside them only J*'s problem, ``jstar_options`` and
``is_jstar_problem``, and what they return are public; the rest is private):

* ``jstar``: the J* served (the best known, else the single path; ``solve``: solve if missing);
  a damaged best is a ``DamagedYardstick``, never a quiet fallback;
* ``single_path_jstar``: the J* procedure from the heuristic guess alone (the ladder, then its
  rescue at a larger budget);
* ``offer_jstar`` (store if lower): J* only moves down: every optimum of J*'s problem a command
  computes is offered here, and a lower one that replays in the env becomes the J* served;
* ``store_best``: a multistart's best with its certificate, unless a lower one is kept.

Its entries are ``solves``' cached solves: keyed by what the solver sees, checked before they
are read.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path
from typing import Any

from gearshift_env.infra.messages import first_line
from gearshift_env.model.cost import Weights
from gearshift_env.model.params import Params
from gearshift_env.model.scenario import Scenario

from .certificate import certify
from .expert import replay_cost
from .ocp import OcpOptions, ShiftOcp, Solution, load_solution, save_solution
from .solves import cached_solution, cached_solve, store_entry

RESCUE_MAX_ITER = 2000  # IPOPT iterations per rung of the J* rescue


def jstar(
    scenario: Scenario | None = None,
    folder: str | Path | None = None,
    solve: bool = True,
    fallback: bool = False,
    params: Params | None = None,
) -> Solution | None:
    """The J* served for a scenario: the jerk + fuel optimum under the env's default cost
    (``Weights()``) on the env's fixed schedule, the best episode cost ``J`` an agent can reach
    in ``Gearshift-v0`` (check ``stats.success`` before scoring with it). The best known (a
    multistart's or an offered optimum, ``BEST`` entries) where there is one, else the single
    path (``single_path_jstar``: solved where missing with ``solve``; without it only a cached
    one, None if there is none, nothing built). A damaged best-known J* is a
    ``DamagedYardstick``; with ``fallback`` the single-path J* is served instead, its
    ``meta["jstar_fallback"]`` saying why."""
    try:
        return _jstar_stages(scenario, params, folder, solve)
    except DamagedYardstick as exc:
        if not fallback:
            raise
        found = single_path_jstar(scenario, params, folder, solve)
        if found is not None:
            found.meta["jstar_fallback"] = str(exc)
        return found


BEST = "jstar-best"  # the entry of a multistart's best optimum (``baselines.multistart``)


def store_best(
    sol: Solution, params: Params | None, scenario: Scenario | None, folder: str | Path | None
) -> Solution:
    """Keep ``sol`` (a multistart's best, its certificate in ``meta``) as the scenario's J*
    unless a lower optimum is kept already: J* only moves down. A solve that did not succeed is
    refused (``ValueError``): it never replaces a J*, however low its objective. Returns the
    one kept."""
    if not sol.stats.success:
        raise ValueError(
            f"not a J*: the solve ended {sol.stats.status!r} (objective {sol.objective:.6g})"
        )
    store, entry, key = store_entry(params, scenario, jstar_options(), folder, BEST)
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
    store, entry, key = store_entry(params, scenario, jstar_options(), folder, BEST)
    path = store.path(entry)
    try:
        sol = store.load(entry, load_solution, key, damaged="raise")
    except Exception as exc:
        raise DamagedYardstick(
            f"the J* {path} is damaged ({first_line(exc)}): restore it "
            f"(`git checkout -- {path}` for a shipped one) or solve it again "
            f"(`gearshift jstar --jstar-cache {path.parent}`)"
        ) from exc
    if sol is not None:
        sol.meta["cached"] = str(path)
    return sol


def single_path_jstar(
    scenario: Scenario | None, params: Params | None, folder: str | Path | None, solve: bool
) -> Solution | None:
    """The J* procedure from the heuristic guess alone (no multistart): the ladder at the
    default budget, then at ``RESCUE_MAX_ITER`` (near its optimum IPOPT creeps along a flat
    valley of the jerk + fuel problem, and a rung stopped at the default budget restarts the
    creep); the first success, else the last stage reached (without ``solve``: the last one
    cached, nothing built or compiled). Both stages are cached."""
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


# -- J* only moves down ---------------------------------------------------------------------
MOVE_TOL = 1e-9  # relative: an offer this close to the served J* is the same optimum
REPLAY_TOL = 1e-6  # relative: an offered optimum's replay in Gearshift-v0 against its objective


def is_jstar_problem(options: OcpOptions) -> bool:
    """Whether ``options`` pose J*'s problem (eq. 30 with the env's weights, on the env's
    fixed schedule and grid), whatever solver settings they solve it with."""

    def posed(o: OcpOptions) -> tuple[Any, ...]:
        return (o.problem, o.weights(), o.schedule(), o.grid)

    return posed(options) == posed(jstar_options())


@dataclasses.dataclass(frozen=True)
class Offer:
    """What became of an optimum offered to the J* store (``offer_jstar``)."""

    moved: bool  # the offered optimum is now the scenario's J*
    objective: float  # the offered one's
    served: float | None  # the J* served afterwards (None: none)
    reason: str  # why it moved or not, in a few words

    def __str__(self) -> str:
        served = "none" if self.served is None else f"{self.served:.6g}"
        return f"J* {'moved to' if self.moved else 'stays at'} {served}: {self.reason}"


def offer_jstar(sol: Solution, folder: str | Path | None, found_by: str) -> Offer:
    """Offer ``sol`` to the J* store of ``folder`` (store-if-lower): where it is an optimum of
    J*'s problem (``is_jstar_problem``), succeeded, lies below the J* served for its scenario
    (by more than ``MOVE_TOL``; or none is served) and replays in ``Gearshift-v0`` to its
    objective within ``REPLAY_TOL``, it becomes the scenario's J* (``store_best``), posed under
    ``jstar_options()``. Its ``meta["found_by"]`` records what found it (``found_by``, its own
    options, the J* it replaced) and its certificate counts it beside the previous J*'s starts.
    Every command that solves J*'s problem offers its optimum here, so no optimum of J*'s
    problem the project computes stays below the served J*. A damaged J* entry is a
    ``DamagedYardstick`` (it is not written over)."""
    objective = float(sol.objective)
    served = _jstar_stages(sol.scenario, sol.params, folder, solve=False)
    ok = served is not None and served.stats.success
    best = float(served.objective) if ok and served is not None else None

    def stays(reason: str) -> Offer:
        return Offer(False, objective, best, reason)

    if not is_jstar_problem(sol.options):
        return stays("not J*'s problem")
    if not sol.stats.success:
        return stays(f"the solve ended {sol.stats.status}")
    if best is not None and not objective < best * (1 - MOVE_TOL):
        return stays(f"the offered optimum {objective:.6g} is not lower")
    replay = replay_cost(sol)
    if not (replay["success"] and abs(replay["relative"]) <= REPLAY_TOL):
        return stays(f"its replay in the env does not land on it ({replay})")
    moved = dataclasses.replace(sol, options=jstar_options(), meta=dict(sol.meta))
    moved.meta["found_by"] = {
        "by": found_by,
        "options": dataclasses.asdict(sol.options),
        "replaced": best,
        "replay": replay,
    }
    cert = (served.meta.get("certificate") if ok and served is not None else None) or {}
    outcomes = [tuple(o) for o in cert.get("objectives", [])]
    if not outcomes and best is not None:
        outcomes.append(("previous", best, True))
    outcomes.append((found_by, objective, True))
    moved.meta["certificate"] = certify(outcomes).as_dict()
    kept = store_best(moved, sol.params, sol.scenario, folder)
    return Offer(kept is moved, objective, float(kept.objective), f"found by {found_by}")


def _jstar_ocp(
    scenario: Scenario | None, params: Params | None, max_iter: int | None = None
) -> ShiftOcp:
    return ShiftOcp(params, scenario, jstar_options(max_iter))


__all__ = [
    "BEST",
    "DamagedYardstick",
    "Offer",
    "is_jstar_problem",
    "jstar",
    "jstar_options",
    "offer_jstar",
    "single_path_jstar",
    "store_best",
]
