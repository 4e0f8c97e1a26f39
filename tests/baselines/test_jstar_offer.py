"""J* only moves down: every optimum of J*'s problem a command computes is offered to the J*
store (``expert.offer_jstar``), and a lower one that replays becomes the J* served."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import pytest

from baselines import reproduce as R
from baselines.jstar import is_jstar_problem, jstar, jstar_options, offer_jstar, store_best
from baselines.ocp import OcpOptions, load_solution
from tests.root import ROOT

# the default shift's J* before `gearshift reproduce` found a lower one (an optimum of J*'s
# problem that replays in the env: a higher J* to offer the lower one against)
PREVIOUS = Path(__file__).parent / "data" / "jstar-default-16.0338.npz"


@pytest.fixture(scope="module")
def optima() -> tuple:
    """(the previous J* of the default shift, the shipped one: lower)."""
    previous = load_solution(PREVIOUS)
    served = jstar(None, ROOT / "results" / "jstar", solve=False)
    assert served is not None and served.objective < previous.objective
    return previous, served


def test_jstar_problem_is_the_problem_not_the_solver_settings():
    base = jstar_options()
    assert is_jstar_problem(base)
    assert is_jstar_problem(OcpOptions(problem="min-jerk-fuel"))  # delta: the env's weight
    for how in ({"max_iter": 3}, {"hessian": "exact"}, {"compiled": False}, {"tol": 1e-8}):
        assert is_jstar_problem(dataclasses.replace(base, **how)), how
    assert not is_jstar_problem(OcpOptions(problem="min-jerk"))
    assert not is_jstar_problem(dataclasses.replace(base, delta=1.7))
    assert not is_jstar_problem(dataclasses.replace(base, durations=(0.7, 0.3, 0.2, 0.5)))
    assert not is_jstar_problem(dataclasses.replace(base, grid=base.grid.refined()))


def test_a_lower_optimum_moves_jstar_and_a_higher_one_does_not(optima, tmp_path):
    previous, lower = optima
    folder = tmp_path / "jstar"
    store_best(previous, None, None, folder)
    assert not offer_jstar(previous, folder, "the same again").moved
    offer = offer_jstar(lower, folder, "a test")
    assert offer.moved and offer.served == pytest.approx(lower.objective, rel=1e-15)
    served = jstar(None, folder, solve=False)
    assert served.objective == lower.objective
    found = served.meta["found_by"]  # the provenance, kept in the file
    assert found["by"] == "a test" and found["replaced"] == previous.objective
    assert abs(found["replay"]["relative"]) <= 1e-6
    assert served.meta["certificate"]["best_start"] == "a test"
    assert not offer_jstar(previous, folder, "higher").moved  # J* only moves down
    assert jstar(None, folder, solve=False).objective == lower.objective


def test_what_is_not_an_optimum_of_jstar_problem_never_becomes_jstar(optima, tmp_path):
    """A failed solve (however low), another problem, or a point whose replay does not land on
    its objective is refused; a failure is refused by the store itself."""
    previous, lower = optima
    folder = tmp_path / "jstar"
    store_best(previous, None, None, folder)
    failed = dataclasses.replace(lower, stats=dataclasses.replace(lower.stats, success=False))
    failed.stats.status = "Maximum_Iterations_Exceeded"
    assert not offer_jstar(failed, folder, "failed").moved
    with pytest.raises(ValueError, match="Maximum_Iterations_Exceeded"):
        store_best(failed, None, None, folder)
    other = dataclasses.replace(lower, options=OcpOptions(problem="min-jerk-fuel", delta=2.0))
    assert offer_jstar(other, folder, "another delta").reason == "not J*'s problem"
    claimed = dataclasses.replace(lower, objective=0.9 * lower.objective)  # says less than it is
    offer = offer_jstar(claimed, folder, "a wrong objective")
    assert not offer.moved and "replay" in offer.reason
    assert jstar(None, folder, solve=False).objective == previous.objective


def test_a_lower_optimum_reproduce_finds_is_the_jstar_evaluate_serves(
    optima, tmp_path, monkeypatch
):
    """``gearshift reproduce``'s fuel sweep meets a lower optimum of J*'s problem at the env's
    delta: it becomes the J* of the folder, Table 3's jerk + fuel side, and the J* that
    ``gearshift evaluate`` scores against afterwards."""
    from gearshift_cli.main import main

    previous, lower = optima
    folder = tmp_path / "jstar"
    store_best(previous, None, None, folder)
    stand_in = dataclasses.replace(previous, options=OcpOptions(problem="min-jerk"))

    class FakeOcp:
        def __init__(self, options, scenario=None):
            self.options = options

        def guess_from_solution(self, warm):
            return None

    def fake_solve(ocp, cache, warm=None, guess=None, name=None):
        if is_jstar_problem(ocp.options):
            return lower  # the sweep's point at 1/g: below the served J*
        return dataclasses.replace(stand_in, options=ocp.options, meta={"name": name})

    def fake_best(solve, starts, warm, k, jobs, log, kept):
        return stand_in, {"heuristic": stand_in}

    monkeypatch.setattr(R, "ShiftOcp", FakeOcp)
    monkeypatch.setattr(R, "cached_solve", fake_solve)
    monkeypatch.setattr(R.table3, "jerk_only_best", fake_best)
    monkeypatch.setattr(R.table3, "SHIPPED", tmp_path / "no-optima")
    monkeypatch.setattr(R, "TRADE_OFF", ())
    lines: list[str] = []
    res = R.solve_all(log=lines.append, jstar_folder=folder, cache=tmp_path / "cache")
    assert res.penalised.objective == lower.objective
    assert any("a lower optimum of J*'s problem" in line for line in lines)
    out = tmp_path / "evaluate"
    args = ["evaluate", "ocp-replay", "--scenarios", "default", "--no-plots"]
    assert main([*args, "--jstar-cache", str(folder), "--out", str(out)]) == 0
    with open(out / "results.csv", newline="") as f:
        (row,) = list(csv.DictReader(f))
    assert float(row["jstar"]) == pytest.approx(lower.objective, rel=1e-12)
