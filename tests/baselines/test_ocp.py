"""The OCP transcription poses the env's problem; solution files; a full solve (slow)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from baselines.heuristic import HeuristicController
from baselines.ocp import (
    Z_SCALE,
    OcpOptions,
    ShiftOcp,
    load_solution,
    save_solution,
    simulate_heuristic,
    solve_robust,
)
from baselines.ocp.nlp import NlpResult
from gearshift_env.model.cost import MIN_JERK
from gearshift_env.model.schedule import DT
from gearshift_env.simulator import Simulator


def _result_at(ocp, x, status, success=False, iterations=0):
    """An NLP result at the point x (zero multipliers, violation and stationarity recomputed)."""
    lam_g, lam_x = np.zeros(len(ocp.nlp.lbg)), np.zeros_like(x)
    return NlpResult(
        x,
        lam_g,
        lam_x,
        1.0,
        status,
        success,
        iterations,
        0.0,
        ocp.max_violation(x),
        ocp.nlp.stationarity(x, ocp.p, lam_g, lam_x),
    )


@pytest.fixture(scope="module")
def min_jerk_ocp():
    return ShiftOcp(options=OcpOptions(problem="min-jerk", compiled=False))


def test_env_rollout_is_a_feasible_point_of_the_transcription(min_jerk_ocp):
    """An env rollout, read into the OCP's variables, satisfies every shooting and linkage
    constraint to round-off, and the OCP objective equals the env's running cost: the NumPy
    simulator and the CasADi transcription integrate the same equations on the same grid."""
    ocp = min_jerk_ocp
    t, z, u, phase = simulate_heuristic(ocp.params, ocp.scenario, ocp.schedule, DT)
    x = ocp.guess_from_trajectory(t, z, u, phase)
    f, rows = ocp.evaluate(x)
    for kind, viol in rows.items():
        if "shooting" in kind or "linkage" in kind or kind.startswith("start"):
            assert viol.max(initial=0.0) < 1e-8, kind
    sim = Simulator(ocp.params, ocp.scenario, ocp.schedule, weights=MIN_JERK, dt=DT)
    ctl = HeuristicController(ocp.params, ocp.scenario, ocp.schedule)
    running = 0.0
    while not sim.state.done:
        st = sim.state
        rep = sim.step(ctl.command(st.phase, st.t, st.t_phase, st.z, st.u, sim.dt))
        running += MIN_JERK.jerk * rep.jerk + MIN_JERK.fuel * 1e3 * rep.fuel
    assert f == pytest.approx(running, rel=1e-9)


@pytest.fixture(scope="module")
def whole_ocp():
    """The previous transcription (CasADi's derivatives of the whole NLP), in the VM."""
    return ShiftOcp(options=OcpOptions(problem="min-jerk", compiled=False, transcription="whole"))


def test_the_blocks_pose_the_whole_nlp_with_its_jacobian(min_jerk_ocp, whole_ocp):
    """At an env rollout the block transcription has the whole-NLP transcription's rows (the
    same bounds and kinds), constraint values, Jacobian (CasADi's own derivatives of the whole
    NLP) and objective, to round-off: the two pose one problem."""
    blocks, whole = min_jerk_ocp, whole_ocp
    t, z, u, phase = simulate_heuristic(blocks.params, blocks.scenario, blocks.schedule, DT)
    x = blocks.guess_from_trajectory(t, z, u, phase)
    assert blocks.nlp.rows == whole.nlp.rows
    np.testing.assert_array_equal(blocks.nlp.lbg, whole.nlp.lbg)
    np.testing.assert_array_equal(blocks.nlp.ubg, whole.nlp.ubg)
    g_b, g_w = blocks.nlp.constraints_at(x, blocks.p), whole.nlp.constraints_at(x, whole.p)
    np.testing.assert_allclose(g_b, g_w, rtol=1e-9, atol=1e-9)
    J_b = np.asarray(blocks.nlp.jacobian_at(x, blocks.p).full())
    J_w = np.asarray(whole.nlp.jacobian_at(x, whole.p).full())
    scale = np.abs(J_w).max(axis=1, keepdims=True) + 1e-300
    assert np.abs(J_b - J_w).max() / scale.max() < 1e-12
    np.testing.assert_allclose(J_b / scale, J_w / scale, rtol=0, atol=1e-9)
    assert blocks.nlp.objective_at(x, blocks.p) == pytest.approx(
        whole.nlp.objective_at(x, whole.p), rel=1e-9
    )


def test_the_exact_hessian_blocks_are_the_whole_nlps_hessian(min_jerk_ocp, whole_ocp):
    """The exact Hessian assembled from the blocks (the second-order adjoint through each
    interval's substeps, the row groups' own Hessians) is CasADi's Hessian of the whole NLP's
    Lagrangian, at an env rollout with random multipliers, the objective's curvature included
    (in the min-jerk problem the two objectives are the same function)."""
    blocks, whole = min_jerk_ocp, whole_ocp
    t, z, u, phase = simulate_heuristic(blocks.params, blocks.scenario, blocks.schedule, DT)
    x = blocks.guess_from_trajectory(t, z, u, phase)
    lam = np.random.default_rng(1).standard_normal(len(blocks.nlp.lbg))
    H_b = np.asarray(blocks.nlp.hessian_at(x, blocks.p, 0.7, lam, "exact").full())
    hess = whole.nlp.solver().get_function("nlp_hess_l")
    H_w = np.asarray(hess(x, whole.p, 0.7, lam).full())
    H_b, H_w = np.triu(H_b + H_b.T - np.diag(np.diag(H_b))), np.triu(H_w)
    assert np.abs(H_b - H_w).max() <= 1e-9 * np.abs(H_w).max()


def test_the_gauss_newton_hessian_is_jt_j_of_the_jerk_residuals(min_jerk_ocp):
    """The Gauss-Newton Hessian is lam_f 2 w_jerk J^T J, J the Jacobian of every substep's
    jerk residuals in the decision variables: its quadratic form at random directions equals
    lam_f 2 w_jerk |J d|^2 with J from CasADi's derivative of the residuals inlined."""
    import casadi as ca

    from baselines.ocp.intervals import PhaseFunctions

    ocp = min_jerk_ocp
    nlp = ocp.nlp
    t, z, u, phase = simulate_heuristic(ocp.params, ocp.scenario, ocp.schedule, DT)
    x = ocp.guess_from_trajectory(t, z, u, phase)
    H = np.asarray(nlp.hessian_at(x, ocp.p, 0.5, np.zeros(len(nlp.lbg)), "gauss-newton").full())
    H = H + H.T - np.diag(np.diag(H))
    w = float(nlp.coefficients(ocp.p)[0])
    rng = np.random.default_rng(2)
    d = rng.standard_normal((nlp.n_x, 3))
    rows = []
    for k, ph in enumerate(nlp._phases):
        assert isinstance(ph, PhaseFunctions)
        v, p, zs, uas, ubs, T = ph._symbols()
        zz, r_all = ph.zs * zs, []
        for j in range(ph.m):
            zz, r = ph._substep_expr(zz, uas, ubs, T, ph._fractions(j), p)
            r_all.append(r)
        jac = ca.Function("J", [v, p], [ca.jacobian(ca.vertcat(*r_all), v)])
        V = x[nlp._v[k]]  # (nv, n)
        for i in range(ph.n):
            J = np.asarray(jac(V[:, i], ocp.p).full())
            rows.append(J @ d[nlp._v[k][:, i]])
    Jd = np.vstack(rows)
    expected = 2.0 * 0.5 * w * np.einsum("ij,ij->j", Jd, Jd)
    got = np.einsum("ij,ik,kj->j", d, H, d)
    np.testing.assert_allclose(got, expected, rtol=1e-9)


def test_the_stage_wise_nlp_is_the_same_problem(whole_ocp):
    """The stage-wise NLP (``baselines.ocp.stages``, fatrop's form) at the env rollout: the same
    objective and the same path and end rows as the phase-wise NLP, every shooting, control
    and duration link met to round-off, and the same trajectories read back."""
    ocp = whole_ocp
    staged = ShiftOcp(options=dataclasses.replace(ocp.options, solver="ipopt-stages"))
    t, z, u, phase = simulate_heuristic(ocp.params, ocp.scenario, ocp.schedule, DT)
    x, xs = (o.guess_from_trajectory(t, z, u, phase) for o in (ocp, staged))
    (f, rows), (fs, rows_s) = ocp.evaluate(x), staged.evaluate(xs)
    assert fs == pytest.approx(f, rel=1e-12) and len(xs) > len(x)
    for kind, viol in rows_s.items():
        if "shooting" in kind or "controls" in kind or kind in ("durations", "start state"):
            assert viol.max(initial=0.0) < 1e-8, kind
        elif kind in rows:  # path rows, end conditions, the final node: the same rows
            np.testing.assert_allclose(np.sort(viol), np.sort(rows[kind]), rtol=1e-12, atol=0)
    for a, b in zip(ocp.nlp.unpack(x, ocp.p), staged.nlp.unpack(xs, staged.p), strict=True):
        np.testing.assert_allclose(a["z"], b["z"], rtol=1e-12)
        np.testing.assert_array_equal(a["u"], b["u"])
        assert a["cost"] == pytest.approx(b["cost"], rel=1e-12)
    lo, hi = staged.nlp.bounds(staged.t_lo, staged.t_hi)
    assert np.all(lo <= xs) and np.all(xs <= hi)


def test_a_shooting_interval_is_the_env_interval_to_the_bit():
    """The OCP's interval value (a chain of calls of one substep function) computes what
    ``rk4_interval`` computes, the env's step, to the last bit, in every phase."""
    import casadi as ca

    from baselines.ocp.blocks import phase_block
    from baselines.ocp.config import N_PARAMS, U_SCALE, Z_SCALE, parameter_vector, symbolic
    from baselines.ocp.intervals import PhaseFunctions
    from gearshift_env.casadi_ops import CASADI
    from gearshift_env.model import state as S
    from gearshift_env.model.cost import Weights
    from gearshift_env.model.integrate import rk4_interval
    from gearshift_env.model.params import Params
    from gearshift_env.model.phases import PHASES
    from gearshift_env.model.scenario import Scenario
    from gearshift_env.steady import shift_boundary

    prm, sc = Params(), Scenario()
    start = shift_boundary(prm, sc).start
    p = parameter_vector(Weights(), sc, start.z, start.u)
    v, ps = ca.SX.sym("v", S.N_Z + 2 * S.N_U + 1), ca.SX.sym("p", N_PARAMS)
    _, scs = symbolic(ps, sc.form)
    rng = np.random.default_rng(0)
    for spec, n_sub in zip(PHASES, (2, 3, 16, 2), strict=True):
        fn = PhaseFunctions(
            phase_block(spec, 7, n_sub, prm, sc.form, DT), N_PARAMS, Z_SCALE, U_SCALE, "t"
        )
        z = Z_SCALE * v[: S.N_Z]
        ua, ub = U_SCALE * v[S.N_Z : S.N_Z + 3], U_SCALE * v[S.N_Z + 3 : S.N_Z + 6]
        z_end, jerk = rk4_interval(spec, z, ua, ub, v[-1] / 7, n_sub, prm, scs, CASADI)
        ref = ca.Function("ref", [v, ps], [z_end, jerk])
        vals = np.concatenate(
            [
                np.asarray(start.z) / Z_SCALE * (1 + 0.01 * rng.standard_normal(S.N_Z)),
                np.asarray(start.u) / U_SCALE * (1 + 0.01 * rng.standard_normal(S.N_U)),
                np.asarray(start.u) / U_SCALE * (1 + 0.01 * rng.standard_normal(S.N_U)),
                [0.028],
            ]
        )
        got_z, _, got_jerk = fn.value(vals, p)
        want_z, want_jerk = ref(vals, p)
        np.testing.assert_array_equal(np.asarray(got_z), np.asarray(want_z))
        assert float(got_jerk) == float(want_jerk)


def test_refined_grid_embeds_the_coarse_one(min_jerk_ocp):
    """The mesh check's refined grid halves the intervals but keeps the RK4 substeps and the
    first-order-hold controls, so two refined intervals are one coarse interval: a coarse point
    with its midpoints integrated is a point of the refined NLP with the same objective (and
    the same path rows at the old nodes). A lower refined optimum is what the finer control
    grid is worth (with the path rows also imposed at the midpoints)."""
    coarse = min_jerk_ocp
    grid = coarse.options.grid.refined()
    fine = ShiftOcp(options=OcpOptions(problem="min-jerk", compiled=False, grid=grid))
    t, z, u, phase = simulate_heuristic(coarse.params, coarse.scenario, coarse.schedule, DT)
    x = coarse.guess_from_trajectory(t, z, u, phase)
    zs, us, durations = [], [], []
    from baselines.ocp.blocks import shift_functions
    from baselines.ocp.config import N_PARAMS
    from baselines.ocp.reference import interval_function

    cost = shift_functions(coarse.params, coarse.scenario.form)["cost"]
    for ph, block in zip(coarse.nlp.unpack(x, coarse.p), fine.nlp.blocks, strict=True):
        n, zk, uk = len(ph["z"]) - 1, ph["z"], ph["u"]
        step = interval_function(block, cost, N_PARAMS).map(n)
        h, p = np.full((1, n), ph["duration"] / n / 2), np.tile(fine.p[:, None], n)
        u_mid = (uk[:-1] + uk[1:]) / 2
        z_mid = np.asarray(step(zk[:-1].T, uk[:-1].T, u_mid.T, h, p)[0]).T
        z_end = np.asarray(step(z_mid.T, u_mid.T, uk[1:].T, h, p)[0]).T
        np.testing.assert_allclose(z_end / Z_SCALE, zk[1:] / Z_SCALE, rtol=0, atol=1e-10)
        zs.append(np.insert(zk, np.arange(1, n + 1), z_mid, axis=0))
        us.append(np.insert(uk, np.arange(1, n + 1), u_mid, axis=0))
        durations.append(ph["duration"])
    f_fine, rows = fine.evaluate(fine.nlp.pack(zs, us, durations))
    for kind, viol in rows.items():
        if "shooting" in kind or "linkage" in kind or kind.startswith("start"):
            assert viol.max(initial=0.0) < 1e-8, kind
    assert f_fine == pytest.approx(coarse.evaluate(x)[0], rel=1e-9)


def test_solution_file_round_trip(min_jerk_ocp, tmp_path):
    ocp = min_jerk_ocp
    t, z, u, phase = simulate_heuristic(ocp.params, ocp.scenario, ocp.schedule, DT)
    x = ocp.guess_from_trajectory(t, z, u, phase)
    sol = ocp._solution(_result_at(ocp, x, "not solved (a guess)"))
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
    with pytest.raises(ValueError, match="durations"):
        OcpOptions(durations=(0.7, 0.0, 0.2, 0.4))
    for scale in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="objective_scale"):
            OcpOptions(objective_scale=scale)


def test_nlp_optimisation_level_comes_from_the_environment(monkeypatch):
    from baselines.codegen import CFLAGS, cflags

    monkeypatch.delenv("GEARSHIFT_NLP_OPT", raising=False)
    assert cflags() == CFLAGS
    monkeypatch.setenv("GEARSHIFT_NLP_OPT", "-O0")
    assert cflags() == ("-O0", *CFLAGS[1:])
    monkeypatch.setenv("GEARSHIFT_NLP_OPT", "-O9")
    with pytest.raises(ValueError, match="GEARSHIFT_NLP_OPT"):
        cflags()


@pytest.fixture(scope="module")
def min_jerk_solution(tmp_path_factory):
    """The default min-jerk problem solved with the compiled NLP, in a solution folder."""
    from baselines.solves import cached_solve

    folder = tmp_path_factory.mktemp("solutions")
    ocp = ShiftOcp(options=OcpOptions(problem="min-jerk"))
    assert ocp.nlp.libraries
    return cached_solve(ocp, folder), folder


def test_min_jerk_solve_and_replay_in_env(min_jerk_solution):
    """Solve the default min-jerk problem with the compiled NLP; the OCP replay policy in
    Gearshift-v0 lands on the OCP states and the env's episode cost equals the objective
    within 1 %. Solved twice through the solution cache: the second call loads the file."""
    import gymnasium as gym

    import gearshift_env  # noqa: F401
    from baselines.expert import OcpReplayPolicy
    from baselines.solves import cached_solve

    sol, folder = min_jerk_solution
    print(sol.stats, sol.meta)
    assert sol.stats.status == "Solve_Succeeded" and sol.stats.success, sol.meta
    assert sol.stats.max_violation <= 1e-6
    # the precision asked, whatever the start: IPOPT's tolerance on the dual infeasibility of the
    # objective times options.scale (its multipliers are small enough that IPOPT does not relax
    # it further), recomputed from the returned point and multipliers
    assert sol.stats.stationarity <= sol.options.tol / sol.options.scale
    again = cached_solve(ShiftOcp(options=OcpOptions(problem="min-jerk")), folder)
    assert "cached" in again.meta and again.objective == sol.objective
    env = gym.make("Gearshift-v0", weights={"fuel": 0.0})
    _, info = env.reset(seed=0)
    policy = OcpReplayPolicy(sol)
    # the OCP's node after every env step; at a phase end the env holds the next phase's start
    nodes = [
        np.vstack([p.z[1:-1], nxt.z[:1]])
        for p, nxt in zip(sol.phases[:-1], sol.phases[1:], strict=True)
    ]
    z_ocp = np.concatenate([*nodes, sol.phases[-1].z[1:]])
    worst = 0.0
    for k in range(len(z_ocp)):
        _, _, term, _, info = env.step(policy(info))
        z_env = np.array(env.unwrapped.sim.state.z)
        worst = max(worst, float(np.max(np.abs(z_env - z_ocp[k]) / Z_SCALE)))
    print("largest scaled state difference of the replay:", worst)
    assert worst < 1e-5
    assert term and info["shift"]["success"] and info["shift"]["within_tolerance"]
    assert info["shift"]["J"] == pytest.approx(sol.objective, rel=0.01)


@pytest.mark.slow  # a re-solve of the min-jerk problem, 1.5 min
def test_refresh_rekeys_an_unchanged_optimum_and_resolves_a_changed_one(
    min_jerk_solution, tmp_path
):
    """A solution file under another key (as after a change of the sources): where the current
    NLP recomputes its objective, violation and stationarity, it is re-keyed as it is, without
    a solve; where they differ (a stored objective off by 1e-6 stands for a changed problem),
    it is re-solved on the current NLP from its own point and multipliers, to an optimum of the
    same basin (within 0.1 %: the warm polish may slide along the flat directions of the
    reduced Hessian, by 0.03 % on one CI machine). Either way the file under the current key
    replaces it; a second refresh finds nothing stale."""
    from baselines.solves import refresh, solution_path

    sol, _ = min_jerk_solution
    current = solution_path(ShiftOcp(options=OcpOptions(problem="min-jerk")), tmp_path, "old")
    for changed in (False, True):
        stale = tmp_path / f"old-{'0' * 24}.npz"
        off = dataclasses.replace(sol, objective=sol.objective * (1 + 1e-6)) if changed else sol
        save_solution(off, str(stale))
        current.unlink(missing_ok=True)
        rows = refresh(tmp_path)
        print(rows)
        assert [r["current"] for r in rows] == [current.name] and not stale.exists()
        assert rows[0]["status"] == "Solve_Succeeded" and rows[0]["rekeyed"] is not changed
        assert rows[0]["objective_before"] == off.objective
        fresh = load_solution(str(current))
        assert fresh.stats.success
        if changed:
            assert fresh.meta["refreshed_from"] == stale.name and rows[0]["iterations"] > 0
            assert rows[0]["objective"] <= sol.objective * (1 + 1e-3)
        else:
            assert fresh.meta["rekeyed_from"] == stale.name and rows[0]["iterations"] == 0
            assert fresh.objective == sol.objective and fresh.stats == sol.stats
            for a, b in zip(fresh.phases, sol.phases, strict=True):
                assert np.array_equal(a.z, b.z) and np.array_equal(a.u, b.u)
        assert refresh(tmp_path) == []


def test_the_key_of_an_optimum_ignores_comments_and_docstrings():
    """J* is keyed by the code of the model and the transcription: a comment, a docstring or a
    layout change leaves the key, a change of the code does not."""
    from gearshift_env.infra.codekey import _code_of

    plain = "def f(x):\n    return 2 * x\n"
    noted = '"""Module."""\n\n\ndef f(x):\n    """Twice x."""\n    return 2*x  # eq. 1\n'
    assert _code_of(noted) == _code_of(plain)
    assert _code_of(plain.replace("2", "3")) != _code_of(plain)


def test_cached_solve_resumes_without_solving_again(min_jerk_ocp, tmp_path, monkeypatch):
    """A finished solve is loaded from its file, failed ones included; other options miss."""
    import baselines.solves as solves

    calls = []

    def fake_solve(ocp, guess=None, warm=None):
        calls.append(ocp.options)
        t, z, u, phase = simulate_heuristic(ocp.params, ocp.scenario, ocp.schedule, DT)
        x = ocp.guess_from_trajectory(t, z, u, phase)
        res = _result_at(ocp, x, "Maximum_Iterations_Exceeded", iterations=400)
        return ocp._solution(res)

    monkeypatch.setattr(solves, "_solve_robust", fake_solve)
    first = solves.cached_solve(min_jerk_ocp, tmp_path, name="x")
    second = solves.cached_solve(min_jerk_ocp, tmp_path, name="x")
    assert len(calls) == 1 and "cached" in second.meta
    assert second.stats.status == "Maximum_Iterations_Exceeded" and not second.stats.success
    np.testing.assert_array_equal(first.raw["x"], second.raw["x"])
    other = ShiftOcp(options=OcpOptions(problem="min-jerk", compiled=False, tol=1e-7))
    solves.cached_solve(other, tmp_path, name="x")
    assert len(calls) == 2
    path = solves.solution_path(min_jerk_ocp, tmp_path, "x")  # damaged: named, solved again
    path.write_bytes(path.read_bytes()[:1000])
    with pytest.warns(UserWarning, match=str(path)):
        assert (
            solves.cached_solution(
                min_jerk_ocp.params, min_jerk_ocp.scenario, min_jerk_ocp.options, tmp_path, "x"
            )
            is None
        )
    assert not path.exists() and len(calls) == 2  # moved aside, nothing solved
    again = solves.cached_solve(min_jerk_ocp, tmp_path, name="x")
    assert len(calls) == 3 and "cached" not in again.meta
    np.testing.assert_array_equal(first.raw["x"], again.raw["x"])


def test_invalid_grids_and_durations_raise():
    from baselines.ocp import Grid

    with pytest.raises(ValueError, match="intervals"):
        Grid(intervals=(10, 10, 10))
    with pytest.raises(ValueError, match="max_durations"):
        Grid(max_durations=(0.7, 0.3, 0.2, -1.0))
    with pytest.raises(ValueError, match="within the grid"):
        ShiftOcp(
            options=OcpOptions(problem="min-jerk", durations=(1.0, 0.3, 0.2, 0.4), compiled=False)
        )
    with pytest.raises(ValueError, match="start state"):
        ShiftOcp(
            options=OcpOptions(
                grid=Grid(intervals=(75, 50, 100), max_durations=(0.3, 0.2, 0.4), first_phase=1),
                compiled=False,
            )
        )


def test_optimal_cost_poses_the_env_default_cost(tmp_path, monkeypatch):
    """J* is the jerk + fuel problem with the env's default weights, cached under 'jstar'."""
    import baselines.jstar as expert
    import baselines.solves as solves
    from gearshift_env.model.cost import Weights

    seen = []

    def fake_solve(ocp, guess=None, warm=None):
        seen.append(ocp)
        x = ocp.nlp.pack(
            [np.zeros((n + 1, len(Z_SCALE))) for n in ocp.counts],
            [np.zeros((n + 1, 3)) for n in ocp.counts],
            ocp.t_lo,
        )
        res = _result_at(ocp, x, "Solve_Succeeded", success=True, iterations=1)
        return ocp._solution(res)

    monkeypatch.setattr(solves, "_solve_robust", fake_solve)
    monkeypatch.setattr(
        expert,
        "OcpOptions",
        lambda **kw: OcpOptions(**kw, compiled=False),  # no compile in this unit test
    )
    expert.jstar(None, tmp_path, solve=True)
    w = Weights()
    assert seen  # the zero point is infeasible, so the rescue ran too: it poses the same cost
    for ocp in seen:
        assert ocp.options.problem == "min-jerk-fuel"
        assert (ocp.weights.jerk, ocp.weights.fuel, ocp.weights.time) == (w.jerk, w.fuel, w.time)
        assert ocp.schedule.mode == "fixed"
    assert len(list(tmp_path.glob("jstar-*.npz"))) == len(seen)


def test_a_failed_optimal_cost_is_rescued_at_a_larger_budget(tmp_path, monkeypatch):
    """Where J* fails at the default budget, the ladder runs once more at RESCUE_MAX_ITER; the
    cache then serves the rescue, and before the rescue ran, the flagged failure."""
    import baselines.jstar as expert
    import baselines.solves as solves

    budgets = []

    def fake_solve(ocp, guess=None, warm=None):
        budgets.append(ocp.options.max_iter)
        t, z, u, phase = simulate_heuristic(ocp.params, ocp.scenario, ocp.schedule, DT)
        x = ocp.guess_from_trajectory(t, z, u, phase)
        rescued = ocp.options.max_iter == expert.RESCUE_MAX_ITER
        status = "Solve_Succeeded" if rescued else "Maximum_Iterations_Exceeded"
        sol = ocp._solution(_result_at(ocp, x, status))
        sol.stats.success = rescued  # as if the heuristic point were the optimum
        return sol

    monkeypatch.setattr(solves, "_solve_robust", fake_solve)
    monkeypatch.setattr(expert, "OcpOptions", lambda **kw: OcpOptions(**kw, compiled=False))
    assert expert.jstar(None, tmp_path, solve=False) is None
    solves.cached_solve(expert._jstar_ocp(None, None), tmp_path, name="jstar")
    flagged = expert.jstar(None, tmp_path, solve=False)
    assert flagged is not None and not flagged.stats.success
    sol = expert.jstar(None, tmp_path, solve=True)
    assert sol.stats.success and budgets == [OcpOptions().max_iter, expert.RESCUE_MAX_ITER]
    again = expert.jstar(None, tmp_path, solve=False)
    assert again is not None and again.stats.success and "cached" in again.meta
    assert len(budgets) == 2 and len(list(tmp_path.glob("jstar-*.npz"))) == 2


def test_a_rung_descends_at_the_guesss_scale_then_polishes_with_the_exact_hessian(
    min_jerk_ocp, monkeypatch
):
    """From a guess whose own objective scale is looser than the fixed one, a rung descends with
    the convex Hessian at the guess's scale and then polishes, warm-started, with the exact
    Hessian at the fixed scale; the rung succeeds only if the polish does (else the ladder goes
    on), and the optimum is verified only where the polish's last iterations needed no
    regularisation. A guess as precise as the fixed scale descends at the fixed scale."""
    from baselines.ocp.ladder import VERIFY_LAST

    ocp = min_jerk_ocp
    x0 = np.ones(ocp.nlp.n_x)
    calls: list[tuple[str, str, bool]] = []
    polish = [("Maximum_Iterations_Exceeded", ()), ("Solve_Succeeded", (1e-4, 0.0, 0.0, 0.0))]

    def fake_solve(guess=None, warm=None, extra=None, loose=False):
        hessian = (extra or {}).get("hessian", "?")
        calls.append((hessian, "own scale" if loose else "fixed scale", warm is not None))
        status, reg = ("Solve_Succeeded", ()) if warm is None else polish.pop(0)
        res = NlpResult(
            x0, np.zeros(len(ocp.nlp.lbg)), np.zeros_like(x0), 1.0, status, True, 1, 0.0, 0.0
        )
        res.regularisation = reg
        ocp.last = res
        return ocp._solution(res)

    monkeypatch.setattr(ocp, "solve", fake_solve)
    monkeypatch.setattr(ocp, "start_scale", lambda x: ocp.options.scale / 10)
    sol = solve_robust(ocp, guess=x0)
    assert sol.stats.success and sol.stats.verified and VERIFY_LAST == 3
    assert [a["rung"] for a in sol.meta["attempts"]] == [
        "guess (convex)",
        "guess: polished (exact)",
        "guess, mu_strategy=adaptive (convex)",
        "guess, mu_strategy=adaptive: polished (exact)",
    ]
    assert calls == [
        ("convex", "own scale", False),
        ("exact", "fixed scale", True),
        ("convex", "own scale", False),
        ("exact", "fixed scale", True),
    ]
    calls.clear()
    polish[:] = [("Solve_Succeeded", (0.0, 1e-3, 0.0))]  # regularised near the end
    monkeypatch.setattr(ocp, "start_scale", lambda x: ocp.options.scale)
    sol = solve_robust(ocp, guess=x0)
    assert sol.stats.success and not sol.stats.verified
    assert calls == [("convex", "fixed scale", False), ("exact", "fixed scale", True)]


@pytest.mark.slow  # two min-time solves from one start, 4 min
def test_gauss_newton_and_exact_hessian_descents_reach_the_same_min_time_optimum(tmp_path):
    """From a start near the minimum-time optimum (the optimum of the convex descent, its
    controls perturbed by 1e-3), the ladder with the Gauss-Newton descent and with the exact
    Hessian's descent, each polished with the exact Hessian, reach the same optimum to 1e-4.
    Not to 1e-6 at the default tolerance: the two stop 1.3e-5 apart (7.844449 after 830
    Gauss-Newton iterations, 7.844550 after 108 exact ones); at tol 1e-10 the exact path
    reaches the tight optimum 7.843280 to 1e-13 and Gauss-Newton does not converge in 1200."""
    from baselines.solves import cached_solve

    base = ShiftOcp(options=OcpOptions(problem="min-time"))
    optimum = cached_solve(base, tmp_path, name="min-time")
    assert optimum.stats.success
    x0 = optimum.raw["x"] * (1 + 1e-3 * np.random.default_rng(3).standard_normal(base.nlp.n_x))
    found = []
    for hessian in ("gauss-newton", "exact"):
        ocp = ShiftOcp(options=OcpOptions(problem="min-time", hessian=hessian))
        sol = solve_robust(ocp, guess=x0)
        assert sol.stats.success, sol.meta["attempts"]
        found.append(sol.objective)
    assert found[0] == pytest.approx(found[1], rel=1e-4)
    assert found[0] == pytest.approx(optimum.objective, rel=1e-4)
