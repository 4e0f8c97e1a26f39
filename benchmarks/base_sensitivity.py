"""How far one optimum's TVLQR carries to the scenarios around it: the default shift's J*
driven by its TVLQR (``baselines.tvlqr.TvlqrPolicy``) in scenarios moved along each range,
with the tracking cost or the shift's own as the stage cost, the states as they are or
relative to their scenario (``agents.interpolated.relative_states``), as the base policy uses
them at a pool point's neighbours (``Interpolator`` over a pool of this one point).

    python benchmarks/base_sensitivity.py [--out results/benchmarks/base_sensitivity.json]
"""

from __future__ import annotations

import argparse
import dataclasses

import gymnasium as gym
import numpy as np

import gearshift_env  # noqa: F401
from agents.interpolated import Interpolator, run_base
from agents.pool_data import TEACHER, Pool, unit
from agents.pool_replay import teacher_arrays
from baselines.jstar import jstar
from gearshift_env.infra.codekey import ROOT
from gearshift_env.infra.files import write_json
from gearshift_env.infra.machine import cpu_model
from gearshift_env.model.scenario import Scenario

MOVES = (  # (field, relative change; the grade's in rad)
    ("m_veh", 0.05),
    ("m_veh", 0.2),
    ("grade", 0.001),
    ("grade", 0.005),
    ("backlash_deg", 0.05),
    ("backlash_deg", 0.2),
    ("w_e0", 0.005),
    ("w_e0", 0.02),
)
TEACHERS = {"tracking": {}, "shift": TEACHER}


def one_point_pool(teacher: dict[str, object]) -> Pool:
    """The default shift's optimum and its TVLQR (``teacher``: ``TvlqrPolicy``'s options)."""
    sc = Scenario()
    sol = jstar(sc, ROOT / "results" / "jstar", solve=False)
    if sol is None:
        raise SystemExit("the shipped J* is missing (results/jstar)")
    t = teacher_arrays(sol, sc, teacher)
    return Pool(
        ("default",), (sc,), unit(sc)[None], np.array([sol.objective]),
        np.array([t["replay_J"]]), t["phase"], t["x"][None], t["action"][None], t["gains"][None],
    )  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    rows = []
    print("cost      states    move                 J     completed")
    for cost, teacher in TEACHERS.items():
        pool = one_point_pool(teacher)
        for relative in (False, True):
            base = Interpolator(pool, k=1, relative=relative)
            for field, change in MOVES:
                value = getattr(Scenario(), field)
                moved = value + change if field == "grade" else value * (1.0 + change)
                sc = dataclasses.replace(Scenario(), **{field: moved})
                shift = run_base(gym.make("Gearshift-v0", scenario=dataclasses.asdict(sc)), base)
                row = {"cost": cost, "relative": relative, "field": field, "change": change}
                row |= {"J": float(shift["J"]), "success": bool(shift["success"])}
                rows.append(row)
                states = "relative" if relative else "as they are"
                print(
                    f"{cost:9s} {states:11s} {field:12s} {change:+6.3f}  {row['J']:9.2f}  "
                    f"{row['success']}",
                    flush=True,
                )
    if args.out:
        write_json(args.out, {"cpu": cpu_model(), "jstar_default": float(pool.objective[0]),
                              "rows": rows})  # fmt: skip


if __name__ == "__main__":
    main()
