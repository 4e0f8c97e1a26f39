"""``gearshift verify``: the shipped results checked against their manifest."""

from __future__ import annotations

import argparse
from typing import Any

from gearshift_cli.common import REPOSITORY
from gearshift_env.infra.manifest import rewrite, verify


def register(command: Any) -> None:
    p = command("verify", "check shipped results against their manifest (results/SHA256SUMS)")
    p.add_argument(
        "folder",
        nargs="?",
        default=str(REPOSITORY / "results"),
        help="a folder of shipped results (default: the repository's results/)",
    )
    p.add_argument(
        "--record",
        action="store_true",
        help="after a deliberate change by hand: make the manifest list the files as they are",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Exit 0 if every file is the one the manifest lists, else 1 with each one named."""

    if args.record:
        changed = rewrite(args.folder)
        for problem in changed:
            print(f"recorded {problem}")
        print(f"the manifest lists {args.folder} as it is ({len(changed)} change(s))")
        return 0
    problems = verify(args.folder)
    for problem in problems:
        print(problem)
    if problems:
        print(
            f"gearshift: {len(problems)} file(s) differ from the manifest: restore them "
            "(`git checkout -- FILE`), or record a deliberate change (`gearshift verify --record`)"
        )
        return 1
    print(f"{args.folder}: every file is the one the manifest lists")
    return 0
