"""The JAX twin's batched env: n shifts reset and stepped by pure functions, jittable,
``vmap``-able and differentiable.

The step is the compiled env's (``batch.decide`` over ``step.step_outputs`` and
``episode.compiled_step``'s rules), evaluated with ``jax.numpy`` in float64 (``twin.ops``).
Each phase's step is its own function (its RK4 substeps a ``lax.fori_loop``); a batch runs a
phase's function only where one of its envs is in that phase (``lax.cond``), so a batch whose
envs share a phase, as on the fixed schedule from a common start, pays for one phase a step.
Under an outer ``vmap`` (the single-env interface, ``twin.gymnax``) the conditions become
selects and every phase is evaluated: correct, and slower.

``EnvParams`` holds what ``gym.make`` would be given, made into arrays once: the scenario pool
(each member's numbers, steady start, first observation) and, static, the rules and the model.
``make_params`` builds it with the single env's argument checks and the batched env's pool.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from gearshift_env.batch import Batch, Rules, Step, decide, select
from gearshift_env.decisions import start_action
from gearshift_env.model.params import Params
from gearshift_env.model.phases import PHASES
from gearshift_env.model.scenario import Scenario, scenario_of
from gearshift_env.observation import N_OBS, observation
from gearshift_env.reward import potential
from gearshift_env.step import (
    END_PARTS,
    N_IN,
    N_OUT,
    OBS_ROWS,
    OUT,
    WEIGHT_FIELDS,
    end_parts,
    step_parts,
)
from gearshift_env.vector import GearshiftVectorEnv

from .ops import JAX, JAX_ARRAYS, float64

__all__ = ["EnvParams", "make_params", "reset", "reset_where", "step"]


@struct.dataclass
class EnvParams:
    """The twin's problem: the scenario pool as arrays, the rules and the model (static)."""

    scenarios: jax.Array  # (P, 6) each member's numbers (NUMERIC_FIELDS)
    z0: jax.Array  # (P, N_Z) its steady start
    u0: jax.Array  # (P, N_U) its applied controls there
    obs0: jax.Array  # (P, N_OBS) its first observation
    command0: jax.Array  # (P, N_U) the action of u0 (the first decision's ramp start)
    pending0: jax.Array  # (P,) the shaped reward's pending penalty at the start
    rules: Rules = struct.field(pytree_node=False)
    model: Params = struct.field(pytree_node=False)
    h_max: float = struct.field(pytree_node=False, default=0.002)
    h_lash: float = struct.field(pytree_node=False, default=0.00025)

    @property
    def pool_size(self) -> int:
        """Scenarios in the pool (1 without randomisation)."""
        return int(self.scenarios.shape[0])

    @property
    def max_steps_in_episode(self) -> int:
        """Decisions until a shift has ended on the fixed schedule (gymnax's name)."""
        steps = round(self.rules.t_end / self.rules.dt)
        return -(-steps // self.rules.every)


def make_params(
    scenario_pool: int = 1024,
    pool_seed: int = 0,
    scenarios: list[Scenario] | None = None,
    **kwargs: Any,
) -> EnvParams:
    """The ``EnvParams`` of ``gym.make("Gearshift-v0", **kwargs)`` on the fixed schedule: the
    same argument checks and the same scenario pool as the batched env
    (``GearshiftVectorEnv``: ``scenario_pool`` members drawn with ``pool_seed`` under
    ``randomize``; or the pool of the given ``scenarios``), so that the twin and the compiled
    env pose one problem."""
    if not float64():
        raise RuntimeError("the JAX twin needs float64 (jax_enable_x64), set by twin.ops")

    venv = GearshiftVectorEnv(1, scenario_pool=scenario_pool, pool_seed=pool_seed, **kwargs)
    pool, t = (venv.pool_of(scenarios) if scenarios else venv._pool), venv.template
    return EnvParams(
        scenarios=jnp.asarray(pool["scenario"]),
        z0=jnp.asarray(pool["z"]),
        u0=jnp.asarray(pool["u"]),
        obs0=jnp.asarray(pool["obs"]),
        command0=jnp.asarray(_start_actions(pool["u"], venv)),
        pending0=jnp.asarray(pool["pending"]),
        rules=venv.rules,
        model=t.params,
        h_max=t.h_max,
        h_lash=t.h_lash,
    )


def _start_actions(u: np.ndarray, venv: Any) -> np.ndarray:

    return np.asarray(start_action(u, venv._box))


# -- reset -----------------------------------------------------------------------------------
def _members(params: EnvParams, member: jax.Array) -> Batch:
    """A batch of fresh episodes of the pool members ``member`` (n,)."""
    n = member.shape[0]
    zero = jnp.zeros(n)
    phi = jnp.zeros(n)
    if params.rules.reward == "shaped":
        phi = potential(0.0, params.pending0[member], False, params.rules.weights.failure, jnp)
    return Batch(
        z=params.z0[member].T,
        u=params.u0[member].T,
        t=zero,
        t_phase=zero,
        phase=jnp.zeros(n, jnp.int64),
        scenario=params.scenarios[member].T,
        cost=zero,
        jerk=zero,
        fuel=zero,
        within=jnp.ones(n, bool),
        reason=jnp.zeros(n, jnp.int64),
        obs=params.obs0[member],
        advanced=jnp.zeros(n, bool),
        command=params.command0[member],
        phi=phi,
        done=jnp.zeros(n, bool),
    )


def reset(
    key: jax.Array | None, params: EnvParams, n: int, member: jax.Array | None = None
) -> Batch:
    """n fresh shifts: of the pool members ``member`` (n,) where given, else drawn uniformly
    from the pool with ``key``."""
    if member is None:
        if key is None:
            raise ValueError("reset needs a key to draw the pool members, or the members")
        member = jax.random.randint(key, (n,), 0, params.pool_size)
    return _members(params, jnp.asarray(member))


def reset_where(key: jax.Array, b: Batch, mask: jax.Array, params: EnvParams) -> Batch:
    """``b`` with the envs of ``mask`` started afresh (members drawn with ``key``)."""
    return select(mask, reset(key, params, mask.shape[0]), b, JAX_ARRAYS)


# -- step ------------------------------------------------------------------------------------
def _columns(values: list[Any], n: int) -> jax.Array:
    """A list of (n,) arrays and scalars as an (len, n) array."""
    return jnp.stack([jnp.broadcast_to(v, (n,)) for v in values])


def _phase_fn(k: int, params: EnvParams) -> Any:
    """The step of n envs in phase ``k``: ``IN`` columns (N_IN, n) -> ``OUT`` columns
    (N_OUT, n); the ``step.END_PARTS`` only where ``ends`` (an env's phase ends at this step,
    or the shaped reward reads the residuals), else zeros."""
    r, model = params.rules, params.model

    def fn(cols: jax.Array, ends: jax.Array) -> jax.Array:
        n = cols.shape[1]
        parts, at = step_parts(k, cols, model, r.dt, params.h_max, params.h_lash, r.form, JAX)

        def end(at: Any) -> dict[str, jax.Array]:
            return {k2: _columns(v, n) for k2, v in end_parts(k, at, model, JAX).items()}

        def none(at: Any) -> dict[str, jax.Array]:
            return {name: jnp.zeros((OUT[name].stop - OUT[name].start, n)) for name in END_PARTS}

        tail = jax.lax.cond(ends, lambda: end(at), lambda: none(at))  # at: closed over
        main = {name: _columns(v, n) for name, v in parts.items()}
        return jnp.concatenate([{**main, **tail}[name] for name in OUT], axis=0)

    return fn


def _cols(b: Batch, command: jax.Array, params: EnvParams) -> jax.Array:
    """The ``IN`` columns of the envs, (N_IN, n)."""
    n = b.t.shape[0]
    w = params.rules.weights
    fixed = jnp.asarray([getattr(w, k) for k in WEIGHT_FIELDS] + [params.rules.t_end])
    cols = jnp.concatenate(
        [
            b.z,
            b.u,
            command.T,
            b.t[None, :],
            b.t_phase[None, :],
            b.scenario,
            jnp.broadcast_to(fixed[:, None], (fixed.shape[0], n)),
        ],
        axis=0,
    )
    assert cols.shape[0] == N_IN
    return cols


def _kernel(params: EnvParams) -> Any:
    """``batch.Kernel`` of the twin: each phase's step where an env going is in it."""
    r = params.rules
    fns = [_phase_fn(k, params) for k in range(len(PHASES))]
    phase_end = jnp.asarray(r.phase_end)

    def kernel(b: Batch, command: jax.Array, going: jax.Array) -> tuple[jax.Array, jax.Array]:
        cols = _cols(b, command, params)
        out = jnp.zeros((N_OUT, cols.shape[1]))
        ending = b.t_phase + r.dt >= phase_end[b.phase]
        for k, fn in enumerate(fns):
            here = going & (b.phase == k)
            ends = jnp.any(here & ending) | (r.reward == "shaped")
            out = jax.lax.cond(
                jnp.any(here),
                lambda o, here=here, fn=fn, ends=ends: jnp.where(here[None, :], fn(cols, ends), o),
                lambda o: o,
                out,
            )
        return out, out[OBS_ROWS:].T.reshape(-1, 2, N_OBS)

    return kernel


def _observer(params: EnvParams) -> Any:
    """``batch.Observe`` of the twin: the envs' observations from the batch itself."""
    r, model = params.rules, params.model

    def observe(b: Batch, which: jax.Array) -> jax.Array:
        sc = scenario_of(list(b.scenario), r.form)
        obs = observation(list(b.z), list(b.u), b.phase, b.t_phase, r.t_end - b.t, sc, model, JAX)
        return jnp.where(which[:, None], _columns(obs, b.t.shape[0]).T, b.obs)

    return observe


def step(
    b: Batch, actions: jax.Array, params: EnvParams, active: jax.Array | None = None
) -> tuple[Batch, Step]:
    """One decision (``rules.every`` env steps) of the ``active`` envs (default: those whose
    shift goes on); ``actions`` (n, 3) in [-1, 1] (clipped)."""
    if active is None:
        active = ~b.done
    return decide(b, actions, active, params.rules, _kernel(params), JAX_ARRAYS, _observer(params))


def summary(b: Batch) -> dict[str, jax.Array]:
    """The episode's KPIs as the env's ``info["shift"]`` names them (arrays of n)."""
    success = b.done & (b.reason == 0)
    return {
        "success": success,
        "within_tolerance": success & b.within,
        "reason": b.reason,
        "duration": b.t,
        "jerk": b.jerk,
        "fuel": b.fuel,
        "J": b.cost,
    }
