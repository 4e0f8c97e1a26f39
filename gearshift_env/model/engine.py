"""Mean-value diesel engine and generator: [P] eqs. (1)-(5) and (27).

Backend-agnostic: every function takes an ``ops`` namespace (see ``gearshift_env.ops``). Three
numerical floors keep the model total outside its physical range (they are inactive on every
operating point of the paper): the square-root arguments of the compressor and turbine flows are
clamped at 0, the turbine pressure ratio at ``1 - 1e-6`` and the compressor efficiency at 0.05.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from .params import PI, Engine, Generator, Limits

_PI_T_MAX = 1.0 - 1e-6
_ETA_C_MIN = 0.05


class EngineOut(NamedTuple):
    """Everything the MVEM computes at one point (SI units; u_mf in mg/cycle)."""

    m_c: Any  # kg/s, compressor mass flow
    m_c_corr: Any  # kg/s, corrected compressor flow (surge line abscissa)
    pi_c: Any  # -, compressor pressure ratio
    eta_c: Any  # -, compressor efficiency
    p_c: Any  # W, compressor power
    m_ac: Any  # kg/s, air into the cylinders
    m_f: Any  # kg/s, fuel flow, eq. (27)
    phi: Any  # -, fuel/air equivalence ratio
    m_e: Any  # N m, engine torque M_e
    p_e: Any  # W, engine power M_e omega_e
    t_em: Any  # K, exhaust manifold temperature
    m_t: Any  # kg/s, turbine flow
    m_wg: Any  # kg/s, wastegate flow
    bsr: Any  # -, blade speed ratio
    p_t_eta: Any  # W, turbine power times efficiency (P_t eta_mech of eq. 4)
    dp_im: Any  # Pa/s, eq. (2)
    dp_em: Any  # Pa/s, eq. (3)
    dw_tc: Any  # rad/s^2, eq. (4)


class _Derived(NamedTuple):
    """Constants derived from an ``Engine`` once (the hot path is called ~1e4 times a shift)."""

    t_ratio: float  # sqrt(T_cb / T_amb)
    pi_max_k: float  # R_c^2 Psi_max / (2 c_p,a T_cb)
    exp_a: float  # gamma_a / (gamma_a - 1)
    k_a: float  # (gamma_a - 1) / gamma_a
    m_c_k: float  # (p_cb / p_amb) / t_ratio
    phi_k: float  # R_a T_cb / (8 R_c^3 p_cb)
    teo_k: float  # eta_sc r_c^(1 - gamma_a)
    teo_im: float  # T_im r_c^(gamma_a - 1)
    teo_exp: float  # 1 - 1 / gamma_a
    k_e: float  # (gamma_e - 1) / gamma_e
    a: float  # efficiency island, quadratic coefficient
    b: float  # efficiency island, linear coefficient
    ig_k: float  # n_cyl H_LHV 1e-6 (1 - r_c^(1 - gamma_cyl))


_DERIVED: dict[int, tuple[Engine, _Derived]] = {}


def _derived(e: Engine) -> _Derived:
    hit = _DERIVED.get(id(e))
    if hit is not None and hit[0] is e:
        return hit[1]
    e0, e_pk, x_pk = e.eta_isl
    a = (e_pk - e0) / (-(x_pk**2))
    t_ratio = (e.t_cb / e.t_amb) ** 0.5
    d = _Derived(
        t_ratio=t_ratio,
        pi_max_k=e.r_comp**2 * e.psi_max / (2.0 * e.cp_a * e.t_cb),
        exp_a=e.gamma_a / (e.gamma_a - 1.0),
        k_a=(e.gamma_a - 1.0) / e.gamma_a,
        m_c_k=(e.p_cb / e.p_amb) / t_ratio,
        phi_k=e.r_a * e.t_cb / (8.0 * e.r_comp**3 * e.p_cb),
        teo_k=e.eta_sc * e.r_c ** (1.0 - e.gamma_a),
        teo_im=e.t_im * e.r_c ** (e.gamma_a - 1.0),
        teo_exp=1.0 - 1.0 / e.gamma_a,
        k_e=(e.gamma_e - 1.0) / e.gamma_e,
        a=a,
        b=-2.0 * a * x_pk,
        ig_k=e.n_cyl * e.h_lhv * 1e-6 * (1.0 - e.r_c ** (1.0 - e.gamma_cyl)),
    )
    if len(_DERIVED) > 64:
        _DERIVED.clear()
    _DERIVED[id(e)] = (e, d)
    return d


def fuel_flow(u_mf: Any, w_e: Any, e: Engine) -> Any:
    """Fuel mass flow [kg/s], [P] eq. (27): u_mf omega_e n_cyl 1e-6 / (4 pi)."""
    return u_mf * w_e * e.n_cyl * 1e-6 / (4.0 * PI)


def cylinder_air_flow(w_e: Any, p_im: Any, e: Engine, ops: Any) -> Any:
    """Air flow into the cylinders [kg/s] with the volumetric efficiency eta_vol(p_im, w_e)."""
    eta_vol = e.v[0] * ops.sqrt(p_im) + e.v[1] * ops.sqrt(w_e) + e.v[2]
    return eta_vol * p_im * w_e * e.v_d / (4.0 * PI * e.r_a * e.t_im)


def indicated_work(u_mf: Any, w_e: Any, e: Engine) -> Any:
    """Gross indicated work per cycle [J] with the MVEM2 efficiency island."""
    k = _derived(e)
    ratio = u_mf / w_e
    return k.ig_k * (k.a * ratio * ratio + k.b * ratio + e.eta_isl[0]) * u_mf


def indicated_work_slope(u_mf: Any, w_e: Any, e: Engine) -> Any:
    """d W_ig / d u_mf [J per mg/cycle], the derivative of ``indicated_work``."""
    k = _derived(e)
    ratio = u_mf / w_e
    return k.ig_k * (3.0 * k.a * ratio * ratio + 2.0 * k.b * ratio + e.eta_isl[0])


def loss_work(w_e: Any, p_im: Any, p_em: Any, e: Engine) -> Any:
    """Friction plus pumping work per cycle [J]: V_D 1e5 fmep(w_e) + V_D (p_em - p_im)."""
    fmep = e.f[0] * w_e**2 + e.f[1] * w_e + e.f[2]
    return e.v_d * 1e5 * fmep + e.v_d * (p_em - p_im)


def engine_torque(u_mf: Any, w_e: Any, p_im: Any, p_em: Any, e: Engine) -> Any:
    """Engine torque M_e [N m] = (W_ig - W_fric - W_pump) / (4 pi)."""
    return (indicated_work(u_mf, w_e, e) - loss_work(w_e, p_im, p_em, e)) / (4.0 * PI)


def smoke_limit_fuel(w_e: Any, p_im: Any, e: Engine, ops: Any) -> Any:
    """Largest u_mf [mg/cycle] with phi <= 1/lambda_min (the smoke limiter)."""
    m_ac = cylinder_air_flow(w_e, p_im, e, ops)
    return 4.0 * PI * 1e6 * m_ac / (w_e * e.afs * e.lambda_min * e.n_cyl)


def engine(
    w_e: Any, p_im: Any, p_em: Any, w_tc: Any, u_mf: Any, u_wg: Any, e: Engine, ops: Any
) -> EngineOut:
    """The genset MVEM: flows, torque, temperatures and the manifold/turbo rates (eqs. 2-4)."""
    k = _derived(e)
    # Compressor.
    pi_c = ops.fmax(p_im / e.p_cb, 1e-3)
    w_corr = w_tc / k.t_ratio
    w_tilde = w_corr / e.w_tc_norm
    pi_c_max = (w_corr * w_corr * k.pi_max_k + 1.0) ** k.exp_a
    m_corr_max = (e.d[0] * w_tilde + e.d[1]) * w_tilde + e.d[2]
    ratio_c = pi_c / pi_c_max
    m_c_corr = m_corr_max * ops.sqrt(ops.fmax(1.0 - ratio_c * ratio_c, 0.0))
    m_c = m_c_corr * k.m_c_k
    d_phi = m_c * k.phi_k / w_tc - e.phi_opt
    d_w = w_tilde - e.w_tc_corr_opt
    eta_c = e.eta_c_max - (e.q[0] * d_phi * d_phi + 2.0 * e.q[2] * d_phi * d_w + e.q[1] * d_w * d_w)
    p_c = m_c * e.cp_a * e.t_cb * (pi_c**k.k_a - 1.0) / ops.fmax(eta_c, _ETA_C_MIN)
    # Cylinder.
    m_ac = cylinder_air_flow(w_e, p_im, e, ops)
    m_f = fuel_flow(u_mf, w_e, e)
    phi = e.afs * m_f / m_ac
    m_e = engine_torque(u_mf, w_e, p_im, p_em, e)
    # Exhaust temperature.
    m_cyl = m_f + m_ac
    q_in = m_f * e.h_lhv / m_cyl
    t_eo = k.teo_k * ops.fmax(p_em / p_im, 1e-3) ** k.teo_exp * (q_in / e.cp_a + k.teo_im)
    t_em = e.t_amb_r + (t_eo - e.t_amb_r) * ops.exp(-e.h_tot_v_tot / (m_cyl * e.cp_e))
    # Turbine and wastegate.
    pi_t = ops.fmin(e.p_es / p_em, _PI_T_MAX)
    expansion = 1.0 - pi_t**k.k_e
    sqrt_rt = ops.sqrt(t_em * e.r_e)
    m_t = p_em * e.t[0] * ops.sqrt(ops.fmax(1.0 - pi_t ** e.t[1], 0.0)) * e.a_t_eff / sqrt_rt
    bsr = e.r_turb * w_tc / ops.sqrt(2.0 * e.cp_e * t_em * expansion)
    eta_tm = e.eta_tm_max - e.c_m * (bsr - e.bsr_opt) ** 2
    p_t_eta = m_t * e.cp_e * t_em * eta_tm * expansion
    m_wg = (
        p_em
        * e.w[0]
        * ops.sqrt(ops.fmax(1.0 - pi_t ** e.w[1], 0.0))
        * e.a_wg_eff
        * u_wg
        / (sqrt_rt)
    )
    return EngineOut(
        m_c=m_c,
        m_c_corr=m_c_corr,
        pi_c=pi_c,
        eta_c=eta_c,
        p_c=p_c,
        m_ac=m_ac,
        m_f=m_f,
        phi=phi,
        m_e=m_e,
        p_e=m_e * w_e,
        t_em=t_em,
        m_t=m_t,
        m_wg=m_wg,
        bsr=bsr,
        p_t_eta=p_t_eta,
        dp_im=e.r_a * e.t_im * (m_c - m_ac) / e.v_im,
        dp_em=e.r_e * t_em * (m_ac + m_f - m_t - m_wg) / e.v_em,
        dw_tc=(p_t_eta - p_c) / (w_tc * e.j_tc),
    )


def generator_shaft_power(p_gen: Any, w_e: Any, g: Generator, ops: Any) -> Any:
    """Mechanical shaft power P_mech [W] of the bidirectional loss model ([P] eq. 5)."""
    g1, g2, g3, g4, g5, g6, g7 = g.g
    a1 = g1 * w_e**2 + g2 * w_e + g3
    a2 = g4 * w_e**2 + g5 * w_e + g6
    s = 0.5 * (1.0 + ops.tanh(g.switch_gain * p_gen))
    p_mech = a2 * p_gen + g7 + s * (a1 - a2) * p_gen
    return p_mech - g7 if g.subtract_no_load_loss else p_mech


def genset_torque(m_e: Any, p_gen: Any, w_e: Any, g: Generator, ops: Any) -> Any:
    """Genset torque M_gs = M_e - P_mech / omega_e, [P] eq. (5)."""
    return m_e - generator_shaft_power(p_gen, w_e, g, ops) / w_e


def power_limit_curves(w_e: Any, lim: Limits) -> tuple[Any, Any, Any]:
    """The three engine power limits [W] of [P] eq. (29): two quadratics in omega_e, P_ice,max."""
    c1, c2, c3, c4, c5, c6 = lim.c
    return (c1 * w_e**2 + c2 * w_e + c3, c4 * w_e**2 + c5 * w_e + c6, 0.0 * w_e + lim.p_ice_max)


def power_limit(w_e: Any, lim: Limits, ops: Any) -> Any:
    """Largest engine power [W]: the smallest of ``power_limit_curves``."""
    curve1, curve2, p_max = power_limit_curves(w_e, lim)
    return ops.fmin(ops.fmin(curve1, curve2), p_max)


def peak_torque_ratio(e: Engine) -> float:
    """u_mf / omega_e at which the indicated work per cycle peaks (d W_ig / d u_mf = 0)."""
    k = _derived(e)
    return float((-2.0 * k.b - (4.0 * k.b * k.b - 12.0 * k.a * e.eta_isl[0]) ** 0.5) / (6.0 * k.a))
