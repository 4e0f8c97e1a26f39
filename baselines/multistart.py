"""Multistart J*: many independent starts of the J* procedure, each kept, and a certificate.

J* is the optimum of a nonconvex NLP: from trivially different starts the J* procedure (the
solve ladder, then the search of the lash's closure time, ``ocp.closure.solve_searched``) ends
``Solve_Succeeded`` at different local optima. A multistart solves it from ``K`` starts:

* ``heuristic``: the guess of the heuristic controller with its default gains;
* ``tuned``: the heuristic with the gains of ``gearshift tune`` (``TUNED_GAINS``);
* ``gains-i``: the heuristic with each tuned gain times exp(0.25 N(0, 1));
* ``noise-s-i``: the heuristic guess times (1 + s N(0, 1)), s = 1e-2 or 1e-4;
* ``policy-NAME``: any policy's rollout in the env (``trajectory_start``);
* ``single-path``: the scenario's J* solved before without a multistart, where there is one.

Every start is a cached solve of its own (``solves.cached_solve``, under the store's lock and
checks, in the solution cache's ``starts`` folder), so an interrupted multistart resumes with
every finished start kept and a rerun solves nothing twice. J* is the best ``Solve_Succeeded``
objective; the ``Certificate`` says how many starts ran and succeeded, how many reached within
0.1 % and 1 % of the best, and their spread; J* is *certified* when at least ``CERTIFY_MIN``
starts reach it within 0.1 %, else it is a best-known value. The best solution is stored as
the scenario's J* entry (``jstar.store_best``) with the certificate in its ``meta``, where
``jstar.jstar`` finds it. Starts run as Ray tasks (``gearshift_env.infra.sweep``), one thread each,
on this machine or a cluster.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gearshift_env.infra import sweep
from gearshift_env.infra.files import write_text
from gearshift_env.infra.sweep import Tally
from gearshift_env.model.params import Params, validate
from gearshift_env.model.scenario import Scenario, validate_scenario

from .certificate import CERTIFY_MIN, Certificate, certify
from .heuristic import Gains
from .jstar import jstar_options, single_path_jstar, store_best
from .ocp import OcpOptions, ShiftOcp, Solution, load_solution, simulate_heuristic
from .ocp.closure import closure_node
from .solves import cached_solution, cached_solve, default_cache
from .tune import load_gains, numeric_gains

TUNED_GAINS = Path(__file__).resolve().parent.parent / "results/heuristic/heuristic-tuned.json"
_GAIN_SPREAD = 0.25
_NOISE = (1e-2, 1e-4)
STARTS = "starts"  # sub-folder of the solution cache where every start's solve is kept


@dataclass(frozen=True)
class Start:
    """One start of a multistart: what the guess is made from (see the module docstring)."""

    name: str
    kind: str  # heuristic | tuned | gains | noise | trajectory
    seed: int = 0
    scale: float = 0.0  # the noise level of kind "noise"


def start_plan(k: int, seed: int = 0) -> list[Start]:
    """The first ``k`` starts of the plan: heuristic, tuned, then gains draws and perturbed
    guesses in turn (deterministic in ``seed``)."""
    if not isinstance(k, int) or k < 1:
        raise ValueError(f"invalid number of starts {k!r}: must be an integer >= 1")
    plan = [Start("heuristic", "heuristic"), Start("tuned", "tuned")]
    i = 0
    while len(plan) < k:
        s = seed * 1000 + i
        plan.append(Start(f"gains-{s}", "gains", s))
        scale = _NOISE[i % len(_NOISE)]
        plan.append(Start(f"noise-{scale:g}-{s}", "noise", s, scale))
        i += 1
    return plan[:k]


def tuned_gains() -> Gains:
    """The gains of ``gearshift tune`` shipped in ``results/heuristic``."""

    return load_gains(TUNED_GAINS)


def drawn_gains(base: Gains, seed: int, spread: float = _GAIN_SPREAD) -> Gains:
    """``base`` with each tuned gain times exp(spread N(0, 1))."""

    rng = np.random.default_rng(seed)
    names = numeric_gains(base)
    factors = np.exp(spread * rng.standard_normal(len(names)))
    return dataclasses.replace(
        base, **{n: getattr(base, n) * float(f) for n, f in zip(names, factors, strict=True)}
    )


def perturbed(x0: np.ndarray, scale: float, seed: int) -> np.ndarray:
    """``x0`` times (1 + scale N(0, 1)), elementwise."""
    rng = np.random.default_rng(seed)
    return np.asarray(x0, float) * (1.0 + scale * rng.standard_normal(np.shape(x0)))


def guess(ocp: ShiftOcp, start: Start) -> np.ndarray:
    """The scaled initial guess of ``start`` for ``ocp``."""
    if start.kind == "trajectory":
        raise ValueError("a trajectory start carries its own guess (trajectory_start)")
    gains = None
    if start.kind == "tuned":
        gains = tuned_gains()
    elif start.kind == "gains":
        gains = drawn_gains(tuned_gains(), start.seed)
    elif start.kind not in ("heuristic", "noise"):
        raise ValueError(f"unknown start kind {start.kind!r}")
    dt = ocp.options.grid.dt
    t, z, u, ph = simulate_heuristic(ocp.params, ocp.scenario, ocp.schedule, dt, gains=gains)
    x0 = ocp.guess_from_trajectory(t, z, u, ph)
    return perturbed(x0, start.scale, start.seed) if start.kind == "noise" else x0


GUESSES = 1  # how the starts' guesses are made: bump where a change should solve them afresh


def _start_name(start: Start) -> str:
    """The store name of a start's solve: its name and a digest of how its guess is made
    (``GUESSES``, the start's fields and the tuned gains), so that a changed generator
    re-solves (the problem itself is in the solve's key)."""
    h = hashlib.sha256(f"guesses {GUESSES}".encode())
    h.update(json.dumps(dataclasses.asdict(start), sort_keys=True).encode())
    if start.kind in ("tuned", "gains"):
        h.update(TUNED_GAINS.read_bytes())
    return f"start-{start.name}-{h.hexdigest()[:8]}"


# -- one start ------------------------------------------------------------------------------
def solve_start(
    start: Start,
    scenario: Scenario | None = None,
    params: Params | None = None,
    folder: str | Path | None = None,
    x0: np.ndarray | None = None,
    options: OcpOptions | None = None,
) -> Solution:
    """The J* procedure (of the problem ``options``, default J*'s) from one start, cached in
    ``folder`` under the start's name."""
    ocp = ShiftOcp(params, scenario, options or jstar_options())
    first = guess(ocp, start) if x0 is None else x0
    return cached_solve(ocp, folder, guess=first, name=_start_name(start))


def cached_start(
    start: Start,
    scenario: Scenario | None,
    params: Params | None,
    folder: str | Path | None,
    options: OcpOptions | None = None,
) -> Solution | None:
    """A start's solve if it is cached (nothing is built or solved)."""
    return cached_solution(params, scenario, options or jstar_options(), folder, _start_name(start))


def stored_starts(folder: str | Path) -> dict[str, Solution]:
    """The starts' solutions kept in ``folder``, by start name (the file names' generator
    digest and scenario key left off: ``start-NAME-<digest>-<key>.npz``), for a folder of one
    multistart's starts (a name kept under several digests gives the last in file order)."""
    return {
        f.name[len("start-") :].rsplit("-", 2)[0]: load_solution(f)
        for f in sorted(Path(folder).glob("start-*.npz"))
    }


def _worker(
    args: tuple[Start, Scenario, Params, str, OcpOptions | None],
) -> tuple[str, Solution]:
    start, scenario, params, folder, options = args
    return start.name, solve_start(start, scenario, params, folder, options=options)


# -- the multistart -------------------------------------------------------------------------
def multistart(
    scenario: Scenario | None = None,
    k: int = 16,
    jobs: int | None = None,
    folder: str | Path | None = None,
    params: Params | None = None,
    seed: int = 0,
    extra: Sequence[tuple[Start, np.ndarray]] = (),
    progress: Callable[[Tally, Certificate], None] | None = None,
    starts_folder: str | Path | None = None,
    address: str | None = None,
    options: OcpOptions | None = None,
) -> tuple[Certificate, Solution | None]:
    """Solve the J* procedure from ``k`` starts of ``start_plan`` (and the ``extra`` starts
    with their own guesses); keep every solve in ``starts_folder`` (default: ``STARTS`` in the
    solution cache); store the best success as the scenario's J* in ``folder`` with its
    certificate. With ``options`` (another problem than J*'s, e.g. the jerk-only one of
    Table 3) the best is returned with its certificate in ``meta`` and stored nowhere. The
    starts are Ray tasks (``gearshift_env.infra.sweep``): on an embedded Ray with ``jobs``
    CPUs (default: all), or on the cluster at ``address``; ``jobs=1`` without an address
    solves them in this process. ``progress(tally, certificate so far)`` after each
    start."""
    params, scenario = validate(params or Params()), validate_scenario(scenario or Scenario())
    starts = str(starts_folder or default_cache() / STARTS)
    is_jstar = options is None or options == jstar_options()
    plan = start_plan(k, seed)
    solved: dict[str, Solution] = {}  # by start (a worker returns its own solution)
    tally = Tally(len(plan) + len(extra))

    def done(name: str, sol: Solution) -> None:
        solved[name] = sol
        tally.done += 1

    def report() -> None:
        if progress is not None:
            progress(tally, _certificate(solved))

    todo = []
    for start in plan:  # finished starts are read, not solved again
        sol = cached_start(start, scenario, params, starts, options)
        if sol is None:
            todo.append(start)
        else:
            done(start.name, sol)
    report()
    tasks = [(s, scenario, params, starts, options) for s in todo]
    serial = address is None and (jobs == 1 or len(tasks) <= 1)
    if not serial and address is None and not sweep.available():
        warnings.warn(
            'Ray is not installed (pip install -e ".[ray]"): one start at a time', stacklevel=2
        )
        serial = True
    if serial:
        for task in tasks:
            done(*_worker(task))
            report()
    elif tasks:
        for outcome in sweep.run(_worker, tasks, address=address, cpus=jobs, tally=tally):
            if outcome.result is not None:
                solved[outcome.result[0]] = outcome.result[1]
            else:
                warnings.warn(f"start {outcome.item[0].name} failed: {outcome.error}", stacklevel=2)
            report()
    for start, x0 in extra:
        done(start.name, solve_start(start, scenario, params, starts, x0=x0, options=options))
        report()
    single = single_path_jstar(scenario, params, folder, solve=False) if is_jstar else None
    if single is not None and single.stats.success:  # the J* known before: one more start
        solved["single-path"] = single
    cert = _certificate(solved)
    best = None
    if cert.best_start:
        best = solved[cert.best_start]
        best.meta["certificate"] = cert.as_dict()
        if is_jstar:
            store_best(best, params, scenario, folder)
    return cert, best


def start_record(name: str, sol: Solution) -> dict[str, Any]:
    """One start's outcome as plain data (a row of ``Certificate.records``)."""

    return {
        "start": name,
        "objective": float(sol.objective),
        "status": sol.stats.status,
        "success": bool(sol.stats.success),
        "verified": bool(sol.stats.verified),
        "closure_node": closure_node(sol) if sol.stats.success else None,
        "iterations": int(sol.meta.get("total_iterations", sol.stats.iterations)),
        "solve_time": float(sol.meta.get("total_solve_time", sol.stats.solve_time)),
    }


def _certificate(solved: dict[str, Solution]) -> Certificate:
    cert = certify((n, s.objective, s.stats.success) for n, s in solved.items())
    records = tuple(start_record(n, s) for n, s in sorted(solved.items()))
    verified = bool(cert.best_start) and solved[cert.best_start].stats.verified
    return dataclasses.replace(cert, verified=verified, records=records)


START_TABLE = "starts.csv"  # every start's outcome, per scenario, beside the J* entries
_START_COLUMNS = (
    "scenario",
    "start",
    "objective",
    "status",
    "success",
    "verified",
    "closure_node",
    "iterations",
    "solve_time",
)


def write_start_table(
    folder: str | Path | None, tables: dict[str, Sequence[dict[str, Any]]]
) -> Path:
    """Every start's outcome (``Certificate.records``) of the scenarios in ``tables`` written
    into ``START_TABLE`` of ``folder`` (the J* folder), the rows of other scenarios kept;
    atomically. Returns its path."""
    import csv
    import io

    path = Path(folder if folder is not None else default_cache()) / START_TABLE
    rows: list[dict[str, Any]] = []
    if path.is_file():
        with path.open(newline="") as f:
            rows = [r for r in csv.DictReader(f) if r["scenario"] not in tables]
    for name, records in tables.items():
        rows += [{"scenario": name, **r} for r in records]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(_START_COLUMNS), extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text(path, buf.getvalue())
    return path


def trajectory_start(
    name: str, ocp: ShiftOcp, t: np.ndarray, z: np.ndarray, u: np.ndarray, phase: np.ndarray
) -> tuple[Start, np.ndarray]:
    """A start from any trajectory (a policy's rollout), for ``multistart(extra=...)``."""
    x0 = ocp.guess_from_trajectory(t, z, u, phase)
    digest = hashlib.sha256(np.ascontiguousarray(x0).tobytes()).hexdigest()[:8]
    return Start(f"policy-{name}-{digest}", "trajectory"), x0


def solution_start(ocp: ShiftOcp, sol: Solution) -> tuple[Start, np.ndarray]:
    """A start from a stored solution of the same scenario (an optimum of earlier code, or of
    another machine), for ``multistart(extra=...)``."""
    x0 = ocp.guess_from_solution(sol)
    digest = hashlib.sha256(np.ascontiguousarray(x0).tobytes()).hexdigest()[:8]
    return Start(f"solution-{digest}", "trajectory"), x0


__all__ = [
    "CERTIFY_MIN",
    "Certificate",
    "Start",
    "certify",
    "drawn_gains",
    "guess",
    "multistart",
    "perturbed",
    "solution_start",
    "start_plan",
    "stored_starts",
    "trajectory_start",
    "write_start_table",
]
