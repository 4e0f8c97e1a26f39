"""Step convergence of the episode cost: the same shift driven at finer RK4 substeps.

Each policy drives the default scenario in ``Gearshift-v0`` with the RK4 substeps of
``model.integrate`` (h_max, h_lash) divided by 1, 2, 4, 8 and 16; the controls stay on the 4 ms
env grid (first-order hold), so what changes is only the integration of the states and the
quadrature of the jerk (eq. 24). Printed per phase: the jerk; per run: J, fuel and the
largest end-condition miss (in tolerances). The policies: the optimum (J* replayed open loop),
the heuristic controller and a shipped agent.

    python benchmarks/step_convergence.py [--agent results/agents/ppo-residual-tuned-reach0.4-2h-s0]
        [--jstar-cache results/jstar] [--out results/benchmarks/step_convergence.json]
"""

from __future__ import annotations

import argparse
from typing import Any

import gymnasium as gym

from agents.evaluate import load_policy, run_episode
from baselines.jstar import jstar
from gearshift_env.infra.files import write_json
from gearshift_env.model.integrate import H_LASH, H_MAX
from gearshift_env.model.phases import PHASES

FACTORS = (1, 2, 4, 8, 16)


def _drive(spec: Any, optimum: Any, factor: int) -> dict[str, Any]:
    # the reference simulator: the compiled kernel unrolls the substeps of a step into C
    env = gym.make(
        "Gearshift-v0", h_max=H_MAX / factor, h_lash=H_LASH / factor, backend="reference"
    )
    ep = run_episode(env, spec.make(env, optimum))
    s = ep.summary
    return {
        "factor": factor,
        "h_max": H_MAX / factor,
        "h_lash": H_LASH / factor,
        "J": s["J"],
        "jerk": s["jerk"],
        "fuel_g": ep.kpis["fuel_g"],
        "jerk_by_phase": {k: v["jerk"] for k, v in s["phases"].items()},
        "worst_miss_tol": ep.kpis["worst_boundary_miss"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--agent", default="results/agents/ppo-residual-tuned-reach0.4-2h-s0")
    ap.add_argument("--jstar-cache", default="results/jstar")
    ap.add_argument("--out", default="results/benchmarks/step_convergence.json")
    args = ap.parse_args()
    optimum = jstar(folder=args.jstar_cache)
    if optimum is None or not optimum.stats.success:
        status = "not solved" if optimum is None else optimum.stats.status
        raise SystemExit(f"J* of the default scenario in {args.jstar_cache}: {status}")
    result: dict[str, Any] = {}
    for name in ("ocp-replay", "heuristic", args.agent):
        spec = load_policy(name)
        result[spec.name] = [_drive(spec, optimum, f) for f in FACTORS]
    write_json(args.out, result, indent=1)
    labels = [spec.label for spec in PHASES]
    print("| policy | substeps / | J | jerk | " + " | ".join(labels) + " | fuel g | worst miss |")
    print("|---|---:|---:|---:|" + "---:|" * len(labels) + "---:|---:|")
    for name, rows in result.items():
        for r in rows:
            by_phase = " | ".join(f"{r['jerk_by_phase'][k]:.4g}" for k in labels)
            print(
                f"| {name} | {r['factor']} | {r['J']:.4g} | {r['jerk']:.4g} | {by_phase} | "
                f"{r['fuel_g']:.5f} | {r['worst_miss_tol']:.3g} |"
            )


if __name__ == "__main__":
    main()
