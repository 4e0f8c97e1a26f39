"""Training PPO and SAC on the batched ``Gearshift`` env, resumable, with a run card.

``gearshift train --algo {ppo,sac} [--timesteps N] [--seed S] [--out DIR]`` trains on
``GearshiftSb3VecEnv`` (the natively batched env) behind ``VecMonitor`` and ``VecNormalize``
(observations normalised), on the ``scaled`` rewards of ``agents.vec_env`` by default (an
episode's cost spans 1e1 for an optimal shift to 1e6 for a wild one, and a failure must stay
the worst outcome). ``--residual heuristic`` learns a correction of the heuristic controller
instead of the whole action (``agents.residual``; its own defaults,
``agents.config.RESIDUAL_DEFAULTS``); there ``timesteps`` counts the learner's decisions, each
``residual_every`` env steps. The run folder holds:

* ``run_card.json``: command, versions, hyperparameters, seed, env kwargs, timesteps done,
  wall time (summed over resumed sessions), status;
* ``checkpoints/``: the model, the normalisation statistics (and SAC's replay buffer) every
  ``checkpoint_every`` steps and when the run is interrupted (Ctrl-C or SIGTERM);
* ``tb/``: TensorBoard logs; ``model.zip`` and ``vecnormalize.npz`` at the end.

Nothing in a run folder is a pickle (``agents.saving``): loading one runs no code.

Running the same command on a folder with checkpoints resumes from the latest one: the step
counter, the optimiser, the normalisation and the replay buffer continue, so no finished step is
lost or repeated (the episodes that were running restart, from freshly drawn scenarios).
"""

from __future__ import annotations

import json
import os
import platform
import signal
import socket
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from filelock import FileLock, Timeout

import gearshift_env
from baselines.heuristic import Gains
from gearshift_env.infra.files import CorruptEntry, Store, write_json, write_with
from gearshift_env.infra.messages import first_line

from .config import TrainConfig
from .expert_data import behaviour_clone, dataset_arrays, load_minari
from .pool_data import load_pool, pool_folder
from .residual import ResidualVecEnv
from .saving import (
    NORMALIZATION_FILE,
    complete_checkpoints,
    load_model,
    load_normalization,
    load_replay_buffer,
    save_normalization,
    save_replay_buffer,
    saved_steps,
)
from .shift_curve import ShiftCurve
from .vec_env import GearshiftSb3VecEnv


def _versions() -> dict[str, str]:
    import gymnasium
    import stable_baselines3
    import torch

    return {
        "gearshift": gearshift_env.__version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "gymnasium": gymnasium.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
    }


def _checkpoint_files(steps: int, sac: bool) -> list[str]:
    files = [f"model_{steps}.zip", f"vecnormalize_{steps}.npz"]
    return [*files, f"replay_buffer_{steps}.npz"] if sac else files


def _latest_checkpoint(folder: Path, sac: bool = False) -> tuple[int, Path] | None:
    """(timesteps, model file) of the newest checkpoint whose files are all intact (checked
    against their checksums); a damaged one is reported, moved aside, and the next older
    one is tried."""
    store = Store(folder / "checkpoints")
    for steps in complete_checkpoints(folder):
        bad = None
        for name in _checkpoint_files(steps, sac):
            try:
                store.check(name)
            except (CorruptEntry, FileNotFoundError) as exc:
                bad = exc
                break
        if bad is None:
            return steps, store.path(f"model_{steps}.zip")
        for name in _checkpoint_files(steps, sac):
            if store.exists(name):
                store.discard(name, f"checkpoint {steps} is damaged ({bad})")
    return None


def _prune(folder: Path, keep: int) -> None:
    """Delete all but the ``keep`` newest complete checkpoints, and the replay buffers (230 MB
    each for SAC's default size) of all but the two newest."""
    store = Store(folder)
    steps = sorted(saved_steps(folder))
    for old in steps[:-keep]:
        for name in (f"model_{old}.zip", f"vecnormalize_{old}.npz"):
            store.remove(name)
    for old in steps[:-2]:
        store.remove(f"replay_buffer_{old}.npz")


class _Interrupted(BaseException):
    """SIGTERM, raised like KeyboardInterrupt so that no ``except Exception`` on the way can
    swallow it (a run once went on after a SIGTERM; the cause was not traced)."""


def make_env(config: TrainConfig, seed: int) -> Any:
    """The training env: the batched env, monitored and normalised."""
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    gamma = config.merged()["gamma"]
    kwargs = config.env_options
    if kwargs.get("reward") == "shaped":  # the shaping's discount is the learner's
        kwargs.setdefault("gamma", gamma)
    inner: Any = GearshiftSb3VecEnv(
        config.env_id, config.envs, reward_transform=config.transform, **kwargs
    )
    if config.residual is not None:
        gains = Gains.from_dict(config.residual_gains) if config.residual_gains else None
        pool = load_pool(pool_folder(config.residual_pool)) if config.residual_pool else None
        inner = ResidualVecEnv(inner, config.residual_scale, config.residual_every, gains, pool)
    venv = VecMonitor(inner)
    venv.seed(seed)
    return VecNormalize(venv, norm_obs=True, norm_reward=False, gamma=gamma)


HEARTBEAT_S = 30.0  # how often a running session writes its wall time into the run card


def read_card(folder: str | Path) -> dict[str, Any]:
    """A run folder's card, with a session that died without a word (``kill -9``, a power
    cut: the card still says "running" but nobody holds the folder's lock) booked as
    ``"killed"``, its wall time up to its last heartbeat added to ``wall_time_s``."""
    path = Path(folder) / "run_card.json"
    card: dict[str, Any] = json.loads(path.read_text()) if path.exists() else {}
    if card.get("status") == "running":
        lock = _folder_lock(Path(folder))
        try:
            lock.acquire(timeout=0)
        except Timeout:  # another process runs it right now
            return card
        try:
            session = card.pop("session", {})
            card["wall_time_s"] = card.get("wall_time_s", 0.0) + session.get("wall_time_s", 0.0)
            card["sessions"] = card.get("sessions", 0) + 1
            card.setdefault("killed_sessions", []).append(session)
            card["status"] = "killed"
            write_json(path, card, default=str)
        finally:
            lock.release()
    return card


def _folder_lock(folder: Path) -> FileLock:
    return FileLock(str(folder / ".run.lock"))


def train(config: TrainConfig, out: str | Path, command: list[str] | None = None) -> Path:
    """Train (or resume) the run of ``config`` in ``out``; return the final model's path.

    The run folder is locked while it trains: a second process on the same folder stops with
    a ``ValueError`` instead of overwriting the first one's checkpoints."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    card = read_card(out)  # books a session that was killed before it could
    lock = _folder_lock(out)
    try:
        lock.acquire(timeout=0)
    except Timeout:
        raise ValueError(f"{out} is in use by another training run") from None
    try:
        return _train_locked(config, out, card, command)
    finally:
        lock.release()


def train_task(item: tuple[TrainConfig, str, list[str] | None]) -> str:
    """``train(config, out, command)`` of one seed's run, as a sweep task (``gearshift train
    --seeds``, ``gearshift_env.infra.sweep``): a retried task resumes from the run's checkpoints."""
    config, out, command = item
    return str(train(config, out, command))


def _where() -> dict[str, str]:
    """The machine a session runs on, and its Ray node when it runs as a Ray task."""
    where = {"host": socket.gethostname()}
    if "ray" in sys.modules:
        import ray

        if ray.is_initialized():
            where["ray_node"] = str(ray.get_runtime_context().get_node_id())
    return where


def _train_locked(
    config: TrainConfig, out: Path, card: dict[str, Any], command: list[str] | None
) -> Path:
    import torch

    torch.set_num_threads(1)
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    if not card and (saved_steps(out / "checkpoints") or (out / "model.zip").exists()):
        raise ValueError(
            f"{out} holds a run without its run_card.json: its settings are unknown, so it is "
            "not resumed; restore the card or use a new --out"
        )
    if card and card.get("config") != _config_dict(config):
        raise ValueError(
            f"{out} holds a run of another configuration; use a new --out "
            f"(theirs: {card.get('config')})"
        )
    run = _Run(config, out, card)
    card.update(
        {
            "config": _config_dict(config),
            "hyperparameters": config.merged(),
            "command": command or sys.argv,
            "versions": _versions(),
            "status": "running",
            "session": run.session,
        }
    )
    write_json(run.card_path, card, default=str)
    if run.learn() == "learned":
        run.checkpoint()  # a later, longer run of the same configuration resumes from here
        write_with(out / "model.zip", run.model.save)
        write_with(out / NORMALIZATION_FILE, lambda f: save_normalization(run.env, f))
        card["status"] = "finished"  # only now: the model is written
        write_json(run.card_path, card, default=str)
    return out / "model.zip"


class _Run:
    """One session of a run: the model (resumed from the latest checkpoint or built), its
    checkpoints, the run card's heartbeat, and the learning until done or interrupted."""

    def __init__(self, config: TrainConfig, out: Path, card: dict[str, Any]) -> None:
        from stable_baselines3 import PPO, SAC

        self.config, self.card, self.card_path = config, card, out / "run_card.json"
        self.sac = config.algo == "sac"
        algo_cls: Any = {"ppo": PPO, "sac": SAC}[config.algo]
        latest = _latest_checkpoint(out, self.sac)
        self.done = latest[0] if latest else 0
        env = make_env(config, config.seed + self.done)  # a resumed run draws new scenarios
        self.store = Store(out / "checkpoints")
        if latest is not None:
            steps, path = latest
            print(f"resuming {out} from {path.name} ({steps} steps)", file=sys.stderr, flush=True)
            load_normalization(self.store.path(f"vecnormalize_{steps}.npz")).restore(env)
            self.model = load_model(algo_cls, path, env=env, **config.merged())
            if self.sac:
                buffer = self.store.path(f"replay_buffer_{steps}.npz")
                load_replay_buffer(self.model.replay_buffer, buffer)
        else:
            self.model = algo_cls(
                "MlpPolicy",
                env,
                seed=config.seed,
                device="cpu",
                tensorboard_log=str(out / "tb"),
                verbose=0,
                **config.merged(),
            )
            if config.bc_dataset is not None:
                card["bc"] = _warm_start(self.model, env, config)
        self.env = env
        self.t0 = time.perf_counter()
        self.session: dict[str, Any] = {
            "pid": os.getpid(),
            **_where(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "wall_time_s": 0.0,
            "resumed_from_steps": self.done,  # 0: a new run
        }

    def checkpoint(self) -> None:
        steps, store = self.model.num_timesteps, self.store
        store.put_with(f"model_{steps}.zip", self.model.save)  # a file object: no suffix added
        if self.sac:
            buffer = self.model.replay_buffer
            store.put_with(f"replay_buffer_{steps}.npz", lambda f: save_replay_buffer(buffer, f))
        # last: a checkpoint with its normalisation is complete
        store.put_with(f"vecnormalize_{steps}.npz", lambda f: save_normalization(self.env, f))
        _prune(store.root, self.config.keep_checkpoints)

    def heartbeat(self) -> None:
        self.session["wall_time_s"] = time.perf_counter() - self.t0
        self.session["timesteps_done"] = int(self.model.num_timesteps)
        write_json(self.card_path, self.card, default=str)

    def learn(self) -> str:
        """Learn the remaining timesteps: "learned" (the model is then written and the run
        ``finished``), "interrupted" (Ctrl-C, SIGTERM) with a checkpoint of the steps learned
        from, or, on any other error, the card ``failed`` with the error's first line and the
        error raised. The run card is closed every way."""

        def on_term(signum: int, frame: Any) -> None:
            raise _Interrupted

        every = _every(self)
        previous = signal.signal(signal.SIGTERM, on_term)
        status, model, card = "learned", self.model, self.card
        try:
            remaining = self.config.timesteps - model.num_timesteps
            if remaining > 0:
                model.learn(
                    remaining,
                    callback=[every, ShiftCurve(self.card_path.parent), _warmup(self)],
                    reset_num_timesteps=False,
                    progress_bar=self.config.progress_bar,
                    tb_log_name=self.config.algo,
                )
        except (KeyboardInterrupt, _Interrupted):
            status = "interrupted"
            model.num_timesteps = every.trained  # a half-collected PPO rollout is collected again
            self.checkpoint()
        except Exception as exc:  # a full disk, a diverged learner: a crash, said as one
            status = "failed"
            card["error"] = first_line(exc)
            raise
        finally:
            signal.signal(signal.SIGTERM, previous)
            wall = time.perf_counter() - self.t0
            card.pop("session", None)
            card["wall_time_s"] = card.get("wall_time_s", 0.0) + wall
            card["sessions"] = card.get("sessions", 0) + 1
            card["timesteps_done"] = int(model.num_timesteps)
            card["status"] = status
            card["last_session"] = {**self.session, "wall_time_s": wall}
            write_json(self.card_path, card, default=str)
        return status


def _every(run: _Run) -> Any:
    """The callback of a session: checkpoints at whole updates (PPO's at the start of a rollout,
    the previous one trained on; SAC's at any step, each step stored and trained on), a
    heartbeat in the run card every ``HEARTBEAT_S`` seconds."""
    from stable_baselines3.common.callbacks import BaseCallback

    every_steps = run.config.checkpoint_every

    class Every(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.next = (run.done // every_steps + 1) * every_steps
            self.trained = run.done  # timesteps whose data the weights have learned from
            self.beat = time.perf_counter()

        def _maybe(self) -> None:
            if self.num_timesteps >= self.next:
                run.checkpoint()
                self.next += every_steps
                run.heartbeat()

        def _on_rollout_start(self) -> None:
            if not run.sac:
                self.trained = self.num_timesteps
                self._maybe()

        def _on_step(self) -> bool:
            if run.sac:
                self.trained = self.num_timesteps
                self._maybe()
            if time.perf_counter() - self.beat > HEARTBEAT_S:
                self.beat = time.perf_counter()
                run.heartbeat()
            return True

    return Every()


def _warmup(run: _Run) -> Any:
    """The callback that keeps PPO's actor (its network, action head and log std) frozen for
    the rollouts that start before ``critic_warmup`` timesteps: only the critic learns."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Warmup(BaseCallback):
        def _on_rollout_start(self) -> None:
            if run.sac:
                return
            frozen = self.num_timesteps < run.config.critic_warmup
            policy: Any = self.model.policy
            actor = [policy.action_net, policy.mlp_extractor.policy_net]
            for p in [policy.log_std, *(q for m in actor for q in m.parameters())]:
                p.requires_grad_(not frozen)

        def _on_step(self) -> bool:
            return True

    return Warmup()


def _warm_start(model: Any, env: Any, config: TrainConfig) -> dict[str, Any]:
    """Behaviour cloning from the expert dataset before RL; the observation normalisation
    starts from the demonstrations' statistics."""

    assert config.bc_dataset is not None
    dataset = load_minari(config.bc_dataset)
    obs, actions = dataset_arrays(dataset)
    env.obs_rms.mean = obs.mean(axis=0).astype(np.float64)
    env.obs_rms.var = obs.var(axis=0).astype(np.float64) + 1e-8
    env.obs_rms.count = float(len(obs))
    t0 = time.perf_counter()
    losses = behaviour_clone(
        model, env.normalize_obs(obs), actions, epochs=config.bc_epochs, seed=config.seed
    )
    if config.algo == "ppo":
        import torch

        with torch.no_grad():
            model.policy.log_std.fill_(config.bc_log_std)
    return {
        "dataset": str(config.bc_dataset),
        "episodes": int(dataset.total_episodes),
        "steps": len(obs),
        "epochs": config.bc_epochs,
        "loss_first": losses[0],
        "loss_last": losses[-1],
        "time_s": time.perf_counter() - t0,
    }


def _config_dict(config: TrainConfig) -> dict[str, Any]:
    """The run card's record of a configuration, with the defaults it took from the
    hyperparameter file resolved (what a resumed run is checked against, what ``gearshift
    evaluate`` builds the env from)."""
    d = asdict(config)
    d["reward_transform"], d["env_kwargs"] = config.transform, config.env_options
    for key in ("timesteps", "progress_bar", "checkpoint_every", "keep_checkpoints"):
        d.pop(key)  # a run may be extended, and its checkpoints do not change what it learns
    if d["residual"] is None:
        # as in the run cards written before residual policies
        del d["residual"], d["residual_scale"], d["residual_every"]
    if d.get("residual_gains") is None:
        d.pop("residual_gains", None)  # as in the run cards written before tuned bases
    if d.get("residual_pool") is None:
        d.pop("residual_pool", None)  # as in the run cards written before the pool's base
    if not d.get("critic_warmup"):
        d.pop("critic_warmup", None)  # as in the run cards written before the warm-up
    return json.loads(json.dumps(d, default=str))
