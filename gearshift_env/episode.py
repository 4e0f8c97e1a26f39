"""The rules of a shift's bookkeeping, once for the single env and the batched one.

What a phase end costs and when it fails the shift, which reasons end a shift, and how a
completed shift is described: written over NumPy arrays of n envs, so that ``Simulator`` (one
env, n = 1) and ``GearshiftVectorEnv`` (n envs) apply the same rules. The costs themselves are
``model.cost``'s (the boundary penalty of eq. 30's soft constraints, the path penalty).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .kernel import OUT
from .model.constraints import STATE_CHECKS
from .model.cost import Weights, boundary_cost, path_cost
from .model.phases import PHASES, Condition, Phase, PhaseSpec
from .model.scenario import Form
from .ops import NUMPY

BLOW_UP = "numerical blow-up (non-finite state)"


@dataclass(slots=True)
class PhaseTotals:
    """What one phase has cost so far."""

    duration: float = 0.0
    jerk: float = 0.0
    fuel: float = 0.0  # kg
    boundary: float = 0.0  # penalty of the conditions missed at its end
    path: float = 0.0  # time integral of the path violation
    cost: float = 0.0  # the phase's share of J


@dataclass(slots=True)
class SimState:
    """The complete mutable state of a simulation (picklable)."""

    z: list[float]
    u: list[float]
    phase: Phase = Phase.TORQUE
    t: float = 0.0
    t_phase: float = 0.0
    torque_sign: float = 1.0
    done: bool = False
    failure: str | None = None
    totals: list[PhaseTotals] = field(default_factory=lambda: [PhaseTotals() for _ in PHASES])
    residuals: dict[str, float] = field(default_factory=dict)
    within: bool = True  # every end condition scored so far held to its tolerance
    phase_end_states: list[list[float]] = field(default_factory=list)  # before the state map


@dataclass(slots=True)
class StepReport:
    """What one env step did."""

    u: list[float]  # applied controls at the step end
    jerk: float
    fuel: float  # kg
    path_violation: float  # scaled, at the step-end node
    cost: float  # increment of J
    finished: bool
    failure: str | None
    phases_ended: list[Phase]
    limited: dict[str, bool]  # which applied controls the limiters changed from the command
    obs: Any = None  # the env's observation (a view, copy it), when the compiled step made it


def gross_miss(spec: PhaseSpec, cond: Condition) -> str:
    """The failure reason of a gross miss of ``cond`` at the end of phase ``spec``."""
    return f"{cond.name} missed at the end of the {spec.label} phase"


# every reason a shift fails, by code (0: none): blow-up, the state checks, the gross misses
REASONS: tuple[str, ...] = (
    "",
    BLOW_UP,
    *(reason for reason, _ in STATE_CHECKS),
    *(gross_miss(spec, c) for spec in PHASES for c in spec.end_conditions),
)
BLOW_UP_CODE, CHECK0 = 1, 2
_GROSS0 = {
    spec.phase: 2 + len(STATE_CHECKS) + sum(len(s.end_conditions) for s in PHASES[: spec.phase])
    for spec in PHASES
}


@dataclass(frozen=True)
class PhaseEnd:
    """The scoring of a phase end for n envs: the boundary penalty, whether every condition
    held to its tolerance, and the failure code of the first gross miss (0 if none)."""

    penalty: Any  # arrays of n (floats where one env's step made them)
    within: Any
    failure: Any


def score_phase_end(
    spec: PhaseSpec, residuals: Sequence[Any] | np.ndarray, w: Weights, form: Form, a: Any = None
) -> PhaseEnd:
    """Score the end conditions of ``spec`` from their residuals (one array of n per
    condition): each violation over its tolerance enters the quadratic boundary penalty; a
    violation beyond the condition's ``fail`` is a gross miss, which fails the shift. Over the
    arrays of ``a`` (an ``Arith``; default NumPy's)."""
    xp, ops = (a or ARRAYS).xp, (a or ARRAYS).ops
    scaled, within = [], xp.ones(xp.shape(residuals[0]), bool)
    failure = xp.zeros(xp.shape(residuals[0]), xp.int64)
    for j, (cond, value) in enumerate(zip(spec.end_conditions, residuals, strict=True)):
        v = cond.violation(xp.asarray(value, float), form, ops)
        scaled.append(v / cond.tol)
        within &= v <= cond.tol
        failure = xp.where((failure == 0) & cond.gross(v), _GROSS0[spec.phase] + j, failure)
    return PhaseEnd(xp.asarray(boundary_cost(scaled, w)), within, failure)


def pending_penalty(
    residuals: np.ndarray, phase: np.ndarray, w: Weights, form: Form, a: Any = None
) -> Any:
    """The boundary penalty each env's current phase would cost if it ended now
    (``score_phase_end``): ``residuals`` (MAX_CONDITIONS, n), padded as ``kernel.OUT``'s, of
    the phase ``phase`` (n,) each env is in."""
    a = a or ARRAYS
    penalty = a.xp.zeros(a.xp.shape(phase))
    for k, spec in enumerate(PHASES):
        at = phase == k
        if a.any(at):
            end = score_phase_end(spec, residuals[: len(spec.end_conditions)], w, form, a)
            penalty = a.where(at, end.penalty, penalty)
    return penalty


def state_check_failure(margins: np.ndarray) -> np.ndarray:
    """Failure codes of the state checks (margins of shape (checks, n), > 0: failed; the first
    failed check names the reason), 0 where every check holds."""
    broken = (margins > 0).any(axis=0)
    return np.where(broken, CHECK0 + np.argmax(margins > 0, axis=0), 0)


def completion(success: bool, within: bool) -> str:
    """How a shift that ended without a failure is described."""
    if not success:
        return "not finished"
    return "completed" if within else "completed, boundary conditions missed"


# -- the rules of a compiled step, once for one env (floats) and for n envs (arrays) --------
@dataclass(frozen=True)
class Arith:
    """The few operations the step's rules need, on floats (one env), NumPy arrays (n envs) or
    JAX arrays (the twin, ``gearshift_env.twin.ops``): ``xp`` the array module, ``ops`` the
    model's backend of the same arrays."""

    where: Any  # where(cond, a, b)
    isfinite: Any
    not_: Any
    any: Any  # whether any entry is (or, traced, may be) true: skips work nobody needs
    first_check: Any  # the failure code of the first failed state check (0: none)
    xp: Any = np
    ops: Any = NUMPY


def _first_check(margins: Sequence[float]) -> int:
    if max(margins) <= 0:  # the common case, every check passed
        return 0
    return next((CHECK0 + i for i, m in enumerate(margins) if m > 0), 0)


FLOATS = Arith(
    where=lambda c, a, b: a if c else b,
    isfinite=math.isfinite,
    not_=lambda c: not c,
    any=bool,
    first_check=_first_check,
)
ARRAYS = Arith(
    where=np.where,
    isfinite=np.isfinite,
    not_=np.logical_not,
    any=lambda c: bool(np.any(c)),
    first_check=state_check_failure,
)


@dataclass(slots=True)
class StepOutcome:
    """What a compiled step did to an env (floats) or to each of n envs (arrays).

    Costs: ``running`` (the step's share of eq. 30's terms), ``penalty`` (the boundary penalty
    of a phase that ended), ``path`` (the path violation held over the step) and
    ``failure_cost`` (the failure weight, once, where the shift failed); ``cost`` is their sum.
    ``reason``: the failure code (``REASONS``, 0 none); ``broken``: it is a state check's, met
    after the phase end. ``z``, ``t``, ``t_phase``, ``phase``: where the env is after the step
    (the next phase's start where a phase ended and the shift goes on); ``z`` where ``finite``.
    """

    finite: Any
    ended: Any  # a phase ended at the step's end
    advance: Any  # ... and the next one starts
    success: Any  # ... and it was the last: the shift is complete
    failed: Any
    broken: Any
    reason: Any
    within: Any  # the ended phase's conditions held to their tolerances (True elsewhere)
    running: Any
    penalty: Any
    path: Any
    failure_cost: Any
    cost: Any
    jerk: Any
    fuel: Any
    violation: Any
    z: Any
    t: Any
    t_phase: Any
    phase: Any


_LAST = len(PHASES) - 1


@functools.cache
def _out_layout() -> Any:
    """Where the kernel's outputs sit (``kernel.OUT``), looked up once."""
    from types import SimpleNamespace

    starts = {k: OUT[k].start for k in ("finite", "cost", "residuals", "violation", "jerk", "fuel")}
    return SimpleNamespace(**starts, margins=OUT["margins"], z=OUT["z"], z_next=OUT["z_next"])


def compiled_step(
    out: Any,
    t: Any,
    t_phase: Any,
    phase: Any,
    phase_end: Any,
    w: Weights,
    form: Form,
    dt: float,
    a: Arith,
    active: Any = True,
) -> StepOutcome:
    """The rules of a step of the compiled kernel (``kernel.OUT`` layout: a list for one env,
    the columns of an (N_OUT, n) array for n): a non-finite step fails the shift (a blow-up);
    a phase ends where its time reaches ``phase_end[phase]`` and its conditions are scored
    (``score_phase_end``: the penalty; a gross miss fails); the path violation at the step's
    end costs its time integral; a state check fails a shift that goes on; a failure costs
    ``w.failure`` once."""
    at_ = _out_layout()
    finite = active & a.isfinite(out[at_.finite])
    running = a.where(finite, out[at_.cost], 0.0)
    t_next = t_phase + dt
    ended = finite & (t_next >= phase_end[phase])
    check = a.first_check(out[at_.margins])
    if a is FLOATS and finite and not ended and not check:  # the common step of one env
        violation = out[at_.violation]
        path = path_cost(violation, dt, w)
        return StepOutcome(
            True, False, False, False, False, False, 0, True, running, 0.0, path, 0.0,
            running + path, out[at_.jerk], out[at_.fuel], violation, out[at_.z], t + dt,
            t_next, phase,
        )  # fmt: skip
    penalty, within, gross = 0.0 * running, a.where(ended, True, True), 0 * (0.0 * running > 1)
    first = at_.residuals
    for k, spec in enumerate(PHASES if a.any(ended) else ()):
        at = ended & (phase == k)
        if not a.any(at):
            continue
        end = score_phase_end(spec, out[first : first + len(spec.end_conditions)], w, form, a)
        penalty = a.where(at, end.penalty, penalty)
        within = a.where(at, end.within, within)
        gross = a.where(at, end.failure, gross)
    blown = active & a.not_(finite)
    failed = blown | (gross > 0)
    reason = a.where(gross > 0, gross, a.where(blown, BLOW_UP_CODE, 0))
    last = phase == _LAST
    going = ended & a.not_(failed)
    advance, success = going & a.not_(last), going & last
    violation = a.where(finite, out[at_.violation], 0.0)
    path = path_cost(violation, dt, w)
    broken = finite & a.not_(failed) & a.not_(success) & (check > 0)
    reason = a.where(broken, check, reason)
    failed = failed | broken
    failure_cost = a.where(failed, w.failure, 0.0)
    return StepOutcome(
        finite=finite,
        ended=ended,
        advance=advance,
        success=success,
        failed=failed,
        broken=broken,
        reason=reason,
        within=within,
        running=running,
        penalty=penalty,
        path=path,
        failure_cost=failure_cost,
        cost=running + penalty + path + failure_cost,
        jerk=a.where(finite, out[at_.jerk], 0.0),
        fuel=a.where(finite, out[at_.fuel], 0.0),
        violation=violation,
        z=a.where(advance, out[at_.z_next], out[at_.z]),
        t=t + a.where(finite, dt, 0.0),
        t_phase=a.where(advance, 0.0, a.where(finite, t_next, t_phase)),
        phase=phase + a.where(advance, 1, 0),
    )
