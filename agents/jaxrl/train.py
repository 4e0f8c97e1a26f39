"""``gearshift train --backend jax``: PPO or SAC on the JAX twin, resumable, with a run card.

The run folder holds what an SB3 run's does, as plain arrays and JSON (nothing pickled):

* ``run_card.json``: command, versions, the run's configuration (algorithm, settings, the
  env's ``gym.make`` keywords), seed, env steps done, wall time (summed over sessions), and a
  ``status``: ``running``, ``interrupted`` (Ctrl-C, SIGTERM; a checkpoint written), ``failed``
  (an error: its first line) or ``finished`` (only once ``policy.npz`` is written);
* ``checkpoints/state_<iteration>.npz``: the learner's whole state (networks, optimiser, key,
  counters; SAC's replay buffer) every ``checkpoint_minutes`` and at an interruption, each
  checked by its sidecar; the newest intact one is resumed from;
* ``learning_curve.csv`` (``agents.curves``): the training shifts' success and J per iteration;
* ``policy.npz`` + ``policy.json`` (``agents.policy_file``): the actor, scored by
  ``gearshift evaluate FOLDER`` in the env it trained in (its decision rate).

A run stops at its budget: ``minutes`` of training (summed over sessions) or ``env_steps``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from filelock import FileLock, Timeout

import gearshift_env
from agents.curves import CURVE, read_curve, write_curve
from agents.saving import numbered
from gearshift_env.infra.files import CorruptEntry, Store, write_json
from gearshift_env.infra.messages import first_line

__all__ = ["ALGOS", "JaxRun", "train"]

ALGOS = ("ppo", "sac")
# the env step a learner drives: the compiled C step from inside the jitted program (the
# faster on a CPU, benchmarks/train_throughput.py) or the JAX twin's (any device)
STEPS = ("auto", "compiled", "twin")
HEARTBEAT_S = 30.0


@dataclass(frozen=True)
class JaxRun:
    """One training run on the twin."""

    algo: str = "ppo"
    seed: int = 0
    env_kwargs: dict[str, Any] = field(default_factory=dict)  # gym.make keywords (fixed timing)
    hyperparameters: dict[str, Any] = field(default_factory=dict)  # over the algorithm's defaults
    minutes: float | None = 110.0  # training budget (None: env_steps alone)
    env_steps: float | None = None  # env-step budget (None: minutes alone)
    checkpoint_minutes: float = 10.0
    keep_checkpoints: int = 3
    scenario_pool: int = 1024  # the randomised env's pool (the batched env's default)
    step: str = "auto"  # STEPS; auto: compiled on a CPU, the twin on an accelerator

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"invalid algo = {self.algo!r}: one of {ALGOS}")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise ValueError(f"invalid seed = {self.seed!r}: an int >= 0")
        if self.minutes is None and self.env_steps is None:
            raise ValueError("a run needs a budget: minutes, env_steps or both")
        for name in ("minutes", "env_steps", "checkpoint_minutes"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, int | float) and 0 < value < 1e15):
                raise ValueError(f"invalid {name} = {value!r}: a number > 0")
        if self.step not in STEPS:
            raise ValueError(f"invalid step = {self.step!r}: one of {STEPS}")
        if not isinstance(self.keep_checkpoints, int) or self.keep_checkpoints < 1:
            raise ValueError(f"invalid keep_checkpoints = {self.keep_checkpoints!r}: an int >= 1")
        self.settings()  # the hyperparameters checked against the algorithm's

    def algorithm(self) -> Any:
        """The algorithm's module (``agents.jaxrl.ppo`` or ``.sac``)."""
        if self.algo == "ppo":
            # lazy: the jax extra, only for the algorithm or twin this run uses
            from . import ppo

            return ppo
        # lazy: the jax extra, only for the algorithm or twin this run uses
        from . import sac

        return sac

    def settings(self) -> Any:
        """The algorithm's configuration: its defaults with the run's hyperparameters."""
        module = self.algorithm()
        cls = module.PpoConfig if self.algo == "ppo" else module.SacConfig
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(self.hyperparameters) - known
        if unknown:
            raise ValueError(
                f"unknown {self.algo} hyperparameters {sorted(unknown)}: {sorted(known)}"
            )
        values = {
            k: tuple(v) if isinstance(v, list) else v for k, v in self.hyperparameters.items()
        }
        return cls(**values)

    def step_fn(self) -> Any:
        """The env step the learner drives (``STEPS``)."""
        import jax

        # lazy: the jax extra, only for the algorithm or twin this run uses
        from gearshift_env.twin import compiled, core

        use = self.step
        if use == "auto":
            use = "compiled" if jax.default_backend() == "cpu" else "twin"
        return compiled.step if use == "compiled" else core.step

    def record(self) -> dict[str, Any]:
        """The run card's record of what the run learns (budgets aside: a run may be
        extended); a resumed run must match it."""
        return {
            "backend": "jax",
            "algo": self.algo,
            "seed": self.seed,
            "env_kwargs": self.env_kwargs,
            "hyperparameters": dataclasses.asdict(self.settings()),
            "scenario_pool": self.scenario_pool,
            "step": self.step,
        }


def _versions() -> dict[str, str]:
    import flax
    import jax
    import optax

    return {
        "gearshift": gearshift_env.__version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "jax": jax.__version__,
        "flax": flax.__version__,
        "optax": optax.__version__,
    }


class _Interrupted(BaseException):
    """SIGTERM, raised like KeyboardInterrupt so no ``except Exception`` swallows it."""


def _state_files(folder: Path) -> list[int]:
    """Iterations of the checkpoints in ``folder``, newest first."""
    return numbered(folder, "state_")


def _is_key(x: Any) -> bool:
    import jax

    return bool(jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key))


def _save_state(store: Store, name: str, state: Any) -> None:
    """The learner's state as one npz of its leaves (a PRNG key by its data), checked."""
    import jax

    def plain(x: Any) -> np.ndarray:
        return np.asarray(jax.random.key_data(x) if _is_key(x) else x)

    leaves = jax.tree.leaves(state)
    arrays: dict[str, Any] = {f"leaf_{k:04d}": plain(x) for k, x in enumerate(leaves)}
    store.put_with(name, lambda f: np.savez(f, **arrays))


def _load_state(path: Path, like: Any) -> Any:
    """A checkpoint's state, shaped as ``like`` (a fresh state of the same configuration)."""
    import jax
    import jax.numpy as jnp

    leaves, treedef = jax.tree.flatten(like)
    with np.load(path, allow_pickle=False) as data:
        if len(data.files) != len(leaves):
            raise ValueError(f"{path}: {len(data.files)} arrays for a state of {len(leaves)}")
        stored = [data[f"leaf_{k:04d}"] for k in range(len(leaves))]
    for old, new in zip(stored, leaves, strict=True):
        want = np.shape(jax.random.key_data(new)) if _is_key(new) else np.shape(new)
        if old.shape != want:
            raise ValueError(f"{path}: an array of {old.shape} for {want}")
    restored = [
        jax.random.wrap_key_data(jnp.asarray(s)) if _is_key(x) else jnp.asarray(s, x.dtype)
        for s, x in zip(stored, leaves, strict=True)
    ]
    return jax.tree.unflatten(treedef, restored)


def _folder_lock(folder: Path) -> FileLock:
    return FileLock(str(folder / ".run.lock"))


def train(
    run: JaxRun,
    out: str | Path,
    command: list[str] | None = None,
    log: Callable[[str], None] = print,
) -> Path:
    """Train (or resume) ``run`` in ``out``; return the folder of its policy. The folder is
    locked while it trains; a folder of another configuration, or with checkpoints but no
    run card, is refused (``ValueError``) before anything is written."""
    out = Path(out)
    card_path = out / "run_card.json"
    card: dict[str, Any] = json.loads(card_path.read_text()) if card_path.exists() else {}
    if card and card.get("config") != json.loads(json.dumps(run.record(), default=str)):
        raise ValueError(
            f"{out} holds a run of another configuration; use a new --out "
            f"(theirs: {card.get('config')})"
        )
    if (
        not card
        and out.is_dir()
        and (_state_files(out / "checkpoints") or (out / "policy.json").exists())
    ):
        raise ValueError(f"{out} holds a run without its run_card.json: use a new --out")
    out.mkdir(parents=True, exist_ok=True)
    lock = _folder_lock(out)
    try:
        lock.acquire(timeout=0)
    except Timeout:
        raise ValueError(f"{out} is in use by another training run") from None
    try:
        return _Session(run, out, card, command, log).run()
    finally:
        lock.release()


class _Session:
    """One session of a run: its state (fresh or resumed), the loop of jitted iterations,
    checkpoints, curve, heartbeat and the card's status."""

    def __init__(
        self,
        run: JaxRun,
        out: Path,
        card: dict[str, Any],
        command: list[str] | None,
        log: Callable[[str], None],
    ) -> None:
        self.run_, self.out, self.card, self.log = run, out, card, log
        self.card_path = out / "run_card.json"
        self.store = Store(out / "checkpoints")
        self.card.update(
            {
                "config": json.loads(json.dumps(run.record(), default=str)),
                "command": command or [],
                "versions": _versions(),
                "status": "running",
                "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "pid": os.getpid(),
            }
        )
        self.t0 = time.perf_counter()
        self.before = float(card.get("wall_time_s", 0.0))

    def wall(self) -> float:
        return self.before + time.perf_counter() - self.t0

    def _write_card(self, **fields: Any) -> None:
        self.card.update(fields)
        write_json(self.card_path, self.card, default=str)

    def run(self) -> Path:
        def on_term(signum: int, frame: Any) -> None:
            raise _Interrupted

        previous = signal.signal(signal.SIGTERM, on_term)
        status, error = "finished", None
        self._write_card()
        try:
            self._learn()
        except (KeyboardInterrupt, _Interrupted):
            status = "interrupted"
        except Exception as exc:
            status = "failed"
            error = first_line(exc)
            raise
        finally:
            signal.signal(signal.SIGTERM, previous)
            if status == "interrupted" and getattr(self, "state", None) is not None:
                self._checkpoint()
            if status == "finished":
                self._export()  # before the card says finished
            self.card["sessions"] = int(self.card.get("sessions", 0)) + 1
            self._write_card(status=status, wall_time_s=self.wall(), error=error)
            if status == "interrupted":
                self.log(
                    f"interrupted: checkpoint at iteration {self.iteration}; run again to resume"
                )
        return self.out

    # -- the loop --------------------------------------------------------------------------
    def _learn(self) -> None:
        import jax

        # lazy: the jax extra, only for the algorithm or twin this run uses
        from gearshift_env.twin import core

        run, algo = self.run_, self.run_.algorithm()
        self.cfg = run.settings()
        self.env = core.make_params(scenario_pool=run.scenario_pool, **run.env_kwargs)
        fresh = algo.init(self.cfg, jax.random.key(run.seed), self.env)
        self.state = fresh
        self.iteration = 0
        for it in _state_files(self.out / "checkpoints"):
            name = f"state_{it}.npz"
            try:
                self.state = _load_state(self.store.check(name), fresh)
            except (CorruptEntry, FileNotFoundError, ValueError) as exc:
                self.store.discard(name, f"checkpoint {it} is damaged ({exc})")
                continue
            self.iteration = it
            self.log(f"resuming from iteration {it} ({self.out / 'checkpoints' / name})")
            break
        self.rows = [r for r in self._curve() if r["learner_steps"] <= self._decisions()]
        env_step = run.step_fn()
        step = jax.jit(lambda s: algo.iteration(self.cfg, s, self.env, env_step))
        per_iteration = algo.env_steps_per_iteration(self.cfg, self.env)
        last_checkpoint = beat = time.perf_counter()
        t_compile = time.perf_counter()
        while not self._done():
            t_it = time.perf_counter()
            self.state, metrics = step(self.state)
            metrics = {k: float(v) for k, v in jax.device_get(metrics).items()}
            if self.iteration == 0 or "compile_s" not in self.card:
                self.card["compile_s"] = time.perf_counter() - t_compile
            self.iteration += 1
            if not np.isfinite(metrics["J_mean"]) and not np.isfinite(metrics.get("loss", 0.0)):
                raise FloatingPointError(
                    f"iteration {self.iteration}: non-finite metrics {metrics}"
                )
            rate = per_iteration / max(time.perf_counter() - t_it, 1e-9)
            self._row(metrics)
            self.log(
                f"{run.algo} s{run.seed}: iteration {self.iteration}, "
                f"{self._env_steps() / 1e6:.1f} M env steps, {rate / 1e3:.0f} k env-steps/s, "
                f"success {100 * metrics['success']:.0f} %, median J {metrics['J_median']:.4g}; "
                f"deterministic: success {100 * metrics['eval_success']:.0f} %, "
                f"median J {metrics['eval_J_median']:.4g}; "
                f"{self.wall() / 60:.1f} min"
            )
            now = time.perf_counter()
            if now - last_checkpoint > 60 * run.checkpoint_minutes:
                self._checkpoint()
                last_checkpoint = now
            if now - beat > HEARTBEAT_S:
                beat = now
                self._write_card(wall_time_s=self.wall(), env_steps_done=self._env_steps())
        self._checkpoint()

    def _env_steps(self) -> float:
        return float(self.state.env_steps)

    def _decisions(self) -> float:
        return self._env_steps() / self.env.rules.every if hasattr(self, "env") else 0.0

    def _done(self) -> bool:
        run = self.run_
        over_time = run.minutes is not None and self.wall() >= 60 * run.minutes
        over_steps = run.env_steps is not None and self._env_steps() >= run.env_steps
        return over_time or over_steps

    # -- files -----------------------------------------------------------------------------
    def _curve_episodes(self) -> float:
        return float(self.rows[-1]["episodes"]) if self.rows else 0.0

    def _curve(self) -> list[dict[str, float]]:
        path = self.out / CURVE
        return read_curve(path) if path.exists() else []

    def _row(self, metrics: dict[str, float]) -> None:
        self.episodes = getattr(self, "episodes", self._curve_episodes()) + metrics["episodes"]
        episodes = self.episodes
        self.rows.append(
            {
                "learner_steps": self._decisions(),
                "env_steps": self._env_steps(),
                "episodes": float(episodes),
                "success_rate": metrics["success"],
                "J_median": metrics["J_median"],
                "J_median_completed": metrics["J_median_completed"],
                "J_median_deterministic": metrics["eval_J_median"],
                "success_rate_deterministic": metrics["eval_success"],
            }
        )
        write_curve(self.out / CURVE, self.rows)

    def _checkpoint(self) -> None:
        _save_state(self.store, f"state_{self.iteration}.npz", self.state)
        for old in _state_files(self.out / "checkpoints")[self.run_.keep_checkpoints :]:
            self.store.remove(f"state_{old}.npz")
        self._write_card(
            wall_time_s=self.wall(), env_steps_done=self._env_steps(), iterations=self.iteration
        )

    def _export(self) -> None:
        policy = self.run_.algorithm().policy(
            self.cfg,
            self.state,
            env=self.run_.env_kwargs,
            meta={
                "algo": self.run_.algo,
                "seed": self.run_.seed,
                "env_steps": self._env_steps(),
                "iterations": self.iteration,
            },
        )
        policy.save(self.out)
        self._write_card(env_steps_done=self._env_steps(), iterations=self.iteration)
