"""Time-varying LQR around an optimum: the OCP's feedforward with state feedback.

The optimum's replay in the env gives the nominal states x*_k = (z, u) before each env step k and
the actions a*_k. The env step of each phase is a CasADi function of the shared model
(``kernel.phase_function``), so its Jacobians along the nominal give the linear dynamics
x_{k+1} - x*_{k+1} = A_k (x_k - x*_k) + B_k (a_k - a*_k), across phase ends too (the state map
into the next phase is part of the step that ends a phase). A backward Riccati recursion with
a diagonal tracking cost on the scaled states and actions (with ``cost="shift"`` also the
shift's own cost, ``TvlqrPolicy``) gives the gains K_k, and the policy
is a_k = clip(a*_k - K_k (x_k - x*_k), -1, 1): the optimum's actions where the shift runs on
the optimum, a correction where it does not. It labels any state of the shift it was built
for at a known step index, in microseconds, so it can serve as an expert that relabels the
states a learner visits.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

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


def lqr_gains(
    inner: Any, nominal: Nominal, q: float = 1.0, r: float = 1.0, shift_cost: bool = False
) -> np.ndarray:
    """The TVLQR gains K_k (K, 3, N_X) along ``nominal`` in the env ``inner`` (unwrapped):
    the backward Riccati recursion over the linearised steps with the stage cost of
    ``TvlqrPolicy`` (a cross term between state and action where ``shift_cost``)."""
    sim = inner.sim
    lo, hi = control_box(sim.params)
    scale = np.r_[SCALE, np.subtract(hi, lo)]
    scale[S.TH_BL] = sim.scenario.beta(sim.params) / 2.0
    tracking = np.zeros((N_X + S.N_U, N_X + S.N_U))
    tracking[:N_X, :N_X] = q * np.diag(1.0 / scale**2)
    tracking[N_X:, N_X:] = r * np.eye(S.N_U)
    fns = _step_functions(inner, shift_cost)
    # the state and the controls after a step do not depend on the times in the row
    rest = np.zeros(N_IN)
    rest[IN["scenario"]] = scenario_numbers(sim.scenario)
    rest[IN["w"]] = [getattr(sim.weights, k) for k in WEIGHT_FIELDS]
    phases = nominal.phase
    n = len(phases)
    steps = []
    for k in range(n):
        x = nominal.x[k]
        v = np.r_[x[: S.N_X], x[S.N_X :], nominal.action[k]]
        parts = [np.array(m) for m in fns[phases[k]](v, rest)]
        ends_phase = k + 1 < n and phases[k + 1] != phases[k]  # as the replay did
        jac = parts[1] if ends_phase else parts[0]
        stage = tracking.copy()
        if shift_cost:
            stage += _psd(parts[2])
            if ends_phase or k + 1 == n:
                stage += 2.0 * sim.weights.boundary * parts[3].T @ parts[3]
        steps.append((jac[:, :N_X], jac[:, N_X:], stage))
    p_mat: Any = tracking[:N_X, :N_X].copy()
    gains: list[Any] = [None] * n
    for k in reversed(range(n)):
        a, b, stage = steps[k]
        qm, rm, cross = stage[:N_X, :N_X], stage[N_X:, N_X:], stage[:N_X, N_X:]
        gains[k] = np.linalg.solve(rm + b.T @ p_mat @ b, cross.T + b.T @ p_mat @ a)
        p_mat = qm + a.T @ p_mat @ a - (cross + a.T @ p_mat @ b) @ gains[k]
        p_mat = 0.5 * (p_mat + p_mat.T)
    return np.array(gains)


def _step_functions(inner: Any, shift_cost: bool) -> list[ca.Function]:
    """Per phase: (v = (x, action), the rest of the step's row) -> d(x', for the phase going
    on and for the next one)/dv; with ``shift_cost`` also the Hessian of the step's running
    cost (eq. 25) and the Jacobian of the phase's end residuals over their tolerances at the
    step's end (``kernel.OUT``)."""
    sim = inner.sim
    form = sim.scenario.form
    select = np.r_[
        np.arange(IN["z"].start, IN["z"].start + S.N_X),
        np.arange(IN["u"].start, IN["u"].stop),
        np.arange(IN["action"].start, IN["action"].stop),
    ]
    at = {int(i): j for j, i in enumerate(select)}
    v, rest = ca.SX.sym("v", len(select)), ca.SX.sym("rest", N_IN)
    row = ca.vertcat(*[v[at[i]] if i in at else rest[i] for i in range(N_IN)])
    out = []
    for k, spec in enumerate(PHASES):
        f = phase_function(k, sim.params, sim.dt, sim.h_max, sim.h_lash, form)
        y = f(row)
        going = ca.vertcat(y[OUT["z"]][: S.N_X], y[OUT["u"]])
        entered = ca.vertcat(y[OUT["z_next"]][: S.N_X], y[OUT["u"]])
        outs = [ca.jacobian(going, v), ca.jacobian(entered, v)]
        if shift_cost:
            tol = ca.DM([c.tol for c in spec.end_conditions])
            residuals = y[OUT["residuals"]][: len(spec.end_conditions)] / tol
            outs += [ca.hessian(y[OUT["cost"]], v)[0], ca.jacobian(residuals, v)]
        out.append(ca.Function(f"step_{k}", [v, rest], outs))
    return out


def _psd(h: np.ndarray) -> np.ndarray:
    """The nearest positive semidefinite matrix (negative eigenvalues set to zero)."""
    w, v = np.linalg.eigh(0.5 * (h + h.T))
    return (v * np.clip(w, 0.0, None)) @ v.T


class TvlqrPolicy:
    """The optimum's actions with time-varying LQR feedback, for the env it was built in.

    ``q`` weighs the tracking of each scaled state and control, ``r`` the scaled action. With
    ``cost="shift"`` the stage cost adds the shift's own: the Hessian of each step's running
    cost (the jerk, time and fuel of eq. 25; its negative curvature dropped) and, at each phase
    end, the Gauss-Newton term of the boundary penalty (eq. 28's residuals over their
    tolerances, by the env's boundary weight), so the feedback spends its effort where the
    jerk and the boundary are sensitive (the torque at the gear's release, the lash closing)
    rather than on every state alike. The step index is counted from ``reset`` (call the
    policy once per step, from the first).
    """

    def __init__(
        self,
        env: gym.Env,
        sol: Solution,
        q: float = 1.0,
        r: float = 1.0,
        cost: Literal["tracking", "shift"] = "tracking",
    ) -> None:
        inner: Any = env.unwrapped
        if inner.sim.schedule.mode != "fixed":
            raise ValueError("TvlqrPolicy needs the fixed schedule (the steps' phases are known)")
        if cost not in ("tracking", "shift"):
            raise ValueError(f"cost = {cost!r}: 'tracking' or 'shift'")
        self.nominal = replay(env, sol)
        self.gains = lqr_gains(inner, self.nominal, q, r, cost == "shift")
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
