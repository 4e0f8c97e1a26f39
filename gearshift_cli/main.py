"""The ``gearshift`` command: every job of the project, each a sub-command (``--help`` of each;
the commands live in ``gearshift_cli.commands``, their options come from the configuration's
dataclasses through ``gearshift_cli.options``).

Exit codes: 0 success; 1 a failed solve or evaluation (reported as such); 2 a usage or input
error (one line on stderr, no traceback); 130 interrupted (Ctrl-C, SIGTERM).
"""

from __future__ import annotations

import argparse
import sys

from gearshift_cli.commands import (
    bench,
    dagger,
    evaluate,
    jstar,
    ocp,
    pool,
    simulate,
    train,
    verify,
)
from gearshift_cli.common import Defaults
from gearshift_env import __version__

DESCRIPTION = """gearshift: a Gymnasium env of an engine-controlled truck gearshift with
driveline backlash, and the optimal-control solution of the same problem as the yardstick.

exit codes: 0 success, 1 a failed solve or evaluation, 2 a usage or input error, 130 interrupted
"""


def _parser() -> argparse.ArgumentParser:

    parser = argparse.ArgumentParser(
        prog="gearshift", description=DESCRIPTION, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--version", action="version", version=f"gearshift {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, text: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=text, description=text, formatter_class=Defaults)

    for module in (simulate, ocp, bench, train, dagger, pool, jstar, evaluate, verify):
        module.register(command)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``gearshift`` console script."""
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (
        ValueError,
        FileNotFoundError,
        IsADirectoryError,
        PermissionError,
        ConnectionError,
    ) as exc:
        print(f"gearshift: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except (RuntimeError, TimeoutError) as exc:  # a failed build (its compiler's message), a lock
        print(f"gearshift: failed: {str(exc).strip()}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("gearshift: interrupted", file=sys.stderr)
        return 130


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    first = text.splitlines()[0]
    return first if first == text else f"{first} (...)"


if __name__ == "__main__":
    raise SystemExit(main())
