"""The figure and table writers of ``gearshift reproduce`` (on stand-in solutions)."""

from __future__ import annotations

import csv
import dataclasses
import json
import types

import numpy as np
import pytest

from baselines import figures as F
from baselines import reproduce as R
from baselines.jstar import Offer
from baselines.ocp import OcpOptions, ShiftOcp, Solution, simulate_heuristic
from baselines.ocp.nlp import NlpResult
from tests.root import ROOT


def _stand_in(problem: str, fuel_scale: float = 1.0) -> Solution:
    """A 'solution' read from a heuristic rollout (the writers only need its data)."""
    ocp = ShiftOcp(options=OcpOptions(problem=problem, compiled=False))
    t, z, u, phase = simulate_heuristic(ocp.params, ocp.scenario, ocp.schedule, ocp.options.grid.dt)
    x = ocp.guess_from_trajectory(t, z, u, phase)
    res = NlpResult(
        x, np.zeros(len(ocp.nlp.lbg)), np.zeros_like(x), 1.0, "Solve_Succeeded", True, 1, 0.0, 0.0
    )
    sol = ocp._solution(res)
    sol.stats.success = True
    for p in sol.phases:  # a different fuel use per phase, to check Table 3's arithmetic
        p.fuel *= fuel_scale
    return sol


@pytest.fixture(scope="module")
def results() -> F.Results:
    jerk_only = _stand_in("min-jerk")
    with_fuel = _stand_in("min-jerk-fuel", fuel_scale=0.9)
    return F.Results(
        min_time=_stand_in("min-time"),
        min_jerk=jerk_only,
        fuel={F.TABLE3_DELTA: with_fuel, 3.0: with_fuel},
        trade_off=[(0.5, jerk_only)],
        first_min_jerk=jerk_only,
        penalised=with_fuel,
        matched=(3.0, with_fuel),
    )


def test_every_figure_writes_a_png_and_a_csv(results, tmp_path):
    F.fig4_kappa(tmp_path, results.min_jerk.params)
    F.fig6_trade_off(tmp_path, results)
    F.fig7_fuel_penalty(tmp_path, results)
    F.write_table3(tmp_path, results)
    phases = F.write_table3_phases(tmp_path, results)
    F.fig8_energy(tmp_path, results)
    F.fig9_transients(tmp_path, results)
    F.fig10_torques(tmp_path, results)
    stems = [
        "fig4_kappa",
        "fig6_trade_off",
        "fig7_fuel_penalty",
        "table3",
        "fig8_energy",
        "fig9_transients",
        "fig10_torques",
    ]
    for stem in stems:
        assert (tmp_path / f"{stem}.png").stat().st_size > 1000
        with open(tmp_path / f"{stem}.csv") as f:
            rows = list(csv.reader(f))
        assert len(rows) > 2 and all(len(r) == len(rows[0]) for r in rows), stem
    assert not list(tmp_path.glob("*.tmp*"))
    # where the fuel goes: one row per phase of the jerk-only, the delta = 1/g and the matched
    assert len(phases) == 3 * 4 and (tmp_path / "table3_phases.csv").stat().st_size > 500
    assert all(r["indicated_work_kJ"] > r["engine_work_kJ"] for r in phases)


def test_table3_is_the_change_per_phase_and_in_total(results, tmp_path):
    rows = F.write_table3(tmp_path, results)
    assert [r[0] for r in rows] == list(F.PAPER_TABLE3)
    for r in rows:
        assert r[1] == pytest.approx(-10.0)  # every phase burns 0.9 x the fuel
        assert r[3] == pytest.approx(-10.0)  # at the matched delta too
        assert (r[5], r[6]) == F.PAPER_TABLE3[r[0]]
    a, b = results.min_jerk, results.penalised
    assert rows[-1][2] == pytest.approx(100 * (b.jerk / a.jerk - 1))
    unmatched = dataclasses.replace(results, matched=None)
    rows = F.write_table3(tmp_path, unmatched)
    assert all(np.isnan(r[3]) and np.isnan(r[4]) and np.isfinite(r[1]) for r in rows)


def test_fig4_kappa_is_one_in_the_gap_and_small_past_the_contacts(results, tmp_path):
    F.fig4_kappa(tmp_path, results.min_jerk.params)
    data = np.loadtxt(tmp_path / "fig4_kappa.csv", delimiter=",", skiprows=1)
    theta, soft, sharp = data.T
    half = np.deg2rad(20.0) / 2
    assert sharp[np.abs(theta) < 0.5 * half].min() > 0.999
    assert sharp[np.abs(theta) > 1.05 * half].max() < 1e-6
    assert soft[np.abs(theta) > 1.05 * half].max() > sharp[np.abs(theta) > 1.05 * half].max()
    assert dataclasses.replace(results.min_jerk.params.backlash).psi1 == 1000.0


def test_table3_compares_the_best_known_optima(monkeypatch, tmp_path):
    """Table 3's jerk-only side is the multistart's best (``table3.jerk_only_best``, given the
    shipped optimum and J* to warm-start from), the fuel sweep continues from it, a sweep
    point of less jerk is solved back to a lower jerk-only reference and the sweep runs again
    from that, and at delta = 1/g the jerk + fuel side is J* where J* is lower."""
    base = _stand_in("min-jerk")
    calls: list[tuple[str, str | None]] = []
    given: list[list[str]] = []

    class FakeOcp:
        def __init__(self, options, scenario=None):
            self.options = options

        def guess_from_solution(self, warm):
            return None

    def named(name, scale, options=None):
        sol = dataclasses.replace(base, meta={"name": name}, options=options or base.options)
        sol.phases = [dataclasses.replace(p, jerk=scale * p.jerk) for p in base.phases]
        sol.objective = sol.jerk
        return sol

    def fake_solve(ocp, folder, warm=None, guess=None, name=None):
        calls.append((name, warm.meta.get("name") if warm is not None else None))
        scale = 2.0
        if name.startswith("fuel-0.3-from-") and warm.meta["name"] != "back":
            scale = 0.8  # below the multistart's best: solved back from
        if name.startswith("min-jerk-from-fuel-0.3-"):
            return named("back", 0.5, ocp.options)
        return named(name, scale, ocp.options)

    def fake_best(solve, folder, warm, k, jobs, log, kept):
        given.append(sorted(warm))
        best = named("multistart-best", 1.0)
        return best, {"multistart-best": best, "heuristic": named("heuristic", 1.5)}

    jstar = named("jstar", 0.1, OcpOptions(problem="min-jerk-fuel", delta=F.TABLE3_DELTA))
    monkeypatch.setattr(R, "ShiftOcp", FakeOcp)
    monkeypatch.setattr(R, "cached_solve", fake_solve)
    monkeypatch.setattr(R, "jstar", lambda scenario, folder, solve: jstar)
    offered: list[str] = []

    def offer(sol, folder, found_by):
        offered.append(found_by)
        return Offer(False, sol.objective, jstar.objective, "not lower")

    monkeypatch.setattr(R, "offer_jstar", offer)
    monkeypatch.setattr(R.table3, "jerk_only_best", fake_best)
    monkeypatch.setattr(R.table3, "SHIPPED", tmp_path / "no-optima")
    res = R.solve_all(log=lambda s: None, cache=tmp_path)
    assert given == [["jstar"]]  # no shipped optimum in this folder: J* alone warm-starts
    first = min(F.FUEL_WEIGHTS)
    sweeps = [warm for name, warm in calls if name.startswith(f"fuel-{first:g}-from-")]
    assert sweeps == ["multistart-best", "back"]  # the sweep again from the lower reference
    refs = [named("multistart-best", 1.0), named("back", 0.5, OcpOptions(problem="min-jerk"))]
    assert res.min_jerk.meta["name"] == "back"
    assert res.min_jerk.meta["certificate"]["best_start"] == "back-from-fuel-0.3"
    assert res.first_min_jerk.meta["name"] == "heuristic"  # the plan's start from its guess
    assert all(s.meta["name"].endswith(R.table3.tag(res.min_jerk)) for s in res.fuel.values())
    assert res.penalised is jstar
    # every solve of J*'s problem (the sweep's points at 1/g, one a reference) is offered
    assert offered == [f"gearshift reproduce: fuel-1-from-{R.table3.tag(s)}" for s in refs]
    assert list(res.near) == ["best"]  # the others lie more than 2 % above the reference
    assert res.matched is None  # every sweep point has twice the reference's jerk


class _Point:
    """A stand-in optimum of the fuel sweep: its jerk, its solve's success, its meta."""

    def __init__(self, jerk: float, success: bool = True) -> None:
        self.jerk, self.meta = jerk, {}
        self.phases = [types.SimpleNamespace(z=np.array([jerk]), u=np.zeros(1))]
        self.stats = dataclasses.make_dataclass("S", [("success", bool)])(success)


def test_the_delta_continuation_lands_on_the_papers_jerk_change():
    """Bracketed on the sweep, bisected in log delta, each solve warm-started from the
    bracket's lower end: the total jerk change lands within the tolerance of +0.29 %."""
    from baselines import table3 as T

    ref = _Point(1.0)

    def change(delta: float) -> float:  # a smooth, rising jerk change [%]
        return 0.1 * np.log1p(delta)

    warm: list[float] = []

    def solve(name, options, start):
        warm.append(start.delta)
        p = _Point(1.0 + change(options.delta) / 100)
        p.delta = options.delta
        return p

    sweep = {}
    for d in (0.3, 1.0, 3.0, 10.0, 30.0):
        sweep[d] = _Point(1.0 + change(d) / 100)
        sweep[d].delta = d
    delta, sol = T.matched(solve, ref, sweep)
    assert abs(T.d_jerk(sol, ref) - T.PAPER_DJERK) <= T.MATCH_TOL
    assert delta == pytest.approx(np.expm1(T.PAPER_DJERK / 0.1), rel=0.05)
    assert sol.meta["matched"]["within_tol"]
    lo, hi = sol.meta["matched"]["bracket"]
    assert 10.0 <= lo < delta * 1.001 and delta * 0.999 < hi <= 30.0
    assert all(10.0 <= w < 30.0 for w in warm)  # from the lower end, inside the bracket


def test_the_delta_continuation_says_when_it_cannot_match():
    from baselines import table3 as T

    ref = _Point(1.0)
    flat = {d: _Point(1.0001) for d in (1.0, 3.0, 10.0)}
    assert T.matched(lambda *a: _Point(1.0001), ref, flat) is None  # never reaches +0.29 %
    jump = {1.0: _Point(1.0), 10.0: _Point(1.01)}  # the path jumps from 0 to +1 %

    def solve(name, options, start):
        return _Point(1.0 if options.delta < 5.0 else 1.01)

    _, sol = T.matched(solve, ref, jump)
    assert not sol.meta["matched"]["within_tol"]
    assert 4.9 < sol.meta["matched"]["bracket"][0] < 5.0 < sol.meta["matched"]["bracket"][1]


OPTIMA = ROOT / "results" / "reproduce" / "optima"


def test_the_shipped_table3_optima_meet_the_papers_trade_and_replay_within_1_percent():
    """The shipped Table 3 optima (``gearshift reproduce --out results/reproduce``) are the
    current code's; the matched jerk + fuel optimum lies within 0.02 points of the paper's
    +0.29 % total jerk change over the jerk-only best; both close the lash at the same node as
    J*; each replays in its env within 1 % of its cost; the committed table is theirs."""
    from baselines import table3 as T
    from baselines.expert import replay_cost
    from baselines.jstar import jstar
    from baselines.ocp.closure import closure_node

    kept, kept_match = T.shipped(OPTIMA, T.JERK_ONLY), T.shipped(OPTIMA, T.MATCHED)
    assert kept is not None and kept_match is not None, "gearshift reproduce --out results/..."
    (jerk_only, current), (at_match, current_too) = kept, kept_match
    assert current and current_too  # the current code's (a rerun reads them as they are)
    assert abs(T.d_jerk(at_match, jerk_only) - T.PAPER_DJERK) <= 0.02
    penalised = jstar(None, ROOT / "results" / "jstar", solve=False)
    nodes = {closure_node(s) for s in (jerk_only, at_match, penalised)}
    assert len(nodes) == 1, nodes
    for sol in (jerk_only, at_match):
        assert sol.stats.success, sol.stats.status
        replay = replay_cost(sol)
        assert replay["success"] and replay["within_tolerance"], replay
        assert abs(replay["relative"]) < 0.01, replay
    with open(ROOT / "results" / "reproduce" / "table3.csv") as f:
        rows = {r["phase"]: r for r in csv.DictReader(f)}
    summary = json.loads((ROOT / "results" / "reproduce" / "summary.json").read_text())
    side = summary["table3_optima"]["penalised"]
    assert side["objective"] <= penalised.objective * (1 + 1e-9)  # J*, or one below it
    at_env = (
        F.table3_cells(jerk_only, penalised) if side["objective"] == penalised.objective else []
    )
    for k, (label, fuel, jerk) in enumerate(F.table3_cells(jerk_only, at_match)):
        row = {key: float(v) for key, v in rows[label].items() if key != "phase"}
        assert (row["matched_d_fuel_pct"], row["matched_d_jerk_pct"]) == pytest.approx(
            (fuel, jerk), abs=1e-6
        )
        if at_env:
            assert (row["d_fuel_pct"], row["d_jerk_pct"]) == pytest.approx(at_env[k][1:], abs=1e-6)


def test_the_continuation_returns_the_sweep_of_the_reference_it_returns():
    """Where every sweep has a point of less jerk and every solve back improves, the last
    reference solved back (``rounds`` of them) still gets its own sweep."""
    from baselines import table3 as T

    def point(jerk: float) -> _Point:
        p = _Point(jerk)
        p.objective = jerk
        return p

    def solve(name, options, start):
        if options.problem == "min-jerk":
            return point(start.jerk * 0.9)  # solved back: lower than the reference
        return point(start.jerk * 0.99 if start.meta.get("ref") else start.jerk)

    def mark(p):
        p.meta["ref"] = True
        return p

    ref = mark(point(1.0))
    calls = []

    def solve_marked(name, options, start):
        calls.append(name)
        out = solve(name, options, start)
        return mark(out) if options.problem == "min-jerk" else out

    final, sweep = T.continuation(solve_marked, ref, [1.0, 3.0], lambda s: None, rounds=2)
    assert final.jerk == pytest.approx(0.99 * 0.9 * 0.99 * 0.9)  # two references solved back
    assert all(name.endswith(T.tag(final)) for name in calls[-2:])  # the last sweep is its own
    assert sweep[1.0].jerk == pytest.approx(0.99 * final.jerk)
