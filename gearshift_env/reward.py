"""What a learner is paid: the env's reward from the episode cost J, once for the single env and
the batched one.

* ``"ranked"`` (the default): every completed shift earns more than every failed one, from any
  state, whatever it costs. The reward of a step is the decrease of ``squash(J)`` over it,
  ``squash(J) = J / (J + w_failure)``, an increasing map of [0, inf) onto [0, 1): a completed
  shift returns ``-squash(J)`` (in (-1, 0], ordered as J), a failed one ``-(1 + left)``, where
  ``left`` is the share of the schedule not yet run at the start of the failing step (> 0), so
  failing later is better, and never as good as completing. The event mode's time limit
  (truncation) counts as failing. ``w_failure`` sets the scale only (where J resolves), not the
  ranking; with ``w_failure = 0`` the scale is 1.
* ``"cost"``: minus the increment of J, the paper's cost as it is (a failed shift is charged
  the cost so far and ``w_failure``: failing early can pay; kept for the recorded agents).

``info["shift"]["J"]`` is the paper's cost in either case; agents are ranked by it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["REWARDS", "check_reward", "ranked_reward", "squash"]

REWARDS = ("ranked", "cost")


def check_reward(reward: Any) -> str:
    """A known reward name, else a ``ValueError``."""
    if reward not in REWARDS:
        raise ValueError(f"invalid reward = {reward!r}: one of {REWARDS}")
    return str(reward)


def squash(cost: Any, scale: float) -> Any:
    """``J / (J + scale)``: increasing, 0 at J = 0, below 1 for every finite J."""
    return cost / (cost + scale)


def ranked_reward(
    cost_before: Any, step_cost: Any, failed: Any, left: Any, failure_weight: float
) -> Any:
    """The ``"ranked"`` reward of a step (floats, or arrays of n envs): ``cost_before`` is J
    before the step, ``step_cost`` its increment, ``failed`` whether the step fails the shift
    (or truncates it), ``left`` the share of the schedule not run at the step's start."""
    scale = failure_weight if failure_weight > 0 else 1.0
    before = squash(cost_before, scale)
    going = before - squash(cost_before + step_cost, scale)
    return np.where(failed, before - 1.0 - left, going)
