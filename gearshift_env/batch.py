"""n shifts between two decisions, and one decision of them: the bookkeeping of the batched
env and of the JAX twin, written once over an array namespace.

``Batch`` holds what n shifts are (state and controls in the kernel's column layout, clocks,
phase, the episode's totals, how it goes, the last decision and the shaped reward's potential);
``decide`` takes one decision of ``decision_every`` env steps: each step's outputs come from a
``kernel`` callback (the compiled C step for NumPy arrays, ``step.step_outputs`` under JAX), and
``book`` books it by ``episode.compiled_step``'s rules, the single env's. The functions return
new arrays (NumPy) or traced values (JAX, jittable and differentiable); ``a`` (an
``episode.Arith``) says which.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

from .decisions import decision_command, decision_target
from .episode import Arith, compiled_step, pending_penalty
from .model.cost import Weights
from .model.scenario import Form
from .reward import potential, ranked_reward, shaping
from .step import OUT

__all__ = ["Batch", "Rules", "Step", "book", "decide", "select"]


class Batch(NamedTuple):
    """n shifts between two env steps (a pytree in JAX)."""

    z: Any  # (N_Z, n) state
    u: Any  # (N_U, n) applied controls
    t: Any  # (n,) time of the shift [s]
    t_phase: Any  # (n,) time in the phase [s]
    phase: Any  # (n,) int
    scenario: Any  # (N_SCENARIO, n) the numbers of each env's scenario (NUMERIC_FIELDS)
    cost: Any  # (n,) J so far
    jerk: Any  # (n,)
    fuel: Any  # (n,) kg
    within: Any  # (n,) bool: every end condition scored so far held to its tolerance
    reason: Any  # (n,) int: the failure code (episode.REASONS), 0 none
    obs: Any  # (n, N_OBS) the observation of the state
    advanced: Any  # (n,) bool: the last env step entered a new phase
    command: Any  # (n, N_U) the last decision's action: where the next decision ramps from
    phi: Any  # (n,) the shaped reward's potential at the state (0 for the other rewards)
    done: Any  # (n,) bool: the shift has ended (completed or failed)


_COLUMNS = ("z", "u", "scenario")  # (rows, n): an env a column, as the kernel's layout
_ROWS = ("obs", "command")  # (n, columns): an env a row


def select(mask: Any, new: Batch, old: Batch, a: Arith) -> Batch:
    """The envs of ``mask`` (n,) from ``new``, the others from ``old``."""
    picked = {}
    for name in Batch._fields:
        m = mask[None, :] if name in _COLUMNS else mask[:, None] if name in _ROWS else mask
        picked[name] = a.where(m, getattr(new, name), getattr(old, name))
    return Batch(**picked)


@dataclass(frozen=True)
class Rules:
    """What n shifts are stepped and paid by (the single env's options)."""

    phase_end: tuple[float, ...]  # time in phase at which each fixed phase ends
    weights: Weights
    form: Form
    dt: float
    t_end: float  # the end of the schedule [s]
    reward: str  # ranked | shaped | cost (``reward.REWARDS``)
    gamma: float  # the shaped reward's discount
    every: int  # env steps per decision (``decision_every``)


# kernel(batch, command, going) -> (out columns (N_OUT, n), observations (n, 2, N_OBS)): one env
# step of the envs ``going`` with the per-step command (n, N_U); the observations if the phase
# goes on ([:, 0]) and if the next starts ([:, 1])
Kernel = Callable[[Batch, Any, Any], tuple[Any, Any]]
# observe(batch, which) -> (n, N_OBS): the observations of the envs ``which`` computed from the
# batch itself (where the kernel's step was not finite, so its observations are not); the
# other rows are the batch's own
Observe = Callable[[Batch, Any], Any]


class Step(NamedTuple):
    """What one env step paid and did (arrays of n)."""

    reward: Any
    done: Any  # the shift ended (completed or failed)
    jerk: Any
    fuel: Any  # kg
    violation: Any  # the path violation at the step's end
    limited: Any  # (N_U, n) 1.0 where a limiter changed the command
    pending: Any  # the shaped reward's pending boundary penalty at the new state (else 0)


def book(
    b: Batch, out: Any, pair: Any, active: Any, rules: Rules, a: Arith, observe: Observe
) -> tuple[Batch, Step]:
    """Book one kernel step ``out`` (``OUT`` columns) of the ``active`` envs by
    ``episode.compiled_step``'s rules: the new batch and what the step paid (``rules.reward``:
    minus the cost, else the ranked reward)."""
    xp, w = a.xp, rules.weights
    o = compiled_step(
        out,
        b.t,
        b.t_phase,
        b.phase,
        xp.asarray(rules.phase_end),
        w,
        rules.form,
        rules.dt,
        a,
        active,
    )
    u = a.where(active, out[OUT["u"]], b.u)
    obs = a.where(o.advance[:, None], pair[:, 1], pair[:, 0])
    obs = a.where(o.finite[:, None], obs, b.obs)
    reward = -o.cost
    if rules.reward != "cost":  # ranked, or ranked and shaped (in ``decide``)
        left = (rules.t_end - b.t) / rules.t_end
        reward = ranked_reward(b.cost, o.cost, o.failed, left, w.failure, xp)
    new = b._replace(
        z=a.where(o.finite, o.z, b.z),
        u=u,
        t=o.t,
        t_phase=o.t_phase,
        phase=o.phase,
        cost=b.cost + o.cost,
        jerk=b.jerk + o.jerk,
        fuel=b.fuel + o.fuel,
        within=b.within & o.within,
        reason=a.where(o.failed, o.reason, b.reason),
        obs=obs,
        advanced=a.where(active, o.advance, b.advanced),
        done=b.done | o.failed | o.success,
    )
    broken = active & a.not_(o.finite)
    if a.any(broken):  # the old state, the new controls
        new = new._replace(obs=a.where(broken[:, None], observe(new, broken), new.obs))
    pending = 0.0 * o.cost
    if rules.reward == "shaped":  # the residuals of the phase each env is in now
        rows = a.where(o.advance, out[OUT["residuals_next"]], out[OUT["residuals"]])
        pending = pending_penalty(rows, new.phase, w, rules.form, a)
    limited = out[OUT["limited"]] * active
    step = Step(reward, o.failed | o.success, o.jerk, o.fuel, o.violation, limited, pending)
    return new, step


def decide(
    b: Batch,
    actions: Any,
    active: Any,
    rules: Rules,
    kernel: Kernel,
    a: Arith,
    observe: Observe,
) -> tuple[Batch, Step]:
    """One decision of the ``active`` envs: ``rules.every`` env steps of the command ramped from
    each env's last decision to ``actions`` (``decisions.decision_command``); an env whose shift
    ends within it steps no further. The rewards, jerk and fuel summed over the steps, the last
    step's violation and limiter flags; with the shaped reward, its shaping term added."""
    xp = a.xp
    target = decision_target(actions, xp)

    def one(i: Any, carry: tuple[Batch, Step, Any]) -> tuple[Batch, Step, Any]:
        batch, total, going = carry
        if rules.every == 1:  # the action itself (a ramp of one step would round it)
            command = target
        else:
            command = decision_command(batch.command, target, rules.every, i)
        out, pair = kernel(batch, command, going)
        batch, s = book(batch, out, pair, going, rules, a, observe)
        total = Step(
            total.reward + a.where(going, s.reward, 0.0),
            total.done | (s.done & going),
            total.jerk + a.where(going, s.jerk, 0.0),
            total.fuel + a.where(going, s.fuel, 0.0),
            a.where(going, s.violation, total.violation),
            a.where(going, s.limited, total.limited),
            a.where(going, s.pending, total.pending),
        )
        return batch, total, going & a.not_(s.done)

    zero = 0.0 * b.cost
    start = Step(zero, active & False, zero, zero, zero, 0.0 * b.u, zero)
    new, total, _ = a.ops.loop(rules.every, one, (b, start, active))
    new = new._replace(command=a.where(active[:, None], target, b.command))
    if rules.reward == "shaped":
        phi = potential(new.cost, total.pending, total.done, rules.weights.failure, xp)
        reward = a.where(active, total.reward + shaping(b.phi, phi, rules.gamma, xp), total.reward)
        new = new._replace(phi=a.where(active, phi, b.phi))
        total = total._replace(reward=reward)
    return new, total
