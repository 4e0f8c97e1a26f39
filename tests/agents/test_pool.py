"""The pool of optima (``agents.pool``) and the base policy interpolated from it
(``agents.interpolated``): the shipped pool's entries and a one-point build."""

from __future__ import annotations

import dataclasses
import json

import gymnasium as gym
import numpy as np
import pytest

import gearshift_env  # noqa: F401
from agents import pool as P
from agents import pool_data as D
from agents.interpolated import BatchedPoolPolicy, PoolPolicy, batched_state, interpolate, weights
from agents.protocol import scenarios as protocol_scenarios
from gearshift_env.model.scenario import scenario_numbers, scenario_of
from tests.root import ROOT

SHIPPED = ROOT / "results" / "pool"


@pytest.fixture(scope="module")
def pool():
    return D.load_pool(SHIPPED)


def test_the_points_cover_the_ranges_and_leave_out_the_evaluation_scenarios():
    points = P.pool_points(8)
    names = [n for n, _ in points]
    assert len(set(names)) == len(names)
    assert {n.split("-")[0] for n in names} == {"train", "corner", "face"}
    evaluation = {tuple(scenario_numbers(sc)) for _, sc in protocol_scenarios("all")}
    assert not evaluation & {tuple(scenario_numbers(sc)) for _, sc in points}
    coords = np.array([D.unit(sc) for _, sc in points])
    assert coords.min() == pytest.approx(0.0) and coords.max() == pytest.approx(1.0)
    parent = P.continuation_tree(points)
    assert set(parent) == set(names)
    seen = {P.ROOT}
    for layer in P.layers(parent):  # every point's parent is solved before it
        assert all(parent[n] in seen for n in layer)
        seen |= set(layer)


def test_shipped_entries_replay_within_one_percent_of_their_optimum_in_one_mode(pool):
    assert len(pool) >= 8
    np.testing.assert_allclose(pool.replay_J, pool.objective, rtol=1e-2)
    assert D.check_replays(pool) == []  # the env today drives each nominal to its recorded J
    traverse = np.flatnonzero(pool.phase == 2)
    for name, sc, x in zip(pool.names, pool.scenarios, pool.x, strict=True):
        closed = D.closure_steps(pool.phase, x, sc)
        assert np.all(closed >= traverse[-1]), f"{name} closes the lash at {closed}, too early"


def test_the_base_at_a_pool_point_is_that_points_optimum(pool):
    i = len(pool) // 2
    env = gym.make("Gearshift-v0", scenario=dataclasses.asdict(pool.scenarios[i]))
    policy = PoolPolicy(env, pool)
    _, info = env.reset(seed=0)
    actions = []
    while True:
        actions.append(policy(info))
        _, _, terminated, truncated, info = env.step(actions[-1])
        if terminated or truncated:
            break
    np.testing.assert_allclose(np.array(actions), pool.action[i], atol=1e-6)
    assert info["shift"]["J"] == pytest.approx(pool.replay_J[i], rel=1e-9)


def test_the_interpolation_carries_a_linear_field_exactly(pool):
    rng = np.random.default_rng(0)
    slope = rng.normal(size=4)
    field = pool.coords @ slope + 3.0
    for q in rng.uniform(0.1, 0.9, size=(5, 4)):
        idx, coef = weights(pool.coords, q, k=12)  # the local linear fit (not the default)
        assert coef.sum() == pytest.approx(1.0)
        assert coef @ field[idx] == pytest.approx(q @ slope + 3.0, rel=1e-2)


def test_the_states_interpolate_relative_to_their_scenario(pool):
    from agents.interpolated import (
        Interpolator,
        relative_jacobian,
        relative_states,
        scale_of,
    )
    from gearshift_env.model import state as S

    i = len(pool) // 3
    sc = pool.scenarios[i]
    ratio, half, half0 = scale_of(sc)
    assert ratio == pytest.approx(sc.w_e0 / 146.6246256369727)  # the engine speed's
    x = pool.x[i]
    rel = relative_states(x, ratio, half, half0)
    np.testing.assert_allclose(rel[:, S.W_W], x[:, S.W_W] / ratio)
    twist = x[:, S.TH_TW] - x[:, S.TH_BL]  # the shaft's torque goes with the speeds
    np.testing.assert_allclose(rel[:, S.TH_TW] - rel[:, S.TH_BL], twist / ratio, atol=1e-15)
    contact = np.abs(x[:, S.TH_BL]) > half
    assert contact.any() and (~contact).any()
    np.testing.assert_allclose(  # the contact at the default's half gap, the gap scaled to it
        np.abs(rel[contact, S.TH_BL]) - half0, np.abs(x[contact, S.TH_BL]) - half, atol=1e-15
    )
    np.testing.assert_allclose(rel[~contact, S.TH_BL], x[~contact, S.TH_BL] * half0 / half)
    step = 1e-7 * np.maximum(np.abs(x[10]), 1.0)  # the Jacobian is the map's
    numeric = [
        (relative_states(x[10] + e, *scale_of(sc)) - rel[10]) / h
        for e, h in zip(np.diag(step), step, strict=True)
    ]
    np.testing.assert_allclose(
        relative_jacobian(x[10], *scale_of(sc)), np.array(numeric).T, atol=1e-6
    )
    nominal = Interpolator(pool).nominal(sc)  # at a pool point: that point's own
    np.testing.assert_allclose(nominal.x, rel, rtol=1e-12)
    for k in (0, 150, 250, 399):
        np.testing.assert_allclose(nominal.label(k, x[k]), pool.action[i][k], atol=1e-6)
    open_loop = Interpolator(pool, feedback=0.0).nominal(sc)
    off = pool.x[i][7] * 1.01
    np.testing.assert_allclose(open_loop.label(7, off), pool.action[i][7], atol=1e-7)
    bad_options = ({"k": 0}, {"feedback": -1.0}, {"metric": (1, 1, 1)}, {"metric": (1, 1, 0, 1)})
    for bad in bad_options:
        with pytest.raises(ValueError):
            Interpolator(pool, **bad)


def test_the_metric_picks_the_neighbour_nearest_along_its_heavy_coordinate(pool):
    from agents.interpolated import Interpolator

    q = np.array([0.5, 0.5, 0.5, 0.37])  # no two points share this start speed
    along = np.argmin(np.abs(pool.coords[:, 3] - q[3]))  # nearest in the start speed alone
    plain = np.argmin(np.linalg.norm(pool.coords - q, axis=1))
    assert along != plain  # the shipped pool has these two apart
    assert Interpolator(pool, metric=(1.0, 1.0, 1.0, 1.0)).weights(q)[0][0] == plain
    assert Interpolator(pool, metric=(1e-3, 1e-3, 1e-3, 1.0)).weights(q)[0][0] == along


def test_the_array_base_gives_the_per_env_actions_on_a_batch(pool):
    venv = gym.make_vec(
        "GearshiftRandom-v0", 6, vectorization_mode="vector_entry_point", scenario_pool=16
    ).unwrapped
    base = BatchedPoolPolicy(venv, pool)
    rng = np.random.default_rng(1)
    _, info = venv.reset(seed=3)
    form = venv.template.base_scenario.form
    nominals: dict[tuple[float, ...], object] = {}  # one interpolation per scenario drawn
    for step in range(120):
        actions = base(info)
        x = batched_state(info)
        for i in range(venv.num_envs):
            drawn = tuple(venv.scenarios[i].tolist())
            if drawn not in nominals:
                nominals[drawn] = interpolate(pool, scenario_of(list(drawn), form))
            nominal = nominals[drawn]
            k = round(info["time"][i] / venv.dt)
            np.testing.assert_allclose(actions[i], nominal.label(k, x[i]), atol=1e-6)
        noisy = np.clip(actions + 0.02 * rng.normal(size=actions.shape), -1, 1)
        _, _, _, _, info = venv.step(noisy.astype(np.float32))
        assert step < 119 or np.any(info["time"] > 0)


def test_a_zero_residual_on_the_pool_base_is_the_base(pool):
    from agents.residual import ResidualVecEnv
    from agents.vec_env import GearshiftSb3VecEnv

    i = len(pool) // 3
    scenario = dataclasses.asdict(pool.scenarios[i])
    venv = ResidualVecEnv(GearshiftSb3VecEnv("Gearshift-v0", 1, scenario=scenario), pool=pool)
    venv.seed(0)
    venv.reset()
    while True:
        _, _, dones, infos = venv.step(np.zeros((1, 3)))
        if dones[0]:
            break
    assert infos[0]["shift"]["J"] == pytest.approx(pool.replay_J[i], rel=1e-9)


def test_moving_the_end_to_the_scenarios_target_lowers_the_cost_where_the_load_differs(pool):
    """train-110 from the other points (its nearest on another grade and mass): the nominal
    moved to its own target steady state over the acceleration phase meets the final
    conditions that the neighbour's end misses."""
    from agents.interpolated import Interpolator, run_base, target_of

    i = pool.names.index("train-110")
    sc = pool.scenarios[i]
    others = pool.without([j for j in range(len(pool)) if j != i])
    env = gym.make("Gearshift-v0", scenario=dataclasses.asdict(sc))
    moved, kept = Interpolator(others), Interpolator(others, target=False)
    np.testing.assert_allclose(
        moved.nominal(sc).x[-1],
        kept.nominal(sc).x[-1] + moved.offset(sc, *moved.weights(pool.coords[i]))[:12],
    )
    assert moved.nominal(sc).x[0] == pytest.approx(kept.nominal(sc).x[0])  # the start is kept
    assert not target_of(sc).flags.writeable  # a cached target cannot be changed by a caller
    j_moved, j_kept = run_base(env, moved)["J"], run_base(env, kept)["J"]
    assert j_moved < 0.5 * j_kept


def test_bad_pools_are_refused(tmp_path, pool):
    with pytest.raises(ValueError, match="no pool entry"):
        D.load_pool(tmp_path)
    name = next(SHIPPED.glob("point-*.npz")).name
    for suffix in ("", ".sha256.json"):
        (tmp_path / (name + suffix)).write_bytes((SHIPPED / (name + suffix)).read_bytes())
    assert len(D.load_pool(tmp_path)) == 1
    data = bytearray((tmp_path / name).read_bytes())
    data[len(data) // 2] ^= 0xFF
    (tmp_path / name).write_bytes(bytes(data))
    with pytest.raises(Exception, match="checksum"):
        D.load_pool(tmp_path)


def test_smoothing_continues_a_point_from_its_lowest_settled_neighbour():
    """Eight points on a line of masses: a point with a neighbour (of its 4 nearest) below 2/3
    of its J* is continued from the lowest of them that is not itself continued again; a
    neighbour once tried is not tried again."""
    import dataclasses as dc

    from gearshift_env.model.scenario import Scenario

    masses = [30_000.0 + 1_000.0 * i for i in range(8)]
    named = {f"p{i}": dc.replace(Scenario(), m_veh=m) for i, m in enumerate(masses)}
    cost = [10.0, 10.5, 30.0, 11.0, 11.5, 12.0, 40.0, 12.5]
    rows = {
        n: {"kept": "continued", "objective": c, "tried": {"continued": {}}}
        for n, c in zip(named, cost, strict=True)
    }
    assert P.smoothing(rows, named) == {"p2": ("p0",), "p6": ("p3",)}
    rows["p2"]["tried"]["from p0"] = {}
    rows["p2"]["objective"] = 25.0  # still far above p0, which it was continued from
    assert P.smoothing(rows, named) == {"p6": ("p3",)}
    rows["p6"]["objective"] = 12.0
    rows["p2"]["objective"] = 12.0
    assert P.smoothing(rows, named) == {}


@pytest.mark.slow  # a continuation solve on Ray, 1 min
def test_a_one_point_build_continues_from_the_default_and_resumes(tmp_path, monkeypatch):
    points = [p for p in P.pool_points(0) if p[0] == "face-backlash_deg-lo"]
    rows = P.build_pool(tmp_path / "pool", points, tmp_path / "solves", cold=False, cpus=1)
    (row,) = rows
    assert row["kept"] == "continued" and row["parent"] == P.ROOT
    built = D.load_pool(tmp_path / "pool")
    assert built.replay_J[0] == pytest.approx(row["objective"], rel=1e-2)
    assert (
        D.closure_steps(built.phase, built.x[0], built.scenarios[0])[0]
        >= np.flatnonzero(built.phase == 2)[-1]
    )

    def no_solve(*args, **kwargs):
        raise AssertionError("a stored point was solved again")

    monkeypatch.setattr(P, "cached_solve", no_solve)
    again = P.build_pool(tmp_path / "pool", points, tmp_path / "solves", cold=False, cpus=1)
    assert json.dumps(again, sort_keys=True) == json.dumps(rows, sort_keys=True)


def test_dagger_rounds_on_a_tiny_pool_fit_the_states_the_learner_visits(tmp_path, pool):
    """Each round's refit lowers the loss on the states that round added (in the second round,
    the learner's own states: what DAgger adds to behaviour cloning), the second round lowers
    the validation points' loss the first left, and every round is scored on them."""
    from agents.config import PoolDaggerConfig
    from agents.evaluate import load_policy, run_episode
    from agents.pool_dagger import pool_dagger, save_run

    near = np.linalg.norm(
        pool.coords - pool.coords[pool.names.index("face-backlash_deg-lo")], axis=1
    )
    tiny = pool.without(np.argsort(near)[:8])
    config = PoolDaggerConfig(rounds=2, updates=200, batch=512, validation=0.25, hidden=(32, 32))
    learner, history, names = pool_dagger(tiny, config)
    assert [h["round"] for h in history] == [-1, 0, 1]
    # measured: 0.45 after the first round (the expert's states), 0.27 after the second
    assert history[2]["val_loss"] < 0.8 * history[1]["val_loss"]
    assert len(names["validation"]) == 2 and not set(names["train"]) & set(names["validation"])
    for h in history[1:]:
        assert h["loss_new_after"] < h["loss_new_before"]
        assert np.isfinite(h["val_loss"]) and 0.0 <= h["val_success"] <= 1.0
    # one rollout per training point and round (a noisy shift that fails ends early)
    assert 0 < history[1]["samples"] < history[-1]["samples"] <= 2 * 6 * len(tiny.phase)
    # the run folder is a policy of the protocol: the pool's base and the learned residual
    save_run(tmp_path / "run", learner, config, SHIPPED, history, names)
    spec = load_policy(str(tmp_path / "run"))
    env = gym.make("Gearshift-v0", scenario=dataclasses.asdict(tiny.scenarios[0]))
    assert np.isfinite(run_episode(env, spec.make(env, None)).summary["J"])
