"""The compiled C step inside a jitted program: ``core.step``'s rules with the kernel's step
(``kernel.StepKernel``) through a host callback (``jax.pure_callback``) in place of the JAX
model. The same numbers as the twin to the C maths' ulps; no gradients (the callback has
none); the program leaves XLA once an env step. ``benchmarks/train_throughput.py`` weighs it
against the twin."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from gearshift_env.batch import Batch, Step, decide
from gearshift_env.kernel import N_OUT, OBS_ROWS, step_kernel
from gearshift_env.observation import N_OBS

from . import core
from .ops import JAX_ARRAYS

__all__ = ["step"]


def _kernel(params: core.EnvParams) -> Any:
    r = params.rules
    c = step_kernel(params.model, r.dt, params.h_max, params.h_lash, r.form)

    def host(phase: np.ndarray, cols: np.ndarray) -> np.ndarray:
        out = np.zeros((N_OUT, cols.shape[1]))
        c.step_batch(np.asarray(phase, np.int64), np.ascontiguousarray(cols, np.float64), out)
        return out

    def kernel(b: Batch, command: jax.Array, going: jax.Array) -> tuple[jax.Array, jax.Array]:
        cols = core._cols(b, command, params)
        shape = jax.ShapeDtypeStruct((N_OUT, cols.shape[1]), jnp.float64)
        out = jax.pure_callback(host, shape, jnp.where(going, b.phase, -1), cols)
        return out, out[OBS_ROWS:].reshape(-1, 2, N_OBS)  # the kernel stores them env by env

    return kernel


def step(
    b: Batch, actions: jax.Array, params: core.EnvParams, active: jax.Array | None = None
) -> tuple[Batch, Step]:
    """``core.step`` with the compiled kernel's step."""
    if active is None:
        active = ~b.done
    return decide(
        b, actions, active, params.rules, _kernel(params), JAX_ARRAYS, core._observer(params)
    )
