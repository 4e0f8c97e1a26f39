"""A rule-based shift, as a production transmission controller does it (every family).

1. Torque phase: ramp the genset torque down to zero along a cosine, fuel only.
2. Synchronisation: track an engine-speed profile to the new gear's synchronous speed with a PD
   law; the generator brakes the engine (fuel at zero engine torque) in an up-shift, fuel and
   the generator speed it up in a down-shift.
3a. Backlash traverse: speed the engine just above synchronism to close the lash, slowing down
   as the gap closes so that the contact is soft.
3b. Acceleration: a flatness feed-forward (wheel-speed profile back to the start speed, the
   shaft torque it needs, the engine speed that makes it) plus PD feedback; the generator
   motors back the energy banked in phase 2, so that E_gen and P_gen end at zero (coasting, the
   energy stays banked). The lash is closed toward the drive side: +beta/2 in traction,
   -beta/2 coasting.

Torque is allocated to fuel and generator by inverting the model's own engine-torque and
generator-loss functions. The controller is the first baseline of the project and the initial
guess generator of the OCP (with the default ``Gains``, set by hand).

Options of ``Gains`` that the defaults leave off, for the tuned controller of ``baselines.tune``:
``unwind`` (phase 1 plans the shaft twist instead of the torque ramp, so that the gear comes out
with the shaft at the free transmission's drag torque and nothing rings in neutral, and pushes
the vehicle ahead by ``precompensate`` times the speed it will lose until the lash closes),
``sync_fuel`` (phase 2 keeps fuel on, the generator braking the difference, so the turbo keeps
spinning) and ``tau_fuel`` (phase 3b low-passes the fuel command).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from gearshift_env.model import state as S
from gearshift_env.model.actuators import fuel_cap
from gearshift_env.model.driveline import road_load, shaft_torque
from gearshift_env.model.engine import engine_torque, generator_shaft_power
from gearshift_env.model.params import Params
from gearshift_env.model.phases import PHASES, Phase, phase_of_label, rhs, shaft_torque_at
from gearshift_env.model.scenario import Scenario
from gearshift_env.model.schedule import Schedule
from gearshift_env.observation import physical_to_action
from gearshift_env.ops import FLOAT
from gearshift_env.steady import shift_boundary


def _cosine_step(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return 0.5 * (1.0 - math.cos(math.pi * s))


def _to_rest(s: float) -> tuple[float, float, float]:
    """0.5 s^3 (1 - s)^2 and its first two derivatives: zero value, slope and curvature at 0,
    zero value and slope at 1, curvature 1 at 1 (with ``_quintic``, a quintic to any end
    curvature)."""
    s = min(max(s, 0.0), 1.0)
    return (
        0.5 * s**3 * (1 - s) ** 2,
        0.5 * s * s * (1 - s) * (3 - 5 * s),
        s * (3 - 12 * s + 10 * s * s),
    )


def _bump(s: float) -> tuple[float, float, float]:
    """64 s^3 (1 - s)^3 (peak 1 at s = 1/2) and its first two derivatives; flat at both ends."""
    s = min(max(s, 0.0), 1.0)
    return (
        64 * s**3 * (1 - s) ** 3,
        192 * s * s * (1 - s) ** 2 * (1 - 2 * s),
        384 * s * (1 - s) * (1 - 5 * s + 5 * s * s),
    )


_BUMP_AREA = 64 / 140  # integral of _bump over [0, 1]: 64 B(4, 4)


def _quintic(s: float) -> tuple[float, float, float]:
    """Smoothstep of order 5 and its first two derivatives (zero slope/curvature at ends)."""
    s = min(max(s, 0.0), 1.0)
    return (
        s**3 * (10 - 15 * s + 6 * s * s),
        30 * s * s * (1 - s) ** 2,
        60 * s * (1 - s) * (1 - 2 * s),
    )


@dataclass(frozen=True, slots=True, kw_only=True)
class Gains:
    """Tuning of the heuristic controller."""

    kp_sync: float = 40.0  # 1/s, engine-speed loop bandwidth in the synchronisation phase
    kp_lash: float = 60.0  # 1/s, engine-speed loop bandwidth in the backlash traverse
    v_close: float = 0.4  # rad/s, largest lash closing speed (wheel side)
    a_close: float = 3.0  # rad/s^2, deceleration of the closing speed toward the contact
    v_land: float = 0.02  # rad/s, closing speed at contact
    hold_fraction: float = 0.5  # share of the torque phase before the ramp-down starts
    gen_assist: float = 40e3  # W, how far the generator may leave its energy plan to help
    boost: float = 0.3  # relative genset-torque bump that pre-compensates the speed loss
    a_recover: float = 0.6  # rad/s^2, largest planned wheel acceleration after the shift
    k_twist: float = 60_000.0  # N m/rad, crank torque per rad of net twist error
    d_twist: float = 2_800.0  # N m s/rad, crank torque per rad/s of twist-rate error
    k_wheel: float = 5.0  # 1/s, wheel-speed correction of the shaft torque reference
    sync_fuel: float = 0.0  # mg/cycle kept on while the generator brakes in synchronisation
    precompensate: float = 1.0  # share of the predicted speed loss gained ahead (``unwind``)
    tau_fuel: float = 0.0  # s, low-pass of the fuel command after the lash closed (0: none)
    unwind: bool = False  # torque phase: plan the shaft twist (True) instead of the torque ramp
    k_twist1: float = 60_000.0  # N m/rad, as k_twist, in the torque phase (``unwind``)
    d_twist1: float = 2_800.0  # N m s/rad, as d_twist, in the torque phase (``unwind``)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> Gains:
        """Gains by name (a gains file's, a run card's); unknown names are an error."""
        unknown = set(values) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"unknown gains {sorted(unknown)}")
        return cls(**values)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            number = isinstance(value, int | float) and not isinstance(value, bool)
            if number and not 0.0 <= value < math.inf:
                raise ValueError(f"invalid gain {f.name} = {value!r}: finite and >= 0")
        if not 0.0 < self.hold_fraction < 1.0:
            raise ValueError(f"invalid hold_fraction = {self.hold_fraction!r}: in (0, 1)")


class HeuristicController:
    """Rule-based shift controller working on the physical state."""

    def __init__(
        self, params: Params, scenario: Scenario, schedule: Schedule, gains: Gains | None = None
    ) -> None:
        self.p, self.sc, self.schedule = params, scenario, schedule
        self.gains = gains or Gains()
        self.boundary = shift_boundary(params, scenario)
        self.reset()

    def reset(self) -> None:
        """Forget the phase plans of the previous shift."""
        self._plan: dict[str, float] = {}

    # -- allocation --------------------------------------------------------------------
    def fuel_for_torque(self, m_e: float, z: Any) -> float:
        """u_mf [mg/cycle] giving engine torque m_e at state z (Newton on the model)."""
        e, u_max = self.p.engine, self.p.limits.u_mf[1]
        if m_e >= engine_torque(u_max, z[S.W_E], z[S.P_IM], z[S.P_EM], e):
            return u_max  # beyond full fuel (Newton would leave the torque's rising branch)
        u = 40.0
        for _ in range(8):
            f0 = engine_torque(u, z[S.W_E], z[S.P_IM], z[S.P_EM], e) - m_e
            f1 = engine_torque(u + 1e-3, z[S.W_E], z[S.P_IM], z[S.P_EM], e) - m_e
            u -= f0 * 1e-3 / (f1 - f0)
        return min(max(u, 0.0), u_max)

    def gen_power_for(self, p_mech: float, w_e: float) -> float:
        """P_gen [W] whose shaft power is p_mech (Newton on the generator loss model)."""
        g = self.p.generator
        p_gen = p_mech
        for _ in range(8):
            f0 = generator_shaft_power(p_gen, w_e, g, FLOAT) - p_mech
            f1 = generator_shaft_power(p_gen + 1.0, w_e, g, FLOAT) - p_mech
            p_gen -= f0 / (f1 - f0)
        lo, hi = self.p.limits.p_gen
        return min(max(p_gen, lo), hi)

    def _fuel_and_gen(
        self, m_gs: float, p_gen: float, z: Any, assist: float | None = None
    ) -> list[float]:
        """Fuel and generator for the genset torque m_gs, the generator near ``p_gen``.

        The engine takes what it can between its zero-fuel drag and its smoke/power cap; the
        generator covers the rest.
        """
        w_e, e = z[S.W_E], self.p.engine
        p_mech = generator_shaft_power(p_gen, w_e, self.p.generator, FLOAT)
        m_e = m_gs + p_mech / w_e
        m_min = engine_torque(0.0, w_e, z[S.P_IM], z[S.P_EM], e)
        cap = fuel_cap(z, self.p, FLOAT)
        m_max = engine_torque(cap, w_e, z[S.P_IM], z[S.P_EM], e)
        if m_e < m_min or m_e > m_max:
            m_e = min(max(m_e, m_min), m_max)
            p_free = self.gen_power_for((m_e - m_gs) * w_e, w_e)
            room = self.gains.gen_assist if assist is None else assist
            p_gen = min(max(p_free, p_gen - room), p_gen + room)
        return [self.fuel_for_torque(m_e, z), 0.0, p_gen]

    # -- the shift ---------------------------------------------------------------------
    def command(
        self, phase: Phase, t: float, t_phase: float, z: Any, u_prev: Any, dt: float
    ) -> list[float]:
        """Physical controls [u_mf, u_wg, P_gen] for the next interval of length dt."""
        tau = t_phase + dt  # the command is the control value at the interval end
        zdot = rhs(PHASES[phase], z, u_prev, self.p, self.sc, FLOAT)  # the model's own rates
        if phase == Phase.TORQUE:
            return self._torque(z, zdot, u_prev, tau)
        if phase == Phase.SYNC:
            return self._sync(z, zdot, tau)
        return self._engage(phase, t, t_phase, z, zdot, u_prev, dt)

    def _torque(self, z: Any, zdot: Any, u_prev: Any, tau: float) -> list[float]:
        """Phase 1: unload the driveline (the unwinding profile, or a bump and a ramp)."""
        p, durations, plan = self.p, self.schedule.durations, self._plan
        if self.gains.unwind:
            return self._fuel_and_gen(self._unwind(z, zdot, tau, durations), 0.0, z)
        if "m0" not in plan:
            plan["m0"] = engine_torque(u_prev[S.U_MF], z[S.W_E], z[S.P_IM], z[S.P_EM], p.engine)
        end = 0.0 if self.schedule.mode == "fixed" else -0.05 * plan["m0"]
        # Pre-compensate the coming speed loss with a torque bump, then ramp down.
        hold = self.gains.hold_fraction * durations[0]
        bump = self.gains.boost * math.sin(math.pi * min(tau / hold, 1.0)) ** 2
        s = (tau - hold) / (durations[0] - hold)
        m_gs = plan["m0"] * (1.0 + bump) + (end - plan["m0"]) * _cosine_step(s)
        return self._fuel_and_gen(m_gs, 0.0, z)

    def _sync(self, z: Any, zdot: Any, tau: float) -> list[float]:
        """Phase 2: brake toward the synchronous speed predicted at the phase end, no faster
        than the generator torque may slew; fuel cut while braking."""
        p, sc, d, durations = self.p, self.sc, self.p.driveline, self.schedule.durations
        w_e, dw_w = z[S.W_E], zdot[S.W_W]
        target = sc.i_g2 * (z[S.W_TR] + d.i_fd * dw_w * max(durations[1] - tau, 0.0))
        err = w_e - target
        slew = 0.7 * p.limits.c_gen
        m_gs = -math.copysign(
            min(
                math.sqrt(2.0 * slew * d.j_genset * abs(err)),
                d.j_genset * self.gains.kp_sync * abs(err),
            ),
            err,
        )
        if self.gains.sync_fuel > 0.0:
            # keep the turbo spinning: fuel on, the generator brakes the difference
            m_fuel = engine_torque(self.gains.sync_fuel, w_e, z[S.P_IM], z[S.P_EM], p.engine)
            p_brake = self.gen_power_for(max(m_fuel - m_gs, 0.0) * w_e, w_e)
            return self._fuel_and_gen(m_gs, p_brake, z, assist=0.0)
        m_drag = engine_torque(0.0, w_e, z[S.P_IM], z[S.P_EM], p.engine)
        if m_gs < m_drag:
            return [0.0, 0.0, self.gen_power_for((m_drag - m_gs) * w_e, w_e)]
        m_full = engine_torque(fuel_cap(z, p, FLOAT), w_e, z[S.P_IM], z[S.P_EM], p.engine)
        if m_gs > m_full:  # a down-shift's speed-up beyond the fuel: the generator motors
            return self._fuel_and_gen(m_gs, 0.0, z)
        return [self.fuel_for_torque(m_gs, z), 0.0, 0.0]

    def _engage(
        self, phase: Phase, t: float, t_phase: float, z: Any, zdot: Any, u_prev: Any, dt: float
    ) -> list[float]:
        """Phases 3a and 3b: the generator returns the banked energy along a half sine while
        the lash closes (``_close``), then traction recovers (``_recover``)."""
        p, sc, durations, plan = self.p, self.sc, self.schedule.durations, self._plan
        t3 = durations[2] + durations[3]
        if "e0" not in plan:
            plan["e0"] = z[S.E_GEN]
            plan["t3_start"] = t - t_phase
        t_in3 = t + dt - plan["t3_start"]
        s3 = min(t_in3 / t3, 1.0)
        # coasting, the banked energy stays banked (nothing could take it back: E_gen >= 0)
        bank = plan["e0"] if sc.drive > 0 else 0.0
        e_expected = plan["e0"] - bank * _cosine_step(s3)
        p_gen = -bank * math.pi / (2 * t3) * math.sin(math.pi * s3)
        p_gen -= 5.0 * (z[S.E_GEN] - e_expected) * (1.0 - s3) if s3 < 1.0 else 0.0
        if s3 >= 1.0:
            p_gen = -5.0 * (z[S.E_GEN] - e_expected)
        s_half, side = sc.beta(p) / 2.0, sc.drive  # the contact at side * beta/2
        gap = max(s_half - side * z[S.TH_TW], s_half - side * z[S.TH_BL], 0.0)
        if "t_contact" not in plan and (
            phase == Phase.ACCEL or (side * z[S.TH_BL] >= 0.98 * s_half and gap <= 0.0)
        ):
            plan["t_contact"], plan["ww_c"] = t, z[S.W_W]
        if phase == Phase.ACCEL and plan["t_contact"] > t - t_phase:
            plan["t_contact"] = t - t_phase  # the traverse ended before this controller saw it
        if "t_contact" not in plan:
            m_ds = shaft_torque_at(PHASES[phase], z, zdot, p)
            return self._close(z, zdot, m_ds, gap, p_gen)
        return self._recover(t, dt, z, zdot, u_prev, p_gen, s3)

    def _close(self, z: Any, zdot: Any, m_ds: float, gap: float, p_gen: float) -> list[float]:
        """Close twist and gap (beta/2 - theta_tw, mirrored coasting) with a braking-distance
        speed law."""
        sc, d, g = self.sc, self.p.driveline, self.gains
        i_tot, j_e = sc.i_g2 * d.i_fd, d.j_genset + d.j_tr3
        v_des = min(g.v_close, math.sqrt(2.0 * g.a_close * gap)) + g.v_land
        w_ref = i_tot * (z[S.W_W] + sc.drive * v_des)
        m_gs = j_e * (g.kp_lash * (w_ref - z[S.W_E]) + i_tot * zdot[S.W_W]) + m_ds / i_tot
        return self._fuel_and_gen(m_gs, p_gen, z)

    def _recover(
        self, t: float, dt: float, z: Any, zdot: Any, u_prev: Any, p_gen: float, s3: float
    ) -> list[float]:
        """Traction recovery: flatness feed-forward of a wheel-speed profile back to the start
        speed at the shift end, plus PD feedback on engine speed and shaft twist."""
        p, sc, d, g, plan = self.p, self.sc, self.p.driveline, self.gains, self._plan
        i_tot, j_e = sc.i_g2 * d.i_fd, d.j_genset + d.j_tr3
        t_end = sum(self.schedule.durations)
        need = 1.875 * abs(sc.w_w0(p) - plan["ww_c"]) / g.a_recover
        t_rec = max(t_end - plan["t_contact"], need, 0.05)
        s, ds, dds = _quintic((t + dt - plan["t_contact"]) / t_rec)
        dww = sc.w_w0(p) - plan["ww_c"]
        w_w_ref = plan["ww_c"] + dww * s
        dw_w_ref = dww * ds / t_rec
        ddw_w_ref = dww * dds / t_rec**2
        m_ds_ref = road_load(w_w_ref, p, sc, FLOAT) + sc.j_veh(p) * (
            dw_w_ref + g.k_wheel * (w_w_ref - z[S.W_W])
        )
        net_ref = m_ds_ref / d.k_ds
        dnet_ref = sc.j_veh(p) * ddw_w_ref / d.k_ds
        net = z[S.TH_TW] - z[S.TH_BL]
        dnet = zdot[S.TH_TW] - zdot[S.TH_BL]
        m_gs = (
            j_e * i_tot * dw_w_ref
            + m_ds_ref / i_tot
            - g.k_twist * (net - net_ref)
            - g.d_twist * (dnet - dnet_ref)
        )
        fade = min(1.0, max(0.0, (1.0 - s3) / 0.25))  # P_gen and E_gen must end at zero
        u = self._fuel_and_gen(m_gs, p_gen, z, assist=g.gen_assist * fade)
        if g.tau_fuel > 0.0:  # the exhaust pressure follows the fuel within milliseconds:
            # a fuel that still moves at the end misses the stationarity of p_em (eq. 28)
            u[S.U_MF] = u_prev[S.U_MF] + (u[S.U_MF] - u_prev[S.U_MF]) * min(1.0, dt / g.tau_fuel)
        return u

    def _unwind(self, z: Any, zdot: Any, tau: float, durations: tuple[float, ...]) -> float:
        """Genset torque of the torque phase that leaves the shaft free to disengage.

        A flatness feed-forward of a net-twist profile plus PD feedback on the twist. The
        profile bumps the twist over the phase (peak at its middle), so that the vehicle gains
        ``precompensate`` times the wheel speed it is predicted to lose until the lash closes
        (the torque gap of phases 2 and 3a), and from ``hold_fraction`` of the phase on runs
        along a quintic to the twist of the shaft's torque in neutral, at rest, and with the
        curvature at which the lumped dynamics (eqs. 13-18) need zero genset torque at the
        phase end (eq. 28). That
        torque is the drag reaction of the free transmission (about ``-i_fd b_tr w_tr``), at
        which the transmission's acceleration is the same coupled and free (eqs. 19-22): it
        runs on without ringing on the shaft.
        """
        p, sc, d, g, plan = self.p, self.sc, self.p.driveline, self.gains, self._plan
        t1, hold = durations[0], g.hold_fraction * durations[0]
        net, dnet = z[S.TH_TW] - z[S.TH_BL], zdot[S.TH_TW] - zdot[S.TH_BL]
        ig, j1, j_veh = sc.i_g1 * d.i_fd, d.j_genset + d.j_tr12, sc.j_veh(p)
        load = road_load(z[S.W_W], p, sc, FLOAT)
        w_tr_end = z[S.W_TR] + zdot[S.W_TR] * max(t1 - tau, 0.0)
        m_free = -d.i_fd * d.b_tr * w_tr_end / (1.0 - d.j_tr12 / (j1 * sc.i_g1**2))
        if "net0" not in plan:
            m0 = d.k_ds * net
            loss = (
                ((m0 + m_free) / 2 - load) * (t1 - hold) + (m_free - load) * durations[1]
            ) / j_veh - load * durations[2] / j_veh  # wheel speed lost until contact
            plan["net0"] = net
            plan["bump"] = -g.precompensate * loss * j_veh / (d.k_ds * _BUMP_AREA * t1)
        net0 = plan["net0"]
        net_end = m_free / d.k_ds
        curv_end = -m_free / (ig * ig * j1) - (m_free - load) / j_veh
        b, db, ddb = _bump(tau / t1)
        span = t1 - hold
        q, dq, ddq = _quintic((tau - hold) / span)
        r, dr, ddr = _to_rest((tau - hold) / span)
        amp = plan["bump"]
        ref = net0 + amp * b + (net_end - net0) * q + curv_end * span**2 * r
        dref = amp * db / t1 + ((net_end - net0) * dq + curv_end * span**2 * dr) / span
        ddref = amp * ddb / t1**2 + (net_end - net0) * ddq / span**2 + curv_end * ddr
        m_ds_ref = shaft_torque(ref, 0.0, dref, 0.0, p)  # eq. 12 on the net twist
        dw_w_ref = (m_ds_ref - load) / j_veh
        return (
            j1 * ig * (dw_w_ref + ddref)
            + m_ds_ref / ig
            - g.k_twist1 * (net - ref)
            - g.d_twist1 * (dnet - dref)
        )


def action_from(
    controller: HeuristicController, info: dict[str, Any], dt: float, i: int | None = None
) -> np.ndarray:
    """The controller's action for the state an env reports in ``info``.

    ``info`` is a single env's (``i=None``) or a batched env's (arrays; ``i`` picks the env).
    """

    def at(value: Any) -> Any:
        return value if i is None else value[i]

    z = [float(at(info["state"][name])) for name in S.STATE_NAMES] + [0.0]
    u_prev = [float(at(info["controls"][name])) for name in S.CONTROL_NAMES]
    phase = phase_of_label(at(info["phase"]))
    t, t_phase = float(at(info["time"])), float(at(info["time_in_phase"]))
    u = controller.command(phase, t, t_phase, z, u_prev, dt)
    return physical_to_action(u, controller.p)


class HeuristicPolicy:
    """The heuristic controller as a policy of a ``GearshiftEnv``: ``action = policy(info)``.

    It reads the physical state from ``info`` (reset and step both return it) and rebuilds its
    plans whenever the env starts a new shift.
    """

    def __init__(self, env: Any, gains: Gains | None = None) -> None:
        self.env = env.unwrapped
        self.gains = gains
        self._controller: HeuristicController | None = None

    def __call__(self, info: dict[str, Any]) -> np.ndarray:
        """The action for the env's current state."""
        env = self.env
        sim = env.sim
        if info["time"] == 0.0 or self._controller is None or (self._controller.sc != sim.scenario):
            self._controller = HeuristicController(
                env.params, sim.scenario, env.schedule, self.gains
            )
        return action_from(self._controller, info, env.dt)


def record_actions(
    env: Any, policy: Any, seed: int | None = None
) -> tuple[list[np.ndarray], dict[str, Any]]:
    """Run one shift; return the actions taken and the final ``info``."""
    _, info = env.reset(seed=seed)
    actions = []
    while True:
        actions.append(policy(info))
        _, _, terminated, truncated, info = env.step(actions[-1])
        if terminated or truncated:
            return actions, info


def run_episode(
    env: Any, policy: Any, seed: int | None = None, options: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Run one shift with ``policy(info) -> action``; return ``info["shift"]`` of its end."""
    _, info = env.reset(seed=seed, options=options)
    while True:
        _, _, terminated, truncated, info = env.step(policy(info))
        if terminated or truncated:
            return dict(info["shift"])
