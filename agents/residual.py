"""Residual policies: a learned correction on top of a base controller.

The agent acts through ``action = clip(base + scale * r, -1, 1)``, where ``base`` is the
heuristic controller's action (``baselines.heuristic``) or the pool's base policy
(``agents.interpolated``: the nearest optimum's TVLQR) for the env's state at every step and
``r`` is the learner's residual (residual policy learning: Silver et al. 2018, Johannink et al.
2019). A residual of zero is the heuristic shift, which completes in every scenario of the
protocol; the learner starts from there instead of from random shifts that fail.

The learner decides every ``every`` env steps; the residual ramps linearly from its value at
the decision to the decision's target in [-1, 1]^3 over those steps (``Ramp``). The jerk term
punishes a control that jumps from one 4 ms step to the next (the heuristic with white noise of
0.02 of the action range per step costs up to twice as much), so a residual that moves smoothly
between decisions explores without paying for that, and a shift is 400 / ``every`` decisions.
The learner observes the env's observation and the residual now (3 more entries).

The base may be the heuristic with other gains (``gains``, for example the tuned ones of
``baselines.tune``; the run card keeps their values) or, given a ``pool``, the pool's base
policy (the run card keeps the pool's folder).

``ResidualVecEnv`` wraps the SB3 adapter for training (all envs decide together; an env whose
shift ends between two decisions starts the next one on the heuristic alone until the next
decision); ``ResidualPolicy`` is the same sum in one ``GearshiftEnv`` (``agents.evaluate``
builds it from the run card's ``residual`` entries).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn, VecEnvWrapper

from baselines.heuristic import Gains, HeuristicController, HeuristicPolicy, action_from
from gearshift_env.model.scenario import scenario_of

from .config import EVERY, SCALE, check_every, check_scale
from .interpolated import BatchedPoolPolicy, Interpolator, PoolPolicy
from .pool_data import Pool
from .vec_env import GearshiftSb3VecEnv

N_EXTRA = 3  # the observation's extra entries: the residual now


class Ramp:
    """Residuals of N envs: a linear ramp over ``every`` steps to each decision's target."""

    def __init__(self, n: int, every: int) -> None:
        self.every = check_every(every)
        self.start = np.zeros((n, 3))
        self.target = np.zeros((n, 3))
        self.k = np.zeros(n, np.int64)  # steps taken since the decision

    def decide(self, target: np.ndarray) -> None:
        """New targets (clipped to [-1, 1]); the ramps start from the residuals now."""
        self.start = self.now()
        self.target = np.clip(np.asarray(target, np.float64).reshape(self.start.shape), -1, 1)
        self.k[:] = 0

    def now(self) -> np.ndarray:
        """The residuals reached so far (the start of the ramps' next step)."""
        return self.start + (self.target - self.start) * (self.k / self.every)[:, None]

    def step(self) -> np.ndarray:
        """The residuals at the end of the next step (the command's), and advance."""
        self.k = np.minimum(self.k + 1, self.every)
        return self.now()

    def clear(self, mask: np.ndarray) -> None:
        """Residual zero for the envs of ``mask`` (a new shift starts on the base alone)."""
        self.start[mask] = self.target[mask] = 0.0


def observe(obs: np.ndarray, ramp: Ramp) -> np.ndarray:
    """The learner's observation: the env's, then the residual now."""
    return np.concatenate([obs.reshape(len(ramp.k), -1), ramp.now()], axis=1).astype(np.float32)


def combine(base: np.ndarray, residual: np.ndarray, scale: float) -> np.ndarray:
    """The action applied: base plus the scaled residual, clipped to the action box."""
    return np.clip(base + scale * np.clip(residual, -1.0, 1.0), -1.0, 1.0).astype(np.float32)


class BatchedHeuristic:
    """One heuristic controller per env of a ``GearshiftVectorEnv``, rebuilt at each shift."""

    def __init__(self, venv: Any, gains: Gains | None = None) -> None:
        self.venv, self.gains = venv, gains
        self.form = venv.template.base_scenario.form
        self.controllers: list[HeuristicController | None] = [None] * venv.num_envs

    def __call__(self, info: dict[str, Any]) -> np.ndarray:
        """The base actions, shape (N, 3), for the states in the batched env's ``info``."""
        v = self.venv
        out = np.empty((v.num_envs, 3), np.float32)
        for i in range(v.num_envs):
            c = self.controllers[i]
            if info["time"][i] == 0.0 or c is None:  # a new shift: its scenario's controller
                sc = scenario_of(v.scenarios[i].tolist(), self.form)
                c = self.controllers[i] = HeuristicController(v.params, sc, v.schedule, self.gains)
            out[i] = action_from(c, info, v.dt, i)
        return out


class ResidualVecEnv(VecEnvWrapper):
    """``GearshiftSb3VecEnv`` whose actions are residual targets on the base (the heuristic
    controller, or the ``pool``'s base policy).

    One step of this env is ``every`` steps of the shifts; its reward is their sum.
    """

    def __init__(
        self,
        venv: GearshiftSb3VecEnv,
        scale: float = SCALE,
        every: int = EVERY,
        gains: Gains | None = None,
        pool: Pool | None = None,
    ) -> None:
        space = venv.observation_space
        assert isinstance(space, gym.spaces.Box)
        extra = np.ones(N_EXTRA, np.float32)
        obs_space = gym.spaces.Box(
            np.concatenate([space.low, -extra]), np.concatenate([space.high, extra])
        )
        super().__init__(venv, observation_space=obs_space)
        self.scale = check_scale(scale)
        self.inner = venv
        batched = venv.venv
        self.base: Any = (
            BatchedHeuristic(batched, gains) if pool is None else BatchedPoolPolicy(batched, pool)
        )
        self.ramp = Ramp(venv.num_envs, every)
        self._targets: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        obs = np.asarray(self.venv.reset())
        self.ramp = Ramp(self.num_envs, self.ramp.every)
        return observe(obs, self.ramp)

    def step_async(self, actions: np.ndarray) -> None:
        self._targets = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        if self._targets is None:
            raise RuntimeError("step_wait() without step_async()")
        self.ramp.decide(self._targets)
        self._targets = None
        n = self.num_envs
        total = np.zeros(n, np.float32)
        ended = np.zeros(n, bool)
        infos: list[dict[str, Any]] = [{} for _ in range(n)]
        for _ in range(self.ramp.every):
            residual = self.ramp.step()
            base = self.base(self.inner.info)
            obs, rewards, dones, step_infos = self.venv.step(combine(base, residual, self.scale))
            total += np.where(ended, 0.0, rewards)  # a new shift's first steps are not scored
            for i in np.flatnonzero(dones & ~ended):
                infos[i] = step_infos[i]
                final = np.asarray(step_infos[i]["terminal_observation"])
                infos[i]["terminal_observation"] = np.concatenate([final, residual[i]])
            self.ramp.clear(dones)
            ended |= dones
        return observe(np.asarray(obs), self.ramp), total, ended, infos


class ResidualPolicy:
    """The residual agent in one ``GearshiftEnv``: ``residual(learner_obs) -> [-1, 1]^3`` every
    ``every`` steps, ramped onto the base's action (the heuristic's, or the ``pool``'s base
    policy's; ``action = policy(obs, info)``)."""

    def __init__(
        self,
        env: Any,
        residual: Any,
        scale: float = SCALE,
        every: int = EVERY,
        gains: Gains | None = None,
        pool: Pool | Interpolator | None = None,
    ) -> None:
        self.base: Any = HeuristicPolicy(env, gains) if pool is None else PoolPolicy(env, pool)
        self.residual, self.scale = residual, check_scale(scale)
        self.ramp = Ramp(1, every)

    def __call__(self, obs: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        if info["time"] == 0.0:
            self.ramp = Ramp(1, self.ramp.every)
        if self.ramp.k[0] in (0, self.ramp.every):
            self.ramp.decide(np.asarray(self.residual(observe(obs, self.ramp)[0])))
        return combine(self.base(info), self.ramp.step()[0], self.scale)
