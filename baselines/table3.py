"""Table 3's optima: the best jerk-only optimum known, the fuel penalty's continuation from it,
and the delta of the paper's trade.

Table 3 compares the jerk + fuel optimum (eq. 30 with delta) with the jerk-only one (delta =
0). Both problems have many local optima whose spread is larger than the effects the table
shows, so each side is the best optimum known:

* the jerk-only side (``jerk_only_best``): the best of ``JERK_STARTS`` starts of the multistart
  plan on the jerk-only problem (``multistart.multistart``) and of warm solves from the
  shipped optimum and from the jerk + fuel J* (so a run on any machine reaches at least what
  was shipped); then ``continuation``: the fuel sweep from it, and the jerk-only problem solved
  back from any sweep point of less jerk, the lower optimum found so the new reference;
* at delta = 1/g (the env's weight): the lower of J* (its own multistart, ``baselines.jstar.jstar``)
  and the continuation's point;
* at the paper's trade (``matched``): the paper gives neither its delta nor absolute values,
  only -3.57 % fuel for +0.29 % jerk in total. The sweep brackets the delta at which the
  total jerk change crosses ``PAPER_DJERK``, and a bisection in log delta (each solve
  warm-started from the bracket's lower end, so the path stays in one basin) narrows it until
  the change is within ``MATCH_TOL``. A shipped matched optimum is solved again at its own
  delta first (``rematched``).

``phase_balance`` says where each optimum's fuel goes, phase by phase.
"""

from __future__ import annotations

import functools
import hashlib
import itertools
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from gearshift_env.infra.files import Store
from gearshift_env.infra.sweep import Tally
from gearshift_env.model.engine import engine_torque, indicated_work
from gearshift_env.model.phases import PHASES

from .certificate import Certificate, certify
from .multistart import cached_start, multistart, start_plan
from .ocp import OcpOptions, Solution, load_solution, save_solution
from .ocp.closure import closure_node
from .ocp.solution import solution_series
from .solves import solution_key

PAPER_DJERK = 0.29  # [%] [P] Table 3: the total jerk change with the fuel penalty
MATCH_TOL = 0.01  # [percentage points] of the total jerk change at the matched delta
MAX_BISECTIONS = 12
MAX_ROUNDS = 4  # jerk-only references solved back from the fuel sweep, at most
JERK_STARTS = 16  # the jerk-only multistart's starts
SHIPPED = Path(__file__).resolve().parent.parent / "results/reproduce/optima"
JERK_ONLY, MATCHED = "min-jerk-best", "fuel-matched"  # the entries in an optima folder

Solve = Callable[[str, OcpOptions, Solution | None], Solution]


def d_jerk(sol: Solution, ref: Solution) -> float:
    """The total jerk change [%] of ``sol`` against ``ref``."""
    return 100.0 * (sol.jerk / ref.jerk - 1.0)


def fuel_options(delta: float) -> OcpOptions:
    """The jerk + fuel problem (eq. 30) at the fuel weight ``delta`` [1/g]."""
    return OcpOptions(problem="min-jerk-fuel", delta=float(delta))


def key_of(sol: Solution) -> str:
    """The key of the problem ``sol`` solves under the current code (``expert.solution_key``)."""
    return solution_key(sol.params, sol.scenario, sol.options, sol.options.schedule())


def shipped(folder: Path, entry: str) -> tuple[Solution, bool] | None:
    """A Table 3 optimum kept in an optima folder, and whether it is the current code's
    (its file named by the current key; else an older code's, still a good start). Checked:
    a damaged entry is reported and not served. None if there is none."""
    store = Store(folder)
    for path in sorted(Path(folder).glob(f"{entry}-*.npz")):
        sol = store.load(path.name, load_solution)
        if sol is not None:
            return sol, path.name == f"{entry}-{key_of(sol)}.npz"
    return None


def keep(folder: Path, entry: str, sol: Solution) -> None:
    """Keep ``sol`` as the optima folder's ``entry`` (named by its key; atomically, with its
    checksum), in place of any older one."""
    store = Store(folder)
    name = f"{entry}-{key_of(sol)}.npz"
    store.put(name, functools.partial(save_solution, sol), key=key_of(sol))
    for old in Path(folder).glob(f"{entry}-*.npz"):
        if old.name != name:
            store.remove(old.name)


def jerk_only_best(
    solve: Solve,
    starts_folder: Path,
    warm: dict[str, Solution],
    k: int = JERK_STARTS,
    jobs: int | None = None,
    log: Callable[[str], None] = print,
    kept: Solution | None = None,
) -> tuple[Solution, dict[str, Solution]]:
    """The best jerk-only optimum of the default shift: the best of ``k`` starts of the
    multistart plan (each solved by the J* procedure and kept in ``starts_folder``), of a
    warm solve (with its multipliers) from each solution of ``warm`` (by label: J*, a shipped
    optimum of older code) and of ``kept`` (a shipped optimum of the current code, as it is),
    the certificate over all of them in its ``meta``; and every start's optimum, by start."""
    options = OcpOptions(problem="min-jerk")

    def progress(tally: Tally, cert: Certificate) -> None:
        log(f"  jerk-only multistart: {tally.done}/{tally.total} starts, best {cert.best:.6g}")

    cert, _ = multistart(
        k=k, jobs=jobs, starts_folder=starts_folder, options=options, progress=progress
    )
    # each start's own entry (by its key), not any file of its name
    plan = [(s.name, cached_start(s, None, None, starts_folder, options)) for s in start_plan(k)]
    found = {name: sol for name, sol in plan if sol is not None}
    outcomes = list(cert.objectives)
    for label, sol in warm.items():
        again = solve(f"min-jerk-from-{label}", options, sol)
        outcomes.append((f"warm-{label}", again.objective, again.stats.success))
        found[f"warm-{label}"] = again
    if kept is not None and kept.stats.success:
        outcomes.append(("shipped", kept.objective, True))
        found["shipped"] = kept
    total = certify(outcomes)
    if not total.best_start:
        raise RuntimeError(f"no start of the jerk-only multistart succeeded: {outcomes}")
    chosen = found[total.best_start]
    chosen.meta["certificate"] = total.as_dict()
    log(
        f"  jerk-only best {chosen.objective:.6g} ({total.best_start}; {total.within_0p1} of "
        f"{total.succeeded} starts within 0.1 %), the lash closes at node {closure_node(chosen)}"
    )
    return chosen, found


def tag(sol: Solution) -> str:
    """A short digest of a solution's trajectory: names the solves continued from it."""
    h = hashlib.sha256()
    for ph in sol.phases:
        h.update(np.ascontiguousarray(ph.z).tobytes())
        h.update(np.ascontiguousarray(ph.u).tobytes())
    return h.hexdigest()[:8]


def continuation(
    solve: Solve,
    ref: Solution,
    deltas: list[float],
    log: Callable[[str], None] = print,
    rounds: int = MAX_ROUNDS,
) -> tuple[Solution, dict[float, Solution]]:
    """The fuel sweep from the jerk-only best ``ref`` over ``deltas`` (ascending), each point
    warm-started from the one below. Where a point has less jerk than ``ref``, the jerk-only
    problem is solved back from the least-jerk one; a lower jerk-only optimum found so is the
    new reference (its certificate counting the solve) and the sweep runs again from it; at
    most ``rounds`` references are solved back. Returns the reference and the sweep from it
    (delta -> optimum)."""
    for round_ in range(rounds + 1):
        name, sweep, prev = tag(ref), {}, ref
        for d in deltas:
            sweep[d] = solve(f"fuel-{d:g}-from-{name}", fuel_options(d), prev)
            prev = sweep[d] if sweep[d].stats.success else prev
        below = [(d, s) for d, s in sweep.items() if s.stats.success and s.jerk < ref.jerk]
        if not below or round_ == rounds:
            break
        d, s = min(below, key=lambda p: p[1].jerk)
        back = solve(f"min-jerk-from-fuel-{d:g}-{name}", OcpOptions(problem="min-jerk"), s)
        if not back.stats.success or back.objective >= ref.objective:
            break
        cert = ref.meta.get("certificate", {})
        outcomes = [tuple(o) for o in cert.get("objectives", [])]
        outcomes.append((f"back-from-fuel-{d:g}", back.objective, True))
        back.meta["certificate"] = certify(outcomes).as_dict()
        log(f"  the jerk-only best is now the solve back from delta = {d:g}: {back.objective:.6g}")
        ref = back
    return ref, sweep


def matched(
    solve: Solve,
    ref: Solution,
    sweep: dict[float, Solution],
    target: float = PAPER_DJERK,
    tol: float = MATCH_TOL,
) -> tuple[float, Solution] | None:
    """The delta (and its optimum) at which the jerk + fuel optimum's total jerk change
    against ``ref`` is ``target`` [%] within ``tol``: bracketed on the continuation ``sweep``
    (delta -> optimum, each warm-started from the one below), narrowed by bisection in log
    delta, each solve warm-started from the bracket's lower end. None where the sweep does
    not bracket the target; the closest point where the bisection does not reach ``tol``
    (a jump of the path between basins), said in its ``meta``."""
    ok = sorted(((d, s) for d, s in sweep.items() if s.stats.success), key=lambda p: p[0])
    bracket = next(
        (
            (a, b)
            for a, b in itertools.pairwise(ok)
            if d_jerk(a[1], ref) < target <= d_jerk(b[1], ref)
        ),
        None,
    )
    if bracket is None:
        return None
    (lo, s_lo), (hi, _) = bracket
    best = min(bracket, key=lambda p: abs(d_jerk(p[1], ref) - target))
    name = tag(ref)
    for _ in range(MAX_BISECTIONS):
        if abs(d_jerk(best[1], ref) - target) <= tol:
            break
        mid = math.sqrt(lo * hi)
        sol = solve(f"fuel-matched-{mid:.8g}-from-{name}", fuel_options(mid), s_lo)
        if not sol.stats.success:
            break
        if d_jerk(sol, ref) < target:
            lo, s_lo = mid, sol
        else:
            hi = mid
        best = min([best, (mid, sol)], key=lambda p: abs(d_jerk(p[1], ref) - target))
    best[1].meta["matched"] = {
        "target_d_jerk_pct": target,
        "d_jerk_pct": d_jerk(best[1], ref),
        "within_tol": abs(d_jerk(best[1], ref) - target) <= tol,
        "bracket": [lo, hi],
    }
    return best


def rematched(
    solve: Solve,
    ref: Solution,
    kept: Solution,
    current: bool,
    target: float = PAPER_DJERK,
    tol: float = MATCH_TOL,
) -> tuple[float, Solution] | None:
    """The shipped matched optimum ``kept``: as it is where it is the current code's
    (``current``), else solved again at its own delta from it (one warm solve where the
    bisection would take several); if it lands within ``tol`` of ``target`` against ``ref``,
    else None."""
    if kept.options.problem != "min-jerk-fuel" or kept.options.delta is None:
        return None
    delta = float(kept.options.delta)
    sol = (
        kept
        if current
        else solve(f"fuel-matched-{delta:.8g}-from-{tag(kept)}", fuel_options(delta), kept)
    )
    if not sol.stats.success or abs(d_jerk(sol, ref) - target) > tol:
        return None
    sol.meta["matched"] = {
        "target_d_jerk_pct": target,
        "d_jerk_pct": d_jerk(sol, ref),
        "within_tol": True,
        "from": "the shipped matched optimum" + ("" if current else ", solved again"),
    }
    return delta, sol


NEAR = 0.02  # jerk-only optima within this of the best: how much the jerk leaves open


def near_optima(
    candidates: dict[str, Solution], best: Solution, within: float = NEAR
) -> dict[str, Solution]:
    """The successful ``candidates`` within ``within`` of ``best``'s objective, ``best``
    first (as "best"), by objective."""
    near = [
        (sol.objective, name, sol)
        for name, sol in candidates.items()
        if sol.stats.success and sol is not best and sol.objective <= best.objective * (1 + within)
    ]
    return {"best": best} | {name: sol for _, name, sol in sorted(near, key=lambda r: r[0])}


def phase_balance(sol: Solution) -> list[dict[str, Any]]:
    """Per phase, where the fuel goes: fuel [g], jerk, the engine's brake and indicated work
    [kJ], fuel per indicated kWh [g], the electrical energy the generator delivers [kJ]
    (negative: it motors) and the roughness of u_mf (the sum of its second differences'
    magnitudes [mg/cycle])."""

    x, e = solution_series(sol), sol.params.engine
    brake = engine_torque(x["u_mf"], x["w_e"], x["p_im"], x["p_em"], e) * x["w_e"]
    indicated = indicated_work(x["u_mf"], x["w_e"], e) * x["w_e"] / (4.0 * math.pi)
    rows = []
    for ph in sol.phases:
        at = x["phase"] == ph.phase
        t = x["t"][at]
        w_ind = float(np.trapezoid(indicated[at], t)) / 1e3
        rows.append(
            {
                "phase": PHASES[ph.phase].label,
                "fuel_g": ph.fuel * 1e3,
                "jerk": ph.jerk,
                "engine_work_kJ": float(np.trapezoid(brake[at], t)) / 1e3,
                "indicated_work_kJ": w_ind,
                "fuel_per_indicated_kWh_g": ph.fuel * 1e3 / w_ind * 3600 if w_ind > 0 else math.nan,
                "generated_kJ": float(x["E_gen"][at][-1] - x["E_gen"][at][0]) / 1e3,
                "u_mf_roughness": float(np.abs(np.diff(x["u_mf"][at], 2)).sum()),
            }
        )
    return rows


def describe(
    jerk_only: Solution, penalised: Solution, at_match: tuple[float, Solution] | None
) -> dict[str, Any]:
    """Table 3's optima as plain data: each one's objective, jerk, fuel, delta, the node at
    which the lash closes and its multistart's certificate (where it has one)."""

    def one(sol: Solution) -> dict[str, Any]:
        cert = sol.meta.get("certificate", {})
        return {
            "delta_per_g": sol.options.delta if sol.options.problem == "min-jerk-fuel" else 0.0,
            "objective": sol.objective,
            "jerk": sol.jerk,
            "fuel_g": sol.fuel * 1e3,
            "closure_node": closure_node(sol),
            "starts": cert.get("starts"),
            "succeeded": cert.get("succeeded"),
            "within_0.1%": cert.get("within_0p1"),
            "best_start": cert.get("best_start"),
        }

    named = {"jerk_only": jerk_only, "penalised": penalised}
    if at_match is not None:
        named["matched"] = at_match[1]
    out: dict[str, Any] = {name: one(sol) for name, sol in named.items()}
    out["one_closure_mode"] = len({o["closure_node"] for o in out.values()}) == 1
    if at_match is not None:
        out["matched"].update(at_match[1].meta.get("matched", {}))
    return out
