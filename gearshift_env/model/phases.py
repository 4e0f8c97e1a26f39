"""The phase table of a shift and the phase dynamics ([P] sections 2.4 and 3.3).

The table serves every shift family (``scenario.FAMILIES``): the synchronism condition reads
the new gear whichever way the engine speed moves, and the lash sides come from the scenario's
drive sign (+beta/2 in traction, -beta/2 coasting).

One state vector in every phase (``state.py``). The table ``PHASES`` says, per phase, which gear
couples the genset to the driveline (or none, in neutral), whether the backlash moves, which
boundary conditions hold at the phase end (eq. 28, as corrected in docs/model.md) and what
happens to the state when the phase starts. The simulator, the env and the OCP all read this
one table.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from . import state as S
from .driveline import backlash_rate, road_load, shaft_torque
from .engine import engine, genset_torque
from .params import Params
from .scenario import Form, Scenario


class Phase(enum.IntEnum):
    """The four phases of an engine-controlled shift ([P] Figs. 1, 3, 5)."""

    TORQUE = 0  # 1: old gear engaged, genset torque driven to zero
    SYNC = 1  # 2: neutral, engine speed synchronised to the new gear
    BACKLASH = 2  # 3a: new gear engaged, lash gap traversed
    ACCEL = 3  # 3b: lash closed, torque restored, stationary end


@dataclass(frozen=True, slots=True)
class Condition:
    """A boundary condition at a phase end: ``residual(...) == 0`` (eq) or ``>= 0`` (ge).

    ``tol`` is the accuracy the shift counts as met (and the penalty scale in the env);
    a violation beyond ``fail`` (in the residual's unit) is a gross miss that fails the shift.
    ``implied``: exactly implied by the phase's other conditions when they hold with equality;
    the env still checks it to its tolerance, the OCP leaves it out (a dependent equality makes
    the constraint Jacobian rank deficient, and IPOPT's multipliers diverge).
    ``coasting_kind``: the kind in a coasting family where it differs (``kind_in``).
    """

    name: str
    kind: str  # "eq" or "ge"
    residual: Callable[[Any, Any, Any, Params, Scenario, Any], Any]  # (z, u, zdot, p, sc, ops)
    tol: float
    fail: float | None = None
    implied: bool = False
    coasting_kind: str | None = None

    def kind_in(self, form: Form) -> str:
        """The condition's kind in the family of ``form``."""
        return self.coasting_kind if self.coasting_kind and form.drive < 0 else self.kind

    def violation(self, value: Any, form: Form, ops: Any = None) -> Any:
        """Non-negative violation of a residual (numbers; arrays with ``ops=NUMPY``)."""
        eq = self.kind_in(form) == "eq"
        if ops is None:
            return abs(value) if eq else max(0.0, -value)
        return ops.fmax(value, -value) if eq else ops.fmax(0.0 * value, -value)

    def gross(self, violation: Any) -> Any:
        """Whether a violation is a gross miss that fails the shift."""
        return violation > self.fail if self.fail is not None else 0.0 * violation > 0.0


@dataclass(frozen=True, slots=True)
class PhaseSpec:
    """How one phase behaves."""

    phase: Phase
    label: str
    gear: int | None  # 1 or 2 when the genset drives the wheels through gear i_g1 / i_g2
    backlash_moves: bool  # eq. (10) active; eq. (23) otherwise
    end_conditions: tuple[Condition, ...]
    free_duration: bool  # in the minimum-time problem the phase ends when its conditions hold
    crosses_lash: bool = False  # the lash gap is crossed here: kappa's steep edge is hit at speed


def genset_out(z: Any, u: Any, p: Params, ops: Any) -> tuple[Any, Any]:
    """The MVEM at (z, u) and the genset torque M_gs of eq. (5)."""
    out = engine(z[S.W_E], z[S.P_IM], z[S.P_EM], z[S.W_TC], u[S.U_MF], u[S.U_WG], p.engine, ops)
    return out, genset_torque(out.m_e, u[S.P_GEN], z[S.W_E], p.generator, ops)


def gear_ratio(spec: PhaseSpec, sc: Scenario) -> float:
    """Gear ratio engaged in a coupled phase."""
    return sc.i_g1 if spec.gear == 1 else sc.i_g2


def rhs(spec: PhaseSpec, z: Any, u: Any, p: Params, sc: Scenario, ops: Any) -> Any:
    """dz/dt of one phase: eqs. (1)-(6), (10), (12)-(23) and the fuel quadrature (26)-(27)."""
    d = p.driveline
    beta = sc.beta(p)
    out, m_gs = genset_out(z, u, p, ops)
    w_e, w_tr, th_tw, th_bl, w_w = z[S.W_E], z[S.W_TR], z[S.TH_TW], z[S.TH_BL], z[S.W_W]
    if spec.gear is None:  # decoupled, eq. (20)
        dth_tw = w_tr / d.i_fd - w_w
    else:  # lumped, eq. (14)
        dth_tw = w_e / (gear_ratio(spec, sc) * d.i_fd) - w_w
    dth_bl = backlash_rate(th_tw, th_bl, dth_tw, spec.backlash_moves, beta, p, ops)
    m_ds = shaft_torque(th_tw, th_bl, dth_tw, dth_bl, p)
    dw_w = (m_ds - road_load(w_w, p, sc, ops)) / sc.j_veh(p)  # eqs. (15), (21)
    if spec.gear is None:  # eqs. (19), (22), M_gs,l = 0
        dw_e = m_gs / d.j_genset
        dw_tr = (-d.b_tr * w_tr - m_ds / d.i_fd) / d.j_tr12
    else:  # eqs. (1), (13), (17), (18)
        i_g = gear_ratio(spec, sc)
        j_tr = d.j_tr12 if spec.gear == 1 else d.j_tr3
        dw_e = (m_gs - m_ds / (i_g * d.i_fd)) / (d.j_genset + j_tr)
        dw_tr = dw_e / i_g
    return ops.stack(
        [dw_e, out.dp_im, out.dp_em, out.dw_tc, dw_tr, dth_tw, dth_bl, dw_w, u[S.P_GEN], out.m_f]
    )


def shaft_torque_at(spec: PhaseSpec, z: Any, zdot: Any, p: Params) -> Any:
    """M_ds (eq. 12) from a state and its derivative."""
    return shaft_torque(z[S.TH_TW], z[S.TH_BL], zdot[S.TH_TW], zdot[S.TH_BL], p)


def _m_gs(z: Any, u: Any, zdot: Any, p: Params, sc: Scenario, ops: Any) -> Any:
    return genset_out(z, u, p, ops)[1]


def _sync(z: Any, u: Any, zdot: Any, p: Params, sc: Scenario, ops: Any) -> Any:
    return z[S.W_E] - sc.i_g2 * z[S.W_TR]


def _lash_closed(z: Any, u: Any, zdot: Any, p: Params, sc: Scenario, ops: Any) -> Any:
    return sc.drive * z[S.TH_BL] / (sc.beta(p) / 2.0) - 0.99  # in units of beta/2, drive side


def _index(i: int, target: Callable[[Params, Scenario], float] | None = None) -> Any:
    def residual(z: Any, u: Any, zdot: Any, p: Params, sc: Scenario, ops: Any) -> Any:
        return z[i] - (target(p, sc) if target else 0.0)

    return residual


def _rate(i: int) -> Any:
    def residual(z: Any, u: Any, zdot: Any, p: Params, sc: Scenario, ops: Any) -> Any:
        return zdot[i]

    return residual


def _p_gen(z: Any, u: Any, zdot: Any, p: Params, sc: Scenario, ops: Any) -> Any:
    return u[S.P_GEN]


_ZERO_TORQUE = Condition("M_gs", "eq", _m_gs, tol=20.0, fail=400.0)

PHASES: tuple[PhaseSpec, ...] = (
    PhaseSpec(Phase.TORQUE, "torque", 1, True, (_ZERO_TORQUE,), True),
    PhaseSpec(
        Phase.SYNC,
        "synchronisation",
        None,
        True,
        (_ZERO_TORQUE, Condition("sync", "eq", _sync, tol=2.0, fail=15.0)),
        False,
    ),
    PhaseSpec(
        Phase.BACKLASH,
        "backlash traverse",
        2,
        True,
        (Condition("lash_closed", "ge", _lash_closed, tol=0.005, fail=0.5),),
        True,
        crosses_lash=True,
    ),
    PhaseSpec(
        Phase.ACCEL,
        "acceleration",
        2,
        False,
        (
            Condition("w_e_final", "eq", _index(S.W_E, lambda p, sc: sc.w_e_final()), tol=2.0),
            Condition("w_w_final", "eq", _index(S.W_W, lambda p, sc: sc.w_w0(p)), tol=0.02),
            # charge sustaining; coasting, the energy the sync brakes out of the engine cannot
            # go back (no fuel left to save, no brake): the battery keeps it (docs/model.md)
            Condition("E_gen_final", "eq", _index(S.E_GEN), tol=2000.0, coasting_kind="ge"),
            Condition("P_gen_final", "eq", _p_gen, tol=1000.0),
            Condition("dw_e", "eq", _rate(S.W_E), tol=2.0),
            Condition("dp_im", "eq", _rate(S.P_IM), tol=2e4),
            Condition("dp_em", "eq", _rate(S.P_EM), tol=2e4),
            Condition("dw_tc", "eq", _rate(S.W_TC), tol=200.0),
            # in gear 2, dtheta_tw = w_e / (i_g2 i_fd) - w_w (eq. 14): zero at the two targets
            Condition("dtheta_tw", "eq", _rate(S.TH_TW), tol=0.01, implied=True),
            Condition("dw_w", "eq", _rate(S.W_W), tol=0.02),
        ),
        True,
    ),
)
LABELS: tuple[str, ...] = tuple(spec.label for spec in PHASES)  # the env's info["phase"]


def phase_of_label(label: str) -> Phase:
    """The phase an env's ``info["phase"]`` names."""
    return Phase(LABELS.index(label))


def enter(spec: PhaseSpec, z: Any, p: Params, sc: Scenario, ops: Any) -> Any:
    """The state map at the start of a phase (docs/model.md).

    At the start of 3a the backlash jumps to -0.6 beta/2 ([P] eq. 28; +0.6 beta/2 coasting, the
    gap to cross mirrored) and theta_tw moves by the same amount, so that the net shaft twist
    theta_tw - theta_bl stays continuous.
    """
    if spec.phase != Phase.BACKLASH:
        return z
    theta_bl = -0.6 * sc.drive * sc.beta(p) / 2.0 + 0.0 * z[S.TH_BL]
    jump = theta_bl - z[S.TH_BL]
    mapped = [z[i] + jump if i == S.TH_TW else z[i] for i in range(S.N_Z)]
    mapped[S.TH_BL] = theta_bl
    return ops.stack(mapped)
