"""gymnax's ``Environment`` interface on the twin: one shift, ``reset_env(key, params)`` and
``step_env(key, state, action, params)``, which gymnax-style trainers ``vmap`` over envs and
``jit`` (gymnax's own ``step`` adds the auto-reset).

``GymnaxGearshift(**kwargs)`` takes ``gym.make``'s keywords for ``Gearshift-v0`` on the fixed
schedule (the family, scenario, randomisation, weights, reward, decision rate, ...); its
``default_params`` are ``core.make_params`` of them. An episode's KPIs are in the ``info`` of
the step that ends it (``info["shift"]``, as the env's), and ``info["discount"]`` is 0 there.
Under ``vmap`` every phase's step is evaluated for every env (``core``): for speed, use
``core.step`` on a batch.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from gymnax.environments import environment, spaces

from gearshift_env.batch import Batch
from gearshift_env.model import state as S
from gearshift_env.observation import N_OBS, OBS_LIMIT

from . import core

__all__ = ["GymnaxGearshift"]


class GymnaxGearshift(environment.Environment[Batch, core.EnvParams]):
    """``Gearshift-v0`` (fixed schedule) as a gymnax environment of one shift; the state is a
    ``Batch`` of one env."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__()
        self.kwargs = dict(kwargs)
        self._params = core.make_params(**kwargs)

    @property
    def default_params(self) -> core.EnvParams:
        return self._params

    @property
    def name(self) -> str:
        return "Gearshift-v0"

    @property
    def num_actions(self) -> int:
        return S.N_U

    def reset_env(self, key: jax.Array, params: core.EnvParams) -> tuple[jax.Array, Batch]:
        b = core.reset(key, params, 1)
        return b.obs[0], b

    def step_env(
        self, key: jax.Array, state: Batch, action: Any, params: core.EnvParams
    ) -> tuple[jax.Array, Batch, jax.Array, jax.Array, dict[str, Any]]:
        b, s = core.step(state, jnp.reshape(jnp.asarray(action, jnp.float64), (1, S.N_U)), params)
        done = b.done[0]
        info = {
            "discount": self.discount(b, params),
            "shift": {k: v[0] for k, v in core.summary(b).items()},
        }
        return b.obs[0], b, s.reward[0], done, info

    def get_obs(self, state: Batch, params: Any = None, key: Any = None) -> jax.Array:
        return state.obs[0]

    def is_terminal(self, state: Batch, params: core.EnvParams) -> jax.Array:
        return state.done[0]

    def discount(self, state: Batch, params: core.EnvParams) -> jax.Array:
        return jnp.where(state.done[0], 0.0, 1.0)

    def action_space(self, params: core.EnvParams | None = None) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (S.N_U,), jnp.float64)

    def observation_space(self, params: core.EnvParams | None = None) -> spaces.Box:
        return spaces.Box(-OBS_LIMIT, OBS_LIMIT, (N_OBS,), jnp.float64)
