"""The certificate of a multistart: J* (the best success) and how far the starts agree on it.

J* is *certified* when at least ``CERTIFY_MIN`` successful starts reach it within
``CERTIFY_TOL`` (relative), else it is a best-known value (``baselines.multistart``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

CERTIFY_MIN = 3  # starts within CERTIFY_TOL of the best that make J* certified
CERTIFY_TOL = 1e-3
NEAR_TOL = 1e-2


@dataclass(frozen=True)
class Certificate:
    """What a multistart found: J* (the best success) and how far the starts agree on it."""

    best: float
    best_start: str
    starts: int
    succeeded: int
    within_0p1: int  # successes within CERTIFY_TOL of the best (the best included)
    within_1: int  # successes within NEAR_TOL of the best
    spread: float  # (worst - best) / best over the successes
    certified: bool
    objectives: tuple[tuple[str, float, bool], ...]  # (start, objective, success)
    verified: bool = False  # the best optimum passed the local-minimum test (ocp.ladder)
    # every start's outcome: name, objective, status, verified, the lash's closure node, work
    records: tuple[dict[str, Any], ...] = ()

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["objectives"] = [list(o) for o in self.objectives]
        d["records"] = [dict(r) for r in self.records]
        return d


def certify(outcomes: Iterable[tuple[str, float, bool]]) -> Certificate:
    """The certificate of a set of (start, objective, success) outcomes."""
    rows = tuple((str(n), float(j), bool(ok)) for n, j, ok in outcomes)
    good = [(j, n) for n, j, ok in rows if ok and math.isfinite(j)]
    if not good:
        return Certificate(math.nan, "", len(rows), 0, 0, 0, math.nan, False, rows)
    best, best_start = min(good)
    scale = max(abs(best), 1e-12)
    gaps = [(j - best) / scale for j, _ in good]
    within = sum(g <= CERTIFY_TOL for g in gaps)
    return Certificate(
        best=best,
        best_start=best_start,
        starts=len(rows),
        succeeded=len(good),
        within_0p1=within,
        within_1=sum(g <= NEAR_TOL for g in gaps),
        spread=max(gaps),
        certified=within >= CERTIFY_MIN,
        objectives=rows,
    )
