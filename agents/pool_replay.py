"""A pool point's optimum replayed in its env, and a neighbour's replay driving another
scenario.

``teacher_arrays``: the kept optimum's replay (``baselines.tvlqr.TvlqrPolicy`` with the pool's
``TEACHER`` cost), its nominal states, actions and gains, what a pool entry holds.
``parent_replay_guess``: a solved point's TVLQR (else its actions open loop) driving a nearby
point's scenario, whose samples start that point's NLP (continuation, ``agents.pool``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

import gearshift_env  # noqa: F401  (registers the ids)
from baselines.ocp import ShiftOcp, Solution
from baselines.tvlqr import TvlqrPolicy, state_of
from gearshift_env.model import state as S
from gearshift_env.model.phases import phase_of_label
from gearshift_env.model.scenario import Scenario

from .pool_data import TEACHER


def teacher_arrays(
    sol: Solution, scenario: Scenario, teacher: dict[str, Any] = TEACHER
) -> dict[str, Any]:
    """The optimum's replay in its env: the nominal, the TVLQR gains (``teacher``:
    ``TvlqrPolicy``'s options) and the replay's J."""
    import gymnasium as gym

    env = gym.make("Gearshift-v0", scenario=dataclasses.asdict(scenario))
    policy = TvlqrPolicy(env, sol, **teacher)
    nominal = policy.nominal
    return {
        "phase": nominal.phase.astype(np.int64),
        "x": nominal.x,
        "action": nominal.action,
        "gains": policy.gains.astype(np.float32),  # half the size; far below their accuracy
        "replay_J": float(nominal.J),
    }


def parent_replay_guess(
    ocp: ShiftOcp, teacher: dict[str, np.ndarray]
) -> tuple[np.ndarray | None, str]:
    """The continuation's start: the parent's TVLQR (its nominal and gains; where that shift
    fails, its actions open loop) driving this point's scenario in the env, as a guess of this
    point's NLP. Unlike the parent's optimum itself, it obeys this scenario's dynamics (the
    lash size, the mass and the speeds move the states of every node), so the solve starts
    nearly feasible. None where neither shift completes (then the parent's optimum is the
    start); and which start it is."""
    gains = teacher["gains"].astype(np.float64)
    for name, k in (("parent's TVLQR", gains), ("parent's actions", np.zeros_like(gains))):
        t, phase, z, u, done = _drive(ocp.scenario, teacher["x"], teacher["action"], k)
        if done:
            return ocp.guess_from_trajectory(t, z, u, phase), name
    return None, "parent's optimum"


def _drive(
    scenario: Scenario, x: np.ndarray, action: np.ndarray, gains: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
    """TVLQR around (x, action) in the scenario's env: the samples (t, phase, z, u) of the
    shift and whether it completed."""
    import gymnasium as gym

    env = gym.make("Gearshift-v0", scenario=dataclasses.asdict(scenario))
    _, info = env.reset(seed=0)
    t, phase, z, u, fuel, k, ended = [], [], [], [], 0.0, 0, False
    while True:
        t.append(info["time"])
        phase.append(phase_of_label(info["phase"]))
        z.append([info["state"][n] for n in S.STATE_NAMES] + [fuel])
        u.append([info["controls"][n] for n in S.CONTROL_NAMES])
        if ended:
            break
        j = min(k, len(action) - 1)
        a = np.clip(action[j] - gains[j] @ (state_of(info) - x[j]), -1.0, 1.0)
        _, _, terminated, truncated, info = env.step(a.astype(np.float32))
        fuel += info["fuel"]
        k += 1
        ended = terminated or truncated
    arrays = (np.array(t), np.array(phase), np.array(z), np.array(u))
    return (*arrays, bool(info["shift"]["success"]))


__all__ = ["parent_replay_guess", "teacher_arrays"]
