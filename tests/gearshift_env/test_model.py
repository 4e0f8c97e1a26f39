"""The model: steady states against the reference values, backend agreement, RK4 order, bad
parameters."""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest

from gearshift_env.casadi_ops import CASADI
from gearshift_env.model import state as S
from gearshift_env.model.actuators import limit_controls
from gearshift_env.model.constraints import path_constraints
from gearshift_env.model.driveline import kappa
from gearshift_env.model.engine import engine, power_limit
from gearshift_env.model.integrate import rk4_interval
from gearshift_env.model.params import Params, replace_nested, validate
from gearshift_env.model.phases import PHASES, Phase, enter, genset_out, rhs
from gearshift_env.model.scenario import Scenario, scenario_from
from gearshift_env.ops import FLOAT, NUMPY
from gearshift_env.steady import shift_boundary, steady_state

# the public truck up-shift example's start state [w_e, p_im, p_em, w_tc, w_tr, net twist, w_w].
S2_START = (
    146.6246256369727,
    154632.4273348582,
    150031.7875300678,
    7227.289167874185,
    26.2500001140364,
    0.061689225585642,
    9.722222263709508,
)


def test_start_state_reproduces_s2(params, scenario):
    start = shift_boundary(params, scenario).start
    z = start.z
    got = (z[S.W_E], z[S.P_IM], z[S.P_EM], z[S.W_TC], z[S.W_TR], z[S.TH_TW] - z[S.TH_BL], z[S.W_W])
    np.testing.assert_allclose(got, S2_START, rtol=2e-7)
    # its equilibrium controls u_f = 53.433 mg/cycle, u_wg = 0, P_gen = 0.
    assert start.u[S.U_MF] == pytest.approx(53.433, abs=1e-3)
    assert start.u[S.U_WG] == 0.0 and start.u[S.P_GEN] == 0.0
    # the backlash rests at the right contact
    assert z[S.TH_BL] >= scenario.beta(params) / 2


def test_start_state_is_steady(params, scenario):
    start = shift_boundary(params, scenario).start
    zdot = np.array(
        rhs(PHASES[Phase.TORQUE], start.z.tolist(), start.u.tolist(), params, scenario, FLOAT)
    )
    scale = np.array([1.0, 1e5, 1e5, 1e4, 1.0, 1.0, 1.0, 1.0])
    assert np.max(np.abs(zdot[:8]) / scale) < 1e-8
    assert start.max_rate < 1e-8


def test_operating_point_matches_params_md_4_3(params, scenario):
    z = shift_boundary(params, scenario).start.z
    out = engine(z[S.W_E], z[S.P_IM], z[S.P_EM], z[S.W_TC], 53.433, 0.0, params.engine, FLOAT)
    expected = {
        "m_e": 449.9,
        "p_e": 65.97e3,
        "m_f": 3.74e-3,
        "m_ac": 0.1299,
        "phi": 0.4246,
        "pi_c": 1.554,
        "bsr": 0.631,
        "eta_c": 0.789,
        "t_em": 722.1,
    }
    for name, value in expected.items():
        assert getattr(out, name) == pytest.approx(value, rel=2e-3), name


def test_target_state_is_new_gear_equilibrium(params, scenario):
    target = shift_boundary(params, scenario).target
    z = target.z
    assert z[S.W_E] == pytest.approx(scenario.w_e0 * scenario.i_g2 / scenario.i_g1)
    assert z[S.W_W] == pytest.approx(scenario.w_w0(params))
    assert target.max_rate < 1e-7
    # same road load: the same shaft torque, more engine torque in the lower ratio
    start = shift_boundary(params, scenario).start.z
    assert z[S.TH_TW] - z[S.TH_BL] == pytest.approx(start[S.TH_TW] - start[S.TH_BL], rel=1e-9)


def test_kappa_switch_positions(params, scenario):
    beta = scenario.beta(params)
    bl = params.backlash
    assert kappa(0.0, beta, bl, FLOAT) == pytest.approx(1.0)
    assert kappa(beta / 2, beta, bl, FLOAT) == pytest.approx(0.5**bl.psi2)
    assert kappa(-beta / 2, beta, bl, FLOAT) == pytest.approx(0.5**bl.psi2)
    assert kappa(beta, beta, bl, FLOAT) < 1e-20
    printed = dataclasses.replace(bl, switch_at="printed")
    assert kappa(beta / 2, beta, printed, FLOAT) == pytest.approx(1.0, abs=1e-6)


def _random_points(rng, n, params, scenario):
    start = shift_boundary(params, scenario).start
    for _ in range(n):
        z = start.z * (1 + 0.2 * rng.uniform(-1, 1, S.N_Z))
        z[S.TH_BL] = rng.uniform(-1.2, 1.2) * scenario.beta(params) / 2
        z[S.TH_TW] = z[S.TH_BL] + rng.uniform(-0.1, 0.1)
        z[S.E_GEN] = rng.uniform(-2e4, 2e4)
        u = np.array([rng.uniform(0, 150), rng.uniform(0, 1), rng.uniform(-150e3, 150e3)])
        yield z, u


def test_numpy_float_and_casadi_backends_agree(params, scenario):
    """Every phase rhs, guard, state map, limiter and constraint: one source, three backends."""
    rng = np.random.default_rng(0)
    z_sym, u_sym, u2_sym = ca.SX.sym("z", S.N_Z), ca.SX.sym("u", S.N_U), ca.SX.sym("u2", S.N_U)
    fns = {}
    for spec in PHASES:
        cond = [
            c.residual(
                z_sym,
                u_sym,
                rhs(spec, z_sym, u_sym, params, scenario, CASADI),
                params,
                scenario,
                CASADI,
            )
            for c in spec.end_conditions
        ]
        z_end, jerk = rk4_interval(spec, z_sym, u_sym, u2_sym, 0.004, 2, params, scenario, CASADI)
        fns[spec.phase] = ca.Function(
            f"phase_{spec.phase.name.lower()}",
            [z_sym, u_sym, u2_sym],
            [
                rhs(spec, z_sym, u_sym, params, scenario, CASADI),
                ca.vertcat(*cond),
                enter(spec, z_sym, params, scenario, CASADI),
                z_end,
                jerk,
            ],
        )
    aux = ca.Function(
        "aux",
        [z_sym, u_sym, u2_sym],
        [
            limit_controls(u_sym, u2_sym, z_sym, 0.004, params, CASADI),
            ca.vertcat(*path_constraints(z_sym, u_sym, params, scenario, CASADI)),
            genset_out(z_sym, u_sym, params, CASADI)[1],
        ],
    )
    points = list(_random_points(rng, 40, params, scenario))
    for z, u in points:
        u2 = np.clip(u + rng.normal(0, [5, 0.1, 1e4]), [0, 0, -150e3], [150, 1, 150e3])
        for spec in PHASES:
            ref = [
                rhs(spec, z.tolist(), u.tolist(), params, scenario, FLOAT),
                [
                    c.residual(
                        z.tolist(),
                        u.tolist(),
                        rhs(spec, z.tolist(), u.tolist(), params, scenario, FLOAT),
                        params,
                        scenario,
                        FLOAT,
                    )
                    for c in spec.end_conditions
                ],
                enter(spec, z.tolist(), params, scenario, FLOAT),
                *rk4_interval(
                    spec, z.tolist(), u.tolist(), u2.tolist(), 0.004, 2, params, scenario, FLOAT
                ),
            ]
            got = fns[spec.phase](z, u, u2)
            for r, g in zip(ref, got, strict=True):
                np.testing.assert_allclose(np.ravel(g.full()), np.ravel(r), rtol=1e-11, atol=1e-9)
        ref_aux = [
            limit_controls(u.tolist(), u2.tolist(), z.tolist(), 0.004, params, FLOAT),
            path_constraints(z.tolist(), u.tolist(), params, scenario, FLOAT),
            genset_out(z.tolist(), u.tolist(), params, FLOAT)[1],
        ]
        for r, g in zip(ref_aux, aux(z, u, u2), strict=True):
            np.testing.assert_allclose(np.ravel(g.full()), np.ravel(r), rtol=1e-11, atol=1e-9)
    # NumPy broadcasts over a batch axis: one call on (N_Z, B) equals B float calls.
    zs = np.array([p[0] for p in points]).T
    us = np.array([p[1] for p in points]).T
    for spec in PHASES:
        batched = rhs(spec, zs, us, params, scenario, NUMPY)
        for k, (z, u) in enumerate(points):
            np.testing.assert_allclose(
                batched[:, k],
                rhs(spec, z.tolist(), u.tolist(), params, scenario, FLOAT),
                rtol=1e-13,
            )


def test_rk4_fourth_order_on_smooth_segment(params, scenario):
    """Halving h on a smooth stretch (torque phase, lash deep in contact) divides the error of
    the state by about 16, and so does the jerk quadrature: from h = 2 ms to 0.5 ms its error
    falls by more than 100 (a second-order quadrature: 16)."""
    z0 = shift_boundary(params, scenario).start.z.tolist()
    u0, u1 = [53.433, 0.0, 0.0], [80.0, 0.2, 20e3]
    spec = PHASES[Phase.TORQUE]
    ref, jerk_ref = rk4_interval(spec, z0, u0, u1, 0.2, 6400, params, scenario, FLOAT)
    scale = np.array([1, 1e5, 1e5, 1e4, 1, 1e-2, 1e-2, 1, 1e4, 1e-3])
    errors, jerk_errors = [], []
    for n in (100, 200, 400):  # h = 2, 1, 0.5 ms: in the asymptotic range
        z, jerk = rk4_interval(spec, z0, u0, u1, 0.2, n, params, scenario, FLOAT)
        errors.append(np.max(np.abs((np.array(z) - np.array(ref)) / scale)))
        jerk_errors.append(abs(jerk / jerk_ref - 1.0))
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    assert all(10 < r < 25 for r in ratios), (errors, ratios)
    assert jerk_errors[0] / jerk_errors[2] > 100 and jerk_errors[2] < 1e-7, jerk_errors


def test_invalid_parameters_name_the_field():
    with pytest.raises(ValueError, match="driveline.j_tr12"):
        validate(
            dataclasses.replace(
                Params(), driveline=dataclasses.replace(Params().driveline, j_tr12=0.0)
            )
        )
    with pytest.raises(ValueError, match="engine.v_im"):
        replace_nested(Params(), {"engine.v_im": -1.0})
    with pytest.raises(ValueError, match="backlash.psi1"):
        replace_nested(Params(), {"backlash": {"psi1": float("nan")}})
    with pytest.raises(ValueError, match="unknown parameter engine.bogus"):
        replace_nested(Params(), {"engine.bogus": 1.0})
    with pytest.raises(ValueError, match="unknown parameter group"):
        replace_nested(Params(), {"nothing.v": 1.0})


def test_invalid_scenarios_name_the_field(params):
    with pytest.raises(ValueError, match="i_g2"):
        scenario_from({"i_g2": 6.0})  # not an up-shift
    with pytest.raises(ValueError, match="backlash_deg"):
        scenario_from({"backlash_deg": 0.0})  # beta <= 0
    with pytest.raises(ValueError, match="unknown scenario keys"):
        scenario_from({"gear": 3})
    with pytest.raises(ValueError, match="grade"):
        scenario_from({"grade": 0.5})
    with pytest.raises(ValueError, match="power limit|smoke"):
        steady_state(146.6, Phase.TORQUE, params, Scenario(m_veh=90_000.0, grade=0.05))


def test_actuator_limits_hold(params):
    """The applied fuel respects the smoke and power limits; u_wg and P_gen/w_e rate limits."""
    rng = np.random.default_rng(3)
    lim = params.limits
    for _ in range(200):
        z = [
            rng.uniform(85, 260),
            rng.uniform(1.0e5, 3.0e5),
            rng.uniform(1.0e5, 3.5e5),
            rng.uniform(2000, 14000),
            0,
            0,
            0,
            0,
            0,
            0,
        ]
        u_prev = [rng.uniform(0, 150), rng.uniform(0, 1), rng.uniform(-150e3, 150e3)]
        u_cmd = [rng.uniform(-50, 300), rng.uniform(-1, 2), rng.uniform(-400e3, 400e3)]
        u = limit_controls(u_cmd, u_prev, z, 0.004, params, FLOAT)
        out = engine(z[0], z[1], z[2], z[3], u[0], u[1], params.engine, FLOAT)
        assert 0.0 <= u[0] <= lim.u_mf[1]
        assert out.phi <= 1 / params.engine.lambda_min + 1e-9
        assert out.p_e <= power_limit(z[0], lim, FLOAT) + 1e-6 * abs(out.p_e) + 1e-6
        assert abs(u[1] - u_prev[1]) <= lim.c_wg * 0.004 + 1e-12 or u[1] in lim.u_wg
        assert abs(u[2] - u_prev[2]) <= lim.c_gen * z[0] * 0.004 + 1e-6 or u[2] in lim.p_gen
