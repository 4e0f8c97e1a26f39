"""The JAX backend of the model's ``ops`` namespace and of the step's rules (``episode.Arith``).

Importing this module switches JAX to float64 (``jax_enable_x64``) for the whole process: the
twin evaluates the model in the precision of the compiled env, so that both give the same
numbers to 1e-9. A learner's own arithmetic may still run in float32 (it casts its inputs).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402  (after the float64 switch)

from gearshift_env.episode import CHECK0, Arith  # noqa: E402
from gearshift_env.ops import Ops  # noqa: E402

__all__ = ["JAX", "JAX_ARRAYS", "float64"]


def _loop(n: int, body: Callable[[Any, Any], Any], carry: Any) -> Any:
    """``lax.fori_loop``: the substeps compiled once, not unrolled (compile time); the carry's
    scalars (a jerk's 0.0) broadcast to the batch the body makes of them."""
    carry = jax.tree.map(jnp.asarray, carry)
    shapes = jax.eval_shape(lambda c: body(jnp.int64(0), c), carry)
    carry = jax.tree.map(lambda x, s: jnp.broadcast_to(x, s.shape).astype(s.dtype), carry, shapes)
    return jax.lax.fori_loop(0, n, body, carry)


def _stack(items: Any) -> list[Any]:
    return list(items)


# The model over n envs at once, as structure of arrays: a quantity is an (n,) array and a
# vector of quantities a Python list of them (``stack``), so that all the model computes is
# elementwise over envs and XLA fuses it into few loops (a vmap of one env's vector code ran
# at half the speed: each stack and index became a concatenate or a slice).
JAX = Ops(
    name="jax",
    tanh=jnp.tanh,
    sqrt=jnp.sqrt,
    exp=jnp.exp,
    sin=jnp.sin,
    cos=jnp.cos,
    fmax=jnp.maximum,
    fmin=jnp.minimum,
    if_else=jnp.where,
    stack=_stack,
    loop=_loop,
)


def _first_check(margins: Any) -> Any:
    margins = jnp.asarray(margins)
    broken = (margins > 0).any(axis=0)
    return jnp.where(broken, CHECK0 + jnp.argmax(margins > 0, axis=0), 0)


# ``any`` answers "may any entry be true": traced values cannot steer Python, so every branch
# that the NumPy rules skip where no env needs it is evaluated (and masked) here.
JAX_ARRAYS = Arith(
    where=jnp.where,
    isfinite=jnp.isfinite,
    not_=jnp.logical_not,
    any=lambda c: True,
    first_check=_first_check,
    xp=jnp,
    ops=JAX,
)


def float64() -> bool:
    """Whether JAX computes in float64 (the twin's precondition)."""
    return bool(jax.config.read("jax_enable_x64"))
