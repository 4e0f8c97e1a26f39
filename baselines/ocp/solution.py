"""An OCP solution as data (arrays per phase, the objective split, the solver's statistics) and
as a file (``.npz`` with a JSON ``meta`` entry, written atomically)."""

from __future__ import annotations

import dataclasses
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

import gearshift_env
from gearshift_env.analysis import series
from gearshift_env.infra.files import write_with
from gearshift_env.infra.manifest import check
from gearshift_env.model import params as P
from gearshift_env.model.params import Params, validate
from gearshift_env.model.phases import PHASES, Phase
from gearshift_env.model.scenario import Scenario

from .config import Grid, OcpOptions

FORMAT_VERSION = 3  # 3: the verification of the optimum (``SolverStats.verified``)


@dataclass(slots=True)
class SolverStats:
    """What the solver reported, and what was recomputed from the returned point."""

    status: str
    success: bool  # Solve_Succeeded and violation <= 1e-6
    iterations: int
    solve_time: float  # s, wall time of the solve
    build_time: float  # s, construction (and compilation, if not cached) of the NLP
    objective: float
    max_violation: float  # max over constraint rows (scaled) and bounds, recomputed
    stationarity: float = float("nan")  # unscaled dual infeasibility, recomputed (cost units)
    # a local minimum: the exact-Hessian iterations that ended the solve needed no
    # regularisation of the Hessian (IPOPT's inertia test passed unaided)
    verified: bool = False

    def as_dict(self) -> dict[str, Any]:
        """Plain data."""
        return dataclasses.asdict(self)


@dataclass(slots=True)
class PhaseTrajectory:
    """One phase of a solution: node times, states and (first-order-hold) controls."""

    phase: Phase
    t: np.ndarray  # (N + 1,)
    z: np.ndarray  # (N + 1, N_Z)
    u: np.ndarray  # (N + 1, N_U)
    jerk: float
    fuel: float  # kg
    cost: float

    @property
    def duration(self) -> float:
        """Phase duration [s]."""
        return float(self.t[-1] - self.t[0])


@dataclass(slots=True)
class Solution:
    """An OCP solution as data (``raw``: the NLP point and multipliers, for warm starts)."""

    phases: list[PhaseTrajectory]
    stats: SolverStats
    params: Params
    scenario: Scenario
    options: OcpOptions
    objective: float
    meta: dict[str, Any] = field(default_factory=dict)
    raw: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def durations(self) -> list[float]:
        """Phase durations [s]."""
        return [p.duration for p in self.phases]

    @property
    def jerk(self) -> float:
        """Total jerk, eq. (24)."""
        return float(sum(p.jerk for p in self.phases))

    @property
    def fuel(self) -> float:
        """Total fuel mass [kg], eq. (26)."""
        return float(sum(p.fuel for p in self.phases))

    def controls(self) -> np.ndarray:
        """The applied controls at the end of every interval, in time order (for a replay)."""
        return np.concatenate([p.u[1:] for p in self.phases])


def solution_series(sol: Solution) -> dict[str, np.ndarray]:
    """Node-wise trajectories of a solution with derived torques (physical units)."""

    t = np.concatenate([ph.t for ph in sol.phases])
    phase = np.concatenate([np.full(len(ph.t), int(ph.phase)) for ph in sol.phases])
    z = np.vstack([ph.z for ph in sol.phases])
    u = np.vstack([ph.u for ph in sol.phases])
    return series(t, phase, z, u, sol.params, sol.scenario)


def objective_split(sol: Solution) -> dict[str, dict[str, float]]:
    """The objective by phase and term (jerk, fuel, time), under the solution's weights."""
    w = sol.options.weights()
    out = {}
    for ph in sol.phases:
        out[PHASES[ph.phase].label] = {
            "jerk": w.jerk * ph.jerk,
            "fuel": w.fuel * 1e3 * ph.fuel,
            "time": w.time * ph.duration,
            "total": ph.cost,
        }
    return out


def save_solution(sol: Solution, path: str | Path) -> None:
    """Write a solution as ``.npz``: arrays ``t{k}``, ``z{k}``, ``u{k}`` per phase k, and
    ``meta`` (JSON: format and package version, params, scenario, options, solver statistics,
    per-phase jerk/fuel/cost and the objective split). Written atomically."""

    meta = {
        "format": FORMAT_VERSION,
        "gearshift_version": gearshift_env.__version__,
        "casadi_version": getattr(ca, "__version__", "unknown"),
        "params": dataclasses.asdict(sol.params),
        "scenario": dataclasses.asdict(sol.scenario),
        "options": dataclasses.asdict(sol.options),
        "stats": sol.stats.as_dict(),
        "objective": sol.objective,
        "phases": [
            {"phase": int(p.phase), "jerk": p.jerk, "fuel": p.fuel, "cost": p.cost}
            for p in sol.phases
        ],
        "objective_split": objective_split(sol),
        **sol.meta,
    }
    arrays: dict[str, Any] = {"meta": np.array(json.dumps(meta))}
    for k, p in enumerate(sol.phases):
        arrays[f"t{k}"], arrays[f"z{k}"], arrays[f"u{k}"] = p.t, p.z, p.u
    for key, value in sol.raw.items():
        arrays[f"raw_{key}"] = value
    write_with(path, lambda f: np.savez_compressed(f, **arrays))  # any suffix, or none


# the entries of ``meta`` that a solution keeps beside its statistics
_META = (
    "attempts",
    "total_iterations",
    "total_solve_time",
    "refreshed_from",
    "rekeyed_from",
    "certificate",
    "closure",
    "found_by",  # an optimum offered to the J* store: what found it (baselines.jstar)
    "provenance",  # how it was found (baselines.solves.provenance)
)


def load_solution(path: str | Path) -> Solution:
    """Read a file written by ``save_solution``; ``ValueError`` naming the file if it is not
    a readable solution file; ``AlteredShippedFile`` if it is a shipped file that is not the
    one the repository ships (``gearshift_env.infra.manifest``)."""
    check(path)
    try:
        return _load_solution(path)
    except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{path}: not a readable solution file ({exc})") from exc


def _tuples(d: dict[str, Any]) -> dict[str, Any]:
    return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}


def _params_from_dict(d: dict[str, Any]) -> Params:
    classes = {
        "engine": P.Engine,
        "generator": P.Generator,
        "driveline": P.Driveline,
        "vehicle": P.Vehicle,
        "backlash": P.Backlash,
        "limits": P.Limits,
    }
    return validate(Params(**{name: cls(**_tuples(d[name])) for name, cls in classes.items()}))


def _load_solution(path: str | Path) -> Solution:
    with np.load(path, allow_pickle=False) as data:
        meta = json.loads(str(data["meta"]))
        if meta.get("format") not in (2, FORMAT_VERSION):  # 2: before the verification
            raise ValueError(f"{path}: unsupported solution format {meta.get('format')!r}")
        phases = [
            PhaseTrajectory(
                Phase(m["phase"]),
                data[f"t{k}"],
                data[f"z{k}"],
                data[f"u{k}"],
                m["jerk"],
                m["fuel"],
                m["cost"],
            )
            for k, m in enumerate(meta["phases"])
        ]
        raw = {k[4:]: data[k] for k in data.files if k.startswith("raw_")}
    opts = _tuples(meta["options"])
    opts["ipopt"] = tuple(tuple(x) for x in opts.get("ipopt", ()))
    opts["grid"] = Grid(**_tuples(opts["grid"]))
    return Solution(
        phases=phases,
        stats=SolverStats(**meta["stats"]),
        params=_params_from_dict(meta["params"]),
        scenario=Scenario(**meta["scenario"]),
        options=OcpOptions(**opts),
        objective=meta["objective"],
        meta={k: meta[k] for k in _META if k in meta},
        raw=raw,
    )
