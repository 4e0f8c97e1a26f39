"""Where the jerk problem is not convex: the reduced Hessian at a min-jerk KKT point.

Solves the default min-jerk problem from the heuristic guess at IPOPT's own objective scale
(the first pass of ``solve_robust``), then takes the Hessian of the Lagrangian at the returned
point and multipliers, projects it onto the null space of the active constraints (the
equalities, the inequality rows within 1e-4 of their bound, the variables at a bound or fixed)
and reports its spectrum: how many eigenvalues are negative and, for the most negative ones,
which phase and which state or control their eigenvectors live in. A second-order minimum has
none; the negative directions are where IPOPT has to regularise its Newton steps.

    OMP_NUM_THREADS=1 python benchmarks/ocp_curvature.py [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from baselines.ocp import ADAPTIVE, ShiftOcp, heuristic_guess
from gearshift_env.files import write_json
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
    ap.add_argument("--show", type=int, default=12, help="most negative eigenvalues to report")
    args = ap.parse_args()
    t0 = time.perf_counter()
    ocp = ShiftOcp()
    sol = ocp.solve(heuristic_guess(ocp), extra=ADAPTIVE, loose=True)
    x, lam_g = sol.raw["x"], sol.raw["lam_g"]
    solver, nlp = ocp.nlp.solver(), ocp.nlp
    hess = np.asarray(solver.get_function("nlp_hess_l")(x, ocp.p, 1.0, lam_g).full())
    hess = hess + hess.T - np.diag(np.diag(hess))  # IPOPT is handed the upper triangle
    jac = np.asarray(solver.get_function("nlp_jac_g")(x, ocp.p)[1].full())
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
            "status": sol.stats.status,
            "iterations": sol.stats.iterations,
            "objective": sol.objective,
            "stationarity": sol.stats.stationarity,
        },
        "active_rows": int(rows.sum()),
        "active_bounds": int(at_bound.sum()),
        "rank": rank,
        "reduced_dimension": int(null.shape[1]),
        "negative_eigenvalues": int((eig < -1e-8).sum()),
        "largest_eigenvalue": float(eig[-1]),
        "most_negative": negative,
        "wall_time": time.perf_counter() - t0,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    write_json(args.out, result, indent=1)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
