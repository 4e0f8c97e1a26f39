"""The multi-phase machinery solves problems with known answers."""

from __future__ import annotations

import os
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from baselines.ocp.nlp import MultiPhaseNlp, PhaseBlock
from baselines.ocp.reference import WholeNlp
from baselines.ocp.transcription import BlockNlp


def _double_integrator(
    n: int,
    name: str,
    compiled: bool = False,
    energy: float = 0.0,
    kind: type[MultiPhaseNlp] = BlockNlp,
    **ipopt: object,
) -> MultiPhaseNlp:
    """x'' = a, |a| <= 1, first-order-hold a, one RK4 step per interval, cost = elapsed time
    (or, with ``energy`` > 0, energy times the midpoint-rule integral of a^2: the sum of
    squares of the residuals sqrt(h) a_mid).

    Phase 1 ends at x = 1/2, phase 2 at rest at x = p[0]; the start is at rest at x = 0 with
    a = p[1]. The control may jump between the phases (bang-bang).
    """
    z, k1, um, ue, h = (
        ca.SX.sym("z", 2),
        ca.SX.sym("k1", 2),
        ca.SX.sym("um"),
        ca.SX.sym("ue"),
        ca.SX.sym("h"),
    )
    p, u = ca.SX.sym("p", 2), ca.SX.sym("u")

    def f(zz: ca.SX, a: ca.SX) -> ca.SX:
        return ca.vertcat(zz[1], a)

    k2 = f(z + h / 2 * k1, um)
    k3 = f(z + h / 2 * k2, um)
    z1 = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + f(z + h * k3, ue))
    residuals = ca.sqrt(h) * um if energy > 0 else ca.SX(0, 1)
    step = ca.Function("step", [z, k1, um, ue, h, p], [z1, f(z1, ue), residuals])
    slope = ca.Function("slope", [z, u, p], [f(z, u)])
    end_1 = ca.Function("end_1", [z, u, p], [z[0] - 0.5])
    end_2 = ca.Function("end_2", [z, u, p], [ca.vertcat(z[0] - p[0], z[1])])
    blocks = [
        PhaseBlock("accelerate", n, 1, step, slope, end=end_1, end_kinds=("eq",)),
        PhaseBlock(
            "brake", n, 1, step, slope, end=end_2, end_kinds=("eq", "eq"), continuous_controls=False
        ),
    ]
    jerk, dz, duration = ca.SX.sym("jerk"), ca.SX.sym("dz", 2), ca.SX.sym("duration")
    cost = ca.Function("cost", [jerk, dz, duration, p], [energy * jerk if energy > 0 else duration])
    start = ca.Function("start", [p], [ca.DM([0.0, 0.0]), p[1]])
    options = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", **ipopt}
    bounds = (np.array([-1.0]), np.array([1.0]))
    return kind(
        name,
        blocks,
        start,
        2,
        np.ones(2),
        np.ones(1),
        bounds,
        cost,
        compiled=compiled,
        solver_options=options,
    )


def _guess(nlp: MultiPhaseNlp, T: float) -> np.ndarray:
    n = nlp.blocks[0].intervals
    return nlp.pack([np.zeros((n + 1, 2))] * 2, [np.zeros((n + 1, 1))] * 2, [T, T])


@pytest.mark.parametrize("kind", [BlockNlp, WholeNlp])
def test_two_phase_minimum_time_double_integrator(kind):
    """From rest at x = 0 to rest at x = 1: T* = 2 s, bang-bang, switching at x = 1/2 after
    1 s; both durations free. RK4 is exact for piecewise-constant acceleration, so the optimum
    of the transcription is the exact one; the block and the whole-NLP transcriptions agree."""
    nlp = _double_integrator(10, f"di_{kind.__name__}", kind=kind, **{"ipopt.tol": 1e-12})
    p = np.array([1.0, 1.0])
    res = nlp.solve(_guess(nlp, 1.5), p, [0.1, 0.1], [5.0, 5.0])
    assert res.status == "Solve_Succeeded"
    assert res.max_violation < 2e-8  # IPOPT relaxes bounds by 1e-8 (bound_relax_factor)
    assert res.objective == pytest.approx(2.0, abs=1e-8)
    first, second = nlp.unpack(res.x, p)
    assert first["duration"] == pytest.approx(1.0, abs=1e-7)
    assert second["duration"] == pytest.approx(1.0, abs=1e-7)
    np.testing.assert_allclose(first["u"], 1.0, atol=1e-7)
    np.testing.assert_allclose(second["u"], -1.0, atol=1e-7)
    np.testing.assert_allclose(second["z"][-1], [1.0, 0.0], atol=1e-9)
    assert res.stationarity < 1e-8  # recomputed: grad f + J^T lam_g + lam_x at the optimum


def _ipopt_objective_scale(log: Path) -> float:
    """The objective's scaled / unscaled value in an IPOPT output file's summary."""
    line = next(t for t in log.read_text().splitlines() if t.startswith("Objective....."))
    scaled, unscaled = (float(v) for v in line.split(":")[1].split())
    return scaled / unscaled


def test_a_fixed_objective_scale_asks_the_same_precision_from_every_start(tmp_path):
    """IPOPT scales the objective by its gradient at the start (here by 1/24 from a steep
    start, by 1 from a flat one); with ``objective_scale`` it sees the objective times that
    scale from both, and the recomputed dual infeasibility meets tol / scale (minimum energy,
    fixed durations)."""
    tol, scale = 1e-6, 1e-2
    nlp = _double_integrator(10, "double_integrator_energy", energy=1e4, **{"ipopt.tol": tol})
    p, T = np.array([1.0, 0.0]), [1.2, 1.2]
    n = nlp.blocks[0].intervals
    steep = nlp.pack([np.zeros((n + 1, 2))] * 2, [np.ones((n + 1, 1))] * 2, T)
    flat = _guess(nlp, 1.2)
    free = np.diff(nlp.bounds(T, T), axis=0).ravel() != 0  # IPOPT takes the durations out
    grad = nlp.gradient_at(steep, p)[free]
    assert np.abs(grad).max() > 1e3  # IPOPT alone would scale this start's objective by < 0.1
    factor = nlp.objective_scaling_factor(steep, p, T, T, scale)
    assert factor == pytest.approx(scale * np.abs(grad).max() / 100.0)
    assert nlp.objective_scaling_factor(flat, p, T, T, scale) == scale  # grad f = 0
    for k, x0 in enumerate((steep, flat)):
        log = {"ipopt.output_file": str(tmp_path / f"{k}.txt"), "ipopt.file_print_level": 5}
        res = nlp.solve(x0, p, T, T, extra=log, objective_scale=scale)
        assert res.status == "Solve_Succeeded" and res.max_violation < 1e-8
        assert _ipopt_objective_scale(tmp_path / f"{k}.txt") == pytest.approx(scale, rel=1e-6)
        assert res.stationarity <= tol / scale
    log = {"ipopt.output_file": str(tmp_path / "own.txt"), "ipopt.file_print_level": 5}
    nlp.solve(steep, p, T, T, extra=log)  # IPOPT's own factor, for contrast
    assert _ipopt_objective_scale(tmp_path / "own.txt") == pytest.approx(100 / np.abs(grad).max())


def test_fixed_durations_are_pinned_and_infeasibility_is_reported():
    """Durations with equal bounds stay fixed; an impossible target ends in a failing status."""
    nlp = _double_integrator(8, "double_integrator_fixed", **{"ipopt.max_iter": 200})
    x0 = _guess(nlp, 1.2)
    ok = nlp.solve(x0, np.array([1.0, 0.0]), [1.2, 1.2], [1.2, 1.2])  # 2.4 s > T*: feasible
    assert ok.status == "Solve_Succeeded" and ok.max_violation < 1e-8
    assert ok.objective == pytest.approx(2.4, abs=1e-12)
    # 10 m in 2.4 s needs more than |a| <= 1 allows (at most 1.44 m): IPOPT must say so
    bad = nlp.solve(x0, np.array([10.0, 0.0]), [1.2, 1.2], [1.2, 1.2])
    assert bad.status != "Solve_Succeeded" and not bad.status.startswith("Solved")
    assert bad.max_violation > 1e-3


def test_compiled_library_is_cached_and_solves_like_the_vm(tmp_path, monkeypatch, capfd):
    """The generated C is compiled once into the cache, saying so, and reused silently; it
    gives the VM's answer."""
    monkeypatch.setenv("GEARSHIFT_CACHE", str(tmp_path))
    first = _double_integrator(10, "di_compiled", compiled=True, **{"ipopt.tol": 1e-12})
    assert first.libraries and all(lib.startswith(str(tmp_path)) for lib in first.libraries)
    said = capfd.readouterr().err
    assert "compiling di_compiled_0_10_first.c" in said and "a few seconds" in said
    assert "compiled in" in said
    stamps = [os.stat(lib).st_mtime_ns for lib in first.libraries]
    second = _double_integrator(10, "di_compiled", compiled=True, **{"ipopt.tol": 1e-12})
    assert second.libraries == first.libraries
    assert [os.stat(lib).st_mtime_ns for lib in second.libraries] == stamps
    assert "compiling" not in capfd.readouterr().err
    assert not list(tmp_path.rglob("*.tmp"))
    vm = _double_integrator(10, "di_vm", **{"ipopt.tol": 1e-12})
    p = np.array([1.0, 1.0])
    a = second.solve(_guess(second, 1.5), p, [0.1, 0.1], [5.0, 5.0])
    b = vm.solve(_guess(vm, 1.5), p, [0.1, 0.1], [5.0, 5.0])
    assert a.status == b.status == "Solve_Succeeded"
    np.testing.assert_allclose(a.x, b.x, atol=1e-9)


def test_unloading_a_compiled_library_keeps_the_process_alive(tmp_path):
    """The C's OpenMP loops start runtime threads; when CasADi unloads the library (its last
    Function deleted) the runtime must stay, or its idle threads crash the process at exit.
    Without the pin this crashed in most runs, so three fresh processes must all exit cleanly."""
    import subprocess
    import sys

    script = (
        "import gc, numpy as np, tests.baselines.test_multiphase as t\n"
        "nlp = t._double_integrator(4, 'di_unload', compiled=True)\n"
        "r = nlp.solve(t._guess(nlp, 1.5), np.array([1.0, 1.0]), [0.1, 0.1], [5.0, 5.0])\n"
        "assert r.status == 'Solve_Succeeded', r.status\n"
        "del nlp, r\n"
        "gc.collect()\n"
    )
    # worker threads are what crashes; scripts/test.sh runs the suite with OMP_NUM_THREADS=1
    env = {**os.environ, "GEARSHIFT_CACHE": str(tmp_path), "OMP_NUM_THREADS": "2"}
    for _ in range(3):
        proc = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True)
        assert proc.returncode == 0, proc.stderr.decode()[-2000:]


def test_a_solve_reports_its_progress_every_few_iterations():
    """``progress`` hears iteration 0 (the start: its objective and violation), then every
    PROGRESS_EVERY iterations; the solve's result is the one without a report."""
    from baselines.ocp.nlp import PROGRESS_EVERY

    nlp = _double_integrator(10, "double_integrator", **{"ipopt.tol": 1e-12})
    p, x0 = np.array([1.0, 1.0]), _guess(nlp, 1.5)
    heard: list[tuple[int, float, float]] = []
    res = nlp.solve(x0, p, [0.1, 0.1], [5.0, 5.0], progress=lambda *a: heard.append(a))
    quiet = nlp.solve(x0, p, [0.1, 0.1], [5.0, 5.0])
    assert res.objective == quiet.objective and res.iterations == quiet.iterations
    assert [k for k, _, _ in heard] == list(range(0, res.iterations + 1, PROGRESS_EVERY))
    lbx, ubx = nlp.bounds([0.1, 0.1], [5.0, 5.0])
    assert heard[0][1] == pytest.approx(nlp.objective_at(x0, p), rel=1e-12)
    assert heard[0][2] == pytest.approx(nlp.max_violation(x0, p, lbx, ubx), rel=1e-12)
