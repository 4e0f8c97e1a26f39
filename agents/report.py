"""The evaluation protocol's reports: a policy's summary by scenario group, its Markdown
table and CSV, and the overview of every evaluated policy (the README's agents table)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from gearshift_env.infra.files import atomic
from gearshift_env.infra.manifest import check
from gearshift_env.model.phases import Phase

from .curves import CURVE, read_curve
from .protocol import PROTOCOL, below_jstar, name_prefix


def summarise(policy: str, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The default and the held-out scenarios' scores (of any family: ``default`` and
    ``downshift-default``, ``held-out-3`` and ``downshift-held-out-3``)."""

    def group(role: str) -> dict[str, Any]:
        sel = [
            r
            for r in rows
            if r["scenario"].removeprefix(name_prefix(r.get("family", "upshift"))).startswith(role)
        ]
        scored = [r["gap"] for r in sel if not math.isnan(r["gap"])]
        ran = [r for r in sel if r["success"] is not None]
        return {
            "scenarios": len(sel),
            "scored": len(scored),
            "success_rate": sum(bool(r["success"]) for r in ran) / len(ran) if ran else math.nan,
            "mean_gap": float(np.mean(scored)) if scored else math.nan,
            "flagged": [r["scenario"] for r in sel if math.isnan(r["jstar"])],
            "certified": sum(bool(r.get("jstar_certified")) for r in sel),
            "below_jstar": [r["scenario"] for r in sel if below_jstar(r)],
        }

    return {
        "protocol": PROTOCOL,
        "policy": policy,
        "default": group("default"),
        "held_out": group("held-out"),
    }


def table(rows: list[dict[str, Any]], summary: dict[str, Any]) -> str:
    """A Markdown table of the rows, with the summary underneath."""
    head = (
        "| scenario | success | J | J* | gap | torque | sync | 3a | 3b | of jerk | of fuel "
        "| of misses | duration s | jerk | fuel g | osc. N m |"
    )
    lines = [head, "|" + "---|" * 16]
    for r in rows:
        if r["success"] is None:
            lines.append(
                f"| {r['scenario']} | – | – | unsolved ({r['jstar_status']}) |" + " – |" * 12
            )
            continue
        keys = [p.name.lower() for p in Phase] + ["jerk", "fuel", "misses"]
        parts = [f"{100 * r[f'gap_{k}']:+.0f} %" for k in keys]
        jstar = f"{r['jstar']:.4g}" if math.isfinite(r["jstar"]) else r["jstar_status"]
        if r.get("jstar_fallback"):
            jstar += " (single path: the best known is damaged)"
        elif math.isfinite(r["jstar"]) and not r["jstar_certified"]:
            jstar += " (best known)"
        if not math.isfinite(r["gap"]):
            parts = ["–"] * len(parts)
        gap = f"{100 * r['gap']:+.1f} %" if math.isfinite(r["gap"]) else "–"
        lines.append(
            f"| {r['scenario']} | {'yes' if r['success'] else 'no'} | {r['J']:.4g} | "
            f"{jstar} | {gap} | " + " | ".join(parts) + " | "
            f"{r['duration']:.3f} | {r['jerk']:.3g} | {r['fuel_g']:.3f} | "
            f"{r['torque_oscillation']:.0f} |"
        )
    for key in ("default", "held_out"):
        g = summary[key]
        if not g["scenarios"]:
            continue  # that group was not asked for
        lines.append(
            f"\n{key}: {g['scored']}/{g['scenarios']} scored, success rate "
            f"{100 * g['success_rate']:.0f} %, mean gap {100 * g['mean_gap']:+.1f} % "
            f"(J/J* {multiple(g['mean_gap'])})"
            + (f"; flagged (J* unsolved): {', '.join(g['flagged'])}" if g["flagged"] else "")
            + f"; J* certified for {g['certified']}/{g['scored']}"
            + (f"; BELOW J*: {', '.join(g['below_jstar'])}" if g["below_jstar"] else "")
        )
    return "\n".join(lines) + "\n"


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with atomic(path) as tmp, tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def _pct(x: float | None) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{100 * x:+.1f} %"


def _seed_group(folder: str) -> str | None:
    """The agent a folder ``NAME-sK`` (K a seed) belongs to, or None for one of no seed."""
    name, _, seed = folder.rpartition("-s")
    return name if name and seed.isdigit() else None


def _run_card(agents: str | Path, folder: str) -> dict[str, Any]:
    """The run card of the agent evaluated in ``folder`` (checked; {} where it has none)."""
    card = Path(agents) / folder / "run_card.json"
    return json.loads(check(card).read_text()) if card.exists() else {}


def _minutes(runs: list[dict[str, Any]]) -> str:
    """The runs' training wall times in minutes: one number, or the range."""
    lo, hi = (f(r.get("wall_time_s", math.nan) / 60 for r in runs) for f in (min, max))
    return f"{lo:.0f}" if round(lo) == round(hi) else f"{lo:.0f}-{hi:.0f}"


def overview(root: str | Path, agents: str | Path = "results/agents") -> str:
    """Markdown tables of the policies evaluated under ``root``: one row per policy (its
    ``summary.json`` and rows), then one per agent trained over several seeds (folders
    ``NAME-sK``): the mean gap and its spread (sample standard deviation) over the seeds, the
    success rate, and the training wall time and steps from the run cards under ``agents``."""
    lines = [
        "| policy | default: success | default: J | default: gap | held-out: success "
        "| held-out: scored | held-out: mean gap |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    seeds: dict[str, list[dict[str, Any]]] = {}
    for folder in sorted(p for p in Path(root).iterdir() if (p / "summary.json").exists()):
        s = json.loads(check(folder / "summary.json").read_text())
        with (folder / "results.csv").open() as f:
            default = next(r for r in csv.DictReader(f) if r["scenario"] == "default")
        d, h = s["default"], s["held_out"]
        rate = "–" if not math.isfinite(h["success_rate"]) else f"{100 * h['success_rate']:.0f} %"
        lines.append(
            f"| {s['policy']} | {100 * d['success_rate']:.0f} % | {float(default['J']):.4g} | "
            f"{_pct(d['mean_gap'])} | {rate} | {h['scored']}/{h['scenarios']} | "
            f"{_pct(h['mean_gap'])} |"
        )
        if (name := _seed_group(folder.name)) is not None:
            seeds.setdefault(name, []).append({"summary": s, "run": _run_card(agents, folder.name)})
    groups = {k: v for k, v in seeds.items() if len(v) > 1}
    if groups:
        lines += [
            "",
            "| agent (seeds) | default: gap, mean ± sd | held-out: mean gap, mean ± sd "
            "| success (all) | training per seed |",
            "|---|---:|---:|---:|---:|",
        ]
    for name, runs in groups.items():

        def spread(key: str, runs: list[dict[str, Any]] = runs) -> str:
            x = np.array([r["summary"][key]["mean_gap"] for r in runs], dtype=float)
            if not np.all(np.isfinite(x)):
                return "–"
            return f"{100 * x.mean():+.1f} ± {100 * x.std(ddof=1):.1f} %"

        ok = [r["summary"][k]["success_rate"] for r in runs for k in ("default", "held_out")]
        minutes = _minutes([r["run"] for r in runs])
        steps = max(_decisions(r["run"]) for r in runs)
        lines.append(
            f"| {name} ({len(runs)}) | {spread('default')} | {spread('held_out')} | "
            f"{100 * min(ok):.0f} % (lowest) | {minutes} min, {steps / 1e6:.1f} M learner steps |"
        )
    return "\n".join(lines)


def _decisions(run: dict[str, Any]) -> float:
    """A run's learner steps (decisions): SB3's timesteps, or the JAX learners' env steps over
    the run's decision rate."""
    if "timesteps_done" in run:
        return float(run["timesteps_done"])
    every = run.get("config", {}).get("env_kwargs", {}).get("decision_every", 1)
    return float(run.get("env_steps_done", 0)) / every


# The README's approaches, one row each (every evaluated policy is in docs/agents.md): the
# evaluation folder's name, or a seeds' group's (NAME-sK folders), and how the row reads it.
APPROACHES: tuple[tuple[str, str], ...] = (
    ("ocp-replay", "J\\*'s controls replayed (the yardstick)"),
    ("heuristic-tuned", "heuristic, CMA-ES-tuned gains"),
    ("pool-base", "the pool of optima's base policy"),
    ("ppo-residual-tuned-reach0.4-2h", "residual PPO on the tuned heuristic"),
    ("ppo-residual-pool", "residual PPO on the pool's base"),
    ("jax-ppo", "PPO from scratch, the JAX learner on the twin"),
    ("ppo-scratch", "PPO from scratch, SB3 through rl-zoo3"),
    ("sac-scratch", "SAC from scratch, SB3 through rl-zoo3"),
)


def _round(v: float) -> str:
    """A positive number to three significant figures, with thousands separators."""
    if v < 10:
        return f"{v:.2f}"
    if v < 1000:
        return f"{v:.3g}"
    return f"{round(v, 2 - math.floor(math.log10(v))):,.0f}"


def multiple(gap: float) -> str:
    """A gap as J over J*: x1.23, x46.2, x9,500."""
    return "–" if not math.isfinite(gap) else f"x{_round(1.0 + gap)}"


def approaches(
    root: str | Path,
    agents: str | Path = "results/agents",
    rows: tuple[tuple[str, str], ...] = APPROACHES,
) -> str:
    """The README's table: one row per approach of ``rows`` found under ``root``, its J over J*
    on the default shift and held out (the mean over the held-out scenarios) as the best seed
    and, over several seeds, their mean ± sd; the lowest success rate; the training per seed."""
    lines = [
        "| approach | seeds | default: J/J\\*, best (mean ± sd) | held-out: J/J\\*, best "
        "(mean ± sd) | success | training per seed |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    folders = sorted(p for p in Path(root).iterdir() if (p / "summary.json").exists())
    for name, label in rows:
        mine = [f for f in folders if name in (f.name, _seed_group(f.name))]
        if not mine:
            continue
        runs = [
            (json.loads(check(f / "summary.json").read_text()), _run_card(agents, f.name))
            for f in mine
        ]
        cells = []
        for key in ("default", "held_out"):
            x = np.array([1.0 + r[0][key]["mean_gap"] for r in runs], float)
            best = multiple(float(np.nanmin(x)) - 1.0)
            if len(x) > 1 and np.all(np.isfinite(x)):
                best += f" ({multiple(x.mean() - 1.0)} ± {_round(x.std(ddof=1))})"
            cells.append(best)
        ok = min(r[0][k]["success_rate"] for r in runs for k in ("default", "held_out"))
        timed = all(math.isfinite(r[1].get("wall_time_s", math.nan)) for r in runs)
        train = f"{_minutes([r[1] for r in runs])} min" if timed else "–"
        lines.append(
            f"| {label} | {len(runs)} | {cells[0]} | {cells[1]} | {100 * ok:.0f} % | {train} |"
        )
    return "\n".join(lines)


def learning_table(root: str | Path) -> str:
    """A Markdown table of the training runs under ``root`` (folders holding a run's
    ``learning_curve.csv`` and ``run_card.json`` and its evaluation's ``summary.json``): the
    env steps and wall time, the env steps by which the training episodes first completed 90 %
    of shifts, the last report's training success and median J, and the protocol's scores."""

    lines = [
        "| run | env steps | wall time | training success ≥ 90 % at | training: success, "
        "median J | default: success, J | held-out: success, mean J |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for folder in sorted(p for p in Path(root).iterdir() if (p / CURVE).exists()):
        rows = read_curve(check(folder / CURVE))
        card = json.loads(check(folder / "run_card.json").read_text())
        s = json.loads(check(folder / "summary.json").read_text())
        first = next((r["env_steps"] for r in rows if r["success_rate"] >= 0.9), None)
        reached = "not reached" if first is None else f"{first / 1e6:.1f} M"
        last = rows[-1]
        d, h = s["default"], s["held_out"]
        lines.append(
            f"| {folder.name} | {last['env_steps'] / 1e6:.1f} M | "
            f"{card.get('wall_time_s', math.nan) / 60:.0f} min | {reached} | "
            f"{100 * last['success_rate']:.0f} %, {last['J_median']:.3g} | "
            f"{100 * d['success_rate']:.0f} %, {_times(d['mean_gap'])} | "
            f"{100 * h['success_rate']:.0f} %, {_times(h['mean_gap'])} |"
        )
    return "\n".join(lines)


def _times(gap: float) -> str:
    """A gap as the share of J* it adds (+x %), or, beyond +1000 %, as J over J* (x J*)."""
    if not math.isfinite(gap) or gap <= 10.0:
        return _pct(gap)
    return f"{1.0 + gap:.3g} J*"
