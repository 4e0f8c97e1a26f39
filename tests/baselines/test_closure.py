"""The closure search finds the better of two closure modes where a single start does not."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from baselines.ocp.closure import search
from baselines.ocp.nlp import PhaseBlock
from baselines.ocp.transcription import BlockNlp

N = 20  # intervals of the one phase, of fixed duration 1


def _obstacle_nlp() -> BlockNlp:
    """A double integrator with a clock, x'' = a, |a| <= 40, from rest at x = 0 to rest at
    x >= 1 in one unit of time, min the integral of a^2, around an obstacle: no node within
    0.25 of (t, x) = (0.5, 1). The switch is x - 1 (the 'lash' closes where x reaches 1): an
    optimum passes below the obstacle and closes at the end (the free optimum, J = 12, of
    x = 3t^2 - 2t^3), or over it and closes early (a local optimum of higher J)."""
    z, k1, um, ue, h = (
        ca.SX.sym(n, k) for n, k in (("z", 3), ("k1", 3), ("um", 1), ("ue", 1), ("h", 1))
    )
    p, u = ca.SX.sym("p", 1), ca.SX.sym("u")

    def f(zz: ca.SX, a: ca.SX) -> ca.SX:
        return ca.vertcat(zz[1], a, 1.0)

    k2 = f(z + h / 2 * k1, um)
    k3 = f(z + h / 2 * k2, um)
    z1 = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + f(z + h * k3, ue))
    step = ca.Function("step", [z, k1, um, ue, h, p], [z1, f(z1, ue), ca.sqrt(h) * um])
    slope = ca.Function("slope", [z, u, p], [f(z, u)])
    ua, ub = ca.SX.sym("ua"), ca.SX.sym("ub")
    node = ca.Function(
        "node", [z, ua, ub, h, p], [(0.0625 - (z[2] - 0.5) ** 2 - (z[0] - 1.0) ** 2) / 0.0625]
    )
    end = ca.Function("end", [z, u, p], [ca.vertcat(z[0] - 1.0, z[1])])
    switch = ca.Function("closed", [z, u, p], [z[0] - 1.0])
    block = PhaseBlock(
        "traverse", N, 1, step, slope, node=node, end=end, end_kinds=("ge", "eq"), switch=switch
    )
    jerk, dz, duration = ca.SX.sym("jerk"), ca.SX.sym("dz", 3), ca.SX.sym("d")
    cost = ca.Function("cost", [jerk, dz, duration, p], [jerk])
    start = ca.Function("start", [p], [ca.DM.zeros(3), ca.DM(0.0)])
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-10}
    bounds = (np.array([-40.0]), np.array([40.0]))
    return BlockNlp(
        "obstacle",
        [block],
        start,
        1,
        np.ones(3),
        np.ones(1),
        bounds,
        cost,
        compiled=False,
        solver_options=opts,
        hessian="exact",
    )


def _over(nlp: BlockNlp) -> np.ndarray:
    """A guess over the obstacle: up to x = 1.5 by t = 0.5, back to x = 1 at rest."""
    t = np.linspace(0.0, 1.0, N + 1)
    x = np.where(t < 0.5, 1.5 * np.sin(np.pi * t), 1.0 + 0.5 * np.sin(np.pi * t) ** 2)
    z = np.stack([x, np.gradient(x, t), t], axis=1)
    return nlp.pack([z], [np.gradient(z[:, 1], t)[:, None]], [1.0])


def _closes_at(nlp: BlockNlp, x: np.ndarray) -> int:
    z = nlp.unpack(x, np.zeros(1))[0]["z"]
    return int(np.argmax(z[:, 0] >= 1.0 - 1e-7))


def test_the_closure_search_finds_the_better_closure_mode_a_single_start_misses():
    nlp = _obstacle_nlp()
    p = np.zeros(1)

    def solve(node, warm):
        lbg, ubg = nlp.switch_bounds(node)
        x0 = warm.x if hasattr(warm, "x") else warm
        res = nlp.solve(x0, p, [1.0], [1.0], lbg=lbg, ubg=ubg, extra={"hessian": "exact"})
        return res.objective, res.status == "Solve_Succeeded" and res.max_violation < 1e-6, res

    objective, success, single = solve(None, _over(nlp))
    assert success and _closes_at(nlp, single.x) < N // 2  # over the obstacle, closed early
    assert objective > 12.5
    best, rows = search(solve, single, [N])
    assert [r["node"] for r in rows] == [N, None] and all(r["success"] for r in rows)
    assert best.objective == pytest.approx(12.0, rel=1e-2)  # below it: x = 3t^2 - 2t^3
    assert _closes_at(nlp, best.x) == N
    with pytest.raises(ValueError, match="closure node"):
        nlp.switch_bounds(N + 1)


def test_switch_bounds_hold_the_switch_open_before_the_node_and_closed_from_it():
    nlp = _obstacle_nlp()
    at, n = nlp.switch_rows()
    assert n == N - 1 and nlp.rows[[k for k, _ in nlp.rows].index("traverse: closure")][1] == n
    lbg, ubg = nlp.switch_bounds(5)
    rows = slice(at, at + n)
    np.testing.assert_array_equal(lbg[rows][:3], -np.inf)  # nodes 1 .. 4: open (<= 0)
    np.testing.assert_array_equal(ubg[rows][:4], 0.0)
    np.testing.assert_array_equal(lbg[rows][4:], 0.0)  # nodes 5 ..: closed (>= 0)
    np.testing.assert_array_equal(ubg[rows][4:], np.inf)
    lbg, ubg = nlp.switch_bounds(None)
    assert np.all(np.isinf(lbg[rows])) and np.all(np.isinf(ubg[rows]))
