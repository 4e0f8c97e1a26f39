"""Tuning the heuristic controller's gains by CMA-ES on training-pool scenarios.

The heuristic (``baselines.heuristic``) is a rule-based controller with a dozen gains. Its
default gains were set by hand; this module searches them for the smallest episode cost J of
``Gearshift-v0`` over scenarios of the training pool of ``GearshiftRandom-v0`` (never the
evaluation protocol's held-out ones): the objective is the mean of log J, so that no scenario
dominates by its scale. The search is CMA-ES (Hansen 2016, "The CMA Evolution Strategy: A
Tutorial", with its default population and learning rates) in the logarithm of the positive
gains; booleans are held at their start values.

The search state is written after every generation (atomically, JSON), and the same command on
the same output resumes from it with every finished generation kept.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import gearshift_env  # noqa: F401  (registers the envs)
from gearshift_env.infra.files import write_json
from gearshift_env.infra.manifest import check
from gearshift_env.model.scenario import Scenario
from gearshift_env.vector import training_pool

from .heuristic import Gains, HeuristicPolicy, run_episode

# where the search starts: the shaft unwound, most of the speed loss gained ahead, the turbo
# kept spinning in synchronisation, the fuel smoothed after the lash closed
TUNED_START = Gains(unwind=True, precompensate=0.9, sync_fuel=5.0, tau_fuel=0.02)


def numeric_gains(gains: Gains) -> list[str]:
    """Names of the gains the search moves: the positive floats (the search runs in their
    logarithm); booleans and gains at zero (switched off) keep their values."""
    return [
        f.name
        for f in dataclasses.fields(gains)
        if isinstance(getattr(gains, f.name), float) and getattr(gains, f.name) > 0.0
    ]


def save_gains(gains: Gains, path: str | Path, meta: dict[str, Any] | None = None) -> None:
    """Write gains as JSON (``{"gains": {...}, "meta": {...}}``), atomically."""
    write_json(path, {"gains": dataclasses.asdict(gains), "meta": meta or {}})


def load_gains(path: str | Path) -> Gains:
    """Gains from a file of ``save_gains`` (unknown names are an error)."""
    data = json.loads(check(path).read_text())  # a shipped file: the one the manifest lists
    if not isinstance(data, dict) or not isinstance(data.get("gains"), dict):
        raise ValueError(f"{path}: not a gains file (expected {{'gains': {{...}}}})")
    try:
        return Gains.from_dict(data["gains"])
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc


def episode_costs(gains: Gains, scenarios: Sequence[Scenario]) -> np.ndarray:
    """J of the heuristic with ``gains`` in ``Gearshift-v0``, one per scenario."""
    env = gym.make("Gearshift-v0")
    out = []
    for sc in scenarios:
        summary = run_episode(env, HeuristicPolicy(env, gains), options={"scenario": sc})
        out.append(summary["J"])
    return np.asarray(out, float)


class Cma:
    """CMA-ES of the ``cma`` package on R^n (its defaults: population 4 + 3 ln n, weights,
    learning rates), resumable from plain data: ``state`` is the values told so far, and
    ``restore`` replays them through a strategy of the same seed, whose samples come from a
    generator of its own (``numpy.random.default_rng(seed)``), so the replay is exact."""

    def __init__(self, mean: Sequence[float] | np.ndarray, sigma: float, seed: int = 0) -> None:
        import cma

        rng = np.random.default_rng(seed)
        options = {
            "randn": lambda *shape: rng.standard_normal(shape),
            "verbose": -9,
            "verb_disp": 0,
            "verb_log": 0,
        }
        self._es = cma.CMAEvolutionStrategy(np.asarray(mean, float).tolist(), sigma, options)
        self.told: list[list[float]] = []

    @property
    def mean(self) -> np.ndarray:
        return np.asarray(self._es.mean, float)

    @property
    def sigma(self) -> float:
        return float(self._es.sigma)

    @property
    def lam(self) -> int:
        return int(self._es.popsize)

    @property
    def generation(self) -> int:
        return len(self.told)

    def ask(self) -> np.ndarray:
        """A population of ``lam`` points, shape (lam, n)."""
        return np.asarray(self._es.ask(), float)

    def tell(self, points: np.ndarray, values: Sequence[float]) -> None:
        """Update the strategy from the population's values (smaller is better)."""
        self._es.tell(list(np.asarray(points, float)), [float(v) for v in values])
        self.told.append([float(v) for v in values])

    def state(self) -> dict[str, Any]:
        """Everything ``restore`` needs to continue the search exactly."""
        return {"told": self.told}

    def restore(self, s: dict[str, Any]) -> None:
        """Continue from ``state`` of a search started like this one (and told nothing yet)."""
        if self.told:
            raise ValueError("restore into a fresh search only")
        for values in s["told"]:
            self.tell(self.ask(), values)


def tune(
    out: str | Path,
    generations: int = 220,
    n_scenarios: int = 16,
    pool_seed: int = 7,
    sigma: float = 0.3,
    seed: int = 0,
    start: Gains = TUNED_START,
    log: Callable[[str], None] = print,
) -> Gains:
    """Search the gains; write the best as ``out`` (``save_gains``) and return them.

    ``out``'s sibling ``<stem>.state.json`` holds the search; a second call with the same
    ``out`` continues it up to ``generations`` in all (other settings are an error).
    """
    out = Path(out)
    state_path = out.with_name(out.stem + ".state.json")
    names = numeric_gains(start)
    if generations < 0 or n_scenarios < 1 or not sigma > 0:
        raise ValueError("invalid tuning settings: generations >= 0, n_scenarios >= 1, sigma > 0")
    settings = {
        "n_scenarios": n_scenarios,
        "pool_seed": pool_seed,
        "sigma": sigma,
        "seed": seed,
        "start": dataclasses.asdict(start),
    }
    scenarios = training_pool(n_scenarios, pool_seed)

    def gains_at(x: np.ndarray) -> Gains:
        return dataclasses.replace(start, **dict(zip(names, np.exp(x).tolist(), strict=True)))

    def objective(x: np.ndarray) -> float:
        try:
            return float(np.mean(np.log(episode_costs(gains_at(x), scenarios))))
        except (ValueError, ZeroDivisionError, OverflowError, FloatingPointError):
            return math.inf  # gains the controller cannot work with (its own numbers fail)

    x0 = np.log([getattr(start, n) for n in names])
    cma = Cma(x0, sigma, seed)
    history: list[dict[str, Any]] = []
    best = {"value": objective(x0), "x": x0.tolist(), "generation": 0}
    if state_path.exists():
        saved = json.loads(state_path.read_text())
        if saved["settings"] != settings:
            raise ValueError(f"{state_path}: a search with other settings; use another --out")
        cma.restore(saved["cma"])
        history, best = saved["history"], saved["best"]
        log(f"resumed at generation {cma.generation}")
    else:
        log(f"start: mean log J = {best['value']:.4f}")
    while cma.generation < generations:
        points = cma.ask()
        values = [objective(x) for x in points]
        cma.tell(points, values)
        k = int(np.argmin(values))
        if values[k] < best["value"]:
            best = {"value": values[k], "x": points[k].tolist(), "generation": cma.generation}
        history.append({"generation": cma.generation, "best": values[k], "sigma": cma.sigma})
        write_json(
            state_path,
            {"settings": settings, "cma": cma.state(), "history": history, "best": best},
        )
        log(f"generation {cma.generation}: {values[k]:.4f} (best {best['value']:.4f})")
    gains = gains_at(np.asarray(best["x"]))
    costs = episode_costs(gains, scenarios)
    meta = {
        "objective": "mean log J over the training-pool scenarios",
        **settings,
        "generations": cma.generation,
        "evaluations": cma.generation * cma.lam,
        "mean_log_J_start": float(np.mean(np.log(episode_costs(start, scenarios)))),
        "mean_log_J": float(np.mean(np.log(costs))),
        "J": costs.tolist(),
    }
    save_gains(gains, out, meta)
    return gains
