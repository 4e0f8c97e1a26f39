"""Time-varying LQR around an optimum: the OCP's feedforward with state feedback.

The optimum's replay in the env gives the nominal states x*_k = (z, u) before each env step k and
the actions a*_k. The env step of each phase is a CasADi function of the shared model
(``kernel.phase_function``), so its Jacobians along the nominal give the linear dynamics
x_{k+1} - x*_{k+1} = A_k (x_k - x*_k) + B_k (a_k - a*_k), across phase ends too (the state map
into the next phase is part of the step that ends a phase). A backward Riccati recursion with
a diagonal tracking cost on the scaled states and actions gives the gains K_k, and the policy
is a_k = clip(a*_k - K_k (x_k - x*_k), -1, 1): the optimum's actions where the shift runs on
the optimum, a correction where it does not. It labels any state of the shift it was built
for at a known step index, in microseconds, so it can serve as an expert that relabels the
states a learner visits.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import gymnasium as gym
import numpy as np

from gearshift_env.kernel import IN, N_IN, OUT, WEIGHT_FIELDS, phase_function
from gearshift_env.model import state as S
from gearshift_env.model.phases import PHASES, phase_of_label
from gearshift_env.model.scenario import scenario_numbers
from gearshift_env.observation import SCALE, control_box

from .expert import OcpReplayPolicy
from .ocp import Solution

N_X = S.N_X + S.N_U  # the dynamic states (not the fuel integral) and the applied controls


@dataclass(frozen=True)
class Nominal:
    """The optimum's replay: per env step the phase, the state before it and its action; the
    replayed shift's cost J."""

    phase: np.ndarray  # (K,)
    x: np.ndarray  # (K + 1, N_X)
    action: np.ndarray  # (K, 3)
    J: float


def state_of(info: dict[str, Any]) -> np.ndarray:
    """x = (the dynamic states, the applied controls) from a single env's ``info``."""
    z = [float(info["state"][name]) for name in S.STATE_NAMES]
    u = [float(info["controls"][name]) for name in S.CONTROL_NAMES]
    return np.array(z + u)


def replay(env: gym.Env, sol: Solution) -> Nominal:
    """Run the optimum's replay in ``env`` (its scenario) and record the nominal."""
    policy = OcpReplayPolicy(sol)
    _, info = env.reset(seed=0)
    phases, xs, actions = [], [state_of(info)], []
    while True:
        a = policy(info)
        phases.append(phase_of_label(info["phase"]))
        actions.append(a)
        _, _, terminated, truncated, info = env.step(a)
        xs.append(state_of(info))
        if terminated or truncated:
            break
    return Nominal(np.array(phases), np.array(xs), np.array(actions, float), info["shift"]["J"])


def _step_jacobians(inner: Any) -> list[ca.Function]:
    """Per phase: (row) -> d(x', for the phase going on and for the next one)/d(x, action)."""
    sim = inner.sim
    form = sim.scenario.form
    out = []
    for k in range(len(PHASES)):
        f = phase_function(k, sim.params, sim.dt, sim.h_max, sim.h_lash, form)
        row = ca.SX.sym("row", N_IN)
        y = f(row)
        going = ca.vertcat(y[OUT["z"]][: S.N_X], y[OUT["u"]])
        entered = ca.vertcat(y[OUT["z_next"]][: S.N_X], y[OUT["u"]])
        jac = [ca.jacobian(e, row) for e in (going, entered)]
        select = np.r_[
            np.arange(IN["z"].start, IN["z"].start + S.N_X),
            np.arange(IN["u"].start, IN["u"].stop),
            np.arange(IN["action"].start, IN["action"].stop),
        ]
        out.append(ca.Function(f"jac_{k}", [row], [j[:, list(select)] for j in jac]))
    return out


class TvlqrPolicy:
    """The optimum's actions with time-varying LQR feedback, for the env it was built in.

    ``q`` weighs the tracking of each scaled state and control, ``r`` the scaled action; the
    step index is counted from ``reset`` (call the policy once per step, from the first).
    """

    def __init__(self, env: gym.Env, sol: Solution, q: float = 1.0, r: float = 1.0) -> None:
        inner: Any = env.unwrapped
        if inner.sim.schedule.mode != "fixed":
            raise ValueError("TvlqrPolicy needs the fixed schedule (the steps' phases are known)")
        self.nominal = replay(env, sol)
        sim = inner.sim
        lo, hi = control_box(sim.params)
        scale = np.r_[SCALE, np.subtract(hi, lo)]
        scale[S.TH_BL] = sim.scenario.beta(sim.params) / 2.0
        qm = q * np.diag(1.0 / scale**2)
        rm = r * np.eye(S.N_U)
        jacs = _step_jacobians(inner)
        # the state and the controls after a step do not depend on the times in the row
        row = np.zeros(N_IN)
        row[IN["scenario"]] = scenario_numbers(sim.scenario)
        row[IN["w"]] = [getattr(sim.weights, k) for k in WEIGHT_FIELDS]
        phases = self.nominal.phase
        n = len(phases)
        a_k, b_k = [], []
        for k in range(n):
            x = self.nominal.x[k]
            row[IN["z"]] = [*x[: S.N_X], 0.0]
            row[IN["u"]] = x[S.N_X :]
            row[IN["action"]] = self.nominal.action[k]
            going, entered = (np.array(j) for j in jacs[phases[k]](row))
            ends_phase = k + 1 < n and phases[k + 1] != phases[k]  # as the replay did
            jac = entered if ends_phase else going
            a_k.append(jac[:, :N_X])
            b_k.append(jac[:, N_X:])
        p_mat: Any = qm.copy()
        gains: list[Any] = [None] * n
        for k in reversed(range(n)):
            a, b = a_k[k], b_k[k]
            gains[k] = np.linalg.solve(rm + b.T @ p_mat @ b, b.T @ p_mat @ a)
            p_mat = qm + a.T @ p_mat @ (a - b @ gains[k])
            p_mat = 0.5 * (p_mat + p_mat.T)
        self.gains = np.array(gains)
        self.k = 0

    def reset(self) -> None:
        """Start again at the first step (after the env's reset)."""
        self.k = 0

    def label(self, k: int, x: np.ndarray) -> np.ndarray:
        """The action at step ``k`` for state ``x`` (``state_of``)."""
        k = min(k, len(self.gains) - 1)
        dx = x - self.nominal.x[k]
        a = self.nominal.action[k] - self.gains[k] @ dx
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    def __call__(self, info: dict[str, Any]) -> np.ndarray:
        """The action for the env's ``info`` of the previous step (step count since reset)."""
        a = self.label(self.k, state_of(info))
        self.k += 1
        return a
