"""Initial guesses of the shift's OCPs: a simulated shift, read onto the shooting grid."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from baselines.heuristic import HeuristicController
from gearshift_env.model.params import Params
from gearshift_env.model.scenario import Scenario
from gearshift_env.model.schedule import Schedule
from gearshift_env.simulator import Simulator

if TYPE_CHECKING:
    from baselines.heuristic import Gains

    from .problem import ShiftOcp


def simulate_heuristic(
    params: Params,
    scenario: Scenario,
    schedule: Schedule,
    dt: float,
    actions: list[list[float]] | None = None,
    gains: Gains | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t, z, u, phase) of a shift driven by the heuristic controller (with ``gains``, default
    its own) or by given physical commands. Each phase's samples span it whole: its end state
    before the state map of the next phase is included."""

    # The Python reference, not the compiled step: the two agree to ~1e-13, but IPOPT's path on
    # the jerk problems is sensitive to its start, so the guess is pinned to one evaluation of
    # the model.
    sim = Simulator(params, scenario, schedule, dt=dt, backend="reference")
    ctl = HeuristicController(params, scenario, schedule, gains)
    st = sim.state
    rows = [(0.0, int(st.phase), list(st.z), list(st.u))]
    k = 0
    while not st.done and st.t < schedule.t_max:
        cmd = (
            actions[k]
            if actions is not None
            else ctl.command(st.phase, st.t, st.t_phase, st.z, st.u, dt)
        )
        report = sim.step(cmd)
        k += 1
        ended = report.phases_ended
        ends = st.phase_end_states[len(st.phase_end_states) - len(ended) :]
        for phase, z_end in zip(ended, ends, strict=True):
            rows.append((st.t, int(phase), list(z_end), list(st.u)))
        if not st.done:
            rows.append((st.t, int(st.phase), list(st.z), list(st.u)))
        if actions is not None and k >= len(actions):
            break
    t = np.array([r[0] for r in rows])
    return (
        t,
        np.array([r[2] for r in rows]),
        np.array([r[3] for r in rows]),
        np.array([r[1] for r in rows]),
    )


def heuristic_guess(ocp: ShiftOcp, gains: Gains | None = None) -> np.ndarray:
    """Initial guess of an OCP from a simulation of the heuristic controller."""
    dt = ocp.options.grid.dt
    t, z, u, ph = simulate_heuristic(ocp.params, ocp.scenario, ocp.schedule, dt, gains=gains)
    return ocp.guess_from_trajectory(t, z, u, ph)
