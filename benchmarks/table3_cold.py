"""Table 3 from an empty cache, as on a machine that has never solved it: the README's command,
``gearshift reproduce``, with its default plan, in a fresh cache (``GEARSHIFT_CACHE`` a new
folder: the compiled NLPs are built again), each cell of its ``table3.csv`` against the committed
``results/reproduce/table3.csv``; with ``--runs 2`` twice, the two tables compared byte for byte.

J*'s folder is a copy of the shipped ``results/jstar`` per run, so that a lower optimum of J*'s
problem found on the way moves the copy's J* (reported) and not the checkout's. A run whose
optima are lower than the shipped ones ends at another table: the report says so, and shipping
it is ``gearshift reproduce --out results/reproduce`` (README, "Commands").

    python benchmarks/table3_cold.py [--runs 2] [--work /tmp/table3-cold] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from baselines.jstar import jstar
from baselines.table3 import JERK_ONLY, SHIPPED, shipped
from gearshift_env.infra.codekey import ROOT
from gearshift_env.infra.files import write_json
from gearshift_env.infra.machine import cpu_model

COMMITTED = ROOT / "results" / "reproduce" / "table3.csv"
CELL_TOL = 0.2  # [percentage points] the README's promise for a cold run


def cells(path: Path) -> dict[tuple[str, str], float]:
    """Every number of a Table 3 CSV by (phase, column)."""
    with open(path, newline="") as f:
        return {
            (row["phase"], column): float(value)
            for row in csv.DictReader(f)
            for column, value in row.items()
            if column != "phase"
        }


def one_run(work: Path, log: Any) -> dict[str, Any]:
    """``gearshift reproduce`` in an empty cache; its table against the committed one."""
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    shutil.copytree(ROOT / "results" / "jstar", work / "jstar")
    env = {**os.environ, "GEARSHIFT_CACHE": str(work / "cache"), "MPLBACKEND": "Agg"}
    cmd = [sys.executable, "-m", "gearshift_cli", "reproduce", "--out", str(work / "out")]
    cmd += ["--jstar-cache", str(work / "jstar")]
    t0 = time.perf_counter()
    with open(work / "reproduce.log", "w") as out:
        proc = subprocess.run(cmd, env=env, stdout=out, stderr=subprocess.STDOUT, check=False)
    seconds = time.perf_counter() - t0
    ours, committed = cells(work / "out" / "table3.csv"), cells(COMMITTED)
    diffs = {f"{p} / {c}": ours[p, c] - committed[p, c] for p, c in committed}
    worst = max(abs(d) for d in diffs.values())
    served = jstar(None, work / "jstar", solve=False)
    before = jstar(None, ROOT / "results" / "jstar", solve=False)
    ship = shipped(work / "out" / "optima", JERK_ONLY)
    kept = shipped(SHIPPED, JERK_ONLY)
    run = {
        "exit": proc.returncode,
        "seconds": seconds,
        "largest_cell_difference": worst,
        "differences": diffs,
        "jstar_shipped": before.objective if before else None,
        "jstar_after": served.objective if served else None,
        "jerk_only_shipped": kept[0].objective if kept else None,
        "jerk_only_after": ship[0].objective if ship else None,
    }
    log(
        f"  exit {proc.returncode}, {seconds:.0f} s; largest cell difference {worst:.4f} points; "
        f"J* {run['jstar_shipped']:.6g} -> {run['jstar_after']:.6g}; jerk-only "
        f"{run['jerk_only_shipped']:.6g} -> {run['jerk_only_after']:.6g}"
    )
    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=1, help="cold runs, one after the other")
    ap.add_argument("--work", default="/tmp/table3-cold", help="emptied first")
    ap.add_argument("--out", default=None, help="write the report (JSON)")
    args = ap.parse_args()
    if args.runs < 1:
        raise SystemExit(f"invalid --runs {args.runs}: must be >= 1")
    runs = []
    for k in range(args.runs):
        print(f"cold run {k + 1}/{args.runs}", flush=True)
        runs.append(one_run(Path(args.work) / f"run-{k}", lambda s: print(s, flush=True)))
    tables = {(Path(args.work) / f"run-{k}/out/table3.csv").read_bytes() for k in range(args.runs)}
    worst = max(r["largest_cell_difference"] for r in runs)
    lower = any(
        r["jstar_after"] < r["jstar_shipped"] or r["jerk_only_after"] < r["jerk_only_shipped"]
        for r in runs
    )
    report = {
        "cpu": cpu_model(),
        "runs": runs,
        "identical_tables": len(tables) == 1,
        "largest_cell_difference": worst,
        "within_tolerance": worst <= CELL_TOL,
        "lower_optima_found": lower,
    }
    verdict = "the committed table" if worst <= CELL_TOL else "ANOTHER table"
    if lower:
        verdict += " (lower optima found: ship them)"
    print(
        f"{args.runs} cold run(s) on {report['cpu']}: {verdict}, largest cell difference "
        f"{worst:.4f} points (promise {CELL_TOL}); tables identical: {report['identical_tables']}"
    )
    if args.out:
        write_json(args.out, report)
    sys.exit(0 if worst <= CELL_TOL and all(r["exit"] == 0 for r in runs) else 1)


if __name__ == "__main__":
    main()
