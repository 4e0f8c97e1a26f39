"""Fixed-step RK4 simulator of one up-shift, with the phase switching of the phase table.

Step size: ``gearshift_env.model.integrate.substeps`` (2 ms, 0.5 ms while the lash is crossed;
its docstring gives the stiffness argument). The step-halving test of the suite shows that a full
shift's end state and totals do not move beyond its stated tolerance.

Timing (``Schedule``): ``"fixed"``: the phase durations of the jerk problems (params.md 2.8);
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
from dataclasses import dataclass, field
from typing import Any

from .model import state as S
from .model.actuators import limit_controls
from .model.constraints import path_constraints
from .model.cost import Weights, boundary_cost, path_cost, running_cost
from .model.integrate import H_LASH, H_MAX, rk4_interval, substeps
from .model.params import Params, validate
from .model.phases import PHASES, Condition, Phase, PhaseSpec, enter, rhs
from .model.scenario import Scenario, validate_scenario
from .ops import FLOAT
from .steady import Boundary, shift_boundary

_EPS_T = 1e-9


@dataclass(frozen=True, slots=True, kw_only=True)
class Schedule:
    """Phase timing of a shift (params.md 2.8, assumption A7)."""

    mode: str = "fixed"  # "fixed" (jerk problems) or "event" (minimum-time problem)
    durations: tuple[float, float, float, float] = (0.7, 0.3, 0.2, 0.4)  # s, fixed mode
    min_durations: tuple[float, float, float, float] = (0.2, 0.3, 0.05, 0.05)  # s, event mode
    t_max: float = 4.0  # s, time limit of an event-mode shift

    def __post_init__(self) -> None:
        if self.mode not in ("fixed", "event"):
            raise ValueError(f"invalid schedule mode = {self.mode!r}: 'fixed' or 'event'")
        for name in ("durations", "min_durations"):
            values = getattr(self, name)
            if len(values) != 4 or not all(isinstance(v, int | float) and v > 0 for v in values):
                raise ValueError(f"invalid schedule {name} = {values!r}: four durations > 0")
        if not self.t_max > sum(self.min_durations):
            raise ValueError(f"invalid schedule t_max = {self.t_max!r}: below the minimums")

    @property
    def total(self) -> float:
        """Nominal shift duration (fixed mode) [s]."""
        return float(sum(self.durations))

    def fixed_duration(self, phase: Phase) -> float | None:
        """Duration a phase must last, or None if it ends on its conditions (event mode)."""
        if self.mode == "fixed" or not PHASES[phase].free_duration:
            return self.durations[phase] if self.mode == "fixed" else self.min_durations[phase]
        return None


@dataclass(slots=True)
class PhaseTotals:
    """What one phase has cost so far."""

    duration: float = 0.0
    jerk: float = 0.0
    fuel: float = 0.0  # kg
    boundary: float = 0.0  # penalty of the conditions missed at its end
    path: float = 0.0  # time integral of the path violation
    cost: float = 0.0  # the phase's share of J


@dataclass(slots=True)
class SimState:
    """The complete mutable state of a simulation (picklable)."""

    z: list[float]
    u: list[float]
    phase: Phase = Phase.TORQUE
    t: float = 0.0
    t_phase: float = 0.0
    torque_sign: float = 1.0
    done: bool = False
    failure: str | None = None
    totals: list[PhaseTotals] = field(default_factory=lambda: [PhaseTotals() for _ in PHASES])
    residuals: dict[str, float] = field(default_factory=dict)
    phase_end_states: list[list[float]] = field(default_factory=list)  # before the state map


@dataclass(slots=True)
class StepReport:
    """What one env step did."""

    u: list[float]  # applied controls at the step end
    jerk: float
    fuel: float  # kg
    path_violation: float  # scaled, at the step-end node
    cost: float  # increment of J
    finished: bool
    failure: str | None
    phases_ended: list[Phase]
    limited: dict[str, bool]  # which applied controls the limiters changed from the command


class _BlowUp(Exception):
    pass


def _finite(z: Any) -> bool:
    try:
        return all(math.isfinite(v) for v in z)
    except TypeError:  # complex from a negative base: the state left the model's domain
        return False


def _check_state(z: list[float]) -> str | None:
    """A physical reason to end the shift, or None."""
    w_e, p_im, p_em, w_tc = z[S.W_E], z[S.P_IM], z[S.P_EM], z[S.W_TC]
    if w_e < 50.0:
        return "stall: engine speed below 50 rad/s"
    if w_e > 300.0:
        return "engine overspeed: above 300 rad/s"
    if not 100.0 < w_tc < 25_000.0:
        return "turbocharger speed out of range"
    if not (2e4 < p_im < 8e5 and 2e4 < p_em < 8e5):
        return "manifold pressure out of the model's range"
    if abs(z[S.TH_TW] - z[S.TH_BL]) > 1.0:
        return "driveshaft overload: net twist beyond 1 rad"
    return None


class Simulator:
    """One up-shift of a scenario, stepped with first-order-hold controls."""

    def __init__(
        self,
        params: Params | None = None,
        scenario: Scenario | None = None,
        schedule: Schedule | None = None,
        weights: Weights | None = None,
        dt: float = 0.004,
        h_max: float = H_MAX,
        h_lash: float = H_LASH,
    ) -> None:
        self.params = validate(params or Params())
        self.scenario = validate_scenario(scenario or Scenario())
        self.schedule = schedule or Schedule()
        self.weights = weights or Weights()
        if not (isinstance(dt, int | float) and 0 < dt <= 0.1):
            raise ValueError(f"invalid dt = {dt!r}: must be in (0, 0.1] s")
        if not (isinstance(h_max, int | float) and 0 < h_max <= dt):
            raise ValueError(f"invalid h_max = {h_max!r}: must be in (0, dt]")
        self.dt = float(dt)
        if not (isinstance(h_lash, int | float) and 0 < h_lash <= h_max):
            raise ValueError(f"invalid h_lash = {h_lash!r}: must be in (0, h_max]")
        self.h_max = float(h_max)
        self.h_lash = float(h_lash)
        self.boundary: Boundary = shift_boundary(self.params, self.scenario)
        self.state = self.initial_state()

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

    def _guard(self, spec: PhaseSpec, z: list[float], u: list[float]) -> float:
        """Event-mode guard of a free phase with one condition: <= 0 when it is met."""
        ((cond, value),) = self._residuals(spec, z, u)
        if cond.kind == "ge":
            return -value
        return value * self.state.torque_sign

    # -- stepping ------------------------------------------------------------------------
    def step(self, u_cmd: list[float]) -> StepReport:
        """Advance by dt with the command ``u_cmd`` (physical units)."""
        st = self.state
        if st.done:
            raise RuntimeError("the shift has ended; call reset()")
        p, dt = self.params, self.dt
        u0 = list(st.u)
        u1 = [float(v) for v in limit_controls(u_cmd, u0, st.z, dt, p, FLOAT)]
        boxes = (p.limits.u_mf, p.limits.u_wg, p.limits.p_gen)
        limited = {
            name: abs(min(max(c, lo), hi) - a) > 1e-9 * max(1.0, abs(hi))
            for name, c, a, (lo, hi) in zip(S.CONTROL_NAMES, u_cmd, u1, boxes, strict=True)
        }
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
                tot = st.totals[st.phase]
                tot.duration += seg
                tot.jerk += j_b
                tot.fuel += fuel_b
                tot.cost += c
                jerk, fuel, cost = jerk + j_b, fuel + fuel_b, cost + c
                st.z, st.t, st.t_phase = z_b, st.t + seg, st.t_phase + seg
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
        c_path = path_cost(viol, dt, self.weights)
        st.totals[min(st.phase, Phase.ACCEL)].path += viol * dt
        st.totals[min(st.phase, Phase.ACCEL)].cost += c_path
        cost += c_path
        if not st.done:
            reason = _check_state(st.z)
            if reason:
                cost += self._fail(reason)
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

    def _final_conditions_hold(self, u: list[float]) -> bool:
        """Event mode: the acceleration phase may end once every final condition holds."""
        st = self.state
        if st.done or st.phase != Phase.ACCEL or self.schedule.mode != "event":
            return False
        if st.t_phase < self.schedule.min_durations[Phase.ACCEL] - _EPS_T:
            return False
        return all(c.violation(v) <= c.tol for c, v in self._residuals(self.spec, st.z, u))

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
        """Score the phase's end conditions, fail on a gross miss, enter the next phase."""
        st = self.state
        st.phase_end_states.append(list(st.z))
        scaled = []
        for cond, value in self._residuals(spec, st.z, u):
            st.residuals[f"{spec.phase.name.lower()}.{cond.name}"] = value
            v = cond.violation(value)
            scaled.append(v / cond.tol)
            if cond.fail is not None and v > cond.fail and st.failure is None:
                st.failure = f"{cond.name} missed at the end of the {spec.label} phase"
        penalty = boundary_cost(scaled, self.weights)
        st.totals[spec.phase].boundary += penalty
        st.totals[spec.phase].cost += penalty
        if st.failure is not None:
            return penalty + self._fail(st.failure)
        if spec.phase == Phase.ACCEL:
            st.done = True
            return penalty
        st.phase = Phase(spec.phase + 1)
        st.t_phase = 0.0
        st.z = [float(v) for v in enter(PHASES[st.phase], st.z, self.params, self.scenario, FLOAT)]
        return penalty

    def _fail(self, reason: str) -> float:
        st = self.state
        st.failure = st.failure or reason
        st.done = True
        st.totals[min(st.phase, Phase.ACCEL)].cost += self.weights.failure
        return self.weights.failure

    # -- summaries -----------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        """The shift's KPIs: success, reason, duration, jerk, fuel [kg], J, and per phase.

        ``success``: every phase completed with no failure (gross misses fail the shift);
        ``within_tolerance``: in addition every boundary condition met to its tolerance.
        """
        st = self.state
        success = st.done and st.failure is None
        met = success and all(_within_tol(k, v) for k, v in st.residuals.items())
        reason = st.failure or (
            ("completed" if met else "completed, boundary conditions missed")
            if success
            else "not finished"
        )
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


def _within_tol(key: str, value: float) -> bool:
    phase_name, cond_name = key.split(".")
    spec = PHASES[Phase[phase_name.upper()]]
    cond = next(c for c in spec.end_conditions if c.name == cond_name)
    return cond.violation(value) <= cond.tol


def _lerp(a: list[float], b: list[float], s: float) -> list[float]:
    return [x + s * (y - x) for x, y in zip(a, b, strict=True)]
