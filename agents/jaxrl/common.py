"""What the JAX learners share: running observation statistics, a flax module's output, and
the deterministic policy's shifts measured inside the jitted iteration."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from gearshift_env.twin import core

__all__ = [
    "ObsStats",
    "apply",
    "deterministic_shifts",
    "horizon",
    "normalize",
    "scale",
    "stats_init",
    "update",
]

CLIP = 10.0  # normalised observations are clipped to +-CLIP


class ObsStats(NamedTuple):
    """Running mean and variance of the observations (Chan's parallel update)."""

    weight: jax.Array  # observations counted
    mean: jax.Array
    m2: jax.Array


def stats_init(dim: int) -> ObsStats:
    """Statistics of no observation yet (a tiny count: the first update sets them)."""
    small = jnp.asarray(1e-4, jnp.float32)
    return ObsStats(small, jnp.zeros(dim, jnp.float32), jnp.full(dim, 1e-4, jnp.float32))


def update(s: ObsStats, x: jax.Array, mask: jax.Array) -> ObsStats:
    """The statistics with the rows of ``x`` (n, dim) where ``mask`` (n,) added."""
    w = mask.astype(jnp.float32)[:, None]
    n = w.sum()
    mean = (x * w).sum(axis=0) / jnp.maximum(n, 1.0)
    m2 = (((x - mean) ** 2) * w).sum(axis=0)
    total = s.weight + n
    delta = mean - s.mean
    return ObsStats(
        total,
        s.mean + delta * n / total,
        s.m2 + m2 + delta**2 * s.weight * n / total,
    )


def scale(s: ObsStats) -> jax.Array:
    return jnp.sqrt(s.m2 / s.weight + 1e-8)


def normalize(s: ObsStats, x: jax.Array) -> jax.Array:
    """``x`` centred and scaled by the statistics, clipped to +-``CLIP``."""
    return jnp.clip((x - s.mean) / scale(s), -CLIP, CLIP)


def apply(net: Any, params: Any, *x: Any) -> Any:
    """A flax module's output (typed loosely: flax's ``apply`` returns a union)."""
    return net.apply({"params": params}, *x)


def horizon(env: core.EnvParams) -> int:
    """Decisions until every env's shift has ended on the fixed schedule."""
    r = env.rules
    steps = round(r.t_end / r.dt)
    return -(-steps // r.every)


def deterministic_shifts(
    act: Callable[[jax.Array], jax.Array], env: core.EnvParams, step: Any, n: int
) -> dict[str, jax.Array]:
    """The shifts of the first ``n`` scenarios of the pool (cycled) under the deterministic
    policy ``act`` (observation float32 -> action): their median J and success rate."""
    member = jnp.arange(n) % env.pool_size
    b = core.reset(None, env, n, member=member)

    def one(b: Any, _: Any) -> tuple[Any, None]:
        a = act(b.obs.astype(jnp.float32))
        b, _ = step(b, a.astype(jnp.float64), env, ~b.done)
        return b, None

    b, _ = jax.lax.scan(one, b, None, length=horizon(env))
    summary = core.summary(b)
    return {"eval_J_median": jnp.median(summary["J"]), "eval_success": summary["success"].mean()}
