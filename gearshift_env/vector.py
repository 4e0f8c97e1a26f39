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

from .batch import Batch, Rules, decide
from .decisions import start_action
from .env import GearshiftEnv, draw_feasible, observe
from .episode import ARRAYS, REASONS, completion
from .kernel import IN, N_IN, N_OUT, WEIGHT_FIELDS, observation_rows, step_kernel
from .model import state as S
from .model.phases import LABELS
from .model.scenario import NUMERIC_FIELDS, Scenario, scenario_numbers, scenario_of
from .observation import N_OBS, control_box, observation
from .ops import FLOAT
from .reward import potential
from .simulator import Simulator, whole_step_phase_ends

_LABELS = np.array(LABELS, dtype=object)


def _env_seeds(seed: Any, n: int) -> list[int | None]:
    """One seed per env from ``reset``'s ``seed`` (Gymnasium's convention), else a
    ``ValueError``."""
    if seed is None:
        return [None] * n
    if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
        if seed < 0:
            raise ValueError(f"invalid seed = {seed!r}: an int >= 0")
        return [int(seed) + i for i in range(n)]
    if isinstance(seed, list | tuple):
        if len(seed) != n:
            raise ValueError(f"seed: {len(seed)} seeds for {n} envs")
        if not all(s is None or isinstance(s, int | np.integer) for s in seed):
            raise ValueError(f"invalid seed = {seed!r}: each an int >= 0 or None")
        return [s for one in seed for s in _env_seeds(one, 1)]
    raise ValueError(f"invalid seed = {seed!r}: an int >= 0, a list of one per env, or None")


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
        self.rules = Rules(
            phase_end=tuple(whole_step_phase_ends(self.schedule, t.dt) or ()),
            weights=self.weights,
            form=t.base_scenario.form,
            dt=t.dt,
            t_end=self.schedule.total,
            reward=t.reward,
            gamma=t.gamma,
            every=t.decision_every,
        )
        if t.randomize and not (isinstance(scenario_pool, int) and scenario_pool >= 1):
            raise ValueError(f"invalid scenario_pool = {scenario_pool!r}: an int >= 1")
        self._pool = self._build_pool(scenario_pool if t.randomize else 1, pool_seed)
        n = num_envs
        # the kernel's buffers: one column per env; weights and the schedule's end fixed
        self._cols_in, self._cols_out = np.zeros((N_IN, n)), np.zeros((N_OUT, n))
        self._cols_in[IN["w"]] = np.array([getattr(self.weights, k) for k in WEIGHT_FIELDS])[
            :, None
        ]
        self._cols_in[IN["t_end"]] = self.schedule.total
        self._batch = empty_batch(n)
        self._member = np.zeros(n, np.int64)  # pool member of each env's episode
        self._needs_reset = np.zeros(n, bool)
        self._rngs = [np.random.default_rng() for _ in range(n)]  # reset(seed=...) seeds them
        self._configuration: dict[str, Any] | None = None  # configuration(), once
        self._box = control_box(self.params)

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
        return self._pool_of(sims)

    def pool_of(self, scenarios: list[Scenario]) -> dict[str, np.ndarray]:
        """The pool arrays of given scenarios (each checked: a steady start and target)."""
        return self._pool_of([self._sim(sc) for sc in scenarios])

    def _pool_of(self, sims: list[Simulator]) -> dict[str, np.ndarray]:
        t = self.template
        return {
            "scenario": np.array([scenario_numbers(s.scenario) for s in sims]),
            "z": np.array([s.state.z for s in sims]),
            "u": np.array([s.state.u for s in sims]),
            "obs": np.array([observe(s, self.schedule.total) for s in sims]),
            # the shaped reward's B at the start (Python residuals: only when it is needed)
            "pending": np.array(
                [s.pending_penalty() if t.reward == "shaped" else 0.0 for s in sims]
            ),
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
        """Start a shift in every env. ``seed`` seeds each env's draws from the scenario pool
        as Gymnasium's vector envs do: an int ``s`` seeds env i with ``s + i``, a list one seed
        per env (``None`` entries from fresh entropy), ``None`` every env from fresh entropy;
        an env's draws do not depend on the others'."""
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}; none are known")
        seeds = _env_seeds(seed, self.num_envs)
        super().reset(seed=seeds[0])
        self._rngs = [np.random.default_rng(s) for s in seeds]
        self._reset(np.ones(self.num_envs, bool))
        return self._batch.obs.astype(np.float32), self._info()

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
        self._batch, done = decide(
            self._batch, a, active, self.rules, self._kernel, ARRAYS, self._observe
        )
        reward, terminated = done.reward, done.done
        step_info = {
            "jerk": done.jerk,
            "fuel": done.fuel,
            "cost": done.violation,
            "limited": done.limited.T > 0,
        }
        truncated = np.zeros(self.num_envs, bool)  # the fixed schedule always ends the shift
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            self._reset(resetting)
            self._needs_reset = terminated.copy()
        info = self._info(step_info, terminated)
        if self.autoreset_mode == AutoresetMode.SAME_STEP and terminated.any():
            # reset at once; the episode's last observation and info go into final_*
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(terminated):
                final_obs[i] = self._batch.obs[i].astype(np.float32)
            self._reset(terminated)
            quiet = {k: np.where(_rows(terminated, v), 0 * v, v) for k, v in step_info.items()}
            info = {
                **self._info(quiet),
                "final_obs": final_obs,
                "_final_obs": terminated,
                "final_info": info,
                "_final_info": terminated,
            }
        return self._batch.obs.astype(np.float32), reward, terminated, truncated, info

    # -- one env step of the kernel, and observations computed in Python -------------------
    def _kernel(
        self, b: Batch, command: np.ndarray, going: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The compiled step of the envs ``going`` (``batch.Kernel``)."""
        cin = self._cols_in
        cin[IN["z"]] = b.z
        cin[IN["u"]] = b.u
        cin[IN["action"]] = command.T
        cin[IN["t"].start] = b.t
        cin[IN["t_phase"].start] = b.t_phase
        self.kernel.step_batch(np.where(going, b.phase, -1), cin, self._cols_out)
        return self._cols_out, observation_rows(self._cols_out)

    def _observe(self, b: Batch, which: np.ndarray) -> np.ndarray:
        """The observations of the envs ``which`` computed in Python (the rare states the
        kernel did not see: its step was not finite); the others as they are."""
        obs = b.obs.copy()
        for i in np.flatnonzero(which):
            obs[i] = observation(
                b.z[:, i].tolist(),
                b.u[:, i].tolist(),
                int(b.phase[i]),
                float(b.t_phase[i]),
                self.schedule.total - float(b.t[i]),
                scenario_of(b.scenario[:, i].tolist(), self.template.base_scenario.form),
                self.params,
                FLOAT,
            )
        return obs

    def _reset(self, mask: np.ndarray) -> None:
        """Start new episodes in the envs of ``mask`` (scenarios drawn from the pool)."""
        k = int(mask.sum())
        if k == 0:
            return
        size = len(self._pool["z"])
        member = np.zeros(k, np.int64)
        if size > 1:
            member[:] = [self._rngs[i].integers(size) for i in np.flatnonzero(mask)]
        self._member[mask] = member
        b, pool = self._batch, self._pool
        b.z[:, mask] = pool["z"][member].T
        b.u[:, mask] = pool["u"][member].T
        b.scenario[:, mask] = pool["scenario"][member].T
        self._cols_in[IN["scenario"]] = b.scenario
        for field in (b.t, b.t_phase, b.phase, b.cost, b.jerk, b.fuel, b.reason, b.phi):
            field[mask] = 0
        b.within[mask], b.advanced[mask], b.done[mask] = True, False, False
        b.obs[mask] = pool["obs"][member]
        b.command[mask] = start_action(pool["u"][member], self._box)
        if self.template.reward == "shaped":
            b.phi[mask] = potential(0.0, pool["pending"][member], False, self.weights.failure)
        self._needs_reset[mask] = False

    def _info(
        self, step: dict[str, np.ndarray] | None = None, done: np.ndarray | None = None
    ) -> dict[str, Any]:
        """The single env's info keys as arrays (with ``_key`` masks); ``shift`` at an end."""
        n, b = self.num_envs, self._batch
        if step is None:
            step = {k: np.zeros(n) for k in ("jerk", "fuel", "cost")}
            step["limited"] = np.zeros((n, S.N_U), bool)
        info: dict[str, Any] = {
            "phase": _LABELS[b.phase],
            "time": b.t.copy(),
            "time_in_phase": b.t_phase.copy(),
            "state": {k: b.z[i].copy() for i, k in enumerate(S.STATE_NAMES)},
            "controls": {k: b.u[i].copy() for i, k in enumerate(S.CONTROL_NAMES)},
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
            success = done & (b.reason == 0)
            reason = np.array([REASONS[r] for r in b.reason], dtype=object)
            reason[success] = np.where(
                b.within[success], completion(True, True), completion(True, False)
            )
            info["shift"] = {
                "success": success,
                "within_tolerance": success & b.within,
                "reason": reason,
                "duration": b.t.copy(),
                "jerk": b.jerk.copy(),
                "fuel": b.fuel.copy(),
                "J": b.cost.copy(),
                "env": np.full(n, self.configuration(), dtype=object),
            }
            info["shift"].update({f"_{k}": done for k in list(info["shift"])})
            info["_shift"] = done
        return info

    def configuration(self) -> dict[str, Any]:
        """The single env's ``configuration`` with this env's id and size (every summary's
        ``env``), built at its first use (``make_vec`` sets the id after construction)."""
        if self._configuration is None:
            spec = getattr(self, "spec", None)
            self._configuration = {
                **self.template.configuration(),
                "id": spec.id if spec is not None else None,
                "num_envs": self.num_envs,
            }
        return self._configuration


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


def empty_batch(n: int) -> Batch:
    """A ``Batch`` of n envs of NumPy arrays, every one before its first reset."""
    return Batch(
        z=np.zeros((S.N_Z, n)),
        u=np.zeros((S.N_U, n)),
        t=np.zeros(n),
        t_phase=np.zeros(n),
        phase=np.zeros(n, np.int64),
        scenario=np.zeros((len(NUMERIC_FIELDS), n)),
        cost=np.zeros(n),
        jerk=np.zeros(n),
        fuel=np.zeros(n),
        within=np.ones(n, bool),
        reason=np.zeros(n, np.int64),
        obs=np.zeros((n, N_OBS)),
        advanced=np.zeros(n, bool),
        command=np.zeros((n, S.N_U)),
        phi=np.zeros(n),
        done=np.zeros(n, bool),
    )
