"""Checkpoint selection on the pool's validation points, for a residual run on the pool's base.

Each kept checkpoint of the run drives a seeded sample of the pool's points, each with the base
built from the pool *without* that point (``agents.interpolated``: the error the base makes
where the pool holds no optimum, as at a scenario it has never seen), and is scored by the
share of shifts completed and then by the mean gap to the points' J*. The best checkpoint
becomes the run's model (``model.zip`` and its normalisation, written atomically), and the run
card records every checkpoint's score. No evaluation scenario is touched.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from gearshift_env.infra.files import atomic, write_json
from gearshift_env.infra.manifest import check

from .evaluate import run_episode, sb3_policy
from .interpolated import Interpolator
from .pool_data import Pool, load_pool, pool_folder
from .saving import complete_checkpoints

VALIDATION_POINTS = 16
CARD = "run_card.json"


def validation_points(pool: Pool, n: int = VALIDATION_POINTS, seed: int = 0) -> list[int]:
    """A seeded sample of ``n`` of the pool's points (all of them if it holds fewer)."""
    if n < 1:
        raise ValueError(f"invalid number of validation points {n!r}: must be >= 1")
    order = np.random.default_rng(seed).permutation(len(pool))
    return sorted(order[: min(n, len(pool))].tolist())


def leave_out_bases(pool: Pool, points: list[int]) -> dict[int, Any]:
    """Per point, the base from the pool without it (``Interpolator``)."""

    every = range(len(pool))
    return {i: Interpolator(pool.without([j for j in every if j != i])) for i in points}


def score(spec: Any, pool: Pool, points: list[int]) -> dict[str, float]:
    """Drive each of the pool's ``points`` with the policy ``spec`` (``evaluate.PolicySpec``):
    the share of shifts completed and the mean gap to the points' J*."""

    gaps, done = [], []
    for i in points:
        env = gym.make("Gearshift-v0", scenario=dataclasses.asdict(pool.scenarios[i]))
        summary = run_episode(env, spec.make(env, None)).summary
        gaps.append(summary["J"] / pool.objective[i] - 1.0)
        done.append(bool(summary["success"]))
    return {"success": float(np.mean(done)), "mean_gap": float(np.mean(gaps))}


def select_checkpoint(
    run: str | Path,
    points: int = VALIDATION_POINTS,
    seed: int = 0,
    progress: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Score every kept checkpoint of ``run`` on the pool's validation points and make the
    best the run's model; returns the record written into the run card."""
    run = Path(run)
    card = json.loads(check(run / CARD).read_text())
    name = card.get("config", {}).get("residual_pool")
    if card.get("config", {}).get("residual") != "pool" or not name:
        raise ValueError(f"{run} is not a residual run on the pool's base (--residual pool)")
    pool = load_pool(pool_folder(name))
    chosen = validation_points(pool, points, seed)
    bases = leave_out_bases(pool, chosen)
    by_scenario = {pool.scenarios[i]: bases[i] for i in chosen}

    def base_of(env: gym.Env) -> Any:
        return by_scenario[env.unwrapped.sim.scenario]  # type: ignore[attr-defined]

    steps = sorted(complete_checkpoints(run))
    if not steps:
        raise ValueError(f"{run} keeps no checkpoints to choose from")
    rows = []
    for s in steps:
        spec = sb3_policy(run / "checkpoints" / f"model_{s}.zip", pool_base=base_of)
        row = {"timesteps": s, **score(spec, pool, chosen)}
        rows.append(row)
        progress(f"checkpoint {s}: success {row['success']:.0%}, gap {row['mean_gap']:+.1%}")
    best = min(rows, key=lambda r: (-r["success"], r["mean_gap"]))
    for src, dst in ((f"model_{best['timesteps']}.zip", "model.zip"),
                     (f"vecnormalize_{best['timesteps']}.npz", "vecnormalize.npz")):  # fmt: skip
        with atomic(run / dst) as tmp:
            shutil.copyfile(run / "checkpoints" / src, tmp)
    record = {
        "points": [pool.names[i] for i in chosen],
        "seed": seed,
        "checkpoints": rows,
        "selected": best["timesteps"],
    }
    card["selection"] = record
    write_json(run / CARD, card, default=str)
    progress(f"selected checkpoint {best['timesteps']} as {run / 'model.zip'}")
    return record
