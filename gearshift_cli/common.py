"""What every command shares: the repository's shipped folders, argument parsers of the
command line's small languages, progress on stderr, the help formatter."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

from baselines.tune import load_gains

REPOSITORY = Path(__file__).resolve().parents[1]
SHIPPED_JSTAR = REPOSITORY / "results" / "jstar"  # the protocol's J* as the repository ships them


class Defaults(argparse.ArgumentDefaultsHelpFormatter):
    """Defaults in ``--help``, except where there is none to show (None, off switches)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default is None or action.default is False or action.default is True:
            return action.help
        return super()._get_help_string(action)


def scenario_arg(text: str) -> dict[str, Any]:
    """Parse ``key=value,key=value`` or a JSON object into scenario overrides."""
    text = text.strip()
    if text.startswith("{"):
        return dict(json.loads(text))
    out: dict[str, Any] = {}
    for item in filter(None, text.split(",")):
        key, _, value = item.partition("=")
        try:
            out[key.strip()] = float(value)
        except ValueError:
            out[key.strip()] = value.strip()
    return out


def count(minimum: int) -> Any:
    """An argparse type: an int of at least ``minimum`` (a usage error before any work)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an int: {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{value} is below {minimum}")
        return value

    parse.__name__ = f"int >= {minimum}"  # argparse names the type in its message
    return parse


def counts(minimum: int) -> Any:
    """An argparse type: comma-separated ints, each of at least ``minimum``."""
    one = count(minimum)

    def parse(text: str) -> tuple[int, ...]:
        return tuple(one(n) for n in text.split(","))

    parse.__name__ = f"ints >= {minimum}"
    return parse


def json_object(text: str) -> dict[str, Any]:
    """A JSON object given on the command line."""
    value = json.loads(text)
    if not isinstance(value, dict):
        raise ValueError(f"invalid JSON object {text!r}")
    return value


def gains_file(path: str) -> dict[str, Any]:
    """A gains file of ``gearshift tune`` as the dict of its gains."""

    return dataclasses.asdict(load_gains(path))


def writable(path: str | Path, folder: bool = False) -> Path:
    """``path`` (a file, or with ``folder`` a folder) checked writable before any work: its
    folder is created and a probe file written and removed there. A place that cannot be
    written is a one-line error now, not after the solve."""
    path = Path(path)
    where = path if folder else path.parent
    try:
        where.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=where, prefix=".gearshift-probe-"):
            pass
    except OSError as exc:
        raise PermissionError(f"cannot write {path}: {exc.strerror or exc}") from exc
    if not folder and path.is_dir():
        raise IsADirectoryError(f"{path} is a folder; give a file name")
    return path


def stderr(line: str) -> None:
    """Progress of a long command, on stderr (stdout keeps the result)."""
    print(f"  {line}", file=sys.stderr, flush=True)


def outcome(summary: dict[str, Any]) -> str:
    """One line on how a shift ended: failed and why, or completed and how well."""
    if not summary["success"]:
        return f"FAILED: {summary['reason']}"
    if summary.get("within_tolerance", True):
        return "shift completed, every boundary condition within its tolerance"
    return "shift completed; some boundary conditions outside their tolerance (they cost J)"
