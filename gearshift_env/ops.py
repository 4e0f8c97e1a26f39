"""Numeric backends for the backend-agnostic model.

The model in :mod:`gearshift_env.model` never imports ``math``, ``numpy`` or ``casadi``: every
non-arithmetic operation goes through an :class:`Ops` instance. Two numeric instances live here:

* ``FLOAT``: Python floats and :mod:`math` (fastest for one env, about 2x NumPy on scalars);
* ``NUMPY``: NumPy arrays, so that every model function broadcasts over a batch axis.

The CasADi instance is built in :mod:`gearshift_env.casadi_ops` so that importing the env does
not import CasADi; the JAX one in :mod:`gearshift_env.twin.ops` (the ``[jax]`` extra).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

Fn1 = Callable[[Any], Any]
Fn2 = Callable[[Any, Any], Any]


@dataclass(frozen=True, slots=True)
class Ops:
    """The operations a model function may use besides ``+ - * / **`` and indexing."""

    name: str
    tanh: Fn1
    sqrt: Fn1
    exp: Fn1
    sin: Fn1
    cos: Fn1
    fmax: Fn2
    fmin: Fn2
    if_else: Callable[[Any, Any, Any], Any]
    stack: Callable[[Sequence[Any]], Any]
    # ``loop(n, body, carry)``: carry = body(j, carry) for j = 0 .. n-1 (a Python loop here and
    # for CasADi, where j is an int; ``lax.fori_loop`` in the JAX twin, where j is traced)
    loop: Callable[[int, Callable[[Any, Any], Any], Any], Any]


def _float_if_else(cond: Any, a: Any, b: Any) -> Any:
    return a if cond else b


def _float_stack(items: Sequence[Any]) -> Any:
    return items  # model code always passes a fresh list


def python_loop(n: int, body: Callable[[Any, Any], Any], carry: Any) -> Any:
    """``carry = body(j, carry)`` for j in range(n), unrolled in Python (j an int)."""
    for j in range(n):
        carry = body(j, carry)
    return carry


FLOAT = Ops(
    name="float",
    tanh=math.tanh,
    sqrt=math.sqrt,
    exp=math.exp,
    sin=math.sin,
    cos=math.cos,
    fmax=max,
    fmin=min,
    if_else=_float_if_else,
    stack=_float_stack,
    loop=python_loop,
)

NUMPY = Ops(
    name="numpy",
    tanh=np.tanh,
    sqrt=np.sqrt,
    exp=np.exp,
    sin=np.sin,
    cos=np.cos,
    fmax=np.maximum,
    fmin=np.minimum,
    if_else=np.where,
    stack=np.stack,
    loop=python_loop,
)
