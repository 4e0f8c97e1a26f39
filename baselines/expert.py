"""The OCP as the expert: a solution replayed open loop, or re-solved in closed loop.

* ``OcpReplayPolicy``: replays a solution open loop in ``Gearshift-v0``.
* ``ShrinkingHorizonPolicy``: re-solves from the env's current state (closed loop).
* ``replay_cost``: a solution's controls replayed in its env, the env's J against the OCP's.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

import gearshift_env  # noqa: F401  (registers the environments)
from gearshift_env.model import state as S
from gearshift_env.model.params import Params
from gearshift_env.model.phases import PHASES, Phase, phase_of_label
from gearshift_env.observation import physical_to_action

from .ocp import Grid, ShiftOcp, Solution


def replay_cost(sol: Solution) -> dict[str, Any]:
    """The solution's controls replayed in its family's env: the env's J against the OCP's.

    For a solution on the env's fixed schedule (the jerk problems); the minimum-time optimum's
    phases end off the env's 4 ms grid, and its bang-bang controls do not replay open loop.
    """
    import gymnasium as gym

    if sol.options.problem == "min-time":
        raise ValueError("a minimum-time optimum does not replay on the env's step grid")
    env = gym.make(
        "Gearshift-v0",
        scenario=sol.scenario,
        weights=sol.options.weights(),
        dt=sol.options.grid.dt,
    )
    policy = OcpReplayPolicy(sol)
    _, info = env.reset(seed=0)
    while True:
        _, _, terminated, truncated, info = env.step(policy(info))
        if terminated or truncated:
            break
    shift = info["shift"]
    return {
        "J_env": float(shift["J"]),
        "relative": float(shift["J"]) / sol.objective - 1.0,
        "success": bool(shift["success"]),
        "within_tolerance": bool(shift["within_tolerance"]),
    }


class OcpReplayPolicy:
    """Open-loop replay of a solution: the action at each env step is the solution's control at
    the step's end, interpolated on the OCP grid of the current phase (on the default grid and
    durations the grid is the env's step grid and the replay reproduces the OCP exactly)."""

    def __init__(self, sol: Solution, params: Params | None = None) -> None:
        self.params = params or sol.params
        self.first_phase = int(sol.phases[0].phase)
        self.plan = {int(p.phase): (p.t - p.t[0], p.u) for p in sol.phases}
        self.dt = sol.options.grid.dt  # the env's step the solution's grid was made for

    def control(self, phase: int, time_in_phase: float, dt: float | None = None) -> np.ndarray:
        """The physical control [u_mf, u_wg, P_gen] commanded for the step ending at
        ``time_in_phase + dt`` (default the grid's step; held at the phase's last node beyond
        its end)."""
        t, u = self.plan[phase]
        tau = min(time_in_phase + (self.dt if dt is None else dt), float(t[-1]))
        return np.array([np.interp(tau, t, u[:, i]) for i in range(u.shape[1])])

    def __call__(self, info: dict[str, Any]) -> np.ndarray:
        """The env action (in [-1, 1]) from the env's ``info`` of the previous step."""
        u = self.control(phase_of_label(info["phase"]), float(info["time_in_phase"]))
        return np.asarray(physical_to_action(u, self.params), dtype=np.float32)


class ShrinkingHorizonPolicy(OcpReplayPolicy):
    """Closed loop: every ``every`` env steps (and at each phase start) re-solve the remaining
    shift from the env's current state, warm-started from the current plan, and follow the new
    plan. A re-solve is adopted when it succeeds or, stopped by its iteration limit, when its
    point is feasible to ``feasible_tol`` (scaled rows: a plan that meets the constraints from
    the measured state, if not yet optimal); otherwise the current plan is kept. ``self.log``
    records each re-solve's status, violation and whether it was adopted. Fixed durations only.
    """

    def __init__(
        self,
        sol: Solution,
        every: int = 25,
        max_iter: int = 100,
        feasible_tol: float = 1e-4,
        dt: float | None = None,
    ) -> None:
        if sol.options.problem == "min-time":
            raise ValueError("the shrinking horizon needs fixed phase durations")
        super().__init__(sol)
        self.sol, self.every, self.max_iter = sol, every, max_iter
        self.dt = sol.options.grid.dt if dt is None else dt
        self.feasible_tol = feasible_tol
        self.durations = {int(p.phase): p.duration for p in sol.phases}
        self.h = {int(p.phase): p.duration / (len(p.t) - 1) for p in sol.phases}
        self.steps = 0
        self.log: list[dict[str, Any]] = []
        self._last_phase = -1

    def __call__(self, info: dict[str, Any]) -> np.ndarray:
        phase, tau = phase_of_label(info["phase"]), float(info["time_in_phase"])
        if phase != self._last_phase or self.steps % self.every == 0:
            # the fuel state only offsets the fuel integral: its start value does not matter
            z = np.array([*(info["state"][k] for k in S.STATE_NAMES), 0.0])
            u = np.array([info["controls"][k] for k in S.CONTROL_NAMES])
            self._resolve(phase, tau, z, u)
            self._last_phase = phase
        self.steps += 1
        return super().__call__(info)

    def _resolve(self, phase: int, tau: float, z: np.ndarray, u: np.ndarray) -> None:
        remaining = self.durations[phase] - tau
        n_first = round(remaining / self.h[phase])
        if n_first < 2:
            return
        later = [s.phase for s in PHASES[phase + 1 :]]
        intervals = (n_first, *[round(self.durations[k] / self.h[k]) for k in later])
        durations = (n_first * self.h[phase], *[self.durations[k] for k in later])
        base = self.sol.options
        grid = Grid(
            intervals=intervals,
            max_durations=durations,
            first_phase=phase,
            h_max=base.grid.h_max,
            h_lash=base.grid.h_lash,
        )
        options = dataclasses.replace(
            base, grid=grid, durations=durations, compiled=False, max_iter=self.max_iter
        )
        ocp = ShiftOcp(self.sol.params, self.sol.scenario, options, start=(z, u))
        guess = ocp.guess_from_trajectory(*self._plan_trajectory(phase, tau, z, u))
        sol = ocp.solve(guess, extra={"ipopt.mu_strategy": "adaptive"})
        adopted = sol.stats.success or sol.stats.max_violation <= self.feasible_tol
        self.log.append(
            {
                "phase": Phase(phase).name,
                "time_in_phase": tau,
                "status": sol.stats.status,
                "max_violation": sol.stats.max_violation,
                "adopted": adopted,
                "iterations": sol.stats.iterations,
                "solve_time": sol.stats.solve_time,
            }
        )
        if adopted:
            for p in sol.phases:
                t = p.t - p.t[0]
                if int(p.phase) == phase:
                    t = t + tau  # the plan of the current phase is in time since its start
                self.plan[int(p.phase)] = (t, p.u)

    def _plan_trajectory(
        self, phase: int, tau: float, z: np.ndarray, u: np.ndarray
    ) -> tuple[np.ndarray, ...]:
        """The current plan from the current state on, as (t, z, u, phase) samples."""
        ts, zs, us, ph = [], [], [], []
        t0 = 0.0
        for p in self.sol.phases:
            k = int(p.phase)
            if k < phase:
                continue
            t_plan, u_plan = self.plan[k]
            t_sol = p.t - p.t[0]
            zp = np.stack([np.interp(t_plan, t_sol, p.z[:, i]) for i in range(p.z.shape[1])], 1)
            keep = t_plan >= tau - 1e-12 if k == phase else np.ones(len(t_plan), bool)
            tk, zk, uk = t_plan[keep], zp[keep], u_plan[keep]
            if k == phase:  # start from where the env is
                tk, zk, uk = np.r_[tau, tk], np.vstack([z, zk]), np.vstack([u, uk])
                tk = tk - tau
            ts.append(t0 + tk)
            zs.append(zk)
            us.append(uk)
            ph.append(np.full(len(tk), k))
            t0 = float(ts[-1][-1])
        return np.concatenate(ts), np.vstack(zs), np.vstack(us), np.concatenate(ph)
