"""``gearshift bench``: the env's throughput against peers measured in the same run."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from gearshift_cli.bench import run as bench
from gearshift_cli.bench import table
from gearshift_cli.common import count, counts, stderr, writable
from gearshift_cli.options import Opt, add, values
from gearshift_env.infra.files import write_json

OPTS = (
    Opt(
        "sizes",
        parse=counts(1),
        metavar="N,N,...",
        help="batch sizes N",
    ),
    Opt("shifts", parse=count(1), help="shifts per single-env run"),
    Opt("repeat", parse=count(1), help="best of this many runs"),
    Opt("sb3", flag="--no-sb3", help="skip the SB3 frames/s runs"),
)


def register(command: Any) -> None:
    p = command("bench", "env throughput against Pendulum, CartPole, SyncVectorEnv")
    add(p, bench, OPTS)
    p.add_argument("--out", default="out/bench/throughput.json", help="JSON file")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Env throughput against peers measured in the same run; table + JSON."""

    if args.out:
        writable(args.out)
    result = bench(progress=stderr, **values(args, OPTS))
    print(table(result))
    if args.out:  # its folder made by writable() above
        out = Path(args.out)
        write_json(out, result)
        print(f"wrote {out}")
    return 0
