"""Multistart J*: the start plan, the certificate, both basins of a two-basin problem, and a
multistart that keeps every start, resumes without solving twice and stores its best."""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest

from baselines.multistart import (
    CERTIFY_MIN,
    Start,
    certify,
    drawn_gains,
    perturbed,
    start_plan,
)


def test_the_certificate_needs_three_starts_within_a_tenth_of_a_percent():
    once = certify([("a", 10.0, True), ("b", 10.5, True), ("c", 12.0, True), ("d", 9.0, False)])
    assert once.best == 10.0 and once.best_start == "a" and not once.certified
    assert (once.starts, once.succeeded, once.within_0p1, once.within_1) == (4, 3, 1, 1)
    assert once.spread == pytest.approx(0.2)
    thrice = certify([("a", 10.0, True), ("b", 10.005, True), ("c", 10.009, True), ("d", 11, True)])
    assert thrice.certified and thrice.within_0p1 == CERTIFY_MIN == 3
    none = certify([("a", 1.0, False)])
    assert math.isnan(none.best) and not none.certified and none.succeeded == 0


def test_the_start_plan_is_deterministic_distinct_and_refuses_no_starts():
    plan = start_plan(16)
    assert [s.kind for s in plan[:4]] == ["heuristic", "tuned", "gains", "noise"]
    assert len({s.name for s in plan}) == 16 and plan == start_plan(16)
    assert start_plan(16, seed=1)[2:] != plan[2:]
    for bad in (0, -3, 2.5):
        with pytest.raises(ValueError, match="starts"):
            start_plan(bad)  # type: ignore[arg-type]


def test_drawn_gains_move_every_tuned_gain_and_keep_the_switches():
    from baselines.multistart import tuned_gains
    from baselines.tune import numeric_gains

    base = tuned_gains()
    drawn = drawn_gains(base, seed=3)
    names = numeric_gains(base)
    assert all(getattr(drawn, n) != getattr(base, n) for n in names)
    others = [f.name for f in dataclasses.fields(base) if f.name not in names]
    assert all(getattr(drawn, n) == getattr(base, n) for n in others)


def test_perturbed_starts_find_both_basins_of_a_two_basin_problem():
    """min (x^2 - 1)^2 + 0.1 x has a local minimum near x = +1 and the global one near -1;
    from a guess on the worse side, perturbed starts reach both, and the certificate names the
    global one."""
    x = ca.SX.sym("x")
    solver = ca.nlpsol(
        "two",
        "ipopt",
        {"x": x, "f": (x**2 - 1) ** 2 + 0.1 * x},
        {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"},
    )
    outcomes = []
    for i in range(12):
        x0 = perturbed(np.array([0.6]), 2.0, seed=i)
        res = solver(x0=x0)
        outcomes.append((f"s{i}", float(res["f"]), solver.stats()["success"]))
    minima = sorted({round(j, 6) for _, j, _ in outcomes})
    assert len(minima) == 2
    cert = certify(outcomes)
    assert cert.best == pytest.approx(minima[0], abs=1e-6) and cert.best < 0 < minima[1]
    assert cert.certified == (cert.within_0p1 >= 3)


def test_a_multistart_keeps_every_start_resumes_and_stores_its_best(tmp_path, monkeypatch):
    """Four starts with a solve that lands where its guess points: each solved once, a rerun
    solves nothing, the best is stored as the scenario's J* with its certificate."""
    import baselines.jstar as expert
    import baselines.solves as solves
    from baselines.multistart import multistart
    from baselines.ocp import OcpOptions

    monkeypatch.setattr(expert, "OcpOptions", lambda **kw: OcpOptions(**kw, compiled=False))
    calls: list[float] = []

    def fake_solve(ocp, guess=None, warm=None):
        from baselines.ocp import heuristic_guess
        from tests.baselines.test_ocp import _result_at

        x = heuristic_guess(ocp) if guess is None else guess
        value = 20.0 + round(float(np.mean(x)) * 1e3) % 3  # three "basins"
        calls.append(value)
        sol = ocp._solution(_result_at(ocp, x, "Solve_Succeeded", success=True))
        sol.stats.success = True
        return dataclasses.replace(sol, objective=value)

    monkeypatch.setattr(solves, "_solve_robust", fake_solve)
    seen = []
    kw = {"k": 4, "jobs": 1, "folder": tmp_path / "jstar", "starts_folder": tmp_path / "starts"}
    cert, best = multistart(**kw, progress=lambda tally, c: seen.append(tally.done))
    assert len(calls) == 4 and seen == [0, 1, 2, 3, 4]
    assert cert.starts == 4 and cert.succeeded == 4 and best is not None
    assert best.objective == cert.best == min(calls)
    again, _ = multistart(**kw)
    assert len(calls) == 4 and again == cert  # nothing solved twice
    assert len(list((tmp_path / "starts").glob("start-*.npz"))) == 4
    found = expert.jstar(None, tmp_path / "jstar", solve=False)
    assert found is not None and found.objective == cert.best
    assert found.meta["certificate"]["starts"] == 4
    # a lower single-path optimum: served only once a multistart has counted it as a start
    low = solves.cached_solve(expert._jstar_ocp(None, None), tmp_path / "jstar", name="jstar")
    low = dataclasses.replace(low, objective=1.0)
    calls.clear()
    monkeypatch.setattr(expert, "cached_solution", _serving(expert.cached_solution, low))
    assert expert.jstar(None, tmp_path / "jstar", solve=False).objective == cert.best
    counted, _ = multistart(**kw)
    assert not calls and counted.starts == 5 and counted.best_start == "single-path"
    served = expert.jstar(None, tmp_path / "jstar", solve=False)
    assert served.objective == 1.0 and served.meta["certificate"]["starts"] == 5
    assert isinstance(Start("x", "heuristic"), Start)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--starts", "0"], "must be >= 1"),
        (["--scenarios", "nowhere"], "unknown scenario"),
        (["--from-policy", "no-such-policy.zip"], "unknown policy"),
        (["--scenarios", "default", "--address", "127.0.0.1:9"], "no Ray cluster at 127.0.0.1:9"),
        (["--scenarios", "default", "--address", "head"], "invalid Ray address 'head'"),
    ],
)
def test_gearshift_jstar_refuses_bad_input_with_one_line(args, message, capsys):
    from gearshift_cli.main import main

    assert main(["jstar", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def _serving(real, low):
    """``cached_solution`` with the single-path entry replaced by ``low``."""

    def lookup(params, scenario, options, folder=None, name=None):
        return low if name == "jstar" else real(params, scenario, options, folder, name)

    return lookup
