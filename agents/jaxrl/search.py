"""The JAX learners' settings searched with Optuna (TPE), each trial a short training run.

A trial is ``gearshift train --backend jax`` for ``minutes`` in a process of its own, pinned to
one core (two trials side by side on the two cores), on ``GearshiftRandom-v0``'s ranked reward
at the decision rate given; its score is the deterministic policy's median J over the pool's
first scenarios in the run's last five iterations (``learning_curve.csv``), any failed shift
ranking it below every run whose shifts all complete (``score``). The study (``study.db``,
SQLite) and every trial's run folder are kept in ``out``: a rerun adds trials to it.

    python -m agents.jaxrl.search ppo --trials 12 --minutes 8 --every 10 --out runs/search-ppo
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

from agents.curves import CURVE, read_curve

__all__ = ["SPACES", "score", "suggest"]

# the searched settings of each algorithm (the rest: the dataclass defaults)
SPACES: dict[str, dict[str, tuple[Any, ...]]] = {
    "ppo": {
        "learning_rate": ("log", 1e-4, 2e-3),
        "log_std": ("float", -2.5, -0.5),
        "hidden": ("choice", [[64, 64], [128, 128], [256, 256]]),
        "epochs": ("choice", [2, 4, 8]),
        "minibatches": ("choice", [2, 4, 8]),
        "gamma": ("choice", [0.99, 0.995, 1.0]),
        "gae_lambda": ("float", 0.8, 0.99),
        "num_envs": ("choice", [512, 1024, 2048]),
    },
    "sac": {
        "learning_rate": ("log", 1e-4, 1e-3),
        "hidden": ("choice", [[64, 64], [128, 128], [256, 256]]),
        "updates_per_decision": ("choice", [2, 4, 8]),
        "batch": ("choice", [256, 1024]),
        "gamma": ("choice", [0.99, 0.995]),
        "num_envs": ("choice", [32, 64, 128]),
        "init_alpha": ("log", 0.01, 0.3),
    },
}


def suggest(trial: Any, algo: str) -> dict[str, Any]:
    """A trial's settings from ``SPACES``."""
    values: dict[str, Any] = {}
    for name, spec in SPACES[algo].items():
        kind, *bounds = spec
        if kind == "log":
            values[name] = trial.suggest_float(name, bounds[0], bounds[1], log=True)
        elif kind == "float":
            values[name] = trial.suggest_float(name, bounds[0], bounds[1])
        else:
            choices = [json.dumps(c) for c in bounds[0]]
            values[name] = json.loads(trial.suggest_categorical(name, choices))
    return values


FAILED = 1e10  # the score of a failed deterministic shift: above any completed one's J


def defaults(algo: str) -> dict[str, Any]:
    """The algorithm's defaults as a trial's parameters (the choices JSON-encoded)."""
    import dataclasses

    # lazy: the jax extra: the learners compile on import of their configs' modules
    from .ppo import PpoConfig
    from .sac import SacConfig

    config = dataclasses.asdict(PpoConfig() if algo == "ppo" else SacConfig())
    out: dict[str, Any] = {}
    for name, (kind, *_) in SPACES[algo].items():
        value = list(config[name]) if isinstance(config[name], tuple) else config[name]
        out[name] = value if kind in ("log", "float") else json.dumps(value)
    return out


def score(folder: Path, last: int = 5) -> float:
    """A run's score (lower is better): the median over its last iterations of the
    deterministic policy's median J where all its shifts completed, else ``FAILED`` times
    (2 - the share completed): a completed shift always ranks above a failed one, as in the
    ranked reward. inf without a curve."""
    path = folder / CURVE
    rows = read_curve(path)[-last:] if path.exists() else []
    if not rows:
        return math.inf
    values = sorted(
        r["J_median_deterministic"]
        if r["success_rate_deterministic"] >= 1.0
        else FAILED * (2.0 - r["success_rate_deterministic"])
        for r in rows
    )
    value = values[len(values) // 2]
    return float(value) if math.isfinite(value) else math.inf


_CORES = threading.Semaphore(2)
_FREE = [0, 1]
_LOCK = threading.Lock()


def _run(algo: str, out: Path, minutes: float, every: int, hp: dict[str, Any]) -> Path:
    with _CORES:
        with _LOCK:
            core = _FREE.pop()
        try:
            env = {
                **os.environ,
                "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
            }
            cmd = ["taskset", "-c", str(core), sys.executable, "-m", "gearshift_cli", "train"]
            cmd += ["--backend", "jax", "--algo", algo, "--env", "GearshiftRandom-v0"]
            cmd += ["--minutes", str(minutes), "--hyperparameters", json.dumps(hp)]
            cmd += ["--env-kwargs", json.dumps({"decision_every": every}), "--out", str(out)]
            with open(out.with_suffix(".log"), "w") as log:
                subprocess.run(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, check=False)
        finally:
            with _LOCK:
                _FREE.append(core)
    return out


def main(argv: list[str] | None = None) -> None:
    import optuna

    ap = argparse.ArgumentParser(prog="python -m agents.jaxrl.search", description=__doc__)
    ap.add_argument("algo", choices=sorted(SPACES))
    ap.add_argument("--trials", type=int, default=12)
    ap.add_argument("--minutes", type=float, default=8.0)
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    out = Path(args.out or f"runs/search-{args.algo}")
    out.mkdir(parents=True, exist_ok=True)
    study = optuna.create_study(
        study_name=args.algo,
        storage=f"sqlite:///{out / 'study.db'}",
        load_if_exists=True,
        sampler=optuna.samplers.TPESampler(seed=0, n_startup_trials=4),
    )
    if not study.trials:  # the defaults are the first trial: a winner must beat them
        study.enqueue_trial(defaults(args.algo))

    def objective(trial: Any) -> float:
        hp = suggest(trial, args.algo)
        folder = _run(args.algo, out / f"trial-{trial.number}", args.minutes, args.every, hp)
        value = score(folder)
        print(f"trial {trial.number}: score {value:.4g} with {hp}", flush=True)
        return value

    study.optimize(objective, n_trials=args.trials, n_jobs=2)
    best = study.best_trial
    summary = {"best": best.number, "score": best.value, "settings": suggest(best, args.algo)}
    (out / "best.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"best trial {best.number}: score {best.value:.4g}: {summary['settings']}")


if __name__ == "__main__":
    main()
