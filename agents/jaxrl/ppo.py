"""PPO on the JAX twin's rules, one ``jax.jit`` per iteration (PureJaxRL's shape): an iteration
runs one whole shift in each of ``num_envs`` envs and updates on it.

Why a file of the project's own (docs/decisions.md): the maintained JAX learners (rejax,
brax.training, gymnax-style trainers) step a single-env interface under ``vmap``, where every
phase of the shift is evaluated for every env at every step (``twin.core``), and reset envs
one by one. On the fixed schedule every shift ends after the same number of decisions, so the
envs of an iteration start together and stay in one phase: ``twin.core.step`` (or the compiled
step, ``twin.compiled``) runs one phase's step per decision. A shift that fails ends early;
its env idles (masked) until the iteration's last decision.

The policy: a Gaussian whose mean is an MLP of the normalised observation (running statistics,
updated after each iteration) and whose log standard deviation is a learned vector; its action
is clipped to [-1, 1] by the env. Advantages by GAE over the decisions, normalised over the
iteration's valid transitions; the clipped surrogate, a value loss, an entropy bonus; Adam with
the gradient's norm clipped. After each iteration the deterministic policy (the mean) drives
``eval_envs`` shifts of the pool: the learning curve's J.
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
from .networks import Mlp, to_policy

__all__ = [
    "PpoConfig",
    "PpoState",
    "env_steps_per_iteration",
    "init",
    "iteration",
    "policy",
]


@dataclass(frozen=True)
class PpoConfig:
    """PPO's settings (the searched space: ``agents.jaxrl.search``)."""

    num_envs: int = 1024
    num_steps: int = 40  # decisions a rollout (a shift of 400 env steps at decision_every 10)
    hidden: tuple[int, ...] = (64, 64)
    learning_rate: float = 3e-4
    epochs: int = 4
    minibatches: int = 4
    gamma: float = 0.99  # per decision
    gae_lambda: float = 0.95
    clip: float = 0.2
    vf_coef: float = 0.5
    ent_coef: float = 0.0
    max_grad_norm: float = 0.5
    log_std: float = -1.0  # the initial log standard deviation of the actions (std 0.37)
    eval_envs: int = 64  # shifts of the deterministic policy after each iteration

    def __post_init__(self) -> None:
        for name in ("num_envs", "num_steps", "epochs", "minibatches", "eval_envs"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"invalid {name} = {value!r}: an int >= 1")
        if not self.hidden or any(not isinstance(h, int) or h < 1 for h in self.hidden):
            raise ValueError(f"invalid hidden = {self.hidden!r}: widths >= 1")
        for name in ("learning_rate", "max_grad_norm"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"invalid {name} = {value!r}: finite and > 0")
        for name in ("gamma", "gae_lambda"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and 0 < value <= 1):
                raise ValueError(f"invalid {name} = {value!r}: in (0, 1]")
        for name in ("clip", "vf_coef", "ent_coef"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"invalid {name} = {value!r}: finite and >= 0")
        if not (isinstance(self.log_std, int | float) and -10 <= self.log_std <= 2):
            raise ValueError(f"invalid log_std = {self.log_std!r}: in [-10, 2]")


class PpoState(NamedTuple):
    """What an iteration carries to the next (a pytree: checkpointed as arrays)."""

    params: Any  # {"actor": ..., "critic": ..., "log_std": (3,)}
    opt_state: Any
    obs: ObsStats
    envs: Any  # the envs' batch (twin.core.Batch), shifts running across iterations
    key: jax.Array
    iteration: jax.Array  # iterations done
    env_steps: jax.Array  # env steps simulated (float64: counts beyond 2^31)


def env_steps_per_iteration(cfg: PpoConfig, env: core.EnvParams) -> float:
    """Env steps an iteration's rollout simulates at most."""
    return float(cfg.num_envs * cfg.num_steps * env.rules.every)


def policy(cfg: PpoConfig, state: PpoState, env: dict[str, Any], meta: dict[str, Any]) -> Any:
    """The actor's mean as plain arrays (``agents.policy_file.MlpPolicy``)."""

    p = to_policy(state.params["actor"], cfg.hidden, "clip", env, meta)
    mean, sd = np.asarray(state.obs.mean, np.float64), np.asarray(scale(state.obs), np.float64)
    return type(p)(p.kernels, p.biases, p.activation, p.output, p.env, p.meta, mean, sd)


def _nets(cfg: PpoConfig) -> tuple[Mlp, Mlp]:
    return Mlp(cfg.hidden, 3, scale=0.01), Mlp(cfg.hidden, 1, scale=1.0)


def optimizer(cfg: PpoConfig) -> optax.GradientTransformation:
    return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(cfg.learning_rate))


def init(cfg: PpoConfig, key: jax.Array, env: core.EnvParams) -> PpoState:
    """Fresh networks, optimiser, observation statistics and envs."""
    actor, critic = _nets(cfg)
    k_actor, k_critic, k_envs, key = jax.random.split(key, 4)
    obs_dim = int(env.obs0.shape[1])
    x = jnp.zeros((1, obs_dim), jnp.float32)
    params = {
        "actor": actor.init(k_actor, x)["params"],
        "critic": critic.init(k_critic, x)["params"],
        "log_std": jnp.full(3, cfg.log_std, jnp.float32),
    }
    opt_state = optimizer(cfg).init(params)
    zero = jnp.zeros((), jnp.int64)
    envs = core.reset(k_envs, env, cfg.num_envs)
    return PpoState(
        params, opt_state, stats_init(obs_dim), envs, key, zero, jnp.zeros((), jnp.float64)
    )


class _Traj(NamedTuple):
    obs: jax.Array  # raw (float32)
    action: jax.Array
    logp: jax.Array
    value: jax.Array
    reward: jax.Array
    done: jax.Array  # the shift ended at this decision (its env starts a new one)
    cost: jax.Array  # J of the shift that ended (else 0)
    success: jax.Array  # it completed
    steps: jax.Array  # env steps the decision ran


def _logp(mean: jax.Array, log_std: jax.Array, action: jax.Array) -> jax.Array:
    z = (action - mean) / jnp.exp(log_std)
    return jnp.sum(-0.5 * z * z - log_std - 0.5 * jnp.log(2 * jnp.pi), axis=-1)


def _rollout(
    cfg: PpoConfig,
    params: Any,
    stats: ObsStats,
    env: core.EnvParams,
    step: Any,
    start: Any,
    key: jax.Array,
) -> tuple[Any, _Traj, jax.Array]:
    """``num_steps`` decisions of every env under the stochastic policy; an env whose shift
    ends starts a new one at once (a pool member drawn). Returns the envs, the transitions and
    the value of the last observations (the bootstrap of the shifts still running)."""
    actor, critic = _nets(cfg)

    def act(b: Any, k: jax.Array) -> tuple[Any, _Traj]:
        k_act, k_reset = jax.random.split(k)
        obs = b.obs.astype(jnp.float32)
        x = normalize(stats, obs)
        mean = apply(actor, params["actor"], x)
        value = apply(critic, params["critic"], x)[:, 0]
        noise = jax.random.normal(k_act, mean.shape, mean.dtype)
        action = mean + jnp.exp(params["log_std"]) * noise
        b2, s = step(b, action.astype(jnp.float64), env, jnp.ones_like(b.done))
        done = b2.done
        shift = core.summary(b2)
        logp = _logp(mean, params["log_std"], action)
        reward = s.reward.astype(jnp.float32)
        cost, success = jnp.where(done, b2.cost, 0.0), done & shift["success"]
        steps = jnp.round((b2.t - b.t) / env.rules.dt)
        tr = _Traj(obs, action, logp, value, reward, done, cost, success, steps)
        return core.reset_where(k_reset, b2, done, env), tr

    end, traj = jax.lax.scan(act, start, jax.random.split(key, cfg.num_steps))
    last = apply(critic, params["critic"], normalize(stats, end.obs.astype(jnp.float32)))[:, 0]
    return end, traj, last


def _advantages(cfg: PpoConfig, traj: _Traj, last: jax.Array) -> tuple[jax.Array, jax.Array]:
    """GAE over the decisions, bootstrapped from ``last`` where a shift runs on, normalised;
    the value targets."""
    next_value = jnp.concatenate([traj.value[1:], last[None]], axis=0)
    live = 1.0 - traj.done.astype(jnp.float32)
    delta = traj.reward + cfg.gamma * next_value * live - traj.value

    def gae(carry: jax.Array, x: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
        d, alive = x
        adv = d + cfg.gamma * cfg.gae_lambda * alive * carry
        return adv, adv

    _, adv = jax.lax.scan(gae, jnp.zeros_like(last), (delta, live), reverse=True)
    target = adv + traj.value
    return (adv - adv.mean()) / (adv.std() + 1e-8), target


def _update(
    cfg: PpoConfig, params: Any, opt_state: Any, stats: ObsStats, flat: Any, key: jax.Array
) -> tuple[Any, Any, Any]:
    """``epochs`` passes of minibatch steps of the clipped surrogate, value and entropy."""
    actor, critic = _nets(cfg)
    tx = optimizer(cfg)
    total = flat[2].shape[0]
    size = total // cfg.minibatches

    def loss_fn(p: Any, batch: Any) -> tuple[jax.Array, dict[str, jax.Array]]:
        tr, a, tgt = batch
        x = normalize(stats, tr.obs)
        mean = apply(actor, p["actor"], x)
        value = apply(critic, p["critic"], x)[:, 0]
        ratio = jnp.exp(_logp(mean, p["log_std"], tr.action) - tr.logp)
        surrogate = jnp.minimum(ratio * a, jnp.clip(ratio, 1 - cfg.clip, 1 + cfg.clip) * a)
        pg = -surrogate.mean()
        vf = 0.5 * ((value - tgt) ** 2).mean()
        entropy = jnp.sum(p["log_std"] + 0.5 * jnp.log(2 * jnp.pi * jnp.e))
        loss = pg + cfg.vf_coef * vf - cfg.ent_coef * entropy
        return loss, {"policy_loss": pg, "value_loss": vf, "entropy": entropy}

    grad_fn = jax.value_and_grad(loss_fn, has_aux=True)

    def epoch(carry: tuple[Any, Any], k: jax.Array) -> tuple[tuple[Any, Any], Any]:
        order = jax.random.permutation(k, total)[: size * cfg.minibatches]
        shape = (cfg.minibatches, size)
        batches = jax.tree.map(lambda x: x[order].reshape((*shape, *x.shape[1:])), flat)

        def one(c: tuple[Any, Any], mb: Any) -> tuple[tuple[Any, Any], Any]:
            p, opt = c
            (_, aux), g = grad_fn(p, mb)
            upd, opt = tx.update(g, opt, p)
            return (optax.apply_updates(p, upd), opt), aux

        return jax.lax.scan(one, carry, batches)

    (params, opt_state), aux = jax.lax.scan(
        epoch, (params, opt_state), jax.random.split(key, cfg.epochs)
    )
    return params, opt_state, aux


def iteration(
    cfg: PpoConfig,
    state: PpoState,
    env: core.EnvParams,
    step: Any = None,
) -> tuple[PpoState, dict[str, jax.Array]]:
    """One iteration: ``num_steps`` decisions of every env, then ``epochs`` passes of minibatch
    updates, then the deterministic policy's shifts. Returns the new state and the iteration's
    metrics (the shifts that ended: their J and success; the deterministic ones'; the losses).
    ``step``: the env's step (default the twin's, ``core.step``)."""
    step = step or core.step
    actor, _ = _nets(cfg)
    key, k_roll, k_perm = jax.random.split(state.key, 3)
    end, traj, last = _rollout(cfg, state.params, state.obs, env, step, state.envs, k_roll)
    adv, target = _advantages(cfg, traj, last)
    steps = cfg.num_steps * cfg.num_envs
    flat = jax.tree.map(lambda x: x.reshape((steps, *x.shape[2:])), (traj, adv, target))
    params, opt_state, aux = _update(cfg, state.params, state.opt_state, state.obs, flat, k_perm)
    stats = update_stats(state.obs, flat[0].obs, jnp.ones(steps, bool))

    def deterministic(obs: jax.Array) -> jax.Array:
        return apply(actor, params["actor"], normalize(stats, obs))

    ended = traj.done.sum()
    costs = jnp.where(traj.done, traj.cost, jnp.nan).ravel()
    completed = jnp.where(traj.success, traj.cost, jnp.nan).ravel()
    metrics = {
        "episodes": ended,
        "J_mean": jnp.nanmean(costs),
        "J_median": jnp.nanmedian(costs),
        "J_median_completed": jnp.nanmedian(completed),
        "success": traj.success.sum() / jnp.maximum(ended, 1),
        "std": jnp.exp(params["log_std"]).mean(),
        **deterministic_shifts(deterministic, env, step, cfg.eval_envs),
        **{k: v.mean() for k, v in aux.items()},
    }
    env_steps = traj.steps.sum()
    new = PpoState(
        params, opt_state, stats, end, key, state.iteration + 1, state.env_steps + env_steps
    )
    return new, metrics
