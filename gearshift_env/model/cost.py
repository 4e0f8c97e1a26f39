"""The episode cost J, defined once for the env reward and the OCP objective ([P] eq. 30).

J = w_jerk Jerk + w_fuel m_fuel + w_time t_f + w_boundary sum (violation / tol)^2
    + w_path sum_nodes (path violation) dt + w_failure [shift failed].

Jerk is eq. (24) in (rad/s^3)^2 s, m_fuel eq. (26) in grams, t_f in s. The boundary term
penalises the boundary conditions of eq. (28) missed at a phase end (zero for an OCP solution,
which meets them as constraints); the path term the constraints of eq. (29) that no actuator
enforces. The defaults are the jerk + fuel problem; ``MIN_TIME`` is the minimum-time problem.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

MAX_WEIGHT = 1e9  # a weight's bound: J stays finite (jerk below 1e13 (rad/s^3)^2 s, ...)
MIN_WEIGHT = 1e-12  # a smaller positive weight: J / w_failure (the reward's scale) overflows


@dataclass(frozen=True, slots=True, kw_only=True)
class Weights:
    """Weights of the episode cost terms."""

    jerk: float = 1.0e-4  # 1/((rad/s^3)^2 s)
    fuel: float = 1.0  # 1/g
    time: float = 0.0  # 1/s
    boundary: float = 1.0  # per squared tolerance unit
    path: float = 10.0  # per (scaled violation x s)
    failure: float = 100.0  # once, when the shift fails

    def __post_init__(self) -> None:
        for name in ("jerk", "fuel", "time", "boundary", "path", "failure"):
            value = getattr(self, name)
            number = isinstance(value, int | float) and not isinstance(value, bool)
            if not number or not (value == 0 or MIN_WEIGHT <= value <= MAX_WEIGHT):
                raise ValueError(
                    f"invalid weight {name} = {value!r}: 0 or in [{MIN_WEIGHT:g}, "
                    f"{MAX_WEIGHT:g}] (beyond, J or the reward's scale leaves the floats)"
                )


MIN_TIME = Weights(jerk=0.0, fuel=0.0, time=10.0)
MIN_JERK = Weights(fuel=0.0)


class CostWeights(Protocol):
    """The weights ``running_cost`` reads (numbers, or the OCP's symbolic parameters)."""

    @property
    def jerk(self) -> Any: ...
    @property
    def fuel(self) -> Any: ...
    @property
    def time(self) -> Any: ...


def running_cost(jerk: Any, fuel_kg: Any, duration: Any, w: CostWeights) -> Any:
    """Cost of one stretch of the shift: its jerk, fuel [kg] and elapsed time [s]."""
    return w.jerk * jerk + w.fuel * 1e3 * fuel_kg + w.time * duration


def path_cost(violation: Any, duration: Any, w: Weights) -> Any:
    """Cost of a path-constraint violation (scaled, >= 0) held over ``duration``."""
    return w.path * violation * duration


def boundary_cost(scaled_violations: list[float], w: Weights) -> float:
    """Penalty of missed boundary conditions, each given as violation / tol."""
    return w.boundary * sum(v * v for v in scaled_violations)
