"""The evaluation protocol: any policy on fixed scenario lists, scored against J*.

Protocol version ``PROTOCOL``: the paper's default shift, and ``N_HELD_OUT`` held-out scenarios
drawn once from the randomisation ranges of ``GearshiftRandom-v0`` (mass, grade, backlash
size, start speed) with the protocol's own seed; training draws its scenario pool from other
seeds, and a test checks that no held-out scenario is in the default training pool. Each
scenario is driven once, deterministically, in ``Gearshift-v0`` (the jerk + fuel cost on the
fixed schedule), and reported with: success, J, J*, the gap (J - J*) / J*, its split by phase
(each phase's J minus the optimum's, over J*) and by term (jerk, fuel, time, and the misses:
the boundary, path and failure penalties, which the optimum meets as constraints; each split
sums to the gap), and the shift's KPIs
(duration, jerk, fuel, the peak driveshaft-torque oscillation after engagement, the path
violation and the worst boundary miss; in the CSV also each boundary condition's residual at its
phase end and its penalty). J* is ``baselines.jstar.jstar`` (cached); a
scenario whose J* did not solve is flagged and left out of the mean gap, never scored.

Policies (``load_policy``): a stable-baselines3 model (a run folder or its ``model.zip``, with
``vecnormalize.npz`` beside it, read with nothing unpickled, ``agents.saving``; a folder of
pickles, rl-zoo3's, only with ``trust_pickle``; a residual one, ``agents.residual``, acts on
the heuristic as its run card says), ``heuristic``, a gains file of ``gearshift tune`` (the
heuristic with those gains, named by the file), ``ocp-replay`` (J*'s controls open loop),
``shrinking-horizon`` (J* re-solved from the env's state), ``random``, a pool folder of
``gearshift pool`` (the base policy interpolated from it, ``agents.interpolated``), a run folder
of ``gearshift pool-dagger`` (that base and the learned residual, ``agents.pool_dagger``).
"""

from __future__ import annotations

import json
import math
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import gearshift_env  # noqa: F401  (registers the envs)
from baselines.expert import OcpReplayPolicy, ShrinkingHorizonPolicy
from baselines.heuristic import Gains, HeuristicPolicy
from baselines.jstar import jstar as optimum
from baselines.tune import load_gains
from gearshift_env.analysis import series
from gearshift_env.decisions import check_every, decision_commands, start_action
from gearshift_env.infra.files import write_json, write_text
from gearshift_env.infra.manifest import check
from gearshift_env.model import state as S
from gearshift_env.model.cost import Weights, boundary_cost, running_cost
from gearshift_env.model.driveline import road_load
from gearshift_env.model.integrate import H_LASH, H_MAX
from gearshift_env.model.params import Params
from gearshift_env.model.phases import PHASES, Phase, phase_of_label
from gearshift_env.model.scenario import Scenario
from gearshift_env.model.schedule import DT
from gearshift_env.observation import control_box
from gearshift_env.ops import FLOAT

from .interpolated import Interpolator, PoolPolicy
from .plots import overlay
from .policy_file import is_policy_folder
from .policy_file import load as load_array_policy
from .pool_data import Pool, is_pool, load_pool, pool_folder
from .protocol import below_jstar, scenarios
from .report import summarise, table, write_csv
from .saving import Normalization, load_model, load_normalization

Policy = Callable[[np.ndarray, dict[str, Any]], np.ndarray]


# -- policies ------------------------------------------------------------------------------
@dataclass
class PolicySpec:
    """A policy by name; ``make(env, jstar)`` builds it for one scenario's env."""

    name: str
    make: Callable[[gym.Env, Any], Policy]
    needs_jstar: bool = False


def _info_policy(policy: Callable[[dict[str, Any]], np.ndarray]) -> Policy:
    return lambda obs, info: policy(info)


def _normalization_file(folder: Path, steps: str | None = None) -> Path:
    """The run's normalisation file: the npz, else a pickle of an older or a foreign run."""
    stem = f"vecnormalize_{steps}" if steps else "vecnormalize"
    npz = folder / f"{stem}.npz"
    return npz if npz.exists() or not (folder / f"{stem}.pkl").exists() else folder / f"{stem}.pkl"


class EveryK:
    """A policy of the env with ``decision_every=k`` run in the evaluation's env (k = 1): it
    decides from the observation every k steps and returns, step by step, the ramp the k-env
    would apply (``decisions.decision_commands``, from ``decisions.start_action`` at a start),
    so that the shift is the one the policy was trained on."""

    def __init__(self, decide: Callable[[np.ndarray], np.ndarray], every: int, env: gym.Env):
        self.decide, self.every = decide, check_every(every)
        self.box = control_box(env.unwrapped.params)  # type: ignore[attr-defined]
        self.queue: list[np.ndarray] = []
        self.previous = np.zeros(S.N_U)

    def __call__(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        if info["time"] == 0.0:  # a new shift
            self.queue = []
            self.previous = start_action(list(info["controls"].values()), self.box)
        if not self.queue:
            target = np.clip(np.asarray(self.decide(obs), np.float64), -1.0, 1.0)
            self.queue = decision_commands(self.previous, target, self.every)
            self.previous = target
        return np.asarray(self.queue.pop(0), np.float64)  # the k-env's commands exactly


def sb3_policy(
    path: Path, trust_pickle: bool = False, pool_base: Callable[[gym.Env], Any] | None = None
) -> PolicySpec:
    """A saved SB3 model with its observation normalisation (from ``gearshift train``, or a
    zoo run); pickles in the folder are loaded only with ``trust_pickle``. ``pool_base(env)``
    replaces a residual run's pool base by another per env (``agents.selection``)."""
    from stable_baselines3 import PPO, SAC

    # lazy: the rl extra (torch, SB3): only a learned policy needs it
    from .zoo import zoo_run

    folder = path if path.is_dir() else path.parent
    model_file = path / "model.zip" if path.is_dir() else path
    norm_file = _normalization_file(folder)
    if model_file.stem.startswith("model_"):  # a checkpoint: checkpoints/model_<steps>.zip
        norm_file = _normalization_file(folder, model_file.stem.split("_")[1])
        folder = folder.parent
    card = folder / "run_card.json"
    config = json.loads(check(card).read_text())["config"] if card.exists() else {}
    zoo = zoo_run(path)
    if zoo is not None:  # an rl-zoo3 log folder (agents.zoo)
        config["algo"], model_file, config["env_kwargs"] = zoo.algo, zoo.model, zoo.env_options
        norm_file = zoo.normalization or path / "no-vecnormalize"
    elif not card.exists():
        raise ValueError(
            f"{folder} has no run_card.json: the env its model learned in (its decision rate, "
            "step length, reward) is unknown, and another env would score another policy"
        )

    gains = config.get("residual_gains")
    base_gains = Gains.from_dict(gains) if gains else None  # a residual agent's base
    pool_name = config.get("residual_pool")
    base_pool = None  # built only where no other base replaces it
    if pool_name and pool_base is None:
        base_pool = _interpolator(load_pool(pool_folder(pool_name)))
    algo = config.get("algo")
    cls: Any = {"ppo": PPO, "sac": SAC}.get(algo or "", PPO)
    if norm_file.exists():  # before the model: an untrusted pickle is refused first
        norm: Normalization | None = load_normalization(check(norm_file), trust_pickle)
    else:
        norm = None
    if trust_pickle:
        model = cls.load(str(check(model_file)), device="cpu")
    else:
        model = load_model(cls, check(model_file))

    def make(env: gym.Env, jstar: Any) -> Policy:
        def act(obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
            x: Any = obs
            if norm is not None:
                batch: Any = norm.normalize_obs(obs[None])
                x = batch[0]
            action, _ = model.predict(x, deterministic=True)
            return np.asarray(action, np.float32)

        trained_in(config.get("env_kwargs", {}), env)
        if config.get("residual") is not None:
            # lazy: the rl extra (torch, SB3): only a learned policy needs it
            from .residual import ResidualPolicy

            scale, every = config["residual_scale"], config["residual_every"]
            pool = base_pool if pool_base is None else pool_base(env)
            return ResidualPolicy(env, lambda obs: act(obs, {}), scale, every, base_gains, pool)
        every = check_every(config.get("env_kwargs", {}).get("decision_every", 1))
        if every > 1:
            return EveryK(lambda obs: act(obs, {}), every, env)
        return act

    return PolicySpec(name=folder.name if path.is_dir() else path.stem, make=make)


_GRID = {"dt": DT, "h_max": H_MAX, "h_lash": H_LASH}  # the env's step and its substeps [s]


def trained_in(env_kwargs: dict[str, Any], env: gym.Env) -> None:
    """Refuse (``ValueError``) to score a policy in an env of another grid than the one it
    learned in (``env_kwargs``, its run's record): a policy trained at 2 ms acts every 2 ms,
    and its J would be compared with the 4 ms J*."""
    here = env.unwrapped
    for name, default in _GRID.items():
        trained = float(env_kwargs.get(name, default))
        if trained != float(getattr(here, name)):
            raise ValueError(
                f"the policy learned at {name} = {trained:g} s, the evaluation's env steps at "
                f"{getattr(here, name):g} s: it scores only in the env it learned in"
            )


def _array_policy(folder: Path) -> PolicySpec:
    """A policy saved as plain arrays (``agents.policy_file``: the JAX learners'), acting at
    the decision rate it trained at (its ``env`` record's ``decision_every``)."""
    actor = load_array_policy(folder)
    every = check_every(actor.env.get("decision_every", 1))

    def make(env: gym.Env, jstar: Any) -> Policy:
        trained_in(actor.env, env)

        def decide(obs: np.ndarray) -> np.ndarray:
            return actor(obs)

        if every > 1:
            return EveryK(decide, every, env)
        return lambda obs, info: decide(obs)

    return PolicySpec(folder.name, make)


def _interpolator(pool: Pool) -> Any:
    """The pool's base (``Interpolator``), built once for all the scenarios a policy is made
    for rather than once per scenario."""

    return Interpolator(pool)


def load_policy(spec: str, seed: int = 0, trust_pickle: bool = False) -> PolicySpec:
    """A policy of the protocol by its name or model path (see the module docstring);
    ``trust_pickle`` lets a model folder's pickles be loaded (they run code)."""

    if spec == "random":

        def make_random(env: gym.Env, jstar: Any) -> Policy:
            rng = np.random.default_rng(seed)
            return lambda obs, info: rng.uniform(-1, 1, 3).astype(np.float32)

        return PolicySpec("random", make_random)
    if spec == "heuristic":
        return PolicySpec("heuristic", lambda env, j: _info_policy(HeuristicPolicy(env)))
    if spec == "ocp-replay":
        return PolicySpec("ocp-replay", lambda env, j: _info_policy(OcpReplayPolicy(j)), True)
    if spec == "shrinking-horizon":
        return PolicySpec(
            "shrinking-horizon", lambda env, j: _info_policy(ShrinkingHorizonPolicy(j)), True
        )
    path = Path(spec)
    if path.suffix == ".json" and path.is_file():
        gains = load_gains(path)
        return PolicySpec(path.stem, lambda env, j: _info_policy(HeuristicPolicy(env, gains)))
    if path.is_dir() and (path / "pool_dagger.json").is_file():
        # lazy: the rl extra (torch, SB3): only a learned policy needs it
        from .pool_dagger import PoolResidualPolicy, filter_share, load_run

        learner, pool, cfg = load_run(path)
        base = _interpolator(pool)

        def make_residual(env: gym.Env, jstar: Any) -> Policy:
            alpha = filter_share(env.unwrapped.dt, cfg.residual_tau)  # type: ignore[attr-defined]
            return PoolResidualPolicy(env, base, learner, cfg.reach, alpha)

        return PolicySpec(path.name, make_residual)
    if is_pool(path):
        base = _interpolator(load_pool(path))
        return PolicySpec(f"{path.name}-base", lambda env, j: _info_policy(PoolPolicy(env, base)))
    if path.is_dir() and (path / "dagger.json").is_file():
        # lazy: the rl extra (torch, SB3): only a learned policy needs it
        from .dagger import load_learner

        learner = load_learner(path)
        return PolicySpec(path.name, lambda env, j: lambda obs, info: learner.act(obs))
    if is_policy_folder(path):
        return _array_policy(path)
    if path.is_dir() or zipfile.is_zipfile(path):
        return sb3_policy(path, trust_pickle)
    if path.exists():
        raise ValueError(
            f"{spec} is no policy: not a gains file (.json), a policy folder or an SB3 model "
            "(a zip or its run folder)"
        )
    raise ValueError(
        f"unknown policy {spec!r}: a model path, a DAgger folder (gearshift dagger), a pool "
        "folder (gearshift pool), a gains file, heuristic, ocp-replay, shrinking-horizon, random"
    )


# -- one episode ---------------------------------------------------------------------------
@dataclass
class Episode:
    """One evaluated shift: the env's summary and the trajectory (step ends)."""

    summary: dict[str, Any]
    params: Params
    scenario: Scenario
    t: np.ndarray
    phase: np.ndarray
    z: np.ndarray
    u: np.ndarray
    path_violation: float  # integral of the scaled path violation [s]
    weights: Weights
    kpis: dict[str, float] = field(default_factory=dict)


def run_episode(env: gym.Env, policy: Policy) -> Episode:
    """Drive one shift; record the trajectory and the KPIs."""
    obs, info = env.reset(seed=0)
    rows = [(info["time"], phase_of_label(info["phase"]), info["state"], info["controls"])]
    fuel = [0.0]  # kg used so far (the state's fuel integral, which info does not carry)
    violation = 0.0
    inner: Any = env.unwrapped
    dt = inner.dt
    while True:
        obs, _, terminated, truncated, info = env.step(policy(obs, info))
        rows.append((info["time"], phase_of_label(info["phase"]), info["state"], info["controls"]))
        fuel.append(fuel[-1] + info["fuel"])
        violation += info["cost"] * dt
        if terminated or truncated:
            break
    t = np.array([r[0] for r in rows])
    z = np.array([[*(r[2][k] for k in S.STATE_NAMES), f] for r, f in zip(rows, fuel, strict=True)])
    u = np.array([[r[3][k] for k in S.CONTROL_NAMES] for r in rows])
    sim = inner.sim
    phase = np.array([r[1] for r in rows])
    ep = Episode(info["shift"], sim.params, sim.scenario, t, phase, z, u, violation, sim.weights)
    ep.kpis = kpis(ep)
    return ep


def kpis(ep: Episode) -> dict[str, float]:
    """The shift's KPIs (see the module docstring)."""
    s, p, sc = ep.summary, ep.params, ep.scenario
    m_ds = series(ep.t, ep.phase, ep.z, ep.u, p, sc)["M_ds"]
    after = ep.phase == Phase.ACCEL
    load = float(road_load(sc.w_w0(p), p, sc, FLOAT))
    oscillation = float(np.max(np.abs(m_ds[after] - load))) if after.any() else math.nan
    misses, each = [], {}
    for key, value in s["residuals"].items():
        phase_name, cond_name = key.split(".")
        spec = PHASES[Phase[phase_name.upper()]]
        cond = next(c for c in spec.end_conditions if c.name == cond_name)
        misses.append(cond.violation(value, sc.form) / cond.tol)
        each[f"residual_{key}"] = float(value)
        each[f"penalty_{key}"] = boundary_cost([misses[-1]], ep.weights)
    return {
        "duration": float(s["duration"]),
        "jerk": float(s["jerk"]),
        "fuel_g": float(s["fuel"]) * 1e3,
        "torque_oscillation": oscillation,
        "path_violation": ep.path_violation,
        "worst_boundary_miss": max(misses) if misses else math.nan,
        **each,
    }


# -- the protocol --------------------------------------------------------------------------
@dataclass
class _Status:
    status: str = "not solved yet"
    success: bool = False


@dataclass
class _Unsolved:
    """Stands in for a J* that has not been solved (``evaluate(solve=False)``)."""

    stats: _Status = field(default_factory=_Status)
    objective: float = math.nan


_NOT_SOLVED: Any = _Unsolved()


def evaluate(
    spec: PolicySpec,
    which: str = "all",
    jstar_folder: str | Path | None = None,
    out: str | Path | None = None,
    plots: bool = True,
    solve: bool = True,
    progress: Callable[[str], None] | None = None,
    jstar_fallback: bool = False,
) -> dict[str, Any]:
    """Run the protocol for one policy; write ``results.csv``, ``results.md``, ``summary.json``
    and, with ``plots``, an overlay of each shift on its optimum into ``out``. Without
    ``solve`` a J* not cached yet is not solved: its scenario is flagged like an unsolved one.
    A damaged best-known J* stops the evaluation (``baselines.expert.DamagedYardstick``); with
    ``jstar_fallback`` its scenario is scored against the single-path J*, and its row and the
    summary say so. ``progress`` is told each scenario's outcome as it is scored."""

    rows: list[dict[str, Any]] = []
    episodes: dict[str, tuple[Episode, Any]] = {}
    chosen = scenarios(which)
    for k, (name, sc) in enumerate(chosen, 1):
        jstar = optimum(sc, jstar_folder, solve, jstar_fallback) or _NOT_SOLVED
        solved = bool(jstar.stats.success)
        if spec.needs_jstar and not solved:
            rows.append(_row(name, sc, None, jstar, solved))
        else:
            env = gym.make("Gearshift-v0", scenario=_scenario_dict(sc))
            ep = run_episode(env, spec.make(env, jstar))
            episodes[name] = (ep, jstar)
            rows.append(_row(name, sc, ep, jstar, solved))
        if progress is not None:
            r = rows[-1]
            scored = f"J {r['J']:.4g}, gap {100 * r['gap']:+.1f} %" if solved else "no J*"
            progress(f"{k}/{len(chosen)} {name}: {scored}")
    summary = summarise(spec.name, rows)
    scored_in = [ep.summary["env"] for ep, _ in episodes.values()]  # each episode's own record
    if scored_in:  # one env for every row, its scenario aside
        summary["env"] = {**scored_in[0], "scenario": "per row"}
    fallbacks = {r["scenario"]: r["jstar_fallback"] for r in rows if r["jstar_fallback"]}
    if fallbacks:
        summary["jstar_fallbacks"] = fallbacks
    if out is not None:
        folder = Path(out)
        folder.mkdir(parents=True, exist_ok=True)
        write_csv(folder / "results.csv", rows)
        write_text(folder / "results.md", table(rows, summary))
        write_json(folder / "summary.json", summary, default=float)
        if plots:
            for name, (ep, jstar) in episodes.items():
                overlay(ep, jstar if jstar.stats.success else None, folder / f"{name}.png", name)
    return {"rows": rows, "summary": summary}


def _scenario_dict(sc: Scenario) -> dict[str, Any]:
    return {k: getattr(sc, k) for k in Scenario.__dataclass_fields__}


def _row(name: str, sc: Scenario, ep: Episode | None, jstar: Any, solved: bool) -> dict[str, Any]:
    row: dict[str, Any] = {"scenario": name, **_scenario_dict(sc)}
    row["jstar"] = float(jstar.objective) if solved else math.nan
    row["jstar_status"] = jstar.stats.status
    row["jstar_fallback"] = getattr(jstar, "meta", {}).get("jstar_fallback", "")
    cert = getattr(jstar, "meta", {}).get("certificate") or {}
    row["jstar_certified"] = bool(cert.get("certified", False))  # a multistart's (multistart.py)
    row["jstar_starts"] = int(cert.get("starts", 1)) if solved else 0
    if ep is None:
        row.update({"success": None, "J": math.nan, "gap": math.nan, "note": "J* not solved"})
        return row
    s = ep.summary
    row["success"] = bool(s["success"])
    row["reason"] = s["reason"]
    row["J"] = float(s["J"])
    row["gap"] = (row["J"] - row["jstar"]) / row["jstar"] if solved else math.nan
    for k, spec_ in enumerate(PHASES):
        opt = float(jstar.phases[k].cost) if solved else math.nan
        row[f"gap_{spec_.phase.name.lower()}"] = (
            (float(s["phases"][spec_.label]["cost"]) - opt) / row["jstar"] if solved else math.nan
        )
    unsolved = {f"gap_{k}": math.nan for k in _TERMS}
    row.update(
        _term_gaps(s["phases"], jstar.phases, ep.weights, row["jstar"]) if solved else unsolved
    )
    row.update(ep.kpis)
    row["note"] = "" if solved else "J* not solved: left out of the mean gap"
    if solved and below_jstar(row):
        row["note"] = "below J*: J* is not the optimum (gearshift jstar --from-policy)"
    return row


_TERMS = ("jerk", "fuel", "time", "misses")


def _term_gaps(
    phases: dict[str, dict[str, float]], optimum: list[Any], w: Weights, jstar: float
) -> dict[str, float]:
    """The gap split by term, each over J*: jerk, fuel and time (the shift's minus the
    optimum's, priced by ``running_cost``) and the misses (what the phases cost beyond their
    running cost: boundary, path and failure penalties; the optimum's are zero up to its
    tolerances). The parts sum to the gap."""
    keys = ("jerk", "fuel", "duration", "cost")
    mine = [sum(float(phases[spec.label][k]) for spec in PHASES) for k in keys]
    best = [sum(float(getattr(ph, k)) for ph in optimum) for k in keys]

    def priced(jerk: float, fuel: float, duration: float, cost: float) -> dict[str, float]:
        return {
            "jerk": running_cost(jerk, 0.0, 0.0, w),
            "fuel": running_cost(0.0, fuel, 0.0, w),
            "time": running_cost(0.0, 0.0, duration, w),
            "misses": cost - running_cost(jerk, fuel, duration, w),
        }

    ours, theirs = priced(*mine), priced(*best)
    return {f"gap_{k}": (ours[k] - theirs[k]) / jstar for k in _TERMS}
