"""The OCP as a policy: closed loop against model mismatch (slow: many re-solves)."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import pytest

import gearshift_env  # noqa: F401
from baselines.expert import OcpReplayPolicy, ShrinkingHorizonPolicy
from baselines.ocp import OcpOptions, ShiftOcp
from baselines.solves import cached_solve


def _episode(env: gym.Env, policy) -> dict:
    _, info = env.reset(seed=0)
    while True:
        _, _, term, trunc, info = env.step(policy(info))
        if term or trunc:
            return dict(info["shift"])


@pytest.mark.slow
def test_shrinking_horizon_corrects_a_heavier_truck(tmp_path):
    """The plan is optimal for 40 t; the env's truck weighs 43 t. Open loop the shift ends off
    its targets; re-solving from the measured state every 100 steps lands closer."""
    sol = cached_solve(ShiftOcp(options=OcpOptions(problem="min-jerk-fuel")), tmp_path)
    assert sol.stats.success
    env = gym.make("Gearshift-v0", scenario={"m_veh": 43_000.0})
    open_loop = _episode(env, OcpReplayPolicy(sol))
    policy = ShrinkingHorizonPolicy(sol, every=100)
    closed_loop = _episode(env, policy)
    print(open_loop, closed_loop, policy.log)
    assert any(entry["adopted"] for entry in policy.log)
    assert closed_loop["success"]

    def boundary(summary: dict) -> float:  # the penalty of missed end conditions, (miss/tol)^2
        return sum(p["boundary"] for p in summary["phases"].values())

    assert boundary(closed_loop) < 0.5 * boundary(open_loop)
    assert closed_loop["J"] < open_loop["J"]


@pytest.mark.parametrize("damage", ["truncated", "flipped"])
def test_a_damaged_best_jstar_stops_the_evaluation_and_names_its_repair(
    jstar_folder, tmp_path, capsys, damage
):
    """A multistart's best J* that fails its check is an error (exit 1, the file and its repair
    named), never a quiet fallback to another optimum; the damaged file stays where it is."""
    import shutil

    from baselines.jstar import BEST, DamagedYardstick, jstar
    from gearshift_cli.main import main

    folder = tmp_path / "jstar"
    shutil.copytree(jstar_folder, folder)
    good = jstar(None, folder, solve=False)
    path = Path(good.meta["cached"])
    assert path.name.startswith(BEST)
    good_copy = tmp_path / path.name
    shutil.copy(path, good_copy)
    shutil.copy(path.with_name(path.name + ".sha256.json"), tmp_path)
    data = bytearray(path.read_bytes())
    if damage == "truncated":
        data = data[: len(data) // 2]
    else:
        data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(DamagedYardstick, match=path.name):
        jstar(None, folder, solve=False)
    args = ["evaluate", "heuristic", "--scenarios", "default", "--no-plots"]
    assert main([*args, "--jstar-cache", str(folder), "--out", str(tmp_path / "ev")]) == 1
    err = capsys.readouterr().err
    assert path.name in err and "git checkout" in err and "gearshift jstar" in err
    assert path.exists() and not list(folder.glob("*.corrupt-*"))
    # asked for explicitly: scored against the single-path J*, and every record says so (a
    # stand-in for it: the shipped folder holds only the best known)
    for p in (good_copy, good_copy.with_name(good_copy.name + ".sha256.json")):
        shutil.copy(p, folder / p.name.replace(f"{BEST}-", "jstar-", 1))
    out = tmp_path / "fallback"
    assert main([*args, "--jstar-cache", str(folder), "--out", str(out), "--jstar-fallback"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert path.name in summary["jstar_fallbacks"]["default"]
    assert "single path" in (out / "results.md").read_text()
    assert path.name in (out / "results.csv").read_text()


def test_the_solver_version_is_in_the_key_of_an_optimum(monkeypatch):
    """An optimum of another CasADi (another IPOPT and MUMPS) has another key: it is never
    served as this one's (``gearshift refresh`` checks it onto the current solver)."""
    import baselines.ocp.digest as digest
    import baselines.solves as expert
    from gearshift_env.model.params import Params
    from gearshift_env.model.scenario import Scenario

    key = expert.solution_key(Params(), Scenario(), OcpOptions())
    monkeypatch.setattr(digest, "solver_version", lambda: "casadi 9.9.9")
    assert expert.solution_key(Params(), Scenario(), OcpOptions()) != key
