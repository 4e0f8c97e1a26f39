"""Gymnasium environment ``Gearshift-v0`` and its families: one shift per episode."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any, TypeVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .decisions import check_every, decision_commands, start_action
from .episode import StepReport
from .model import state as S
from .model.cost import MIN_TIME, Weights
from .model.integrate import H_LASH, H_MAX
from .model.params import Params, replace_nested
from .model.phases import LABELS
from .model.scenario import Scenario, family_default, scenario_from
from .model.schedule import DT, Schedule
from .observation import N_OBS, OBS_LIMIT, control_box, observation
from .ops import FLOAT
from .render import draw_shift
from .reward import SCALAR, check_gamma, check_reward, potential, ranked_reward, shaping
from .simulator import Simulator

RANDOM_RANGES: dict[str, tuple[float, float]] = {  # the up-shift's (the paper's family)
    "m_veh": (30_000.0, 45_000.0),  # kg
    "grade": (-0.01, 0.01),  # rad
    "backlash_deg": (20.0, 40.0),  # crankshaft degrees ([P] citing Lagerberg 2004a)
    "w_e0": (1300.0 * math.pi / 30.0, 1500.0 * math.pi / 30.0),  # rad/s
}
_DOWN = 4.3982 / 5.5857  # the down-shift starts in the up-shift's target gear
FAMILY_RANGES: dict[str, dict[str, tuple[float, float]]] = {
    "upshift": RANDOM_RANGES,
    # the up-shift's vehicle speeds, the reverse gear pair
    "downshift": {
        **RANDOM_RANGES,
        "w_e0": (RANDOM_RANGES["w_e0"][0] * _DOWN, RANDOM_RANGES["w_e0"][1] * _DOWN),
    },
    # the slopes on which the vehicle coasts on fuel >= 0 (draws beyond the engine's drag at
    # zero fuel are refused by the steady start and drawn again)
    "coasting-upshift": {**RANDOM_RANGES, "grade": (-0.0325, -0.0300)},
}


T = TypeVar("T")


def observe(sim: Simulator, t_end: float) -> list[float]:
    """The observation of a simulator's current state (``t_end``: the schedule's end)."""
    st = sim.state
    return observation(
        st.z, st.u, st.phase, st.t_phase, t_end - st.t, sim.scenario, sim.params, FLOAT
    )


def draw_feasible(
    rng: np.random.Generator,
    ranges: dict[str, tuple[float, float]],
    base: Scenario,
    build: Callable[[Scenario], T],
    tries: int = 50,
) -> T:
    """``build`` of the first scenario drawn uniformly from ``ranges`` that it accepts.

    ``build`` raises ``ValueError`` for a scenario without a steady start or target within the
    engine's limits; after ``tries`` such draws the ranges are reported as infeasible.
    """
    for _ in range(tries):
        draw = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in ranges.items()}
        try:
            return build(scenario_from(draw, base))
        except ValueError:
            continue
    raise ValueError(f"no feasible scenario found in the ranges {ranges}")


class GearshiftEnv(gym.Env[np.ndarray, np.ndarray]):
    """Engine-controlled gearshift of a diesel-electric heavy truck with driveline backlash.

    ## Description
    Nezhadali & Eriksson's powertrain (mean-value diesel engine + generator, a lumped/decoupled
    driveline with a smooth backlash). One episode is one shift through four phases: torque
    (old gear, drive the genset torque to zero), synchronisation (neutral, engine to the new
    gear's speed), backlash traverse (new gear engaged, lash crossed) and acceleration (torque
    restored, stationary end at the new engine speed and the start wheel speed). The episode is
    the problem the OCP in ``baselines`` solves: same model, phases, boundary conditions, cost.

    ## Families
    ``family="upshift"`` (the paper's up-shift under traction), ``"downshift"``
    (``GearshiftDown-v0``: under traction, the engine sped up to the new gear in the
    synchronisation) or ``"coasting-upshift"`` (``GearshiftCoasting-v0``: the vehicle pushes the
    engine down a slope, the lash at its other contact, crossed the other way). ``scenario``
    overrides fields of the family's default scenario. ``family=None`` (``Gearshift-v0``): the
    scenario's family (a ``Scenario``'s, or a dict's ``"family"`` key), else the up-shift.

    ## Timing
    ``timing="fixed"`` (``Gearshift-v0``): the paper's jerk problems; phases last 0.7, 0.3, 0.2
    and 0.4 s. ``timing="event"`` (``GearshiftMinTime-v0``): the minimum-time problem; the
    torque phase ends when M_gs reaches zero, the traverse when the lash closes, the shift when
    every final condition holds; time costs ``weights.time`` per second; truncated at ``t_max``.

    ## Action Space
    ``Box(-1, 1, (3,), float32)``, mapped linearly to u_mf in [0, 150] mg/cycle, u_wg in
    [0, 1] and P_gen in [-150, 150] kW. Values outside [-1, 1] are clipped; NaN, infinity or a
    wrong shape raise ``ValueError``. The command is the control value at the step end; the
    applied control ramps linearly to it (first-order hold) after the smoke and power limiter
    and the rate limits of u_wg and P_gen.

    ## Observation Space
    ``Box(-10, 10, (26,), float32)``: the nine physical states scaled ((x - c) / s; theta_bl in
    units of beta/2), the genset torque M_gs [kN m] (eq. 5, which the torque phase must bring to
    zero), the phase one-hot (4), time in phase [s], time left in the schedule (or to
    the time limit) [s], the previous applied controls in [-1, 1] (3), and the scenario's targets
    (final engine speed, wheel speed, i_g1, i_g2, beta, vehicle mass, grade), all clipped.

    ## Rewards
    From the episode cost J = w_jerk Jerk + w_fuel m_fuel[g] + w_time t + w_boundary
    sum(miss/tol)^2 + w_path integral(path violation) + w_failure [failed],
    ``gearshift_env.model.cost``, the OCP's objective too (defaults: the jerk + fuel problem).
    ``reward="ranked"`` (default): the decrease of squash(J), increasing onto [0, 1), so that a
    completed shift returns -squash(J) and a failed one -(1 + the share of the schedule left),
    always less; ``reward="shaped"``: ranked plus potential-based shaping with the learner's
    discount ``gamma`` (the optimal policy unchanged); ``reward="cost"``: minus the increment of
    J (``gearshift_env.reward``). ``info["shift"]["J"]`` is J in every case.

    ``info`` also reports ``"limited"``: which applied controls a limiter changed this step.

    ## Episode End
    ``terminated`` when the shift is done (``info["shift"]["success"]``) or failed (a stall,
    an overspeed, a blow-up, a gross miss such as engaging far out of synchronisation);
    ``truncated`` only at the time limit of the event mode.

    ## Arguments
    ``params`` (Params or {"group.field": value}), ``scenario`` (Scenario or dict),
    ``family``, ``timing``, ``schedule`` (Schedule or dict), ``weights`` (Weights or dict),
    ``dt`` [s], ``h_max``, ``h_lash`` [s] (RK4 substeps, see ``model.integrate.substeps``),
    ``randomize`` (bool: the family's ``FAMILY_RANGES``, or {field: (lo, hi)}),
    ``render_mode="rgb_array"``, ``backend`` (``"auto"``: the compiled step of ``kernel`` where
    it applies, else the Python reference; ``"compiled"``; ``"reference"``), ``reward``
    (``"ranked"``, ``"shaped"`` or ``"cost"``, above), ``gamma`` (the discount the shaped reward
    assumes, in (0, 1]), ``decision_every`` (k: one action per k steps of dt,
    its command ramped linearly from the previous action's over them, the rewards summed;
    ``gearshift_env.decisions``).

    ``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")`` gives the natively
    batched ``vector.GearshiftVectorEnv`` (fixed timing).

    ## Version History
    v0: initial release.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012

    def __init__(
        self,
        params: Params | dict[str, Any] | None = None,
        scenario: Scenario | dict[str, Any] | None = None,
        family: str | None = None,
        timing: str = "fixed",
        schedule: Schedule | dict[str, Any] | None = None,
        weights: Weights | dict[str, Any] | None = None,
        dt: float = DT,
        h_max: float = H_MAX,
        h_lash: float = H_LASH,
        randomize: bool | dict[str, tuple[float, float]] = False,
        render_mode: str | None = None,
        backend: str = "auto",
        reward: str = "ranked",
        decision_every: int = 1,
        gamma: float = 0.999,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"invalid render_mode = {render_mode!r}: None or 'rgb_array'")
        self.render_mode = render_mode
        self.reward = check_reward(reward)
        self.gamma = check_gamma(gamma)
        self.decision_every = check_every(decision_every)
        self.params = (
            params if isinstance(params, Params) else replace_nested(Params(), params or {})
        )
        self.base_scenario = scenario_from(scenario, family_default(family or "upshift"))
        if family is not None and self.base_scenario.family != family:
            raise ValueError(
                f"invalid scenario family = {self.base_scenario.family!r}: this env's family is "
                f"{family!r} (its registered id sets it)"
            )
        if isinstance(schedule, dict):
            schedule = Schedule(**{"mode": timing, **schedule})
        self.schedule = schedule or Schedule(mode=timing)
        if self.schedule.mode != timing:
            raise ValueError(
                f"timing = {timing!r} disagrees with schedule.mode = {self.schedule.mode!r}"
            )
        default_w = MIN_TIME if self.schedule.mode == "event" else Weights()
        if weights is not None and not isinstance(weights, Weights | dict):
            raise ValueError(f"invalid weights = {weights!r}: a Weights, a dict of them or None")
        if isinstance(weights, dict):
            unknown = set(weights) - {f.name for f in dataclasses.fields(Weights)}
            if unknown:
                raise ValueError(f"unknown weights {sorted(unknown)}")
            weights = dataclasses.replace(default_w, **weights)
        self.weights = weights or default_w
        self.dt, self.h_max, self.h_lash, self.backend = dt, h_max, h_lash, backend
        if not isinstance(randomize, bool | dict):
            raise ValueError(f"invalid randomize = {randomize!r}: True, False or a dict of ranges")
        if randomize is True:
            randomize = dict(FAMILY_RANGES[self.base_scenario.family])
        if randomize:
            assert isinstance(randomize, dict)
            unknown = set(randomize) - set(RANDOM_RANGES)
            if unknown:
                raise ValueError(
                    f"unknown randomized fields {sorted(unknown)}; known: {sorted(RANDOM_RANGES)}"
                )
        self.randomize: dict[str, tuple[float, float]] = dict(randomize or {})
        self.sim = self._simulator(self.base_scenario)  # it checks dt and the substeps
        # and normalises them once: a float32 dt is the float every reader of the env sees
        self.dt, self.h_max, self.h_lash = self.sim.dt, self.sim.h_max, self.sim.h_lash
        steps = round(self.schedule.total / self.dt)
        if self.decision_every > steps:
            raise ValueError(
                f"invalid decision_every = {self.decision_every}: at most the shift's {steps} steps"
            )
        self._box = control_box(self.params)
        self._event = self.schedule.mode == "event"
        self._t_end = self.schedule.t_max if self._event else self.schedule.total
        self.action_space = spaces.Box(-1.0, 1.0, (S.N_U,), np.float32)
        self.observation_space = spaces.Box(-OBS_LIMIT, OBS_LIMIT, (N_OBS,), np.float32)
        self._history: list[tuple[float, int, list[float], list[float]]] = []
        self._cost = 0.0  # J so far
        self._command = start_action(self.sim.state.u, self._box)  # the last decision's
        self._phi = 0.0  # the shaped reward's potential at the current state

    # -- Gymnasium API -------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a shift; ``options={"scenario": {...}}`` sets this episode's scenario."""
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"scenario"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; known: ['scenario']")
        if "scenario" in options:
            self.sim = self._simulator(scenario_from(options["scenario"], self.base_scenario))
        elif self.randomize:
            self.sim = self._sample_simulator()
        elif self.sim.scenario != self.base_scenario:
            self.sim = self._simulator(self.base_scenario)
        else:
            self.sim.reset()
        self._history = []
        self._cost = 0.0
        self._command = start_action(self.sim.state.u, self._box)
        self._phi = self._potential(ended=False) if self.reward == "shaped" else 0.0
        self._record()
        return self._obs(), self._info(None)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply one command for dt seconds (with ``decision_every`` k: for k dt, ramped)."""
        if type(action) is not np.ndarray or action.shape != (S.N_U,):  # the fast case first
            action = np.asarray(action, dtype=np.float64)
            if action.shape != (S.N_U,):
                raise ValueError(f"action must have shape (3,), got {action.shape}")
        values = action.tolist()
        if not all(map(math.isfinite, values)):
            raise ValueError(f"action must be finite, got {values}")
        if self.sim.state.done:
            raise RuntimeError("step() after the episode ended; call reset()")
        result = self._step(values) if self.decision_every == 1 else self._decide(values)
        if self.reward != "shaped":
            return result
        obs, reward, terminated, truncated, info = result
        phi = self._potential(ended=terminated or truncated)
        reward += float(shaping(self._phi, phi, self.gamma, SCALAR))
        self._phi = phi
        return obs, reward, terminated, truncated, info

    def _decide(self, values: list[float]) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One decision of ``decision_every`` steps, its command ramped (``decisions``)."""
        total, sums = 0.0, {"jerk": 0.0, "fuel": 0.0}
        for command in decision_commands(self._command, values, self.decision_every):
            obs, reward, terminated, truncated, info = self._step(command.tolist())
            total += reward
            sums = {k: v + info[k] for k, v in sums.items()}
            if terminated or truncated:
                break
        self._command = np.clip(np.asarray(values), -1.0, 1.0)
        return obs, total, terminated, truncated, {**info, **sums}

    def _step(self, values: list[float]) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One step of dt."""
        sim = self.sim
        t_before = sim.state.t
        report = sim.step_action(values)
        if self.render_mode is not None:
            self._record()
        terminated = report.finished
        truncated = not terminated and self._event and sim.state.t >= self._t_end - 1e-9
        info = self._info(report)
        if terminated or truncated:
            info["shift"] = {**sim.summary(), "env": self.configuration()}
        obs = self._obs() if report.obs is None else np.array(report.obs, np.float32)
        reward = -report.cost
        if self.reward != "cost":  # ranked, or ranked and shaped (in step)
            failed = truncated or (terminated and sim.state.failure is not None)
            left = (self._t_end - t_before) / self._t_end
            reward = float(
                ranked_reward(self._cost, report.cost, failed, left, self.weights.failure, SCALAR)
            )
        self._cost += report.cost
        return obs, reward, terminated, truncated, info

    def configuration(self) -> dict[str, Any]:
        """What makes this env's scores comparable: its id, family, grid (``dt`` and the RK4
        substeps), decision rate, reward, weights, schedule and backend. Every episode summary
        carries it (``info["shift"]["env"]``)."""
        return {
            "id": self.spec.id if self.spec is not None else None,
            "family": self.base_scenario.family,
            "dt": self.dt,
            "h_max": self.h_max,
            "h_lash": self.h_lash,
            "decision_every": self.decision_every,
            "reward": self.reward,
            "gamma": self.gamma,
            "weights": dataclasses.asdict(self.weights),
            "schedule": dataclasses.asdict(self.schedule),
            "randomized": sorted(self.randomize),
            "backend": self.sim.backend,
        }

    def render(self) -> np.ndarray | None:
        """An RGB picture of the shift so far (``render_mode="rgb_array"``)."""
        if self.render_mode != "rgb_array":
            return None

        return draw_shift(self._history, self.sim)

    # -- helpers -------------------------------------------------------------------------
    def _simulator(self, scenario: Scenario) -> Simulator:
        return Simulator(
            self.params,
            scenario,
            self.schedule,
            self.weights,
            dt=self.dt,
            h_max=self.h_max,
            h_lash=self.h_lash,
            backend=self.backend,
        )

    def _sample_simulator(self) -> Simulator:
        """A simulator of a scenario drawn from the randomisation ranges (feasible ones only)."""
        return draw_feasible(self.np_random, self.randomize, self.base_scenario, self._simulator)

    def _potential(self, ended: bool) -> float:
        """Phi of the shaped reward at the current state (``reward.potential``)."""
        pending = 0.0 if ended else self.sim.pending_penalty()
        return float(potential(self._cost, pending, ended, self.weights.failure, SCALAR))

    def _record(self) -> None:
        st = self.sim.state
        self._history.append((st.t, int(st.phase), list(st.z), list(st.u)))

    def _obs(self) -> np.ndarray:
        return np.array(observe(self.sim, self._t_end), np.float32)

    def _info(self, report: StepReport | None) -> dict[str, Any]:
        st = self.sim.state
        if report is None:  # at reset
            jerk = fuel = cost = 0.0
            limited = dict.fromkeys(S.CONTROL_NAMES, False)
        else:
            jerk, fuel, limited = report.jerk, report.fuel, report.limited
            cost = report.path_violation
        # zip's strict check would cost a sixth of this, every step: z's lengths are fixed, and
        # z[9] (the fuel integral) has no name here
        return {
            "phase": LABELS[st.phase],
            "time": st.t,
            "time_in_phase": st.t_phase,
            "state": dict(zip(S.STATE_NAMES, st.z)),  # noqa: B905
            "controls": dict(zip(S.CONTROL_NAMES, st.u)),  # noqa: B905
            "jerk": jerk,
            "fuel": fuel,
            "cost": cost,
            "limited": limited,
        }
