"""The figure and table writers of ``gearshift reproduce`` (on stand-in solutions)."""

from __future__ import annotations

import csv
import dataclasses

import numpy as np
import pytest

from baselines import figures as F
from baselines import reproduce as R
from baselines.ocp import DT, OcpOptions, ShiftOcp, Solution, simulate_heuristic
from baselines.ocp.nlp import NlpResult


def _stand_in(problem: str, fuel_scale: float = 1.0) -> Solution:
    """A 'solution' read from a heuristic rollout (the writers only need its data)."""
    ocp = ShiftOcp(options=OcpOptions(problem=problem, compiled=False))
    t, z, u, phase = simulate_heuristic(ocp.params, ocp.scenario, ocp.schedule, DT)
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
    )


def test_every_figure_writes_a_png_and_a_csv(results, tmp_path):
    F.fig4_kappa(tmp_path, results.min_jerk.params)
    F.fig6_trade_off(tmp_path, results)
    F.fig7_fuel_penalty(tmp_path, results)
    F.table3(tmp_path, results)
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


def test_table3_is_the_change_per_phase_and_in_total(results, tmp_path):
    rows = F.table3(tmp_path, results)
    assert [r[0] for r in rows] == list(F.PAPER_TABLE3)
    for r in rows:
        assert r[1] == pytest.approx(-10.0)  # every phase burns 0.9 x the fuel
        assert (r[3], r[4]) == F.PAPER_TABLE3[r[0]]
    a, b = results.min_jerk, results.fuel[F.TABLE3_DELTA]
    assert rows[-1][2] == pytest.approx(100 * (b.jerk / a.jerk - 1))


def test_fig4_kappa_is_one_in_the_gap_and_small_past_the_contacts(results, tmp_path):
    F.fig4_kappa(tmp_path, results.min_jerk.params)
    data = np.loadtxt(tmp_path / "fig4_kappa.csv", delimiter=",", skiprows=1)
    theta, soft, sharp = data.T
    half = np.deg2rad(20.0) / 2
    assert sharp[np.abs(theta) < 0.5 * half].min() > 0.999
    assert sharp[np.abs(theta) > 1.05 * half].max() < 1e-6
    assert soft[np.abs(theta) > 1.05 * half].max() > sharp[np.abs(theta) > 1.05 * half].max()
    assert dataclasses.replace(results.min_jerk.params.backlash).psi1 == 1000.0


def test_the_jerk_only_reference_is_the_lowest_found(monkeypatch, tmp_path):
    """The sweep solves min-jerk again from the penalised optimum of least jerk, and takes it
    as Table 3's reference where it beats the solve from the heuristic guess."""
    base = _stand_in("min-jerk")
    jerk_of = {"min-jerk": 3.0, "fuel-0.3": 1.0, "min-jerk-from-fuel-0.3": 0.5}
    calls: list[tuple[str, str | None]] = []

    class FakeOcp:
        def __init__(self, options, scenario=None):
            self.options = options

        def guess_from_solution(self, warm):
            return None

    def fake_solve(ocp, folder, warm=None, guess=None, name=None):
        calls.append((name, warm.meta.get("name") if warm is not None else None))
        sol = dataclasses.replace(base, meta={"name": name}, options=ocp.options)
        scale = jerk_of.get(name, 2.0)
        sol.phases = [dataclasses.replace(p, jerk=scale * p.jerk) for p in base.phases]
        sol.objective = sol.jerk
        return sol

    monkeypatch.setattr(R, "ShiftOcp", FakeOcp)
    monkeypatch.setattr(R, "cached_solve", fake_solve)
    res = R.solve_all(tmp_path, log=lambda s: None)
    assert ("min-jerk-from-fuel-0.3", "fuel-0.3") in calls
    assert res.min_jerk.meta["name"] == "min-jerk-from-fuel-0.3"
    assert res.first_min_jerk.meta["name"] == "min-jerk"
