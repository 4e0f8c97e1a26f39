"""Table 3 from an empty solution cache, as on a machine that has never solved it: the
shipped optima (``results/reproduce/optima``) and J* as starts, ``--starts`` plan starts of
the jerk-only multistart, the fuel sweep re-solved from the shipped jerk-only best; each
cell against the committed ``results/reproduce/table3.csv``. The trade-off points of Fig. 6
are left out (they do not enter Table 3).

    python benchmarks/table3_cold.py [--cache /tmp/table3-cold] [--starts 2]
"""

from __future__ import annotations

import argparse
import csv
import shutil
import time
from pathlib import Path

from baselines import table3 as T
from baselines.expert import jstar
from baselines.figures import FUEL_WEIGHTS, TABLE3_DELTA, table3_cells
from baselines.reproduce import _solver
from gearshift_env.infra.codekey import ROOT
from gearshift_env.infra.machine import cpu_model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--cache", default="/tmp/table3-cold", help="emptied first")
    ap.add_argument("--starts", type=int, default=2)
    args = ap.parse_args()
    t0 = time.perf_counter()
    cache = Path(args.cache)
    shutil.rmtree(cache, ignore_errors=True)
    solve = _solver(cache, print)
    best_jf = jstar(None, ROOT / "results" / "jstar", solve=False)
    ship, ship_match = T.shipped(T.SHIPPED, T.JERK_ONLY), T.shipped(T.SHIPPED, T.MATCHED)
    if best_jf is None or ship is None or ship_match is None:
        raise SystemExit("no shipped optima: gearshift reproduce --out results/reproduce first")
    warm = {"jstar": best_jf} if ship[1] else {"jstar": best_jf, "shipped": ship[0]}
    kept = ship[0] if ship[1] else None
    best, _ = T.jerk_only_best(solve, cache / "starts", warm, args.starts, 1, print, kept)
    ref, sweep = T.continuation(solve, best, sorted({*FUEL_WEIGHTS, TABLE3_DELTA}), print)
    penalised = min([best_jf, sweep[TABLE3_DELTA]], key=lambda s: s.objective)
    at_match = T.rematched(solve, ref, *ship_match) or T.matched(solve, ref, sweep)
    if at_match is None:
        raise SystemExit("the continuation does not reach the paper's jerk change")
    with open(ROOT / "results" / "reproduce" / "table3.csv") as f:
        committed = {r["phase"]: r for r in csv.DictReader(f)}
    columns = ("d_fuel_pct", "d_jerk_pct", "matched_d_fuel_pct", "matched_d_jerk_pct")
    worst = 0.0
    cells = zip(table3_cells(ref, penalised), table3_cells(ref, at_match[1]), strict=True)
    for (label, fuel, jerk), (_, fuel_m, jerk_m) in cells:
        ours = (fuel, jerk, fuel_m, jerk_m)
        diff = max(abs(v - float(committed[label][c])) for v, c in zip(ours, columns, strict=True))
        worst = max(worst, diff)
        print(f"{label:>18}: " + " ".join(f"{v:+8.3f}" for v in ours) + f"   off by {diff:.4f}")
    print(
        f"largest difference from the committed table {worst:.4f} points; "
        f"{time.perf_counter() - t0:.0f} s on {cpu_model()}"
    )


if __name__ == "__main__":
    main()
