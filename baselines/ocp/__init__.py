"""The paper's multi-phase gearshift OCPs (eq. 30): direct multiple shooting, RK4, IPOPT.

The transcription is fed the same phase table, dynamics, integrator, step-size rule, actuator
limits, path constraints, boundary conditions and cost as the simulator and the env:

* every shooting interval is ``model.integrate.rk4_chain`` with first-order-hold controls and
  the env's RK4 substeps (``model.integrate.rk4_substep``); on the default grid at the default
  durations each interval is one env step (4 ms), so a replay of the controls is the env's own
  rollout;
* the applied control at the end of an interval obeys what ``model.actuators.limit_controls``
  enforces in the env, so the env's limiter leaves an OCP control unchanged;
* ``model.constraints.path_constraints`` <= 0 at every node, the phase-end ``Condition`` s of
  the table (scaled by their tolerances), ``model.phases.enter`` as the phase linkage;
* the objective is ``model.cost.running_cost`` of every phase.

The package, by job: ``config`` (grid, options, scales, parameter vector), ``blocks`` (the
model's phases as NLP blocks), ``nlp`` (the multi-phase NLP: layout, solving),
``transcription`` (derivatives assembled from per-interval blocks, the default) and
``reference`` / ``stages`` (CasADi's derivatives of the whole NLP, the previous path),
``problem`` (one problem for one scenario), ``solution`` (solutions as data and files),
``ladder`` (the solve ladder), ``guess`` (initial guesses), ``closure`` (the lash-closure
search).
"""

from .config import (
    N_PARAMS,
    OBJECTIVE_SCALE,
    PROBLEMS,
    U_SCALE,
    Z_SCALE,
    Grid,
    OcpOptions,
    parameter_vector,
)
from .guess import heuristic_guess, simulate_heuristic
from .ladder import ADAPTIVE, WARM_START, solve_robust
from .problem import ShiftOcp, as_result
from .solution import (
    PhaseTrajectory,
    Solution,
    SolverStats,
    load_solution,
    objective_split,
    save_solution,
)

__all__ = [
    "ADAPTIVE",
    "N_PARAMS",
    "OBJECTIVE_SCALE",
    "PROBLEMS",
    "U_SCALE",
    "WARM_START",
    "Z_SCALE",
    "Grid",
    "OcpOptions",
    "PhaseTrajectory",
    "ShiftOcp",
    "Solution",
    "SolverStats",
    "as_result",
    "heuristic_guess",
    "load_solution",
    "objective_split",
    "parameter_vector",
    "save_solution",
    "simulate_heuristic",
    "solve_robust",
]
