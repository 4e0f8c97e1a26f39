"""Model parameters as frozen, typed dataclasses (every field and its source: docs/parameters.md).

The default values are the rounded set of the public truck up-shift example (the one whose
up-shift start state is an exact steady state); ``full_precision_engine()`` gives the LiU-D-El
set. Units are SI unless a comment says otherwise. Variants are made with
:func:`dataclasses.replace`; :func:`validate` checks a parameter set and raises ``ValueError``
naming the offending field.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

PI = 3.141592653589793


@dataclass(frozen=True, slots=True, kw_only=True)
class Engine:
    """Mean-value diesel engine, "MVEM2" of Sivertsson & Eriksson 2014 ([P] eqs. 1-5)."""

    n_cyl: int = 6  # -
    v_d: float = 0.0067  # m^3, total displacement
    r_c: float = 17.2  # -, compression ratio
    j_tc: float = 1.8695e-4  # kg m^2, turbocharger
    v_im: float = 0.0143  # m^3, intake manifold
    v_em: float = 0.0015  # m^3, exhaust manifold
    r_a: float = 287.0  # J/(kg K)
    r_e: float = 286.0  # J/(kg K)
    cp_a: float = 1011.0  # J/(kg K)
    cp_e: float = 1332.0  # J/(kg K)
    gamma_a: float = 1.3964  # -
    gamma_e: float = 1.2734  # -
    gamma_cyl: float = 1.35  # -
    h_lhv: float = 42.9e6  # J/kg
    afs: float = 14.75  # -, stoichiometric air/fuel ratio
    lambda_min: float = 1.2  # -, smoke limit
    p_amb: float = 1.0111e5  # Pa
    p_cb: float = 9.9510e4  # Pa, before compressor
    p_es: float = 1.0587e5  # Pa, after turbine
    t_amb: float = 298.4636  # K
    t_amb_r: float = 298.8639  # K, reference of the exhaust heat loss
    t_cb: float = 295.5297  # K, before compressor
    t_im: float = 292.0892  # K, intake manifold (intercooled, constant)
    r_comp: float = 0.0328  # m, compressor radius
    r_turb: float = 0.0325  # m, turbine radius
    psi_max: float = 1.6379954553019531  # -
    d: tuple[float, float, float] = (0.0418780981, 0.3415677438, 0.1918151897)  # kg/s
    phi_opt: float = 0.059789874955498576  # -
    w_tc_corr_opt: float = 0.5106  # -, in units of 15000 rad/s
    eta_c_max: float = 0.791464366803671  # -
    q: tuple[float, float, float] = (79.2671, 0.7985, -1.4358)  # Q1, Q2, Q3
    surge: tuple[float, float] = (12.3530, 0.6861)  # s1 [1/(kg/s)], s2 [-]
    v: tuple[float, float, float] = (1.4393e-4, -0.0239, 1.1339)  # volumetric efficiency
    eta_isl: tuple[float, float, float] = (0.665, 0.709, 0.445)  # e0, e_pk, x_pk
    f: tuple[float, float, float] = (3.7591e-5, -0.0052, 0.7196)  # fmep [bar] polynomial
    eta_sc: float = 1.256268541438139  # -
    h_tot_v_tot: float = 44.6091  # W/K, product h_tot V_tot
    a_t_eff: float = 7.88e-4  # m^2
    t: tuple[float, float] = (0.6859, 2.3633)  # turbine flow t1, t2
    eta_tm_max: float = 0.7074862810341996  # -
    bsr_opt: float = 0.622  # -
    c_m: float = 2.0245020778000478  # -
    a_wg_eff: float = 3.14e-4  # m^2
    w: tuple[float, float] = (0.6666, 5.3517)  # wastegate flow w1, w2
    w_tc_norm: float = 15000.0  # rad/s, hard-coded normalisation of the corrected speed


@dataclass(frozen=True, slots=True, kw_only=True)
class Generator:
    """Bidirectional generator loss model ([P] eq. 5)."""

    g: tuple[float, float, float, float, float, float, float] = (
        2.1584e-6,
        -6.2603e-4,
        1.0956,
        -1.5119e-6,
        8.0325e-4,
        0.8229,
        360.3522,
    )
    subtract_no_load_loss: bool = True  # as the public example: P_mech(0) = 0
    switch_gain: float = 0.005  # 1/W, tanh gain of the generating/motoring switch


@dataclass(frozen=True, slots=True, kw_only=True)
class Driveline:
    """Transmission, final drive and driveshaft ([P] eqs. 12-23)."""

    i_fd: float = 2.7  # -, final drive
    k_ds: float = 110_000.0  # N m/rad, driveshaft stiffness
    b_ds: float = 400.0  # N m s/rad, driveshaft damping
    b_tr: float = 30.0  # N m s/rad, transmission damping (decoupled phase)
    j_tr12: float = 0.2  # kg m^2, transmission inertia of the old gear (eqs. 17, 19)
    j_tr3: float = 0.3  # kg m^2, transmission inertia of the new gear
    j_genset: float = 5.4  # kg m^2, J_e + J_gen + J_co (eq. 22)


@dataclass(frozen=True, slots=True, kw_only=True)
class Vehicle:
    """Wheel and road load ([P] eqs. 15, 16 with the rolling term added)."""

    r_w: float = 0.5715  # m
    j_w: float = 13_140.0 - 40_000.0 * 0.5715**2  # kg m^2, so that J_veh = 13 140 at 40 t
    c_r: float = 0.03  # -
    g: float = 9.81  # m/s^2
    c_d: float = 0.6  # -
    a_f: float = 9.0  # m^2
    rho_air: float = 1.22  # kg/m^3


@dataclass(frozen=True, slots=True, kw_only=True)
class Backlash:
    """Smooth backlash switch kappa ([P] eqs. 10, 11)."""

    psi1: float = 1000.0  # 1/rad
    psi2: float = 10.0  # -
    switch_at: str = "half"  # "half": tanh at +-beta/2 (assumption A1); "printed": +-beta


@dataclass(frozen=True, slots=True, kw_only=True)
class Limits:
    """Box, path and rate limits ([P] eq. 29)."""

    u_mf: tuple[float, float] = (0.0, 150.0)  # mg/cycle
    u_wg: tuple[float, float] = (0.0, 1.0)  # -
    p_gen: tuple[float, float] = (-150e3, 150e3)  # W
    w_e: tuple[float, float] = (82.15, 265.0)  # rad/s
    p_im: tuple[float, float] = (80_500.0, 3.5e5)  # Pa
    p_em: tuple[float, float] = (88_000.0, 4.0e5)  # Pa
    w_tc: tuple[float, float] = (495.0, 15_000.0)  # rad/s
    theta_net: tuple[float, float] = (-0.7854, 0.7854)  # rad, net driveshaft twist
    w_w_rel: tuple[float, float] = (0.6, 1.05)  # x omega_w(t0); the public example: 6 ... 10 rad/s
    bsr: tuple[float, float] = (0.15, 1.1)  # -
    p_ice_max: float = 205_000.0  # W
    c: tuple[float, float, float, float, float, float] = (
        3.7461,
        623.40,
        -21721.0,
        -3.2003,
        1878.8,
        -62537.0,
    )  # power-limit polynomials in omega_e [W]
    c_wg: float = 3.0  # 1/s, wastegate rate limit (assumption A5)
    c_gen: float = 1.0e4  # N m/s, generator torque rate limit |dP_gen/dt|/omega_e (A5)


@dataclass(frozen=True, slots=True, kw_only=True)
class Params:
    """The whole powertrain: one value of this type fixes the physics."""

    engine: Engine = field(default_factory=Engine)
    generator: Generator = field(default_factory=Generator)
    driveline: Driveline = field(default_factory=Driveline)
    vehicle: Vehicle = field(default_factory=Vehicle)
    backlash: Backlash = field(default_factory=Backlash)
    limits: Limits = field(default_factory=Limits)


def full_precision_engine() -> Engine:
    """The LiU-D-El package's full-precision engine set (docs/parameters.md)."""
    return Engine(
        j_tc=1.869540430286112e-4,
        v_im=0.014327560284128137,
        v_em=0.0015226652360285993,
        gamma_a=1.396408839779006,
        gamma_e=1.273422562141491,
        p_amb=101111.3414634146,
        p_cb=99510.43244339319,
        p_es=105867.84580426458,
        t_amb=298.4636219512196,
        t_amb_r=298.8638938343683,
        t_cb=295.5296907741318,
        t_im=292.0891717332523,
        r_comp=0.03275,
        w_tc_corr_opt=0.5105612952392576,
        q=(79.2671039956, 0.7984655165, -1.435792375),
        surge=(12.353, 0.68608),
        v=(1.4393372540e-4, -2.3917117338e-2, 1.1338889888),
        f=(3.7591330218e-5, -5.2335168093e-3, 0.71956047115),
        h_tot_v_tot=44.60912244726859,
        a_t_eff=7.87999397635743e-4,
        t=(0.6858719379, 2.363296385),
        bsr_opt=0.6220166028521582,
        a_wg_eff=3.1399708183953964e-4,
        w=(0.6666405799, 5.3517440997),
    )


_POSITIVE = {
    "engine": (
        "v_d r_c j_tc v_im v_em r_a r_e cp_a cp_e h_lhv afs lambda_min p_amb p_cb p_es "
        "t_amb t_amb_r t_cb t_im r_comp r_turb psi_max eta_c_max eta_sc h_tot_v_tot a_t_eff "
        "eta_tm_max a_wg_eff w_tc_norm"
    ),
    "driveline": "i_fd k_ds b_ds b_tr j_tr12 j_tr3 j_genset",
    "vehicle": "r_w j_w g a_f rho_air",
    "backlash": "psi1 psi2",
    "limits": "p_ice_max c_wg c_gen",
}


def _fail(path: str, value: Any, why: str) -> None:
    raise ValueError(f"invalid parameter {path} = {value!r}: {why}")


def validate(p: Params) -> Params:
    """Check a numeric parameter set; raise ``ValueError`` naming the bad field. Returns ``p``."""
    if not isinstance(p, Params):
        raise TypeError(f"expected Params, got {type(p).__name__}")
    for group, names in _POSITIVE.items():
        obj = getattr(p, group)
        for name in names.split():
            value = getattr(obj, name)
            if not isinstance(value, int | float) or not value > 0 or value != value:
                _fail(f"{group}.{name}", value, "must be a finite number > 0")
    for gamma in ("gamma_a", "gamma_e", "gamma_cyl"):
        if not getattr(p.engine, gamma) > 1.0:
            _fail(f"engine.{gamma}", getattr(p.engine, gamma), "must be > 1")
    if not (isinstance(p.engine.n_cyl, int) and p.engine.n_cyl > 0):
        _fail("engine.n_cyl", p.engine.n_cyl, "must be a positive integer")
    for name in ("c_d", "c_r"):
        if not getattr(p.vehicle, name) >= 0:
            _fail(f"vehicle.{name}", getattr(p.vehicle, name), "must be >= 0")
    if p.backlash.switch_at not in ("half", "printed"):
        _fail("backlash.switch_at", p.backlash.switch_at, "must be 'half' or 'printed'")
    for f_ in dataclasses.fields(p.limits):
        value = getattr(p.limits, f_.name)
        if isinstance(value, tuple) and len(value) == 2 and not value[0] < value[1]:
            _fail(f"limits.{f_.name}", value, "lower bound must be below the upper bound")
    return p


def replace_nested(p: Params, overrides: dict[str, Any]) -> Params:
    """Return ``p`` with ``{"group.field": value}`` or ``{"group": {"field": value}}`` replaced.

    Unknown groups or fields raise ``ValueError`` naming them.
    """
    groups: dict[str, dict[str, Any]] = {}
    for key, value in overrides.items():
        if isinstance(value, dict):
            for sub, v in value.items():
                groups.setdefault(key, {})[sub] = v
        elif "." in key:
            group, sub = key.split(".", 1)
            groups.setdefault(group, {})[sub] = value
        else:
            raise ValueError(f"unknown parameter {key!r}: use 'group.field' or a nested dict")
    changes: dict[str, Any] = {}
    known_groups = {f_.name for f_ in dataclasses.fields(p)}
    for group, subs in groups.items():
        if group not in known_groups:
            raise ValueError(f"unknown parameter group {group!r}; known: {sorted(known_groups)}")
        obj = getattr(p, group)
        known = {f_.name for f_ in dataclasses.fields(obj)}
        for sub in subs:
            if sub not in known:
                raise ValueError(f"unknown parameter {group}.{sub}; known: {sorted(known)}")
        changes[group] = dataclasses.replace(obj, **subs)
    return validate(dataclasses.replace(p, **changes))
