"""``gearshift evaluate``: a policy scored against J* on the evaluation protocol."""

from __future__ import annotations

import argparse
import math
from typing import Any

from agents.evaluate import evaluate, load_policy
from agents.protocol import below_jstar
from agents.report import table
from gearshift_cli.common import SHIPPED_JSTAR, stderr, writable
from gearshift_cli.options import Opt, add, values

OPTS = (
    Opt(
        "which",
        flag="--scenarios",
        help="protocol part: all, default, held-out (the up-shift's), downshift, "
        "coasting-upshift, FAMILY-default, FAMILY-held-out or a name",
    ),
    Opt("plots", flag="--no-plots", help="no overlay plots"),
    Opt(
        "jstar_fallback",
        help="where a best-known J* is damaged, score against the single-path J* (each such row "
        "and the summary say so) instead of stopping",
    ),
    # the command flags a missing J* by default: a solve costs minutes
    Opt(
        "solve",
        default=False,
        help="solve a J* missing from the folder into it (up to 6 min each) instead of flagging it",
    ),
)


def register(command: Any) -> None:
    p = command("evaluate", "score a policy against J* on the evaluation protocol")
    p.add_argument(
        "policy",
        help="model path, gains file (gearshift tune), heuristic, ocp-replay, "
        "shrinking-horizon, random",
    )
    add(p, evaluate, OPTS)
    p.add_argument("--out", default=None, help="folder (default out/evaluate/POLICY)")
    p.add_argument(
        "--jstar-cache",
        default=None,
        help="J* folder (default: the shipped results/jstar, else ~/.cache/gearshift/solutions)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the random policy")
    p.add_argument(
        "--trust-pickle",
        action="store_true",
        help="load the pickles of a model folder (rl-zoo3's vecnormalize.pkl, an older run's): "
        "a pickle runs whatever code it holds, so only for folders of someone you trust",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Score a policy on the evaluation protocol against J*."""

    spec = load_policy(args.policy, seed=args.seed, trust_pickle=args.trust_pickle)
    out = writable(args.out or f"out/evaluate/{spec.name}", folder=True)
    folder = args.jstar_cache or (SHIPPED_JSTAR if SHIPPED_JSTAR.is_dir() else None)
    result = evaluate(spec, jstar_folder=folder, out=out, progress=stderr, **values(args, OPTS))
    print(table(result["rows"], result["summary"]))
    print(f"wrote {out}")
    for r in result["rows"]:
        if below_jstar(r):
            print(
                f"gearshift: {r['scenario']}: J {r['J']:.6g} below J* {r['jstar']:.6g}: that J* "
                f"is not the optimum; polish this policy's rollout into a start with "
                f"`gearshift jstar --scenarios {r['scenario']} --from-policy {args.policy}`"
            )
    unscored = [r["scenario"] for r in result["rows"] if not math.isfinite(r["jstar"])]
    if unscored:
        print(
            f"gearshift: {len(unscored)} scenario(s) not scored, no J* in {folder or 'the cache'}:"
            f" {unscored} (--solve solves them, up to 6 min each)"
        )
    return 1 if unscored else 0
