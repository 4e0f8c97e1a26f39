"""``gearshift pool``: the pool of optima over the training range (``agents.pool``); the base
policy interpolated from it, scored at each point from the others (``agents.interpolated``)."""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from collections import Counter
from typing import Any

from agents.config import PoolDaggerConfig
from agents.interpolated import leave_one_out
from agents.plots import pool_figure
from agents.pool import N_TRAINING, build_pool, neighbour_of, pool_points, stored_rows
from agents.pool_data import load_pool
from agents.report import write_csv
from gearshift_cli.common import count, writable
from gearshift_cli.options import Opt, add, values
from gearshift_env.infra.files import write_json

OPTS = (
    Opt("cpus", flag="--jobs", parse=count(1), help="CPUs of the embedded Ray (default: all)"),
    Opt("address", help="Ray cluster to run on: auto or HOST:PORT (default: local)"),
)
DAGGER_OPTS = tuple(
    Opt(name)
    for name in (
        "rounds",
        "beta",
        "reach",
        "noise",
        "noise_tau",
        "smooth",
        "validation",
        "updates",
        "batch",
        "learning_rate",
        "seed",
    )
)
POINTS_FILE = "points.csv"  # a row per point: its solves, what was kept
LOO_FILE = "leave-one-out.csv"  # a row per kept point: the base policy from the others
SUMMARY_FILE = "summary.json"
FIGURE_FILE = "pool.png"


def register(command: Any) -> None:

    p = command("pool", "the pool of optima over the training range, by continuation (resumable)")
    p.add_argument("--out", default="out/pool", help="the pool's folder: its entries and tables")
    p.add_argument(
        "--solutions", default=None, help="folder of the cached solves (default ~/.cache)"
    )
    p.add_argument("--training", type=count(1), default=N_TRAINING, help="training-pool draws")
    add(p, build_pool, OPTS)
    p.add_argument(
        "--smooth",
        type=count(0),
        default=0,
        help="then N rounds continuing again each point whose nearest neighbours hold a far "
        "lower optimum, from the lowest of them (default: 0)",
    )
    p.add_argument(
        "--no-cold",
        dest="cold",
        action="store_false",
        help="continuation only (no solve from the heuristic guess per point)",
    )
    p.add_argument(
        "--report",
        action="store_true",
        help="solve nothing: the tables (and --leave-one-out) of the entries the folder holds",
    )
    p.add_argument(
        "--leave-one-out",
        action="store_true",
        help="then score the interpolated base policy at each point from the others",
    )
    p.set_defaults(func=run)

    d = command(
        "pool-dagger", "DAgger on the residual of the pool's base policy (agents.pool_dagger)"
    )
    add(d, PoolDaggerConfig, DAGGER_OPTS)
    d.add_argument("--pool", default="results/pool", help="the pool's folder (gearshift pool)")
    d.add_argument("--out", default="out/pool-dagger", help="folder of the learner and its rounds")
    d.set_defaults(func=run_dagger)


def run_dagger(args: argparse.Namespace) -> int:
    """DAgger rounds over the pool's training points; the best round's learner into --out."""
    # lazy: the rl extra (torch, SB3): only this command needs it
    from agents.pool_dagger import pool_dagger, save_run

    config = PoolDaggerConfig(**values(args, DAGGER_OPTS))
    out = writable(args.out, folder=True)
    pool = load_pool(args.pool)
    t0 = time.perf_counter()
    learner, history, names = pool_dagger(pool, config, progress=_print_round)
    save_run(out, learner, config, args.pool, history, names, time.perf_counter() - t0)
    print(f"wrote {out} (gearshift evaluate {out} scores it)")
    return 0


def _print_round(row: dict[str, Any]) -> None:
    what = "the base alone" if row["round"] < 0 else f"round {row['round']}"
    print(
        f"{what}: {row['samples']} samples; validation: mean gap "
        f"{100 * row['val_mean_gap']:+.1f} %, {100 * row['val_success']:.0f} % completed, "
        f"loss {row['val_loss']:.3g}",
        flush=True,
    )


def run(args: argparse.Namespace) -> int:
    """Build (or resume) the pool; write its tables; with --leave-one-out score the base."""

    if args.training < 0:
        raise ValueError(f"invalid --training {args.training}: must be >= 0")
    out = writable(args.out, folder=True)
    points = pool_points(args.training)
    if args.report:
        rows = stored_rows(out)
    else:
        print(f"{len(points)} points into {out}; progress per point (solves are cached)")
        rows = build_pool(
            out,
            points,
            args.solutions,
            cold=args.cold,
            smooth=args.smooth,
            progress=lambda line: print(line, flush=True),
            **values(args, OPTS),
        )
    write_csv(out / POINTS_FILE, [_flat(r) for r in rows])
    kept = [r for r in rows if r.get("kept")]
    modes = [t["in_mode"] for r in rows for t in r.get("tried", {}).values()]
    summary: dict[str, Any] = {
        "points": len(points),
        "solved": len(rows),
        "cold_starts": sum("cold" in r.get("tried", {}) for r in rows),
        "solves_in_the_mode": sum(modes) / max(1, len(modes)),
        "kept": len(kept),
        "kept_from": dict(Counter(_kind(r["kept"]) for r in kept)),
        "continued_from": dict(Counter(r.get("continued_from") for r in rows)),
        "solve_hours": sum(r.get("wall_time", 0.0) for r in rows) / 3600,
    }
    if args.leave_one_out:
        pool = load_pool(out)
        loo = leave_one_out(pool)
        write_csv(out / LOO_FILE, loo)
        summary["leave_one_out"] = {
            "success": sum(r["success"] for r in loo) / len(loo),
            **_spread("gap", [r["gap"] for r in loo]),
            **_spread(
                "jstar_error",
                [abs(r["jstar_interpolated"] / r["jstar"] - 1) for r in loo],
            ),
            **_spread("action_error", [r["action_error"] for r in loo]),
        }
        pool_figure(pool, loo, out / FIGURE_FILE)
    write_json(out / SUMMARY_FILE, summary)
    print(json.dumps(summary, indent=1))
    return 0 if len(kept) == len(rows) or args.report else 1


def _spread(name: str, values: list[float]) -> dict[str, float]:
    """Mean, median and largest of ``values``, keyed ``name_mean`` and so on."""
    return {
        f"{name}_mean": statistics.fmean(values),
        f"{name}_median": statistics.median(values),
        f"{name}_max": max(values),
    }


def _kind(kind: str) -> str:
    """A kept or tried solve's kind, the continuations from neighbours as one."""

    return kind if neighbour_of(kind) is None else "from a neighbour"


def _flat(row: dict[str, Any]) -> dict[str, Any]:
    """A point's summary as one CSV row (its solves' columns prefixed by their kind)."""

    out = {k: v for k, v in row.items() if k not in ("tried", "scenario")}
    for field, value in row.get("scenario", {}).items():
        if isinstance(value, float):
            out[field] = value
    neighbours = [k for k in row.get("tried", {}) if _kind(k) != k]
    for kind, tried in row.get("tried", {}).items():
        if kind in neighbours:  # one column set per continuation from a neighbour
            column = f"{_kind(kind)} {neighbours.index(kind) + 1}"
            out[f"{column}_name"], kind = neighbour_of(kind), column
        out.update({f"{kind}_{k}": v for k, v in tried.items()})
    return {
        k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in out.items()
    }


__all__ = ["LOO_FILE", "POINTS_FILE", "SUMMARY_FILE", "register", "run"]
