"""The CasADi backend of the model's ``ops`` namespace (imported only where CasADi is used)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import casadi as ca

from .ops import Ops, python_loop


def _stack(items: Sequence[Any]) -> Any:
    return ca.vertcat(*items)


CASADI = Ops(
    name="casadi",
    tanh=ca.tanh,
    sqrt=ca.sqrt,
    exp=ca.exp,
    sin=ca.sin,
    cos=ca.cos,
    fmax=ca.fmax,
    fmin=ca.fmin,
    if_else=ca.if_else,
    stack=_stack,
    loop=python_loop,
)
