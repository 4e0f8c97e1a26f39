"""Fixed-step RK4 simulator of one gearshift, with the phase switching of the phase table.

Step size: ``gearshift_env.model.integrate.substeps`` (2 ms, 0.5 ms while the lash is crossed;
its docstring gives the stiffness argument). The step-halving test of the suite shows that a full
shift's end state and totals do not move beyond its stated tolerance.

Timing (``Schedule``): ``"fixed"``: the phase durations of the jerk problems (docs/model.md);
each phase ends at its scheduled time and its boundary conditions are scored there.
``"event"``: the minimum-time problem: the torque phase ends when M_gs reaches zero, the
backlash traverse when theta_bl reaches 0.99 beta/2 (both after their minimum durations, located
inside the substep), the synchronisation lasts its fixed duration, and the shift ends at the
first step end at which every final condition holds to its tolerance.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np

from .episode import (
    BLOW_UP,
    FLOATS,
    REASONS,
    PhaseEnd,
    SimState,
    StepReport,
    compiled_step,
    completion,
    score_phase_end,
)
from .infra.codegen import compiler
from .infra.messages import first_line
from .kernel import IN, N_IN, N_OUT, OBS_ROWS, OUT, WEIGHT_FIELDS, step_kernel
from .model import state as S
from .model.actuators import limit_controls, limited_flags
from .model.constraints import STATE_CHECKS, path_constraints
from .model.cost import Weights, path_cost, running_cost
from .model.integrate import H_LASH, H_MAX, rk4_interval, substeps
from .model.params import Params, validate
from .model.phases import PHASES, Condition, Phase, PhaseSpec, enter, rhs
from .model.scenario import Scenario, as_float, is_real, scenario_numbers, validate_scenario
from .model.schedule import DT, Schedule
from .observation import action_of, command, control_box
from .ops import FLOAT
from .steady import Boundary, shift_boundary

_EPS_T = 1e-9
BACKENDS = ("auto", "compiled", "reference")
_JERK, _FUEL, _COST, _VIOL, _FINITE = (
    OUT[k].start for k in ("jerk", "fuel", "cost", "violation", "finite")
)
_Z_OUT, _Z_NEXT, _U_OUT = OUT["z"], OUT["z_next"], OUT["u"]
_RESIDUALS, _MARGINS = OUT["residuals"], OUT["margins"]
_LIM = OUT["limited"].start
assert S.CONTROL_NAMES == ("u_mf", "u_wg", "P_gen")


def whole_step_phase_ends(schedule: Schedule, dt: float) -> list[float] | None:
    """The time in phase at which each fixed phase ends, when every duration is a whole
    number of steps (else None); with slack, since the time in phase is a sum of steps."""
    steps = [d / dt for d in schedule.durations]
    if any(abs(k - round(k)) > 1e-9 for k in steps):
        return None
    return [round(k) * dt - _EPS_T for k in steps]


class _BlowUp(Exception):
    pass


def _finite(z: Any) -> bool:
    try:
        return all(math.isfinite(v) for v in z)
    except TypeError:  # complex from a negative base: the state left the model's domain
        return False


def _check_state(z: list[float]) -> str | None:
    """A physical reason to end the shift (the first failed state check), or None."""
    code = FLOATS.first_check([margin(z, FLOAT) for _, margin in STATE_CHECKS])
    return REASONS[code] if code else None


class Simulator:
    """One gearshift of a scenario, stepped with first-order-hold controls."""

    def __init__(
        self,
        params: Params | None = None,
        scenario: Scenario | None = None,
        schedule: Schedule | None = None,
        weights: Weights | None = None,
        dt: float = DT,
        h_max: float = H_MAX,
        h_lash: float = H_LASH,
        backend: str = "auto",
    ) -> None:
        self.params = validate(params or Params())
        self.scenario = validate_scenario(scenario or Scenario())
        self.form = self.scenario.form  # the compiled functions' fields, read every step
        self.schedule = schedule or Schedule()
        self.weights = weights or Weights()
        dt, h_max, h_lash = (as_float(x) if is_real(x) else x for x in (dt, h_max, h_lash))
        if not (is_real(dt) and MIN_DT <= dt <= 0.1):
            raise ValueError(f"invalid dt = {dt!r}: must be in [{MIN_DT:g}, 0.1] s")
        # at most MAX_SUBSTEPS RK4 substeps a step (a finer one is no step of this model)
        if not (is_real(h_max) and dt / MAX_SUBSTEPS <= h_max <= dt):
            raise ValueError(f"invalid h_max = {h_max!r}: must be in [dt/{MAX_SUBSTEPS}, dt]")
        self.dt = float(dt)
        if not (is_real(h_lash) and dt / MAX_SUBSTEPS <= h_lash <= h_max):
            raise ValueError(f"invalid h_lash = {h_lash!r}: must be in [dt/{MAX_SUBSTEPS}, h_max]")
        self.h_max = float(h_max)
        self.h_lash = float(h_lash)
        self.boundary: Boundary = shift_boundary(self.params, self.scenario)
        self._box = control_box(self.params)
        self.state = self.initial_state()
        self.backend, self.backend_note = self._choose_backend(backend)

    def __getstate__(self) -> dict[str, Any]:
        """Pickle without the compiled kernel's buffers (``__setstate__`` binds them again)."""
        state = dict(self.__dict__)
        for key in ("_kernel_step", "_load_inputs", "_row_in", "_row_out", "_obs_views"):
            state.pop(key, None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        if self.backend == "compiled":
            self._choose_backend("compiled")

    def _choose_backend(self, backend: str) -> tuple[str, str]:
        """``"compiled"`` (``kernel.StepKernel``) where it applies, else ``"reference"``.

        The compiled step covers a step that stays inside one phase: the fixed schedule with
        every phase duration a whole number of steps. ``"auto"`` falls back to the reference
        (this module's Python) elsewhere or without a C compiler and says why.
        """
        if backend not in BACKENDS:
            raise ValueError(f"invalid backend = {backend!r}: one of {BACKENDS}")
        if backend == "reference":
            return "reference", "requested"
        why = None
        ends = whole_step_phase_ends(self.schedule, self.dt)
        if self.schedule.mode != "fixed":
            why = "the event schedule ends phases inside a step"
        elif ends is None:
            why = f"the phase durations are not whole numbers of dt = {self.dt} s"
            if backend == "auto":
                _warn_once(f"gearshift: using the Python reference step (about 25x slower): {why}")
        elif compiler() is None:
            why = "no C compiler found"
        if why is not None:
            if backend == "compiled":
                raise ValueError(f"the compiled backend does not apply: {why}")
            return "reference", why
        try:
            kernel = step_kernel(self.params, self.dt, self.h_max, self.h_lash, self.form)
        except (RuntimeError, OSError) as exc:  # the compiler failed, the cache is read-only
            if backend == "compiled":
                raise
            why = f"the compiled step could not be built ({first_line(exc)})"
            _warn_once(f"gearshift: using the Python reference step: {why}")
            return "reference", why
        self._row_in, self._row_out = np.zeros(N_IN), np.zeros(N_OUT)
        self._row_in[IN["scenario"]] = scenario_numbers(self.scenario)
        self._row_in[IN["w"]] = [getattr(self.weights, k) for k in WEIGHT_FIELDS]
        self._row_in[IN["t_end"]] = self.schedule.total
        self._kernel_step = kernel.bind(self._row_in, self._row_out)
        self._load_inputs = kernel.loader(self._row_in)
        self._obs_views = (self._row_out[OUT["obs"]], self._row_out[OUT["obs_next"]])
        assert ends is not None
        self._phase_ends = ends
        return "compiled", kernel.path

    # -- state ---------------------------------------------------------------------------
    def initial_state(self) -> SimState:
        """The computed steady start of the scenario."""
        start = self.boundary.start
        z = [float(v) for v in start.z]
        m_gs = (
            PHASES[Phase.TORQUE]
            .end_conditions[0]
            .residual(z, start.u.tolist(), None, self.params, self.scenario, FLOAT)
        )
        return SimState(z=z, u=[float(v) for v in start.u], torque_sign=1.0 if m_gs >= 0 else -1.0)

    def reset(self) -> SimState:
        """Start a new shift of the same scenario."""
        self.state = self.initial_state()
        return self.state

    def snapshot(self) -> SimState:
        """A deep copy of the state (for look-ahead or resuming)."""
        return copy.deepcopy(self.state)

    @property
    def spec(self) -> PhaseSpec:
        """The current phase's table entry."""
        return PHASES[self.state.phase]

    # -- model calls ---------------------------------------------------------------------
    def _integrate(
        self, spec: PhaseSpec, z: list[float], u_a: list[float], u_b: list[float], length: float
    ) -> tuple[list[float], float]:
        n = substeps(spec, length, self.h_max, self.h_lash)
        try:
            z_end, jerk = rk4_interval(
                spec, z, u_a, u_b, length, n, self.params, self.scenario, FLOAT
            )
        except (ValueError, OverflowError, ZeroDivisionError, TypeError) as exc:
            raise _BlowUp(str(exc)) from exc
        if not (_finite(z_end) and _finite([jerk])):
            raise _BlowUp("non-finite state")
        return z_end, float(jerk)

    def _residuals(
        self, spec: PhaseSpec, z: list[float], u: list[float]
    ) -> list[tuple[Condition, float]]:
        zdot = rhs(spec, z, u, self.params, self.scenario, FLOAT)
        return [
            (c, float(c.residual(z, u, zdot, self.params, self.scenario, FLOAT)))
            for c in spec.end_conditions
        ]

    def pending_penalty(self) -> float:
        """The boundary penalty the current phase's end conditions would cost if the phase
        ended at the current state (``episode.score_phase_end``): the shaped reward's B."""
        values = [v for _, v in self._residuals(self.spec, self.state.z, self.state.u)]
        return float(score_phase_end(self.spec, values, self.weights, self.form).penalty)

    def _guard(self, spec: PhaseSpec, z: list[float], u: list[float]) -> float:
        """Event-mode guard of a free phase with one condition: <= 0 when it is met."""
        ((cond, value),) = self._residuals(spec, z, u)
        if cond.kind_in(self.form) == "ge":
            return -value
        return value * self.state.torque_sign

    # -- stepping ------------------------------------------------------------------------
    def step(self, u_cmd: list[float]) -> StepReport:
        """Advance by dt with the command ``u_cmd`` (physical units)."""
        if self.backend == "compiled":
            return self.step_action(action_of(u_cmd, self._box))
        return self._step_reference(u_cmd)

    def step_action(self, action: list[float]) -> StepReport:
        """``step`` with the env's action in [-1, 1]^3 (clipped, mapped onto the control box)."""
        if self.backend == "compiled":
            return self._step_compiled(action)
        return self._step_reference(command(action, self._box, FLOAT))

    def _step_reference(self, u_cmd: list[float]) -> StepReport:
        """``step`` in Python: any schedule, phase ends inside a step, events located."""
        st = self.state
        if st.done:
            raise RuntimeError("the shift has ended; call reset()")
        p, dt = self.params, self.dt
        u0 = list(st.u)
        u1 = [float(v) for v in limit_controls(u_cmd, u0, st.z, dt, p, FLOAT)]
        flags = limited_flags(u_cmd, u1, p, FLOAT)
        limited = {name: f > 0 for name, f in zip(S.CONTROL_NAMES, flags, strict=True)}
        jerk = fuel = cost = 0.0
        ended: list[Phase] = []
        tau = 0.0  # time into the step
        try:
            while tau < dt - _EPS_T and not st.done:
                spec = self.spec
                fixed = self.schedule.fixed_duration(st.phase)
                seg = dt - tau
                if fixed is not None:
                    seg = min(seg, fixed - st.t_phase)
                u_a = _lerp(u0, u1, tau / dt)
                u_b = _lerp(u0, u1, (tau + seg) / dt)
                z_b, j_b = self._integrate(spec, st.z, u_a, u_b, seg)
                switch = fixed is not None and st.t_phase + seg >= fixed - _EPS_T
                if fixed is None and spec.phase != Phase.ACCEL:
                    t_min = self.schedule.min_durations[st.phase]
                    if st.t_phase + seg >= t_min - _EPS_T and self._guard(spec, z_b, u_b) <= 0:
                        lo = max(0.0, t_min - st.t_phase)
                        seg = self._locate(spec, st.z, u0, u1, tau, seg, lo)
                        u_b = _lerp(u0, u1, (tau + seg) / dt)
                        z_b, j_b = self._integrate(spec, st.z, u_a, u_b, seg)
                        switch = True
                fuel_b = z_b[S.M_FUEL] - st.z[S.M_FUEL]
                c = running_cost(j_b, fuel_b, seg, self.weights)
                self._advance(z_b, seg, j_b, fuel_b, c)
                jerk, fuel, cost = jerk + j_b, fuel + fuel_b, cost + c
                tau += seg
                if switch:
                    cost += self._end_phase(spec, u_b)
                    ended.append(spec.phase)
            if self._final_conditions_hold(u1):
                cost += self._end_phase(self.spec, u1)
                ended.append(Phase.ACCEL)
        except _BlowUp as exc:
            cost += self._fail(f"numerical blow-up ({exc})")
        st.u = u1
        g = path_constraints(st.z, u1, p, self.scenario, FLOAT) if not st.failure else []
        viol = float(sum(max(0.0, v) for v in g))
        cost += self._step_end(viol, _check_state(st.z))
        return StepReport(
            u=u1,
            jerk=jerk,
            fuel=fuel,
            path_violation=viol,
            cost=cost,
            finished=st.done,
            failure=st.failure,
            phases_ended=ended,
            limited=limited,
        )

    def _step_compiled(self, action: list[float]) -> StepReport:
        """``step`` through the compiled kernel (a step that stays inside one phase), booked by
        ``episode.compiled_step``'s rules, as the batched env books its envs."""
        st = self.state
        if st.done:
            raise RuntimeError("the shift has ended; call reset()")
        phase = st.phase
        self._load_inputs(*st.z, *st.u, *action, st.t, st.t_phase)
        self._kernel_step(phase)
        out = self._row_out[:OBS_ROWS].tolist()  # the observations stay in their views
        u1 = out[_U_OUT]
        limited = {"u_mf": out[_LIM] > 0, "u_wg": out[_LIM + 1] > 0, "P_gen": out[_LIM + 2] > 0}
        o = compiled_step(
            out,
            st.t,
            st.t_phase,
            int(phase),
            self._phase_ends,
            self.weights,
            self.form,
            self.dt,
            FLOATS,
        )
        ended: list[Phase] = []
        obs = None
        if not o.finite:
            cost = self._fail(BLOW_UP)
        else:
            cost = o.running
            self._advance(out[_Z_OUT], self.dt, o.jerk, o.fuel, o.running)
            obs = self._obs_views[0]
            if o.ended:
                spec = PHASES[phase]
                values = out[_RESIDUALS][: len(spec.end_conditions)]
                end = PhaseEnd(o.penalty, o.within, int(o.reason) if not o.broken else 0)
                cost += self._close_phase(spec, values, end, out[_Z_NEXT])
                ended.append(spec.phase)
                obs = self._obs_views[1]
        st.u = u1
        cost += self._step_end(o.violation, REASONS[o.reason] if o.broken else None)
        return StepReport(
            u1,
            o.jerk,
            o.fuel,
            o.violation,
            cost,
            st.done,
            st.failure,
            ended,
            limited,
            None if st.done else obs,
        )

    def _advance(self, z: list[float], seg: float, jerk: float, fuel: float, cost: float) -> None:
        """Book a stretch of ``seg`` seconds of the current phase that ended in state ``z``."""
        st = self.state
        tot = st.totals[st.phase]
        tot.duration += seg
        tot.jerk += jerk
        tot.fuel += fuel
        tot.cost += cost
        st.z, st.t, st.t_phase = z, st.t + seg, st.t_phase + seg

    def _step_end(self, violation: float, reason: str | None) -> float:
        """Book the path violation held over the step; fail on a state check. Return the cost."""
        st = self.state
        c_path = path_cost(violation, self.dt, self.weights)
        tot = st.totals[st.phase]  # the phase index never passes ACCEL
        tot.path += violation * self.dt
        tot.cost += c_path
        if not st.done and reason:
            c_path += self._fail(reason)
        return c_path

    def _final_conditions_hold(self, u: list[float]) -> bool:
        """Event mode: the acceleration phase may end once every final condition holds."""
        st = self.state
        if st.done or st.phase != Phase.ACCEL or self.schedule.mode != "event":
            return False
        if st.t_phase < self.schedule.min_durations[Phase.ACCEL] - _EPS_T:
            return False
        form = self.form
        return all(c.violation(v, form) <= c.tol for c, v in self._residuals(self.spec, st.z, u))

    def _locate(
        self,
        spec: PhaseSpec,
        z0: list[float],
        u0: list[float],
        u1: list[float],
        tau: float,
        seg: float,
        lo: float,
    ) -> float:
        """Bisect for the time into the segment at which the event guard reaches zero."""
        hi = seg
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            z_m, _ = self._integrate(
                spec, z0, _lerp(u0, u1, tau / self.dt), _lerp(u0, u1, (tau + mid) / self.dt), mid
            )
            if self._guard(spec, z_m, _lerp(u0, u1, (tau + mid) / self.dt)) <= 0:
                hi = mid
            else:
                lo = mid
        return max(hi, 1e-9)

    def _end_phase(self, spec: PhaseSpec, u: list[float]) -> float:
        """Score the phase's end conditions at the state (the reference step) and close it."""
        values = [v for _, v in self._residuals(spec, self.state.z, u)]
        end = score_phase_end(spec, values, self.weights, self.form)
        return self._close_phase(spec, values, end)

    def _close_phase(
        self,
        spec: PhaseSpec,
        values: Sequence[float],
        end: PhaseEnd,
        z_next: list[float] | None = None,
    ) -> float:
        """Book a scored phase end (``episode.score_phase_end``): its penalty, a gross miss's
        failure, and the entry into the next phase (``z_next`` the state entered, where the
        compiled step computed it); return the cost."""
        st = self.state
        st.phase_end_states.append(list(st.z))
        for cond, value in zip(spec.end_conditions, values, strict=True):
            st.residuals[f"{spec.phase.name.lower()}.{cond.name}"] = value
        st.within = st.within and bool(end.within)
        if end.failure and st.failure is None:
            st.failure = REASONS[int(end.failure)]
        penalty = float(end.penalty)
        st.totals[spec.phase].boundary += penalty
        st.totals[spec.phase].cost += penalty
        if st.failure is not None:
            return penalty + self._fail(st.failure)
        if spec.phase == Phase.ACCEL:
            st.done = True
            return penalty
        st.phase = Phase(spec.phase + 1)
        st.t_phase = 0.0
        if z_next is None:
            z_next = enter(PHASES[st.phase], st.z, self.params, self.scenario, FLOAT)
        st.z = [float(v) for v in z_next]
        return penalty

    def _fail(self, reason: str) -> float:
        st = self.state
        st.failure = st.failure or reason
        st.done = True
        st.totals[st.phase].cost += self.weights.failure
        return self.weights.failure

    # -- summaries -----------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        """The shift's KPIs: success, reason, duration, jerk, fuel [kg], J, and per phase.

        ``success``: every phase completed with no failure (gross misses fail the shift);
        ``within_tolerance``: in addition every boundary condition met to its tolerance.
        """
        st = self.state
        success = st.done and st.failure is None
        met = success and st.within
        reason = st.failure or completion(success, met)
        per_phase = {spec.label: dataclasses.asdict(st.totals[spec.phase]) for spec in PHASES}
        return {
            "success": bool(success),
            "within_tolerance": bool(met),
            "reason": reason,
            "duration": st.t,
            "jerk": sum(t.jerk for t in st.totals),
            "fuel": sum(t.fuel for t in st.totals),
            "J": sum(t.cost for t in st.totals),
            "residuals": dict(st.residuals),
            "phases": per_phase,
        }


MIN_DT = 1e-4  # [s] the shortest env step: a shift of 1.6 s is then 16,000 steps
MAX_SUBSTEPS = 1000  # RK4 substeps of one step, at most

_WARNED: set[str] = set()


def _warn_once(message: str) -> None:
    """One warning per distinct message and process (a vector env builds many simulators)."""
    if message not in _WARNED:
        _WARNED.add(message)
        warnings.warn(message, RuntimeWarning, stacklevel=3)


def _lerp(a: list[float], b: list[float], s: float) -> list[float]:
    return [x + s * (y - x) for x, y in zip(a, b, strict=True)]
