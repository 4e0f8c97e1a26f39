"""How a problem of eq. (30) is posed and solved: the shooting grid, the options, the scales
and the NLP's parameter vector."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from gearshift_env.model import state as S
from gearshift_env.model.cost import MIN_JERK, MIN_TIME, Weights
from gearshift_env.model.integrate import H_LASH, H_MAX, substeps
from gearshift_env.model.phases import PHASES, Phase, PhaseSpec
from gearshift_env.model.scenario import (
    NUMERIC_FIELDS,
    Form,
    Scenario,
    scenario_numbers,
    scenario_of,
)
from gearshift_env.model.schedule import DT, Schedule

PROBLEMS = ("min-time", "min-jerk", "min-jerk-fuel")
SOLVERS = ("ipopt", "fatrop", "ipopt-stages")
TRANSCRIPTIONS = ("blocks", "whole")
HESSIANS = ("convex", "exact", "gauss-newton")
# The objective scale IPOPT works with, the same from every start (IPOPT's own gradient-based
# factor is one of the start, so that one tolerance would ask another precision of each start;
# docs/optimal-control.md, "One precision from every start").
OBJECTIVE_SCALE = {"min-time": 1.0, "min-jerk": 0.03, "min-jerk-fuel": 0.03}

Z_SCALE = np.array([100.0, 1e5, 1e5, 1e4, 10.0, 0.01, 0.01, 10.0, 1e4, 1e-3])
U_SCALE = np.array([100.0, 1.0, 1e5])

# the NLP parameter vector: cost weights, scenario numbers, start state and controls
WEIGHT_PARAMS = ("jerk", "fuel", "time")
SCENARIO_PARAMS = NUMERIC_FIELDS
N_PARAMS = len(WEIGHT_PARAMS) + len(SCENARIO_PARAMS) + S.N_Z + S.N_U


@dataclass(frozen=True, slots=True, kw_only=True)
class Grid:
    """The shooting grid: intervals per phase and the longest durations the phases may take.

    The longest duration fixes each phase's RK4 substeps (the env's rule applied to its longest
    interval). From ``first_phase`` on (a shrinking-horizon re-solve starts mid-shift).
    """

    # the env's step [s]: the intervals of the env's step grid (their default), the scale of
    # the rate rows, the step of the simulations the guesses come from, the replays' step: the
    # one place the OCP reads it
    dt: float = DT
    # default: the env's step grid over the schedule's fixed durations (175/75/50/100 at 4 ms)
    intervals: tuple[int, ...] = ()
    max_durations: tuple[float, ...] = Schedule().durations  # s
    first_phase: int = Phase.TORQUE
    h_max: float = H_MAX
    h_lash: float = H_LASH

    def __post_init__(self) -> None:
        if not (isinstance(self.dt, int | float) and 0 < self.dt <= 0.1):
            raise ValueError(f"invalid grid dt = {self.dt!r}: in (0, 0.1] s")
        if not self.intervals:
            steps = tuple(max(1, round(d / self.dt)) for d in self.max_durations)
            object.__setattr__(self, "intervals", steps)
        n = len(PHASES) - self.first_phase
        if not 0 <= self.first_phase < len(PHASES):
            raise ValueError(f"invalid grid first_phase = {self.first_phase!r}")
        if len(self.intervals) != n or any(not isinstance(k, int) or k < 1 for k in self.intervals):
            raise ValueError(f"invalid grid intervals = {self.intervals!r}: {n} integers >= 1")
        if len(self.max_durations) != n or not all(d > 0 for d in self.max_durations):
            raise ValueError(f"invalid grid max_durations = {self.max_durations!r}: {n} > 0")

    @property
    def specs(self) -> tuple[PhaseSpec, ...]:
        """The phases on the grid."""
        return PHASES[self.first_phase :]

    def substeps(self) -> tuple[int, ...]:
        """RK4 substeps per interval of each phase."""
        return tuple(
            substeps(s, d / n, self.h_max, self.h_lash)
            for s, d, n in zip(self.specs, self.max_durations, self.intervals, strict=True)
        )

    def refined(self, factor: int = 2) -> Grid:
        """The same grid with ``factor`` times the intervals (a mesh check)."""
        return dataclasses.replace(self, intervals=tuple(factor * k for k in self.intervals))

    def finer_substeps(self, factor: int = 2) -> Grid:
        """The same grid with the RK4 substeps ``factor`` times shorter (an integration check)."""
        return dataclasses.replace(self, h_max=self.h_max / factor, h_lash=self.h_lash / factor)


@dataclass(frozen=True, slots=True, kw_only=True)
class OcpOptions:
    """How to pose and solve one of the problems of eq. (30)."""

    problem: str = "min-jerk"
    delta: float | None = None  # fuel weight [1/g] of min-jerk-fuel (default: Weights().fuel)
    durations: tuple[float, ...] | None = None  # s, fixed durations (default: the schedule's)
    grid: Grid = field(default_factory=Grid)
    # IPOPT's tolerance on the scaled optimality error (the objective scaled by ``scale``)
    tol: float = 1e-5
    # What IPOPT's objective is multiplied by, whatever the start (default: OBJECTIVE_SCALE of
    # the problem); ``tol`` on the scaled dual infeasibility is tol / objective_scale in units
    # of the cost per unit of a scaled variable.
    objective_scale: float | None = None
    max_iter: int = 400
    compiled: bool = True  # evaluate the NLP as compiled C (else CasADi's virtual machine)
    # "blocks": derivatives assembled from per-interval blocks (the default); "whole": CasADi's
    # derivatives of the whole NLP (the previous path, a reference)
    transcription: str = "blocks"
    # the Hessian of the descent, before the exact-Hessian polish: "convex" (the exact
    # Hessian's per-interval blocks with their negative eigenvalues clipped), "exact" or
    # "gauss-newton" (transcription "blocks"; docs/optimal-control.md, "The solve")
    hessian: str = "convex"
    solver: str = "ipopt"  # ipopt, or (transcription "whole") fatrop / ipopt-stages
    ipopt: tuple[tuple[str, Any], ...] = ()  # extra IPOPT options

    def __post_init__(self) -> None:
        if self.solver not in SOLVERS:
            raise ValueError(f"invalid solver = {self.solver!r}: one of {SOLVERS}")
        if self.problem not in PROBLEMS:
            raise ValueError(f"invalid problem = {self.problem!r}: one of {PROBLEMS}")
        if self.transcription not in TRANSCRIPTIONS:
            raise ValueError(f"invalid transcription = {self.transcription!r}: {TRANSCRIPTIONS}")
        if self.hessian not in HESSIANS:
            raise ValueError(f"invalid hessian = {self.hessian!r}: one of {HESSIANS}")
        if self.solver != "ipopt" and self.transcription != "whole":
            raise ValueError(f"solver {self.solver!r} needs transcription='whole'")
        if self.delta is not None and not self.delta >= 0:
            raise ValueError(f"invalid delta = {self.delta!r}: must be >= 0")
        if self.durations is not None and not all(d > 0 for d in self.durations):
            raise ValueError(f"invalid durations = {self.durations!r}: must be > 0")
        scale = self.objective_scale
        if scale is not None and not (isinstance(scale, int | float) and 0 < scale < np.inf):
            raise ValueError(f"invalid objective_scale = {scale!r}: must be finite and > 0")

    @property
    def scale(self) -> float:
        """The objective scale IPOPT works with (``objective_scale`` or the problem's)."""
        return (
            OBJECTIVE_SCALE[self.problem] if self.objective_scale is None else self.objective_scale
        )

    def weights(self) -> Weights:
        """The cost weights of the problem (the env's cost with the other terms at zero)."""
        if self.problem == "min-time":
            return MIN_TIME
        if self.problem == "min-jerk":
            return MIN_JERK
        w = Weights()
        return w if self.delta is None else dataclasses.replace(w, fuel=self.delta)

    def schedule(self, base: Schedule | None = None) -> Schedule:
        """The env's timing mode of the problem."""
        base = base or Schedule()
        mode = "event" if self.problem == "min-time" else "fixed"
        if self.durations is not None and self.grid.first_phase == 0:
            base = dataclasses.replace(base, durations=tuple(self.durations))  # type: ignore[arg-type]
        return dataclasses.replace(base, mode=mode)


class SymbolicWeights(NamedTuple):
    """The cost weights as entries of the parameter vector."""

    jerk: Any
    fuel: Any
    time: Any


def symbolic(p: Any, form: Form) -> tuple[SymbolicWeights, Scenario]:
    """Cost weights and scenario whose numbers are entries of the parameter vector."""
    nw = len(WEIGHT_PARAMS)
    return SymbolicWeights(*(p[i] for i in range(nw))), scenario_of(p[nw:], form)


def start_of(p: Any) -> tuple[Any, Any]:
    """The start state and controls in the parameter vector."""
    i0 = len(WEIGHT_PARAMS) + len(SCENARIO_PARAMS)
    return p[i0 : i0 + S.N_Z], p[i0 + S.N_Z : i0 + S.N_Z + S.N_U]


def parameter_vector(w: Weights, sc: Scenario, z0: Any, u0: Any) -> np.ndarray:
    """The NLP parameters of a problem: weights, scenario, start state and controls."""
    return np.concatenate(
        [
            [getattr(w, k) for k in WEIGHT_PARAMS],
            scenario_numbers(sc),
            np.asarray(z0, float),
            np.asarray(u0, float),
        ]
    )
