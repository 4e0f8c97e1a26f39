"""An optimum's key is what the solver sees: an edit of code that leaves the NLP as it was
re-keys nothing, an edit of a model equation re-keys every optimum."""

from __future__ import annotations

import pytest

import baselines.ocp.digest as digest
from baselines.jstar import jstar_options
from baselines.solves import solution_key
from gearshift_env.model.params import Params
from gearshift_env.model.scenario import Scenario, family_default

SCENARIOS = [Scenario(), Scenario(m_veh=35_000.0), family_default("coasting-upshift")]


def _keys() -> list[str]:
    o = jstar_options()
    return [solution_key(Params(), sc, o, o.schedule()) for sc in SCENARIOS]


@pytest.fixture
def fresh(tmp_path, monkeypatch):
    """An empty cache and no digest remembered: every key computed from the NLP built anew."""
    monkeypatch.setenv("GEARSHIFT_CACHE", str(tmp_path))
    digest.nlp_digest.cache_clear()
    yield
    digest.nlp_digest.cache_clear()


def test_an_edit_outside_the_nlps_mathematics_rekeys_nothing(fresh, monkeypatch):
    """Any edit of the code (the store, the env's bookkeeping, the heuristic, the OCP's own
    modules alike: the code digest changes) builds the NLP's functions again, which are the
    same: the same keys."""
    before = _keys()
    digest.nlp_digest.cache_clear()
    monkeypatch.setattr(digest, "code_digest", lambda *modules: "an edited checkout")
    assert _keys() == before


def test_an_edit_of_a_model_equation_rekeys_every_optimum(fresh, monkeypatch):
    import gearshift_env.model.phases as phases

    before = _keys()
    digest.nlp_digest.cache_clear()
    real = phases.road_load

    def heavier_road(w_w, p, sc, ops):  # the road load 0.1 % higher
        return 1.001 * real(w_w, p, sc, ops)

    monkeypatch.setattr(phases, "road_load", heavier_road)
    monkeypatch.setattr(digest, "code_digest", lambda *modules: "a model edit")
    after = _keys()
    assert all(a != b for a, b in zip(after, before, strict=True))


def test_the_problems_numbers_and_the_solvers_options_are_in_the_key(fresh):
    import dataclasses

    o = jstar_options()
    base = solution_key(Params(), Scenario(), o, o.schedule())
    assert solution_key(Params(), Scenario(grade=0.001), o, o.schedule()) != base
    for change in ({"tol": 1e-6}, {"hessian": "exact"}, {"delta": 1.5}):
        other = dataclasses.replace(o, **change)
        assert solution_key(Params(), Scenario(), other, other.schedule()) != base, change
    evaluated = dataclasses.replace(o, compiled=False)  # how it is evaluated: the same numbers
    assert solution_key(Params(), Scenario(), evaluated, evaluated.schedule()) == base


def test_the_grids_step_is_in_both_keys_and_the_pools_keys_hold_at_the_default():
    """An optimum for the env at 2 ms is another problem (another grid, other rate rows) in the
    optimum's key and the pool's; at the default 4 ms the pool's keys are those it shipped with."""
    import dataclasses

    from baselines.ocp import Grid
    from baselines.solves import problem_key

    o = jstar_options()
    fine = dataclasses.replace(o, grid=Grid(dt=0.002))
    assert fine.grid.intervals == (350, 150, 100, 200)
    assert solution_key(Params(), Scenario(), fine, fine.schedule()) != solution_key(
        Params(), Scenario(), o, o.schedule()
    )
    assert problem_key(Params(), Scenario(), fine) != problem_key(Params(), Scenario(), o)
    from agents.pool_data import load_pool
    from tests.root import ROOT

    assert len(load_pool(ROOT / "results" / "pool").scenarios) == 150  # each entry's key checked
