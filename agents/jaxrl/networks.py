"""The learners' networks (flax): MLP actors and critics, and the actor as plain arrays.

An actor maps the observation (float32) to the mean of its action; PPO's is a Gaussian with a
state-independent log standard deviation, SAC's a tanh-squashed Gaussian whose log standard
deviation is a second head. ``to_policy`` exports an actor's mean as an
``agents.policy_file.MlpPolicy`` (NumPy arrays), which the protocol scores.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax.numpy as jnp
import numpy as np

from agents.policy_file import MlpPolicy

__all__ = ["Mlp", "QPair", "SquashedActor", "to_policy"]


class Mlp(nn.Module):
    """Dense layers of ``hidden`` units (tanh), then a linear output of ``out`` units."""

    hidden: Sequence[int]
    out: int
    scale: float = 1.0  # of the output layer's initial weights (small: near-zero actions)

    @nn.compact
    def __call__(self, x: Any) -> Any:
        for k, width in enumerate(self.hidden):
            x = nn.tanh(
                nn.Dense(
                    width, kernel_init=nn.initializers.orthogonal(np.sqrt(2)), name=f"hidden_{k}"
                )(x)
            )
        init = nn.initializers.orthogonal(self.scale)
        return nn.Dense(self.out, kernel_init=init, name="output")(x)


class SquashedActor(nn.Module):
    """SAC's actor: the mean and the log standard deviation of a Gaussian before tanh."""

    hidden: Sequence[int]
    act_dim: int

    @nn.compact
    def __call__(self, x: Any) -> tuple[Any, Any]:
        for k, width in enumerate(self.hidden):
            x = nn.tanh(nn.Dense(width, name=f"hidden_{k}")(x))
        mean = nn.Dense(self.act_dim, name="output")(x)
        log_std = nn.Dense(self.act_dim, name="log_std")(x)
        return mean, jnp.clip(log_std, -10.0, 2.0)


class QPair(nn.Module):
    """Two Q networks (clipped double Q) of (observation, action)."""

    hidden: Sequence[int]

    @nn.compact
    def __call__(self, obs: Any, action: Any) -> Any:
        x = jnp.concatenate([obs, action], axis=-1)
        q = [Mlp(self.hidden, 1, name=f"q{k}")(x)[..., 0] for k in range(2)]
        return jnp.stack(q)


def to_policy(
    params: Any, hidden: Sequence[int], output: str, env: dict[str, Any], meta: dict[str, Any]
) -> MlpPolicy:
    """An actor's mean (flax parameters of ``Mlp`` or ``SquashedActor``) as an ``MlpPolicy``."""
    names = [f"hidden_{k}" for k in range(len(hidden))] + ["output"]
    kernels = tuple(np.asarray(params[n]["kernel"], np.float64) for n in names)
    biases = tuple(np.asarray(params[n]["bias"], np.float64) for n in names)
    return MlpPolicy(kernels, biases, "tanh", output, env, meta)
