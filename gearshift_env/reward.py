"""What a learner is paid: the env's reward from the episode cost J, once for the single env and
the batched one.

* ``"ranked"`` (the default): every completed shift earns more than every failed one, from any
  state, whatever it costs. The reward of a step is the decrease of ``squash(J)`` over it, an
  increasing map of [0, inf) onto [0, 1) that resolves J on a log scale (``squash``): a
  completed shift returns ``-squash(J)`` (in (-1, 0], ordered as J), a failed one
  ``-(1 + left)``, where ``left`` is the share of the schedule not yet run at the start of the
  failing step (> 0), so failing later is better, and never as good as completing. The event
  mode's time limit (truncation) counts as failing. ``w_failure`` sets the scale only (where J
  resolves), not the ranking; with ``w_failure = 0`` the scale is 1.
* ``"shaped"``: ``"ranked"`` plus potential-based shaping (Ng, Harada and Russell 1999)
  ``F = gamma Phi(s') - Phi(s)`` with ``gamma`` the learner's discount, which leaves the optimal
  policy unchanged: the discounted return is the ranked one minus ``Phi(s_0)``, because
  ``Phi = 0`` once the shift has ended. ``Phi(s) = squash(J) - squash(J + B(s))``, where ``B(s)``
  is the boundary penalty the current phase's end conditions would cost if the phase ended at
  ``s`` (their misses over their tolerances, eq. 30): minus the reward the phase end still
  stands to take, paid step by step as the state nears the conditions.
* ``"cost"``: minus the increment of J, the paper's cost as it is (a failed shift is charged
  the cost so far and ``w_failure``: failing early can pay; kept for the recorded agents).

``info["shift"]["J"]`` is the paper's cost in every case; agents are ranked by it.
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np

__all__ = [
    "REWARDS",
    "SCALAR",
    "check_gamma",
    "check_reward",
    "potential",
    "ranked_reward",
    "shaping",
    "squash",
]

REWARDS = ("ranked", "shaped", "cost")

SCALAR = SimpleNamespace(
    log1p=math.log1p,
    asarray=lambda x, dtype=float: dtype(x),
    float64=float,
    where=lambda c, a, b: a if c else b,
)  # the few array functions the rewards use, on Python floats: the single env's ``xp``


def check_reward(reward: Any) -> str:
    """A known reward name, else a ``ValueError``."""
    if reward not in REWARDS:
        raise ValueError(f"invalid reward = {reward!r}: one of {REWARDS}")
    return str(reward)


def check_gamma(gamma: Any) -> float:
    """A discount in (0, 1], else a ``ValueError``."""
    ok = isinstance(gamma, int | float | np.floating) and not isinstance(gamma, bool)
    if not ok or not math.isfinite(gamma) or not 0.0 < gamma <= 1.0:
        raise ValueError(f"invalid gamma = {gamma!r}: a number in (0, 1]")
    return float(gamma)


def _scale(failure_weight: float) -> float:
    return failure_weight if failure_weight > 0 else 1.0


def squash(cost: Any, scale: float, xp: Any = np) -> Any:
    """``L / (1 + L)`` with ``L = ln(1 + J / scale)``: increasing, 0 at J = 0, below 1 for every
    finite J, and as sensitive to a doubling of J at J = 1e7 as a few per cent of it at the
    optimum (J / (J + scale) would flatten beyond a few times the scale). ``xp``: the array
    module (NumPy, or ``jax.numpy`` in the twin)."""
    lg = xp.log1p(xp.asarray(cost, xp.float64) / scale)
    return lg / (1.0 + lg)


def ranked_reward(
    cost_before: Any, step_cost: Any, failed: Any, left: Any, failure_weight: float, xp: Any = np
) -> Any:
    """The ``"ranked"`` reward of a step (floats, or arrays of n envs): ``cost_before`` is J
    before the step, ``step_cost`` its increment, ``failed`` whether the step fails the shift
    (or truncates it), ``left`` the share of the schedule not run at the step's start."""
    scale = _scale(failure_weight)
    before = squash(cost_before, scale, xp)
    going = before - squash(cost_before + step_cost, scale, xp)
    return xp.where(failed, before - 1.0 - left, going)


def potential(cost: Any, pending: Any, ended: Any, failure_weight: float, xp: Any = np) -> Any:
    """``Phi`` of the ``"shaped"`` reward: ``squash(J) - squash(J + pending)`` (<= 0), with
    ``pending`` the current phase's boundary penalty at the state; 0 once the shift ended."""
    scale = _scale(failure_weight)
    value = squash(cost, scale, xp) - squash(xp.asarray(cost) + pending, scale, xp)
    return xp.where(ended, 0.0, value)


def shaping(phi_before: Any, phi_after: Any, gamma: float, xp: Any = np) -> Any:
    """``F = gamma Phi(s') - Phi(s)``, added to the ranked reward of the decision s -> s'."""
    return gamma * xp.asarray(phi_after) - phi_before
