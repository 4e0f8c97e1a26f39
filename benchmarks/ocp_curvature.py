"""Where the problem is not convex: the reduced Hessian at a KKT point of the solve ladder.

Solves a problem of the default scenario by the solve ladder (``solve_robust``, the polish's
exact Hessian at the end), then takes the exact Hessian of the Lagrangian at the returned point
and multipliers, projects it onto the null space of the active constraints (the equalities, the
inequality rows within 1e-4 of their bound, the variables at a bound or fixed) and reports its
spectrum: how many eigenvalues are negative and, for the most negative ones, which phase and
which state or control their eigenvectors live in. A second-order minimum has none; the
negative directions are where IPOPT has to regularise its Newton steps, and why a
``Solve_Succeeded`` point may not be verified.

``--solution FILE`` takes a stored optimum instead (e.g. a shipped J*,
``results/jstar/jstar-best-*.npz``): its point and multipliers, on its own problem.

    OMP_NUM_THREADS=1 python benchmarks/ocp_curvature.py [--problem min-jerk-fuel]
        [--solution FILE] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from baselines.ocp import OcpOptions, ShiftOcp, load_solution, solve_robust
from gearshift_env.infra.files import write_json
from gearshift_env.model.state import CONTROL_NAMES, N_U, N_Z, STATE_NAMES

_Z_NAMES = (*STATE_NAMES, "m_fuel")


def _share(v: np.ndarray, ocp: ShiftOcp) -> dict[str, float]:
    """Squared weight of a unit vector per (phase, variable), the shares above 3 %."""
    out: dict[str, float] = {}
    w = v**2
    for spec, lay in zip(ocp.options.grid.specs, ocp.nlp.layout, strict=True):
        z = w[lay.z].reshape(lay.n + 1, N_Z).sum(axis=0)
        u = w[lay.u].reshape(lay.n + 1, N_U).sum(axis=0)
        for name, share in (*zip(_Z_NAMES, z, strict=True), *zip(CONTROL_NAMES, u, strict=True)):
            if share > 0.03:
                out[f"{spec.label}: {name}"] = round(float(share), 3)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="results/benchmarks/ocp_curvature.json")
    ap.add_argument("--problem", default="min-jerk-fuel")
    ap.add_argument("--solution", default=None, help="a stored optimum instead of a solve")
    ap.add_argument("--show", type=int, default=12, help="most negative eigenvalues to report")
    args = ap.parse_args()
    t0 = time.perf_counter()
    if args.solution:
        sol = load_solution(args.solution)
        ocp = ShiftOcp(sol.params, sol.scenario, sol.options)
    else:
        ocp = ShiftOcp(options=OcpOptions(problem=args.problem))
        sol = solve_robust(ocp)
    x, lam_g = sol.raw["x"], sol.raw["lam_g"]
    nlp = ocp.nlp
    hess = np.asarray(nlp.hessian_at(x, ocp.p, 1.0, lam_g, "exact").full())  # type: ignore[attr-defined]
    hess = hess + hess.T - np.diag(np.diag(hess))  # the upper triangle, mirrored
    jac = np.asarray(nlp.jacobian_at(x, ocp.p).full())
    g = nlp.constraints_at(x, ocp.p)
    lbx, ubx = nlp.bounds(ocp.t_lo, ocp.t_hi)
    slack = np.minimum(nlp.ubg - g, g - nlp.lbg)
    rows = (nlp.lbg == nlp.ubg) | (slack < 1e-4)
    at_bound = (lbx == ubx) | (np.minimum(x - lbx, ubx - x) < 1e-6)
    active = np.vstack([jac[rows], np.eye(len(x))[at_bound]])
    _, sv, vt = np.linalg.svd(active, full_matrices=True)
    rank = int((sv > 1e-9 * sv[0]).sum())
    null = vt[rank:].T
    eig, vec = np.linalg.eigh(null.T @ hess @ null)
    negative = [
        {"eigenvalue": float(eig[k]), "where": _share(null @ vec[:, k], ocp)}
        for k in range(min(args.show, int((eig < 0).sum())))
    ]
    result = {
        "point": {
            "problem": ocp.options.problem,
            "solution": Path(args.solution).name if args.solution else None,
            "status": sol.stats.status,
            "verified": sol.stats.verified,
            "iterations": sol.meta["total_iterations"],
            "objective": sol.objective,
            "stationarity": sol.stats.stationarity,
        },
        "active_rows": int(rows.sum()),
        "active_bounds": int(at_bound.sum()),
        "rank": rank,
        "reduced_dimension": int(null.shape[1]),
        "negative_eigenvalues": int((eig < -1e-8).sum()),
        "near_zero_eigenvalues": int((np.abs(eig) <= 1e-8).sum()),
        "smallest_positive": float(eig[eig > 1e-8].min(initial=np.inf)),
        "largest_eigenvalue": float(eig[-1]),
        "most_negative": negative,
        "wall_time": time.perf_counter() - t0,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    write_json(args.out, result, indent=1)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
