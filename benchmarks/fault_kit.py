"""What the fault-injection script's faults share: a fault's outcome row, a private cache's
environment, running code in another process, damaging a file, watching processes, a scratch
folder (``benchmarks/faults.py``)."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PYTHON = sys.executable


@dataclass
class Row:
    """One fault's outcome."""

    fault: str
    survived: bool
    data_lost: int  # finished results that are missing or changed afterwards
    note: str  # what was observed
    silent: int = 0  # results that changed with exit 0 and no word of why
    seconds: float = 0.0
    injected: str = ""  # how the fault was made (from its ``Fault``)
    expected: str = ""  # what should happen


@dataclass(frozen=True)
class Fault:
    """A fault: the function that injects and scores it, and its two descriptions."""

    run: Callable[[Path], Row]
    injected: str
    expected: str


def user_env(**extra: str) -> dict[str, str]:
    """The user's environment (its warm kernel cache: for faults that damage no cache entry)."""
    env = {**os.environ, "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1", **extra}
    env.setdefault("GEARSHIFT_NLP_OPT", "-O0")
    return env


def gearshift(*args: str, **extra: str) -> subprocess.CompletedProcess:
    """``gearshift ARGS`` in the user's environment (``extra``: variables to set)."""
    cmd = [PYTHON, "-m", "gearshift_cli", *args]
    return subprocess.run(
        cmd, cwd=ROOT, env=user_env(**extra), capture_output=True, text=True, timeout=900
    )


def one_line_refusal(done: subprocess.CompletedProcess, text: str) -> bool:
    """Exit 2 with ``text`` in a stderr of one line (no traceback, no usage)."""
    return (
        done.returncode == 2 and text in done.stderr and len(done.stderr.strip().split("\n")) == 1
    )


def env_for(cache: Path, **extra: str) -> dict[str, str]:
    env = {**os.environ, "GEARSHIFT_CACHE": str(cache), "MPLBACKEND": "Agg"}
    env.setdefault("OMP_NUM_THREADS", "1")
    env.setdefault("GEARSHIFT_NLP_OPT", "-O0")  # faults need the library, not its speed
    env.update(extra)
    return env


def py(code: str, cache: Path, cwd: Path, **extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [PYTHON, "-c", textwrap.dedent(code)],
        cwd=cwd,
        env=env_for(cache, **extra),
        capture_output=True,
        text=True,
        timeout=1800,
    )


def counting_compiler(folder: Path) -> tuple[Path, Path]:
    """A ``CC`` that logs each call and runs gcc: (the script, its log)."""
    log = folder / "cc.log"
    cc = folder / "cc"
    cc.write_text(f'#!/bin/sh\necho "$$" >> "{log}"\nexec gcc "$@"\n')
    cc.chmod(0o755)
    return cc, log


def calls(log: Path) -> int:
    return len(log.read_text().splitlines()) if log.exists() else 0


def leftovers(cache: Path) -> list[str]:
    """Temporaries and build folders anywhere in the cache."""
    return sorted(
        str(p.relative_to(cache))
        for p in cache.rglob("*")
        if p.name.endswith(".tmp") or p.name.startswith(".build-")
    )


def processes(pattern: str) -> list[int]:
    out = subprocess.run(["pgrep", "-f", pattern], capture_output=True, text=True).stdout
    return [int(pid) for pid in out.split()]


def damage(path: Path, how: str) -> None:
    data = bytearray(path.read_bytes())
    if how == "truncated":
        path.write_bytes(bytes(data[: len(data) // 2]))
    else:  # altered: flip one byte in the middle (constants, code)
        data[len(data) // 2] ^= 0x10
        path.write_bytes(bytes(data))


def kill_when(proc: subprocess.Popen, pattern: str, timeout: float) -> bool:
    t_end = time.time() + timeout
    while time.time() < t_end:
        if processes(pattern):
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
            return True
        time.sleep(0.2)
    return False


@contextlib.contextmanager
def scratch() -> Iterator[Path]:
    with tempfile.TemporaryDirectory(prefix="gearshift-faults-") as tmp:
        yield Path(tmp)


def table(rows: list[Row]) -> str:
    """The fault table (Markdown), its two counts below it."""
    lines = [
        "| fault | how injected | expected | observed | survived | data lost | changed silently |",
        "|---|---|---|---|---|---:|---:|",
    ]
    lines += [
        f"| {r.fault} | {r.injected} | {r.expected} | {r.note} | "
        f"{'yes' if r.survived else 'NO'} | {r.data_lost} | {r.silent} |"
        for r in rows
    ]
    lost, silent = sum(r.data_lost for r in rows), sum(r.silent for r in rows)
    survived = sum(r.survived for r in rows)
    lines += ["", f"survived: {survived} of {len(rows)}; data lost: {lost}; "
              f"results changed silently: {silent}"]  # fmt: skip
    return "\n".join(lines)
