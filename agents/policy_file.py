"""A policy as plain arrays: ``policy.npz`` (the actor's layers) and ``policy.json`` (its
architecture, the env it was trained in, how it was trained). Loading one runs no code, and
scoring it needs NumPy only (not the learner's framework).

The actor is an MLP: ``x -> act(W x + b)`` per hidden layer, a linear output, then ``clip``
(a Gaussian policy's mean, PPO) or ``tanh`` (a squashed one's, SAC) onto the action box
[-1, 1]^3. The deterministic action (the mean) is what the protocol scores.
"""

from __future__ import annotations

import json
import math
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gearshift_env.infra.files import write_json, write_with
from gearshift_env.infra.manifest import check

__all__ = ["FORMAT", "POLICY_JSON", "POLICY_NPZ", "MlpPolicy", "is_policy_folder", "load"]

FORMAT = 1
POLICY_JSON, POLICY_NPZ = "policy.json", "policy.npz"
ACTIVATIONS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "tanh": np.tanh,
    "relu": lambda x: np.maximum(x, 0.0),
}
OUTPUTS = ("clip", "tanh")


@dataclass(frozen=True)
class MlpPolicy:
    """An MLP actor as arrays (``kernels[i]``: (in, out), ``biases[i]``: (out,))."""

    kernels: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    activation: str = "tanh"
    output: str = "clip"
    env: dict[str, Any] = field(default_factory=dict)  # gym.make keywords it was trained with
    meta: dict[str, Any] = field(default_factory=dict)  # algorithm, seed, steps, ...
    obs_mean: np.ndarray | None = None  # the input is (obs - obs_mean) / obs_scale, where given
    obs_scale: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"invalid activation {self.activation!r}: one of {list(ACTIVATIONS)}")
        if self.output not in OUTPUTS:
            raise ValueError(f"invalid output {self.output!r}: one of {OUTPUTS}")
        if not self.kernels or len(self.kernels) != len(self.biases):
            raise ValueError("an MLP needs as many biases as kernels, at least one layer")
        for k, (w, b) in enumerate(zip(self.kernels, self.biases, strict=True)):
            if w.ndim != 2 or b.shape != (w.shape[1],):
                raise ValueError(f"layer {k}: a kernel {w.shape} and a bias {b.shape}")
            if k and w.shape[0] != self.kernels[k - 1].shape[1]:
                raise ValueError(
                    f"layer {k}: {w.shape[0]} inputs after {self.kernels[k - 1].shape[1]}"
                )
            if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
                raise ValueError(f"layer {k}: non-finite weights")
        for name in ("obs_mean", "obs_scale"):
            v = getattr(self, name)
            if v is not None and (
                v.shape != (self.kernels[0].shape[0],) or not np.all(np.isfinite(v))
            ):
                raise ValueError(
                    f"{name}: {np.shape(v)} finite entries for {self.kernels[0].shape[0]} inputs"
                )
        if self.obs_scale is not None and not np.all(self.obs_scale > 0):
            raise ValueError("obs_scale: entries > 0")

    @property
    def obs_dim(self) -> int:
        return int(self.kernels[0].shape[0])

    @property
    def act_dim(self) -> int:
        return int(self.kernels[-1].shape[1])

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """The deterministic action of an observation (or a batch of them)."""
        x = np.asarray(obs, np.float64)
        if x.shape[-1] != self.obs_dim:
            raise ValueError(
                f"an observation of {x.shape[-1]} entries for a policy of {self.obs_dim}"
            )
        if self.obs_mean is not None:
            x = x - self.obs_mean
        if self.obs_scale is not None:
            x = x / self.obs_scale
        act = ACTIVATIONS[self.activation]
        for w, b in zip(self.kernels[:-1], self.biases[:-1], strict=True):
            x = act(x @ w + b)
        y = x @ self.kernels[-1] + self.biases[-1]
        return np.tanh(y) if self.output == "tanh" else np.clip(y, -1.0, 1.0)

    def save(self, folder: str | Path) -> None:
        """Write ``policy.npz`` and ``policy.json`` into ``folder`` (each atomically)."""
        folder = Path(folder)
        arrays: dict[str, Any] = {f"kernel_{k}": w for k, w in enumerate(self.kernels)}
        arrays |= {f"bias_{k}": b for k, b in enumerate(self.biases)}
        for name in ("obs_mean", "obs_scale"):
            if getattr(self, name) is not None:
                arrays[name] = getattr(self, name)
        write_with(folder / POLICY_NPZ, lambda f: np.savez(f, **arrays))
        spec = {
            "format": FORMAT,
            "layers": len(self.kernels),
            "sizes": [self.obs_dim, *(int(w.shape[1]) for w in self.kernels)],
            "activation": self.activation,
            "output": self.output,
            "env": self.env,
            "meta": self.meta,
        }
        write_json(folder / POLICY_JSON, spec, default=_plain)


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    raise TypeError(f"not JSON: {type(value).__name__}")


def is_policy_folder(path: str | Path) -> bool:
    """Whether ``path`` is a folder holding a policy of this format."""
    return Path(path).is_dir() and (Path(path) / POLICY_JSON).is_file()


def load(folder: str | Path) -> MlpPolicy:
    """The policy of a folder; a missing, damaged or foreign file is a ``ValueError`` naming
    it."""

    folder = Path(folder)
    spec_file, npz_file = folder / POLICY_JSON, folder / POLICY_NPZ
    try:
        spec = json.loads(check(spec_file).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{spec_file}: not a readable policy description ({exc})") from exc
    if not isinstance(spec, dict) or spec.get("format") != FORMAT:
        raise ValueError(f"{spec_file}: not a policy of format {FORMAT} (its: {spec!r:.80})")
    try:
        with np.load(check(npz_file), allow_pickle=False) as data:
            n = int(spec["layers"])
            kernels = tuple(np.asarray(data[f"kernel_{k}"], np.float64) for k in range(n))
            biases = tuple(np.asarray(data[f"bias_{k}"], np.float64) for k in range(n))
            norm = {
                name: np.asarray(data[name], np.float64) if name in data.files else None
                for name in ("obs_mean", "obs_scale")
            }
    except (OSError, KeyError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise ValueError(f"{npz_file}: not a readable policy's weights ({exc})") from exc
    try:
        return MlpPolicy(
            kernels,
            biases,
            str(spec.get("activation", "tanh")),
            str(spec.get("output", "clip")),
            dict(spec.get("env", {})),
            dict(spec.get("meta", {})),
            **norm,
        )
    except ValueError as exc:
        raise ValueError(f"{npz_file}: {exc}") from exc
