"""The decision rate: one action held over several env steps, once for the single env and the
batched one (``decision_every``)."""

from __future__ import annotations

from typing import Any

import numpy as np

from .observation import action_of

__all__ = [
    "check_every",
    "decision_command",
    "decision_commands",
    "decision_target",
    "start_action",
]


def check_every(every: Any) -> int:
    """A decision interval in env steps: an int >= 1, else a ``ValueError``."""
    if isinstance(every, bool) or not isinstance(every, int | np.integer) or every < 1:
        raise ValueError(f"invalid decision_every = {every!r}: an int >= 1")
    return int(every)


def decision_target(action: Any, xp: Any = np) -> Any:
    """The command a decision ramps to: the action clipped to [-1, 1] (``xp``: the arrays')."""
    return xp.clip(xp.asarray(action, xp.float64), -1.0, 1.0)


def decision_command(previous: Any, target: Any, every: int, i: Any) -> Any:
    """The command of step i (0-based, an int or a traced loop index) of a decision of
    ``every`` steps: ramped linearly from the previous decision's to the target."""
    return previous + (target - previous) * ((i + 1) / every)


def decision_commands(previous: Any, action: Any, every: int) -> list[Any]:
    """The ``every`` per-step commands of one decision: the action clipped to [-1, 1], ramped
    linearly from the previous decision's (numbers or arrays over envs; the last is the
    action), so that with the first-order hold inside each step the applied control ramps
    over the decision's ``every`` steps."""
    target = decision_target(action)
    return [decision_command(previous, target, every, i) for i in range(every)]


def start_action(u: Any, box: tuple[tuple[float, ...], tuple[float, ...]]) -> np.ndarray:
    """The action of the applied controls ``u`` ((3,) or (n, 3)) at an episode's start: where
    its first decision ramps from (``observation.action_of``, clipped to [-1, 1])."""
    rows = np.atleast_2d(np.asarray(u, np.float64))
    actions = np.clip([action_of(row, box) for row in rows], -1.0, 1.0)
    return actions.reshape(np.shape(u))
