"""The files of a run, read and written without pickle: loading one runs no code.

* **Normalisation statistics** (``vecnormalize.npz``): the running mean, variance and count of
  the observations (and returns) of SB3's ``VecNormalize`` with its settings, as arrays;
  ``Normalization`` applies them for evaluation and ``restore`` puts them back into a fresh
  ``VecNormalize`` to resume.
* **Replay buffers** (``replay_buffer_<steps>.npz``): the filled part of SAC's buffer as arrays.
* **Models** (``model.zip``, SB3's format): the weights are read by ``torch.load`` with
  ``weights_only=True``; the entries SB3 stores as cloudpickle (the spaces, the policy class,
  the schedules, the last observations) are not unpickled but rebuilt: the spaces from the
  readable copy SB3 writes beside each pickle, the rest from the algorithm's defaults and the
  run's hyperparameters (``load_model``).

A folder written elsewhere (rl-zoo3's ``vecnormalize.pkl``, a run of an older release) holds
pickles, which run code when loaded: ``load_normalization`` reads one only when told to trust
it (``gearshift evaluate --trust-pickle``).
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

__all__ = [
    "NORMALIZATION_FILE",
    "Normalization",
    "UntrustedPickle",
    "complete_checkpoints",
    "load_model",
    "load_normalization",
    "load_replay_buffer",
    "numbered",
    "save_normalization",
    "save_replay_buffer",
    "saved_steps",
]

NORMALIZATION_FILE = "vecnormalize.npz"
_SETTINGS = ("clip_obs", "clip_reward", "gamma", "epsilon", "norm_obs", "norm_reward")


class UntrustedPickle(ValueError):
    """A pickle that would be loaded without the user having said to trust it."""


@dataclass(frozen=True)
class Normalization:
    """``VecNormalize``'s statistics and settings, as arrays (``normalize_obs`` as SB3's)."""

    obs_mean: np.ndarray
    obs_var: np.ndarray
    obs_count: float
    ret_mean: np.ndarray
    ret_var: np.ndarray
    ret_count: float
    clip_obs: float
    clip_reward: float
    gamma: float
    epsilon: float
    norm_obs: bool
    norm_reward: bool

    @classmethod
    def of(cls, vecnorm: Any) -> Normalization:
        """The statistics of a ``VecNormalize``."""
        obs, ret = vecnorm.obs_rms, vecnorm.ret_rms
        return cls(
            np.asarray(obs.mean), np.asarray(obs.var), float(obs.count),
            np.asarray(ret.mean), np.asarray(ret.var), float(ret.count),
            *(getattr(vecnorm, name) for name in _SETTINGS),
        )  # fmt: skip

    def normalize_obs(self, obs: np.ndarray) -> np.ndarray:
        """Observations scaled as ``VecNormalize.normalize_obs`` scales them."""
        if not self.norm_obs:
            return obs
        scaled = (obs - self.obs_mean) / np.sqrt(self.obs_var + self.epsilon)
        return np.clip(scaled, -self.clip_obs, self.clip_obs).astype(obs.dtype)

    def restore(self, vecnorm: Any) -> Any:
        """Put these statistics into a fresh ``VecNormalize`` (to resume a run); returns it."""
        if vecnorm.obs_rms.mean.shape != self.obs_mean.shape:
            raise ValueError(
                f"normalisation of {self.obs_mean.shape} observations for an env of "
                f"{vecnorm.obs_rms.mean.shape}"
            )
        for rms, mean, var, count in (
            (vecnorm.obs_rms, self.obs_mean, self.obs_var, self.obs_count),
            (vecnorm.ret_rms, self.ret_mean, self.ret_var, self.ret_count),
        ):
            rms.mean, rms.var, rms.count = mean.copy(), var.copy(), count
        for name in _SETTINGS:
            setattr(vecnorm, name, getattr(self, name))
        return vecnorm


_FIELDS = tuple(Normalization.__dataclass_fields__)


def save_normalization(vecnorm: Any, f: IO[bytes]) -> None:
    """Write a ``VecNormalize``'s statistics (or a ``Normalization``) as an npz to an open
    binary file."""
    stats = vecnorm if isinstance(vecnorm, Normalization) else Normalization.of(vecnorm)
    arrays: dict[str, Any] = {name: np.asarray(getattr(stats, name)) for name in _FIELDS}
    np.savez(f, **arrays)


def load_normalization(path: str | Path, trust_pickle: bool = False) -> Normalization:
    """The statistics of a ``vecnormalize.npz`` (or, with ``trust_pickle``, of a pickled
    ``VecNormalize``, as rl-zoo3 writes; without it such a file is refused)."""
    path = Path(path)
    if path.suffix == ".pkl":
        if not trust_pickle:
            raise UntrustedPickle(
                f"{path} is a pickle, and loading a pickle runs whatever code it holds: "
                "pass --trust-pickle if you trust whoever wrote it"
            )
        import pickle

        with path.open("rb") as f:
            return Normalization.of(pickle.load(f))
    with np.load(path, allow_pickle=False) as data:
        fields = {name: data[name] for name in _FIELDS}
    for name in ("obs_count", "ret_count", "clip_obs", "clip_reward", "gamma", "epsilon"):
        fields[name] = float(fields[name])
    fields["norm_obs"], fields["norm_reward"] = (
        bool(fields["norm_obs"]),
        bool(fields["norm_reward"]),
    )
    return Normalization(**fields)


_BUFFER = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def save_replay_buffer(buffer: Any, f: IO[bytes]) -> None:
    """Write the filled part of an SB3 ``ReplayBuffer`` as an npz to an open binary file."""
    n = buffer.buffer_size if buffer.full else buffer.pos
    arrays = {name: getattr(buffer, name)[:n] for name in _BUFFER if name in vars(buffer)}
    np.savez(f, pos=buffer.pos, full=buffer.full, **arrays)


def load_replay_buffer(buffer: Any, path: str | Path) -> None:
    """Fill an SB3 ``ReplayBuffer`` of the same shape from ``save_replay_buffer``'s file."""
    with np.load(path, allow_pickle=False) as data:
        for name in _BUFFER:
            if name in data:
                stored, target = data[name], getattr(buffer, name)
                if stored.shape[1:] != target.shape[1:] or len(stored) > len(target):
                    raise ValueError(f"{path}: a buffer of {stored.shape} for {target.shape}")
                target[: len(stored)] = stored
        buffer.pos, buffer.full = int(data["pos"]), bool(data["full"])


def _box(readable: dict[str, Any], where: str) -> Any:
    """A Box space from the readable copy SB3 writes beside a pickled one."""
    from gymnasium import spaces

    if readable.get(":type:") != "<class 'gymnasium.spaces.box.Box'>":
        raise UntrustedPickle(f"{where}: a space of {readable.get(':type:')}, not a Box")
    shape, dtype = tuple(readable["_shape"]), np.dtype(readable["dtype"])

    def values(text: str) -> np.ndarray:
        return np.array(text.replace("[", " ").replace("]", " ").split(), dtype).reshape(shape)

    return spaces.Box(values(readable["low"]), values(readable["high"]), shape, dtype)


def load_model(cls: Any, path: str | Path, env: Any = None, **hyperparameters: Any) -> Any:
    """An SB3 model of algorithm ``cls`` from its ``model.zip``, with nothing unpickled (see
    the module docstring); ``hyperparameters`` (the run's) give the schedules to resume with."""
    from stable_baselines3.common.buffers import ReplayBuffer, RolloutBuffer

    path = Path(path)
    with zipfile.ZipFile(path) as z:
        data = json.loads(z.read("data"))
    pickled = {k for k, v in data.items() if isinstance(v, dict) and ":serialized:" in v}
    rebuilt: dict[str, Any] = {
        "policy_class": cls.policy_aliases["MlpPolicy"],
        "observation_space": _box(data["observation_space"], f"{path} observation_space"),
        "action_space": _box(data["action_space"], f"{path} action_space"),
        "lr_schedule": float(hyperparameters.get("learning_rate", 3e-4)),
        "learning_rate": float(hyperparameters.get("learning_rate", 3e-4)),  # rl-zoo3 pickles it
        "clip_range": float(hyperparameters.get("clip_range", 0.2)),
        "train_freq": hyperparameters.get("train_freq", 1),
        "rollout_buffer_class": RolloutBuffer,
        "replay_buffer_class": ReplayBuffer,
    }
    custom = {key: rebuilt.get(key) for key in pickled}  # the rest (last observations): None
    return cls.load(str(path), env=env, device="cpu", custom_objects=custom)


def numbered(folder: Path, prefix: str) -> list[int]:
    """The numbers N of the files ``<prefix>N.npz`` in ``folder``, newest (largest) first."""
    found = []
    for path in folder.glob(f"{prefix}*.npz"):
        stem = path.name[len(prefix) : -len(".npz")]
        if stem.isdigit():
            found.append(int(stem))
    return sorted(found, reverse=True)


def saved_steps(folder: Path) -> list[int]:
    """Timesteps of the normalisation files in a checkpoints folder (written last of a
    checkpoint), newest first."""
    return numbered(folder, "vecnormalize_")


def complete_checkpoints(folder: Path) -> list[int]:
    """Timesteps of the complete checkpoints (their normalisation written last), newest first."""
    ckpt = folder / "checkpoints"
    return [s for s in saved_steps(ckpt) if (ckpt / f"model_{s}.zip").exists()]
