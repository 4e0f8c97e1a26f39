"""The OCP transcription poses the env's problem; solution files; a full solve (slow)."""

from __future__ import annotations

import numpy as np
import pytest

from baselines.heuristic import HeuristicController
from baselines.ocp import (
    Z_SCALE,
    OcpOptions,
    ShiftOcp,
    SolverStats,
    load_solution,
    save_solution,
    simulate_heuristic,
    solve_robust,
)
from gearshift_env.model.cost import MIN_JERK
from gearshift_env.simulator import Simulator


@pytest.fixture(scope="module")
def min_jerk_ocp():
    return ShiftOcp(options=OcpOptions(problem="min-jerk"))


def test_env_rollout_is_a_feasible_point_of_the_transcription(min_jerk_ocp):
    """An env rollout, read into the OCP's variables, satisfies every shooting and linkage
    constraint to round-off, and the OCP objective equals the env's running cost: the NumPy
    simulator and the CasADi transcription integrate the same equations on the same grid."""
    ocp = min_jerk_ocp
    t, z, u, phase = simulate_heuristic(ocp.params, ocp.scenario, ocp.schedule, ocp.options.dt)
    x = ocp.guess_from_trajectory(t, z, u, phase)
    f, rows = ocp.evaluate(x)
    for kind, viol in rows.items():
        if "shooting" in kind or "linkage" in kind or kind.startswith("start"):
            assert viol.max(initial=0.0) < 1e-8, kind
    sim = Simulator(ocp.params, ocp.scenario, ocp.schedule, weights=MIN_JERK, dt=ocp.options.dt)
    ctl = HeuristicController(ocp.params, ocp.scenario, ocp.schedule)
    running = 0.0
    while not sim.state.done:
        st = sim.state
        rep = sim.step(ctl.command(st.phase, st.t, st.t_phase, st.z, st.u, sim.dt))
        running += MIN_JERK.jerk * rep.jerk + MIN_JERK.fuel * 1e3 * rep.fuel
    assert f == pytest.approx(running, rel=1e-9)


def test_solution_file_round_trip(min_jerk_ocp, tmp_path):
    ocp = min_jerk_ocp
    t, z, u, phase = simulate_heuristic(ocp.params, ocp.scenario, ocp.schedule, ocp.options.dt)
    x = ocp.guess_from_trajectory(t, z, u, phase)
    stats = SolverStats(
        "not solved (a guess)", False, 0, 0.0, ocp.build_time, 0.0, ocp.max_violation(x)
    )
    sol = ocp._solution(x, stats)
    path = tmp_path / "guess.npz"
    save_solution(sol, str(path))
    back = load_solution(str(path))
    assert back.params == sol.params and back.scenario == sol.scenario
    assert back.options == sol.options
    assert back.stats == sol.stats and not back.stats.success
    for a, b in zip(back.phases, sol.phases, strict=True):
        np.testing.assert_array_equal(a.z, b.z)
        np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(back.controls(), sol.controls())
    assert not list(tmp_path.glob("*.tmp*"))  # written atomically


def test_bad_options_raise():
    with pytest.raises(ValueError, match="problem"):
        OcpOptions(problem="min-cost")
    with pytest.raises(ValueError, match="delta"):
        OcpOptions(problem="min-jerk-fuel", delta=-1.0)


def test_min_jerk_solve_and_replay_in_env(min_jerk_ocp):
    """Solve the default min-jerk problem; its controls replayed in Gearshift-v0 land on the
    OCP states and the env's episode cost equals the OCP objective within 1 %."""
    import gymnasium as gym

    import gearshift_env  # noqa: F401
    from baselines.heuristic import physical_to_action

    sol = solve_robust(min_jerk_ocp)
    print(sol.stats, sol.meta)
    assert sol.stats.status == "Solve_Succeeded", sol.meta
    assert sol.stats.max_violation <= 1e-6
    env = gym.make("Gearshift-v0", weights={"fuel": 0.0})
    env.reset(seed=0)
    # the OCP's node after every env step; at a phase end the env holds the next phase's start
    nodes = [
        np.vstack([p.z[1:-1], nxt.z[:1]])
        for p, nxt in zip(sol.phases[:-1], sol.phases[1:], strict=True)
    ]
    z_ocp = np.concatenate([*nodes, sol.phases[-1].z[1:]])
    for k, u in enumerate(sol.controls()):
        _, _, term, _, info = env.step(physical_to_action(u, env.unwrapped.params))
        assert np.max(np.abs(np.array(env.unwrapped.sim.state.z) - z_ocp[k]) / Z_SCALE) < 1e-5
    assert term and info["shift"]["success"] and info["shift"]["within_tolerance"]
    assert info["shift"]["J"] == pytest.approx(sol.objective, rel=0.01)
