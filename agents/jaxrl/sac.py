"""SAC on the JAX twin, one ``jax.jit`` per iteration: an iteration runs one whole shift in each
of ``num_envs`` envs, storing every decision's transitions in a replay buffer held on the
device and taking ``updates_per_decision`` gradient steps after each decision.

As ``agents.jaxrl.ppo`` (and for its reason) the envs of an iteration start together on the
fixed schedule, so the twin steps one phase a decision; the decisions after a shift has ended
are not stored. The policy: a tanh-squashed Gaussian (``networks.SquashedActor``); two Q
networks with target copies (Polyak averaging); the entropy temperature tuned to a target
entropy of -3 (the action's dimension, negated).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from gearshift_env.twin import core

from .common import ObsStats, apply, deterministic_shifts, normalize, scale, stats_init
from .common import update as update_stats
from .networks import QPair, SquashedActor, to_policy

__all__ = [
    "SacConfig",
    "SacState",
    "env_steps_per_iteration",
    "init",
    "iteration",
    "policy",
]


@dataclass(frozen=True)
class SacConfig:
    """SAC's settings (the searched space: ``agents.jaxrl.search``)."""

    num_envs: int = 64
    num_steps: int = 40  # decisions an iteration (a shift of 400 env steps at decision_every 10)
    hidden: tuple[int, ...] = (256, 256)
    learning_rate: float = 3e-4
    buffer: int = 1_000_000  # transitions the replay buffer holds
    batch: int = 256
    updates_per_decision: int = 8  # gradient steps after each decision of the num_envs envs
    gamma: float = 0.99  # per decision
    tau: float = 0.005  # Polyak averaging of the target critics
    learning_starts: int = 10_000  # transitions stored before the first update
    init_alpha: float = 0.1  # the entropy temperature's start
    eval_envs: int = 64  # shifts of the deterministic policy after each iteration

    def __post_init__(self) -> None:
        for name in (
            "num_envs",
            "num_steps",
            "buffer",
            "batch",
            "updates_per_decision",
            "eval_envs",
        ):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"invalid {name} = {value!r}: an int >= 1")
        if not isinstance(self.learning_starts, int) or self.learning_starts < 0:
            raise ValueError(f"invalid learning_starts = {self.learning_starts!r}: an int >= 0")
        if not self.hidden or any(not isinstance(h, int) or h < 1 for h in self.hidden):
            raise ValueError(f"invalid hidden = {self.hidden!r}: widths >= 1")
        for name in ("learning_rate", "init_alpha"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"invalid {name} = {value!r}: finite and > 0")
        for name in ("gamma", "tau"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and 0 < value <= 1):
                raise ValueError(f"invalid {name} = {value!r}: in (0, 1]")


class Buffer(NamedTuple):
    """The replay buffer (a ring of ``SacConfig.buffer`` transitions)."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    done: jax.Array
    size: jax.Array  # transitions stored (at most the capacity)
    pos: jax.Array  # where the next one goes


class SacState(NamedTuple):
    """What an iteration carries to the next (a pytree: checkpointed as arrays)."""

    actor: Any
    critic: Any
    target: Any
    log_alpha: jax.Array
    opt_actor: Any
    opt_critic: Any
    opt_alpha: Any
    buffer: Buffer
    obs: ObsStats
    envs: Any  # the envs' batch (twin.core.Batch), shifts running across iterations
    key: jax.Array
    iteration: jax.Array
    env_steps: jax.Array


def _nets(cfg: SacConfig) -> tuple[SquashedActor, QPair]:
    return SquashedActor(cfg.hidden, 3), QPair(cfg.hidden)


def _tx(cfg: SacConfig) -> optax.GradientTransformation:
    return optax.adam(cfg.learning_rate)


def env_steps_per_iteration(cfg: SacConfig, env: core.EnvParams) -> float:
    """Env steps an iteration simulates at most."""
    return float(cfg.num_envs * cfg.num_steps * env.rules.every)


def init(cfg: SacConfig, key: jax.Array, env: core.EnvParams) -> SacState:
    """Fresh networks, optimisers, an empty buffer and envs."""
    actor, critic = _nets(cfg)
    k_a, k_c, k_envs, key = jax.random.split(key, 4)
    obs_dim = int(env.obs0.shape[1])
    x, a = jnp.zeros((1, obs_dim), jnp.float32), jnp.zeros((1, 3), jnp.float32)
    pa = actor.init(k_a, x)["params"]
    pc = critic.init(k_c, x, a)["params"]
    log_alpha = jnp.asarray(math.log(cfg.init_alpha), jnp.float32)
    tx = _tx(cfg)
    c = cfg.buffer
    buffer = Buffer(
        jnp.zeros((c, obs_dim), jnp.float32),
        jnp.zeros((c, 3), jnp.float32),
        jnp.zeros(c, jnp.float32),
        jnp.zeros((c, obs_dim), jnp.float32),
        jnp.zeros(c, jnp.float32),
        jnp.zeros((), jnp.int64),
        jnp.zeros((), jnp.int64),
    )
    return SacState(
        pa, pc, pc, log_alpha, tx.init(pa), tx.init(pc), tx.init(log_alpha), buffer,
        stats_init(obs_dim), core.reset(k_envs, env, cfg.num_envs), key,
        jnp.zeros((), jnp.int64), jnp.zeros((), jnp.float64),
    )  # fmt: skip


def _sample(actor: SquashedActor, params: Any, obs: jax.Array, key: jax.Array) -> tuple[Any, Any]:
    """An action of the squashed Gaussian and its log-probability."""
    mean, log_std = apply(actor, params, obs)
    std = jnp.exp(log_std)
    eps = jax.random.normal(key, mean.shape, mean.dtype)
    pre = mean + std * eps
    action = jnp.tanh(pre)
    logp = jnp.sum(-0.5 * eps * eps - log_std - 0.5 * jnp.log(2 * jnp.pi), axis=-1)
    logp -= jnp.sum(2 * (jnp.log(2.0) - pre - jax.nn.softplus(-2 * pre)), axis=-1)
    return action, logp


def _store(
    b: Buffer, obs: Any, action: Any, reward: Any, next_obs: Any, done: Any, valid: Any
) -> Buffer:
    """Append the valid rows of a decision (invalid ones: shifts already ended) to the ring."""
    cap = b.obs.shape[0]
    order = jnp.argsort(~valid)  # the valid rows first, in their order
    count = valid.sum()
    idx = (b.pos + jnp.arange(valid.shape[0])) % cap
    keep = jnp.arange(valid.shape[0]) < count

    def put(store: jax.Array, rows: jax.Array) -> jax.Array:
        rows = rows[order]
        old = store[idx]
        mask = keep.reshape((-1,) + (1,) * (rows.ndim - 1))
        return store.at[idx].set(jnp.where(mask, rows.astype(store.dtype), old))

    return Buffer(
        put(b.obs, obs),
        put(b.action, action),
        put(b.reward, reward),
        put(b.next_obs, next_obs),
        put(b.done, done),
        jnp.minimum(b.size + count, cap),
        (b.pos + count) % cap,
    )


TARGET_ENTROPY = -3.0  # minus the action's dimension


def _update(cfg: SacConfig, s: SacState, k: jax.Array) -> tuple[SacState, dict[str, jax.Array]]:
    """One gradient step of the critics, the actor and the temperature on a sampled batch."""
    actor, critic = _nets(cfg)
    tx = _tx(cfg)
    k_idx, k_next, k_pi = jax.random.split(k, 3)
    idx = jax.random.randint(k_idx, (cfg.batch,), 0, jnp.maximum(s.buffer.size, 1))
    b = s.buffer
    obs, nxt = normalize(s.obs, b.obs[idx]), normalize(s.obs, b.next_obs[idx])
    act, rew, done = b.action[idx], b.reward[idx], b.done[idx]
    alpha = jnp.exp(s.log_alpha)
    next_a, next_logp = _sample(actor, s.actor, nxt, k_next)
    q_next = apply(critic, s.target, nxt, next_a).min(axis=0)
    y = jax.lax.stop_gradient(rew + cfg.gamma * (1.0 - done) * (q_next - alpha * next_logp))

    def critic_loss(pc: Any) -> jax.Array:
        return ((apply(critic, pc, obs, act) - y[None]) ** 2).mean()

    lc, gc = jax.value_and_grad(critic_loss)(s.critic)
    upd, opt_c = tx.update(gc, s.opt_critic, s.critic)
    pc = optax.apply_updates(s.critic, upd)

    def actor_loss(pa: Any) -> tuple[jax.Array, jax.Array]:
        a, logp = _sample(actor, pa, obs, k_pi)
        return (alpha * logp - apply(critic, pc, obs, a).min(axis=0)).mean(), logp

    (la, logp), ga = jax.value_and_grad(actor_loss, has_aux=True)(s.actor)
    upd, opt_a = tx.update(ga, s.opt_actor, s.actor)
    pa = optax.apply_updates(s.actor, upd)

    def alpha_loss(log_alpha: jax.Array) -> jax.Array:
        return -(log_alpha * jax.lax.stop_gradient(logp + TARGET_ENTROPY)).mean()

    lal, gal = jax.value_and_grad(alpha_loss)(s.log_alpha)
    upd, opt_al = tx.update(gal, s.opt_alpha, s.log_alpha)
    new = s._replace(
        actor=pa, critic=pc, log_alpha=optax.apply_updates(s.log_alpha, upd),
        target=jax.tree.map(lambda t, c: (1 - cfg.tau) * t + cfg.tau * c, s.target, pc),
        opt_actor=opt_a, opt_critic=opt_c, opt_alpha=opt_al,
    )  # fmt: skip
    return new, {"critic_loss": lc, "actor_loss": la, "alpha_loss": lal, "alpha": alpha}


def _decision(
    cfg: SacConfig, env: core.EnvParams, step: Any, s: SacState, k: jax.Array
) -> tuple[SacState, Any]:
    """One decision of the envs (random actions until ``learning_starts``), its transitions
    stored, an env whose shift ended started anew, then ``updates_per_decision`` gradient steps
    once enough transitions are stored."""
    actor, _ = _nets(cfg)
    b = s.envs
    k_act, k_reset, k_upd = jax.random.split(k, 3)
    obs = b.obs.astype(jnp.float32)
    action, _ = _sample(actor, s.actor, normalize(s.obs, obs), k_act)
    random = jax.random.uniform(k_act, action.shape, action.dtype, -1.0, 1.0)
    action = jnp.where(s.buffer.size < cfg.learning_starts, random, action)
    b2, out = step(b, action.astype(jnp.float64), env, jnp.ones_like(b.done))
    every = jnp.ones_like(b.done)
    buffer = _store(
        s.buffer, obs, action, out.reward.astype(jnp.float32),
        b2.obs.astype(jnp.float32), b2.done.astype(jnp.float32), every,
    )  # fmt: skip
    done, shift = b2.done, core.summary(b2)
    ended = (done, jnp.where(done, b2.cost, 0.0), done & shift["success"])
    steps = jnp.round((b2.t - b.t) / env.rules.dt).sum()
    s = s._replace(
        buffer=buffer,
        obs=update_stats(s.obs, obs, every),
        envs=core.reset_where(k_reset, b2, done, env),
    )

    def learn(s: SacState) -> tuple[SacState, dict[str, jax.Array]]:
        keys = jax.random.split(k_upd, cfg.updates_per_decision)
        s, aux = jax.lax.scan(lambda s, k: _update(cfg, s, k), s, keys)
        return s, jax.tree.map(jnp.mean, aux)

    def wait(s: SacState) -> tuple[SacState, dict[str, jax.Array]]:
        zero = jnp.zeros((), jnp.float32)
        names = ("critic_loss", "actor_loss", "alpha_loss")
        return s, {**dict.fromkeys(names, zero), "alpha": jnp.exp(s.log_alpha)}

    s, aux = jax.lax.cond(s.buffer.size >= cfg.learning_starts, learn, wait, s)
    return s, (aux, ended, steps)


def iteration(
    cfg: SacConfig, state: SacState, env: core.EnvParams, step: Any = None
) -> tuple[SacState, dict[str, jax.Array]]:
    """One iteration: ``num_steps`` decisions of every env, ``updates_per_decision`` gradient
    steps after each once ``learning_starts`` transitions are stored, then the deterministic
    policy's shifts. Returns the new state and the iteration's metrics (the shifts that ended:
    their J and success; the deterministic ones'; losses). ``step``: the env's step (default
    the twin's, ``core.step``)."""
    step = step or core.step
    actor, _ = _nets(cfg)
    key, k_roll = jax.random.split(state.key)
    state, (aux, (done, cost, success), steps) = jax.lax.scan(
        lambda s, k: _decision(cfg, env, step, s, k),
        state,
        jax.random.split(k_roll, cfg.num_steps),
    )

    def deterministic(obs: jax.Array) -> jax.Array:
        mean, _ = apply(actor, state.actor, normalize(state.obs, obs))
        return jnp.tanh(mean)

    ended = done.sum()
    costs = jnp.where(done, cost, jnp.nan).ravel()
    metrics = {
        "episodes": ended,
        "J_mean": jnp.nanmean(costs),
        "J_median": jnp.nanmedian(costs),
        "J_median_completed": jnp.nanmedian(jnp.where(success, cost, jnp.nan).ravel()),
        "success": success.sum() / jnp.maximum(ended, 1),
        **deterministic_shifts(deterministic, env, step, cfg.eval_envs),
        **{k: v.mean() for k, v in aux.items()},
    }
    state = state._replace(
        key=key, iteration=state.iteration + 1, env_steps=state.env_steps + steps.sum()
    )
    return state, metrics


def policy(cfg: SacConfig, state: SacState, env: dict[str, Any], meta: dict[str, Any]) -> Any:
    """The actor's mean as plain arrays (``agents.policy_file.MlpPolicy``, tanh output)."""

    p = to_policy(state.actor, cfg.hidden, "tanh", env, meta)
    mean, sd = np.asarray(state.obs.mean, np.float64), np.asarray(scale(state.obs), np.float64)
    return type(p)(p.kernels, p.biases, p.activation, p.output, p.env, p.meta, mean, sd)
