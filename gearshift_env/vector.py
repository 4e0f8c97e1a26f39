"""``Gearshift-v0`` natively batched: N shifts stepped by one compiled call per step.

``gym.make_vec("Gearshift-v0", num_envs=N, vectorization_mode="vector_entry_point")`` builds a
``GearshiftVectorEnv``. Each env is the single env's problem: the same compiled step
(``kernel``) advances every env in its own phase and scenario in one C loop; what a step costs
and when a phase ends follow ``episode``'s rules, the same ``Simulator`` applies to one env, so
a batch of envs gives the single env's trajectories (a test checks it against
``SyncVectorEnv``).

Vector semantics are Gymnasium's: ``autoreset_mode`` NEXT_STEP (default: the step after an
episode ends resets that env and ignores its action) or SAME_STEP (reset at once; the last
observation and info in ``info["final_obs"]`` / ``info["final_info"]``); ``info`` holds arrays
with ``_key`` masks; at an episode end ``info["shift"]`` has its KPIs (success,
within_tolerance, reason, duration, jerk, fuel, J).

Domain randomisation (``randomize``) draws each episode's scenario from a pool of
``scenario_pool`` scenarios sampled once from the ranges (seeded by ``pool_seed``): a steady
start costs ~3 ms of Newton iterations, far more than a batched step, so it is solved once per
pool member. The fixed schedule is required (the event-driven minimum-time schedule ends phases
inside a step; use ``SyncVectorEnv`` of ``GearshiftMinTime-v0``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .decisions import decision_commands, start_action
from .env import GearshiftEnv, draw_feasible, observe, pending_of
from .episode import ARRAYS, REASONS, compiled_step, completion, pending_penalty
from .kernel import IN, N_DYNAMIC, N_IN, N_OUT, OUT, WEIGHT_FIELDS, observation_rows, step_kernel
from .model import state as S
from .model.phases import LABELS
from .model.scenario import Scenario, scenario_numbers, scenario_of
from .observation import N_OBS, control_box, observation
from .ops import FLOAT
from .reward import potential, ranked_reward, shaping
from .simulator import Simulator, whole_step_phase_ends

_LABELS = np.array(LABELS, dtype=object)


class GearshiftVectorEnv(VectorEnv):
    """``num_envs`` shifts of ``Gearshift-v0`` stepped together (arguments as the single env).

    Extra arguments: ``scenario_pool`` (pool size under randomisation), ``pool_seed``,
    ``autoreset_mode`` (``AutoresetMode`` or its value).
    """

    metadata: dict[str, Any] = {  # noqa: RUF012
        "autoreset_mode": AutoresetMode.NEXT_STEP,
        "render_modes": [],
    }

    def __init__(
        self,
        num_envs: int = 1,
        *,
        scenario_pool: int = 1024,
        pool_seed: int = 0,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
        **kwargs: Any,
    ) -> None:
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"invalid num_envs = {num_envs!r}: an int >= 1")
        if render_mode is not None:
            raise ValueError("the batched env does not render; use the single env")
        mode = AutoresetMode(autoreset_mode)
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(f"invalid autoreset_mode = {mode}: NEXT_STEP or SAME_STEP")
        if kwargs.pop("backend", "compiled") != "compiled":
            raise ValueError("the batched env always uses the compiled step")
        # the single env parses and checks every argument (and the compiled step applies)
        self.template = GearshiftEnv(**kwargs, backend="compiled")
        t = self.template
        self.params, self.schedule, self.weights = t.params, t.schedule, t.weights
        self.dt = t.dt
        self.num_envs = num_envs
        self.render_mode = None
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        self.autoreset_mode = mode
        self.single_observation_space = t.observation_space
        self.single_action_space = t.action_space
        self.observation_space = batch_space(t.observation_space, num_envs)
        self.action_space = batch_space(t.action_space, num_envs)
        self.kernel = step_kernel(t.params, t.dt, t.h_max, t.h_lash, t.base_scenario.form)
        self._phase_end = np.array(whole_step_phase_ends(self.schedule, t.dt))
        if t.randomize and not (isinstance(scenario_pool, int) and scenario_pool >= 1):
            raise ValueError(f"invalid scenario_pool = {scenario_pool!r}: an int >= 1")
        self._pool = self._build_pool(scenario_pool if t.randomize else 1, pool_seed)
        n = num_envs
        # one column per env (the kernel's layout); the _rows views index them env by env
        self._cols_in, self._cols_out = np.zeros((N_IN, n)), np.zeros((N_OUT, n))
        self._rows_in = self._cols_in.T
        self._rows_in[:, IN["w"]] = [getattr(self.weights, k) for k in WEIGHT_FIELDS]
        self._rows_in[:, IN["t_end"]] = self.schedule.total
        self._phase = np.zeros(n, np.int64)
        self._member = np.zeros(n, np.int64)  # pool member of each env's episode
        self._obs = np.zeros((n, N_OBS))
        self._needs_reset = np.zeros(n, bool)
        self._totals = np.zeros((n, 3))  # J, jerk, fuel of the episode
        self._within = np.ones(n, bool)
        self._reason = np.zeros(n, np.int64)
        self._box = control_box(self.params)
        self._command = np.zeros((n, S.N_U))  # each env's last decision (the ramps' start)
        self._phi = np.zeros(n)  # the shaped reward's potential at each env's state
        self._advanced = np.zeros(n, bool)  # whether the last kernel step entered a new phase

    @property
    def decision_every(self) -> int:
        """Env steps per action (the single env's ``decision_every``)."""
        return self.template.decision_every

    # -- scenarios -----------------------------------------------------------------------
    def _build_pool(self, size: int, seed: int) -> dict[str, np.ndarray]:
        """Scenario numbers, steady starts and first observations of the pool members."""
        t = self.template
        rng = np.random.default_rng(seed)
        sims: list[Simulator] = []
        for _ in range(size):
            if t.randomize:
                sims.append(draw_feasible(rng, t.randomize, t.base_scenario, self._sim))
            else:
                sims.append(self._sim(t.base_scenario))
        return {
            "scenario": np.array([scenario_numbers(s.scenario) for s in sims]),
            "z": np.array([s.state.z for s in sims]),
            "u": np.array([s.state.u for s in sims]),
            "obs": np.array([observe(s, self.schedule.total) for s in sims]),
            # the shaped reward's B at the start (Python residuals: only when it is needed)
            "pending": np.array([pending_of(s) if t.reward == "shaped" else 0.0 for s in sims]),
        }

    def _sim(self, sc: Scenario) -> Simulator:
        t = self.template
        return Simulator(
            t.params, sc, t.schedule, t.weights, t.dt, t.h_max, t.h_lash, backend="reference"
        )

    def pool_scenarios(self) -> list[Scenario]:
        """The scenarios of the pool, in draw order."""
        form = self.template.base_scenario.form
        return [scenario_of(row.tolist(), form) for row in self._pool["scenario"]]

    @property
    def scenarios(self) -> np.ndarray:
        """Each env's current scenario numbers (``scenario.NUMERIC_FIELDS``), shape (N, 6)."""
        return self._pool["scenario"][self._member]

    # -- Gymnasium API -------------------------------------------------------------------
    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a shift in every env (``seed`` seeds the draws from the scenario pool)."""
        if isinstance(seed, list):
            seed = seed[0] if seed else None
        super().reset(seed=seed)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; none are known")
        self._reset(np.ones(self.num_envs, bool))
        return self._obs.astype(np.float32), self._info()

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every env; envs whose episode ended at the last step are reset (NEXT_STEP)."""
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (self.num_envs, S.N_U):
            raise ValueError(f"actions must have shape ({self.num_envs}, 3), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("actions must be finite")
        resetting = self._needs_reset.copy()
        active = ~resetting
        reward, terminated, step_info = self._decide(a, active)
        if self.template.reward == "shaped":
            phi = self._potential(terminated)
            reward = np.where(active, reward + shaping(self._phi, phi, self.template.gamma), reward)
            np.copyto(self._phi, phi, where=active)
        truncated = np.zeros(self.num_envs, bool)  # the fixed schedule always ends the shift
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            self._reset(resetting)
            self._needs_reset = terminated.copy()
        info = self._info(step_info, terminated)
        if self.autoreset_mode == AutoresetMode.SAME_STEP and terminated.any():
            # reset at once; the episode's last observation and info go into final_*
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(terminated):
                final_obs[i] = self._obs[i].astype(np.float32)
            self._reset(terminated)
            quiet = {k: np.where(_rows(terminated, v), 0 * v, v) for k, v in step_info.items()}
            info = {
                **self._info(quiet),
                "final_obs": final_obs,
                "_final_obs": terminated,
                "final_info": info,
                "_final_info": terminated,
            }
        return self._obs.astype(np.float32), reward, terminated, truncated, info

    # -- the rules of a step, over arrays ------------------------------------------------
    def _decide(
        self, actions: np.ndarray, active: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        """One decision of the active envs: ``decision_every`` kernel steps of the ramped
        commands (``gearshift_env.decisions``); an env whose shift ends within it steps no
        further. The rewards, jerk and fuel summed; the last step's violation and flags."""
        every, rows = self.template.decision_every, self._rows_in
        if every == 1:
            rows[:, IN["action"]] = actions
            self.kernel.step_batch(np.where(active, self._phase, -1), self._cols_in, self._cols_out)
            return self._advance(active)
        going, ended = active.copy(), np.zeros(self.num_envs, bool)
        reward = np.zeros(self.num_envs)
        sums = {"jerk": np.zeros(self.num_envs), "fuel": np.zeros(self.num_envs)}
        for command in decision_commands(self._command, actions, every):
            rows[:, IN["action"]] = command
            self.kernel.step_batch(np.where(going, self._phase, -1), self._cols_in, self._cols_out)
            r, done, step_info = self._advance(going)
            reward += np.where(going, r, 0.0)
            for k in sums:
                sums[k] += np.where(going, step_info[k], 0.0)
            ended |= done & going
            going &= ~done
        np.copyto(self._command, np.clip(actions, -1.0, 1.0), where=active[:, None])
        return reward, ended, {**step_info, **sums}

    def _advance(self, active: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        """Book the kernel's step of the active envs by ``episode.compiled_step``'s rules (the
        single env's), on the kernel's column layout (one contiguous row of n envs per
        quantity). Returns the rewards, the terminations and the step's jerk, fuel, path
        violation and limiter flags."""
        cin, out = self._cols_in, self._cols_out
        t_before = cin[IN["t"].start].copy()
        o = compiled_step(
            out,
            cin[IN["t"].start],
            cin[IN["t_phase"].start],
            self._phase,
            self._phase_end,
            self.weights,
            self.template.base_scenario.form,
            self.dt,
            ARRAYS,
            active,
        )
        self._within &= o.within
        np.copyto(self._reason, o.reason, where=o.failed)
        np.copyto(cin[IN["z"]], o.z, where=o.finite)
        np.copyto(cin[IN["u"]], out[OUT["u"]], where=active)
        cin[IN["t"].start] = o.t
        cin[IN["t_phase"].start] = o.t_phase
        self._phase[:] = o.phase
        both = observation_rows(out)
        entered = o.advance.any()
        obs = np.where(o.advance[:, None], both[:, 1], both[:, 0]) if entered else both[:, 0]
        np.copyto(self._obs, obs, where=o.finite[:, None])
        for i in np.flatnonzero(active & ~o.finite):  # the old state, the new controls
            self._obs[i] = self._observe(int(i))
        np.copyto(self._advanced, o.advance, where=active)
        reward = -o.cost
        if self.template.reward != "cost":  # ranked, or ranked and shaped (in step)
            left = (self.schedule.total - t_before) / self.schedule.total
            reward = ranked_reward(self._totals[:, 0], o.cost, o.failed, left, self.weights.failure)
        self._totals += np.stack([o.cost, o.jerk, o.fuel], axis=1)
        step_info = {
            "jerk": o.jerk,
            "fuel": o.fuel,
            "cost": o.violation,
            "limited": active[:, None] & (out[OUT["limited"]].T > 0),
        }
        return reward, o.failed | o.success, step_info

    def _potential(self, ended: np.ndarray) -> np.ndarray:
        """Phi of the shaped reward at each env's state (``reward.potential``): the residuals
        of the kernel's last step, of the phase entered where it entered one."""
        out = self._cols_out
        rows = np.where(self._advanced, out[OUT["residuals_next"]], out[OUT["residuals"]])
        t = self.template
        pending = pending_penalty(rows, self._phase, self.weights, t.base_scenario.form)
        return np.asarray(potential(self._totals[:, 0], pending, ended, self.weights.failure))

    def _observe(self, i: int) -> list[float]:
        """Env ``i``'s observation computed in Python (the rare states the kernel did not see)."""
        row = self._rows_in[i]
        return observation(
            row[IN["z"]].tolist(),
            row[IN["u"]].tolist(),
            int(self._phase[i]),
            float(row[IN["t_phase"].start]),
            self.schedule.total - float(row[IN["t"].start]),
            scenario_of(row[IN["scenario"]].tolist(), self.template.base_scenario.form),
            self.params,
            FLOAT,
        )

    def _reset(self, mask: np.ndarray) -> None:
        """Start new episodes in the envs of ``mask`` (scenarios drawn from the pool)."""
        k = int(mask.sum())
        if k == 0:
            return
        size = len(self._pool["z"])
        member = self.np_random.integers(size, size=k) if size > 1 else np.zeros(k, np.int64)
        self._member[mask] = member
        rows = self._rows_in
        rows[mask, :N_DYNAMIC] = 0.0
        rows[mask, IN["z"]] = self._pool["z"][member]
        rows[mask, IN["u"]] = self._pool["u"][member]
        rows[mask, IN["scenario"]] = self._pool["scenario"][member]
        self._phase[mask] = 0
        self._command[mask] = start_action(self._pool["u"][member], self._box)
        self._obs[mask] = self._pool["obs"][member]
        self._totals[mask] = 0.0
        if self.template.reward == "shaped":
            pending = self._pool["pending"][member]
            self._phi[mask] = potential(0.0, pending, False, self.weights.failure)
        self._within[mask] = True
        self._reason[mask] = 0
        self._needs_reset[mask] = False

    def _info(
        self, step: dict[str, np.ndarray] | None = None, done: np.ndarray | None = None
    ) -> dict[str, Any]:
        """The single env's info keys as arrays (with ``_key`` masks); ``shift`` at an end."""
        n, rows = self.num_envs, self._rows_in
        if step is None:
            step = {k: np.zeros(n) for k in ("jerk", "fuel", "cost")}
            step["limited"] = np.zeros((n, S.N_U), bool)
        info: dict[str, Any] = {
            "phase": _LABELS[self._phase],
            "time": rows[:, IN["t"].start].copy(),
            "time_in_phase": rows[:, IN["t_phase"].start].copy(),
            "state": {k: rows[:, i].copy() for i, k in enumerate(S.STATE_NAMES)},
            "controls": {
                k: rows[:, IN["u"].start + i].copy() for i, k in enumerate(S.CONTROL_NAMES)
            },
            "jerk": step["jerk"],
            "fuel": step["fuel"],
            "cost": step["cost"],
            "limited": {k: step["limited"][:, i] for i, k in enumerate(S.CONTROL_NAMES)},
        }
        every = np.ones(n, bool)
        for key in ("state", "controls", "limited"):
            info[key].update({f"_{k}": every for k in list(info[key])})
        info.update({f"_{k}": every for k in list(info)})
        if done is not None and done.any():
            success = done & (self._reason == 0)
            reason = np.array([REASONS[r] for r in self._reason], dtype=object)
            reason[success] = np.where(
                self._within[success], completion(True, True), completion(True, False)
            )
            info["shift"] = {
                "success": success,
                "within_tolerance": success & self._within,
                "reason": reason,
                "duration": rows[:, IN["t"].start].copy(),
                "jerk": self._totals[:, 1].copy(),
                "fuel": self._totals[:, 2].copy(),
                "J": self._totals[:, 0].copy(),
            }
            info["shift"].update({f"_{k}": done for k in list(info["shift"])})
            info["_shift"] = done
        return info


def training_pool(n: int, pool_seed: int = 0) -> list[Scenario]:
    """The first ``n`` scenarios of the training pool of ``GearshiftRandom-v0``."""
    import gymnasium as gym

    venv: Any = gym.make_vec(
        "GearshiftRandom-v0",
        1,
        vectorization_mode="vector_entry_point",
        scenario_pool=n,
        pool_seed=pool_seed,
    ).unwrapped
    return list(venv.pool_scenarios())


def _rows(mask: np.ndarray, like: np.ndarray) -> np.ndarray:
    """``mask`` over envs, shaped to broadcast against ``like`` (N, ...)."""
    return mask.reshape(mask.shape + (1,) * (like.ndim - 1))
