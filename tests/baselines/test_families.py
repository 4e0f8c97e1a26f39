"""The shift families beyond the paper's up-shift: a down-shift under traction and an up-shift
while coasting downhill (one model, one phase table; the family is a scenario key)."""

import json
import warnings

import gymnasium as gym
import numpy as np
import pytest

import gearshift_env  # noqa: F401
from baselines.heuristic import Gains, HeuristicPolicy
from gearshift_env.env import FAMILY_RANGES, draw_feasible
from gearshift_env.model import state as S
from gearshift_env.model.params import Params
from gearshift_env.model.phases import PHASES, Phase, rhs
from gearshift_env.model.scenario import FAMILIES, Scenario, family_default
from gearshift_env.ops import FLOAT
from gearshift_env.steady import shift_boundary
from tests.root import ROOT

IDS = {"upshift": "Gearshift-v0", "downshift": "GearshiftDown-v0"}
IDS["coasting-upshift"] = "GearshiftCoasting-v0"
TUNED = ROOT / "results" / "heuristic" / "heuristic-tuned.json"
RATE_SCALE = np.array([1.0, 1e5, 1e5, 1e4, 1.0, 1.0, 1.0, 1.0])  # w_e .. w_w


def _scaled_rates(phase, z, u, p, sc):
    zdot = np.array(rhs(PHASES[phase], z.tolist(), u.tolist(), p, sc, FLOAT))
    return np.abs(zdot[:8]) / RATE_SCALE


@pytest.mark.parametrize("family", FAMILIES)
def test_start_and_target_are_steady_across_the_family_ranges(family):
    """Default and six random scenarios of each family: every scaled rate below 1e-8 at the
    start (old gear) and the target (new gear), the lash at the family's drive-side contact."""
    p = Params()
    rng = np.random.default_rng(7)
    base = family_default(family)
    boundaries = [(base, shift_boundary(p, base))] + [
        draw_feasible(rng, FAMILY_RANGES[family], base, lambda sc: (sc, shift_boundary(p, sc)))
        for _ in range(6)
    ]
    for sc, b in boundaries:
        for phase, point in ((Phase.TORQUE, b.start), (Phase.ACCEL, b.target)):
            assert np.max(_scaled_rates(phase, point.z, point.u, p, sc)) < 1e-8, (sc, phase)
            assert sc.drive * point.z[S.TH_BL] >= sc.beta(p) / 2.0
            assert point.u[S.U_MF] >= 0.0 and point.u[S.P_GEN] == 0.0
        up = b.target.z[S.W_E] < b.start.z[S.W_E]
        assert up == (family != "downshift")


@pytest.mark.parametrize("family", FAMILIES)
def test_heuristic_completes_each_family_crossing_the_lash_its_way(family):
    """The tuned heuristic completes a shift of every family; in the traverse the lash moves
    from -0.6 drive beta/2 toward the drive side (up in traction, down coasting) and closes."""
    gains = Gains.from_dict(json.loads(TUNED.read_text())["gains"])
    env = gym.make(IDS[family], backend="reference")
    policy = HeuristicPolicy(env, gains)
    _, info = env.reset()
    sc, p = env.unwrapped.sim.scenario, env.unwrapped.params
    assert sc.family == family
    lash = []
    while True:
        _, _, terminated, truncated, info = env.step(policy(info))
        if info["phase"] == "backlash traverse":
            lash.append(info["state"]["theta_bl"] / (sc.beta(p) / 2.0))
        if terminated or truncated:
            break
    assert info["shift"]["success"], info["shift"]["reason"]
    assert info["shift"]["J"] < 500.0  # the untuned rules ring the shaft: J ~ 5e4 .. 5e5
    side = np.asarray(lash) * sc.drive  # > 0 on the drive side
    assert side[0] < -0.5 and side[-1] >= 0.98  # from the far side of the gap to the contact
    assert np.count_nonzero(np.diff(np.sign(side))) == 1  # crossed once, not rattled back


@pytest.mark.parametrize("env_id", ["GearshiftDown-v0", "GearshiftCoasting-v0"])
def test_check_env_is_silent_for_each_family(env_id):
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(env_id)
        check_env(env.unwrapped)
        venv = gym.make_vec(env_id, num_envs=3, vectorization_mode="vector_entry_point")
        venv.reset(seed=0)
        venv.step(venv.action_space.sample())


@pytest.mark.parametrize(
    ("env_id", "kwargs", "field"),
    [
        ("GearshiftDown-v0", {"scenario": {"i_g1": 5.5857, "i_g2": 4.3982}}, "i_g2"),
        ("Gearshift-v0", {"scenario": {"i_g1": 4.3982, "i_g2": 5.5857}}, "i_g2"),
        ("GearshiftCoasting-v0", {"scenario": {"grade": 0.01}}, "grade"),
        ("Gearshift-v0", {"scenario": {"grade": -0.031}}, "grade"),
        ("GearshiftCoasting-v0", {"scenario": {"grade": -0.06}}, "grade"),
        ("GearshiftDown-v0", {"scenario": {"family": "upshift"}}, "family"),
        ("Gearshift-v0", {"family": "sideways"}, "family"),
    ],
)
def test_a_scenario_mixing_the_families_names_the_field(env_id, kwargs, field):
    """Bad input: a clear ValueError naming the field, and no model warning leaks."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match=f"invalid scenario {field} ="):
            gym.make(env_id, **kwargs)


def test_too_steep_for_coasting_says_how_steep_it_may_be():
    with pytest.raises(ValueError, match=r"down to grade = -0\.03\d+ only"):
        shift_boundary(Params(), Scenario(family="coasting-upshift", grade=-0.05))


FAMILY_OPTIMA = ROOT / "results" / "families"


def test_shipped_family_optima_are_current_and_replay_in_their_env_within_1_percent():
    """Each optimum of results/families (``gearshift reproduce --family``) is the current code's
    (its key found), and its replay in the family's env lands on the OCP's cost within 1 %,
    the shift completed within tolerance."""
    from baselines.expert import replay_cost
    from baselines.ocp import load_solution
    from baselines.solves import cached_solution

    paths = sorted(FAMILY_OPTIMA.glob("*/solutions/*.npz"))
    assert {load_solution(p).scenario.family for p in paths} >= {"downshift"}
    for path in paths:
        sol = load_solution(path)
        name = path.stem.rpartition("-")[0]
        current = cached_solution(sol.params, sol.scenario, sol.options, path.parent, name)
        assert current is not None, f"{path} is stale: gearshift refresh {path.parent}"
        assert sol.stats.success, sol.stats.status
        if sol.options.problem == "min-time":
            continue  # its phases end off the env's step grid (replay_cost)
        replay = replay_cost(sol)
        assert replay["success"] and replay["within_tolerance"], path.name
        assert abs(replay["relative"]) < 0.01, (path.name, replay)


@pytest.mark.parametrize("family", ["downshift", "coasting-upshift"])
def test_each_family_has_a_shipped_multistart_jstar_that_replays_within_1_percent(family):
    """The J* of each family's default (a multistart's best, results/jstar) is the current
    code's, carries its certificate, and its replay in the family's env lands within 1 %."""
    from baselines.expert import replay_cost
    from baselines.jstar import jstar

    sol = jstar(family_default(family), FAMILY_OPTIMA.parent / "jstar", solve=False)
    assert sol is not None, f"no J*: gearshift jstar --scenarios {family}-default"
    assert sol.stats.success and sol.scenario.family == family
    cert = sol.meta["certificate"]
    assert cert["best"] == pytest.approx(sol.objective) and cert["succeeded"] >= 8
    replay = replay_cost(sol)
    assert replay["success"] and replay["within_tolerance"], replay
    assert abs(replay["relative"]) < 0.01, replay


def test_the_protocol_scores_a_family_against_its_own_jstar(jstar_folder):
    """``gearshift evaluate --scenarios downshift-default``: the row is scored against the
    family's J* and lands in the summary's default group (as the up-shift's ``default``)."""
    from agents.evaluate import evaluate, load_policy

    result = evaluate(load_policy("ocp-replay"), "downshift-default", jstar_folder, plots=False)
    (row,) = result["rows"]
    assert row["family"] == "downshift" and row["success"]
    assert abs(row["gap"]) < 1e-5 and not row["note"]
    default = result["summary"]["default"]
    assert default["scored"] == 1 and default["mean_gap"] == pytest.approx(row["gap"])
