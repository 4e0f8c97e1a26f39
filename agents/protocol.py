"""Evaluation protocol 1: its scenarios (the paper's default shift and ``N_HELD_OUT`` held-out
draws of each family, named as the tables name them) and what counts as below J*."""

from __future__ import annotations

from typing import Any

import numpy as np

from gearshift_env.env import FAMILY_RANGES, draw_feasible
from gearshift_env.model.params import Params
from gearshift_env.model.scenario import FAMILIES, Scenario, family_default
from gearshift_env.steady import shift_boundary

PROTOCOL = "1"
N_HELD_OUT = 8
_HELD_OUT_SEED = 20_261_214
BELOW_TOL = 1e-5  # relative; the optimum's own replay lands within 3e-7 of its J*


def held_out_scenarios(
    n: int = N_HELD_OUT, params: Params | None = None, family: str = "upshift"
) -> list[Scenario]:
    """The protocol's held-out scenarios of a family (feasible draws from its
    ``FAMILY_RANGES``)."""
    p = params or Params()
    rng = np.random.default_rng(_HELD_OUT_SEED)

    def feasible(sc: Scenario) -> Scenario:
        shift_boundary(p, sc)  # raises ValueError without a steady start and target
        return sc

    ranges, base = FAMILY_RANGES[family], family_default(family)
    return [draw_feasible(rng, ranges, base, feasible) for _ in range(n)]


def name_prefix(family: str) -> str:
    """What a family's scenario names start with: none for the paper's up-shift
    (``default``, ``held-out-3``), ``downshift-`` and so on for the others."""
    return "" if family == "upshift" else f"{family}-"


def scenarios(which: str = "all") -> list[tuple[str, Scenario]]:
    """Named scenarios of the protocol: ``default``, ``held-out``, ``all`` (the up-shift's, as
    the protocol's tables) or one by name (``held-out-3``); the other families' under their
    name: ``downshift`` (its default and held-out), ``downshift-default``,
    ``downshift-held-out``, ``downshift-held-out-3``, and so for ``coasting-upshift``."""
    groups: dict[str, list[tuple[str, Scenario]]] = {}
    every: list[tuple[str, Scenario]] = []
    for family in FAMILIES:
        prefix = name_prefix(family)
        default = [(f"{prefix}default", family_default(family))]
        held = [
            (f"{prefix}held-out-{k}", sc) for k, sc in enumerate(held_out_scenarios(family=family))
        ]
        groups[f"{prefix}default"], groups[f"{prefix}held-out"] = default, held
        groups[family if prefix else "all"] = default + held
        every += default + held
    chosen = groups.get(which, [s for s in every if s[0] == which])
    if not chosen:
        names = ", ".join(n for n, _ in every)
        raise ValueError(f"unknown scenario {which!r}: {', '.join(groups)} or one of {names}")
    return chosen


def below_jstar(row: dict[str, Any]) -> bool:
    """The policy's J lies below J* by more than the replay's integration error: a lower
    optimum exists (False where J* is not solved)."""
    return bool(row["J"] < row["jstar"] * (1 - BELOW_TOL))
