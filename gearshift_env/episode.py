"""The rules of a shift's bookkeeping, once for the single env and the batched one.

What a phase end costs and when it fails the shift, which reasons end a shift, and how a
completed shift is described: written over NumPy arrays of n envs, so that ``Simulator`` (one
env, n = 1) and ``GearshiftVectorEnv`` (n envs) apply the same rules. The costs themselves are
``model.cost``'s (the boundary penalty of eq. 30's soft constraints, the path penalty).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .model.constraints import STATE_CHECKS
from .model.cost import Weights, boundary_cost
from .model.phases import PHASES, Condition, PhaseSpec
from .model.scenario import Form
from .ops import NUMPY

BLOW_UP = "numerical blow-up (non-finite state)"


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

    penalty: np.ndarray
    within: np.ndarray
    failure: np.ndarray


def score_phase_end(
    spec: PhaseSpec, residuals: Sequence[Any] | np.ndarray, w: Weights, form: Form
) -> PhaseEnd:
    """Score the end conditions of ``spec`` from their residuals (one array of n per
    condition): each violation over its tolerance enters the quadratic boundary penalty; a
    violation beyond the condition's ``fail`` is a gross miss, which fails the shift."""
    scaled, within = [], np.ones(np.shape(residuals[0]), bool)
    failure = np.zeros(np.shape(residuals[0]), np.int64)
    for j, (cond, value) in enumerate(zip(spec.end_conditions, residuals, strict=True)):
        v = cond.violation(np.asarray(value, float), form, NUMPY)
        scaled.append(v / cond.tol)
        within &= v <= cond.tol
        failure = np.where((failure == 0) & cond.gross(v), _GROSS0[spec.phase] + j, failure)
    return PhaseEnd(np.asarray(boundary_cost(scaled, w)), within, failure)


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
