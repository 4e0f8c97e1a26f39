"""The JAX twin against the compiled env: the shipped rollouts, 1,024 shifts of every family
(random and heuristic actions, failing shifts included), its gradients against finite
differences, and gymnax's interface."""

from __future__ import annotations

import numpy as np
import pytest

jax = pytest.importorskip("jax")

import gymnasium as gym  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import gearshift_env  # noqa: E402, F401
from gearshift_env.model.phases import LABELS  # noqa: E402
from gearshift_env.twin import core  # noqa: E402
from tests.gearshift_env.rollouts import OUT as ROLLOUTS  # noqa: E402

REL = 1e-9


def _close(a, b, rel=REL, floor=1e-12):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.all(np.abs(a - b) <= rel * np.maximum(np.abs(b), floor) + 1e-300)


@pytest.fixture(scope="module")
def step():
    return jax.jit(core.step)


def _f32(x):
    return np.asarray(x, np.float64).astype(np.float32)


# -- the shipped rollouts -------------------------------------------------------------------
SINGLE = {  # case of rollouts.npz -> (env id, seed, steps, gym.make keywords)
    "single": ("Gearshift-v0", 0, 900, {}),
    "single_reference": ("Gearshift-v0", 1, 500, {"backend": "reference"}),
    "down": ("GearshiftDown-v0", 3, 600, {}),
    "coasting": ("GearshiftCoasting-v0", 4, 600, {}),
    "random": ("GearshiftRandom-v0", 5, 600, {}),
}
FAMILY = {"GearshiftDown-v0": "downshift", "GearshiftCoasting-v0": "coasting-upshift"}


def _single_env_run(env_id, seed, steps, kwargs):
    """The compiled (or reference) single env on the rollout's actions: each step's reward,
    end, the scenario of each episode and each episode's per-phase cost."""
    env = gym.make(env_id, reward="cost", **kwargs)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    actions, scenarios, phases = [], [env.unwrapped.sim.scenario], []
    for _ in range(steps):
        a = rng.uniform(-1, 1, 3).astype(np.float32)
        actions.append(a)
        _, _, term, trunc, info = env.step(a)
        if term or trunc:
            phases.append({k: v["cost"] for k, v in info["shift"]["phases"].items()})
            env.reset()
            scenarios.append(env.unwrapped.sim.scenario)
    return np.array(actions), scenarios, phases


@pytest.mark.parametrize(
    "case",  # the families and the reference backend compile their own twins: 40 s each
    [c if c in ("single", "random") else pytest.param(c, marks=pytest.mark.slow) for c in SINGLE],
)
def test_the_twin_reproduces_the_shipped_rollouts(case, step):
    """Each single-env rollout of ``rollouts.npz`` (the event-timed ones aside: the twin is the
    fixed schedule's): every reward and J to 1e-9 relative, every observation equal after the
    env's float32 cast, the ends, and each shift's per-phase cost (the compiled env's) to
    1e-9."""
    env_id, seed, steps, kwargs = SINGLE[case]
    ref = np.load(ROLLOUTS)
    actions, scenarios, phase_costs = _single_env_run(env_id, seed, steps, kwargs)
    family = FAMILY.get(env_id)
    options = {"family": family} if family else {}
    params = core.make_params(scenarios=scenarios, reward="cost", **options)
    b = core.reset(None, params, 1, member=jnp.array([0]))
    rows, rewards, ends, js, costs = [np.asarray(b.obs[0])], [], [], [], []
    episode, by_phase = 0, np.zeros(len(LABELS))
    for a in actions:
        phase = int(b.phase[0])
        b, s = step(b, jnp.asarray(a[None].astype(np.float64)), params)
        rewards.append(float(s.reward[0]))
        by_phase[phase] -= float(s.reward[0])
        rows.append(np.asarray(b.obs[0]))
        ends.append(bool(s.done[0]))
        if s.done[0]:
            js.append(float(b.cost[0]))
            costs.append(by_phase)
            episode += 1
            by_phase = np.zeros(len(LABELS))
            b = core.reset(None, params, 1, member=jnp.array([episode]))
            rows.append(np.asarray(b.obs[0]))
    assert _close(rewards, ref[f"{case}.reward"])
    assert np.array_equal(ends, ref[f"{case}.end"])
    assert _close(js, ref[f"{case}.J"])
    obs = _f32(np.array(rows)[::7])
    np.testing.assert_allclose(obs, ref[f"{case}.obs"], rtol=2e-7, atol=1e-7)
    if kwargs.get("backend") == "reference":
        return  # its per-phase split books a phase's last step apart (the compiled env's: below)
    for ours, theirs in zip(costs, phase_costs, strict=True):
        assert _close(ours, [theirs[k] for k in LABELS], floor=1e-9)


def test_the_twin_replays_the_shipped_heuristic_shift(step):
    ref = np.load(ROLLOUTS)
    params = core.make_params(reward="cost")
    b = core.reset(None, params, 3, member=jnp.zeros(3, jnp.int64))
    rewards, rows = [], [np.asarray(b.obs)]
    for a in ref["heuristic.actions"]:
        b, s = step(
            b, jnp.asarray(np.tile(a, (3, 1)).astype(np.float32).astype(np.float64)), params
        )
        rewards.append(np.asarray(s.reward))
        rows.append(np.asarray(b.obs))
    assert _close(np.array(rewards)[:, 0], ref["heuristic.reward"])
    assert _close(np.array(rewards), ref["vector_heuristic.reward"])
    assert bool(b.done.all()) and _close(b.cost[0], ref["heuristic.J"][0])
    np.testing.assert_allclose(
        _f32(np.array(rows)), ref["vector_heuristic.obs"], rtol=2e-7, atol=1e-7
    )


# -- 1,024 shifts of each family against the batched env -------------------------------------
@pytest.mark.parametrize("family", ["upshift", "downshift", "coasting-upshift"])
def test_1024_shifts_of_each_family_match_the_batched_env(family, step):
    """Randomised scenarios of the family, half the envs on random actions (most fail), half on
    the heuristic's actions of the family's default shift (many complete): every env's rewards,
    internal float64 observations and J to 1e-9 relative until its shift ends, and the same
    ends."""
    n = 1024
    kwargs = {"family": family, "randomize": True, "reward": "ranked", "scenario_pool": 64}
    venv = gym.make_vec("Gearshift-v0", n, vectorization_mode="vector_entry_point", **kwargs)
    inner = venv.unwrapped
    venv.reset(seed=11)
    params = core.make_params(**kwargs)
    assert np.array_equal(np.asarray(params.scenarios), inner._pool["scenario"])
    b = core.reset(None, params, n, member=jnp.asarray(inner._member))
    from baselines.heuristic import HeuristicPolicy, record_actions

    single = gym.make("Gearshift-v0", family=family)
    heuristic, _ = record_actions(single, HeuristicPolicy(single), seed=0)  # the default's shift
    rng = np.random.default_rng(3)
    going = np.ones(n, bool)
    ended_twin, ended_env = np.zeros(n, bool), np.zeros(n, bool)
    for t, h in enumerate(np.asarray(heuristic)):
        a = rng.uniform(-1, 1, (n, 3))
        a[n // 2 :] = h
        a = a.astype(np.float32)
        _, r, term, _, info = venv.step(a)
        b, s = step(b, jnp.asarray(a.astype(np.float64)), params)
        # a ranked reward is a difference of squashed costs: its error is the squash's
        assert _close(np.asarray(s.reward)[going], r[going], floor=1e-6), t
        assert _close(np.asarray(b.obs)[going], inner._batch.obs[going], floor=1e-6), t
        done = np.asarray(s.done)
        assert np.array_equal(done[going], term[going]), t
        if term.any():
            j = info["shift"]["J"]
            assert _close(np.asarray(b.cost)[going & term], j[going & term]), t
        ended_twin |= done & going
        ended_env |= term & going
        going &= ~term
    assert np.array_equal(ended_twin, ended_env) and ended_env.all()
    success = np.asarray(core.summary(b)["success"])
    assert 0 < success.sum() < n  # completed and failed shifts both compared


# -- gradients ------------------------------------------------------------------------------
@pytest.mark.slow  # the gradient's compilation takes minutes (docs/benchmarks.md)
def test_the_gradient_of_j_through_a_shift_matches_finite_differences():
    """J of the first 200 steps of the default shift (the torque phase and the
    synchronisation) as a function of their actions (the heuristic's, scaled by 0.9 to keep
    them off the action box's kinks): ``jax.grad`` through the rollout is finite and agrees with
    central differences, action by action and along random directions."""
    params = core.make_params(reward="cost")
    actions = jnp.asarray(np.load(ROLLOUTS)["heuristic.actions"][:200] * 0.9, jnp.float64)

    def cost(a):
        b = core.reset(None, params, 1, member=jnp.array([0]))

        def body(b, x):
            b, _ = core.step(b, x[None], params)
            return b, None

        b, _ = jax.lax.scan(body, b, a)
        return b.cost[0]

    grad = jax.jit(jax.grad(cost))(actions)
    assert bool(jnp.all(jnp.isfinite(grad))) and float(jnp.abs(grad).max()) > 0
    f = jax.jit(cost)
    eps = 1e-6
    for k, c in ((0, 0), (0, 2), (60, 0), (150, 2), (199, 0)):
        e = jnp.zeros_like(actions).at[k, c].set(1.0)
        fd = (f(actions + eps * e) - f(actions - eps * e)) / (2 * eps)
        assert abs(float(fd - grad[k, c])) <= 1e-5 * abs(float(fd)) + 1e-9, (k, c)
    rng = np.random.default_rng(0)
    for _ in range(2):
        d = jnp.asarray(rng.standard_normal(actions.shape))
        fd = (f(actions + eps * d) - f(actions - eps * d)) / (2 * eps)
        assert abs(float(fd - jnp.vdot(grad, d))) <= 1e-4 * abs(float(fd)) + 1e-6


# -- gymnax's interface ---------------------------------------------------------------------
def test_the_gymnax_interface_steps_a_vmapped_batch_as_the_core_does():
    from gearshift_env.twin.gymnax import GymnaxGearshift

    env = GymnaxGearshift(randomize=True, scenario_pool=16, reward="ranked")
    params = env.default_params
    keys = jax.random.split(jax.random.key(0), 8)
    obs, state = jax.vmap(env.reset_env, in_axes=(0, None))(keys, params)
    assert obs.shape == (8, 26) and env.observation_space(params).contains(obs[0])
    actions = jnp.zeros((8, 3))
    step = jax.jit(jax.vmap(env.step_env, in_axes=(0, 0, 0, None)))
    obs2, _, reward, done, info = step(keys, state, actions, params)
    members = jnp.argmax(
        jnp.all(params.scenarios[None] == state.scenario[:, :, 0][:, None], axis=-1), axis=1
    )
    b = core.reset(None, params, 8, member=members)
    b, s = core.step(b, actions, params)
    assert _close(reward, s.reward) and _close(obs2, b.obs, floor=1e-6)
    assert not bool(done.any()) and bool(jnp.all(info["discount"] == 1.0))


def test_float32_actions_are_their_float64_values():
    params = core.make_params(reward="cost")
    a32 = np.full((2, 3), 0.3, np.float32)
    b = core.reset(None, params, 2, member=jnp.zeros(2, jnp.int64))
    _, s32 = core.step(b, jnp.asarray(a32), params)
    _, s64 = core.step(b, jnp.asarray(a32.astype(np.float64)), params)
    assert np.array_equal(np.asarray(s32.reward), np.asarray(s64.reward))
    assert jnp.asarray(a32).dtype == jnp.float32  # the twin casts, the caller's array is its own
