"""Locks that say who holds them.

* ``EntryLock``: a ``filelock.FileLock`` (the kernel's ``flock``: released when its process
  dies) whose holder writes ``<lock>.holder.json`` (pid, host, command, since). A process that
  has waited ``REPORT_AFTER_S`` seconds prints once, on stderr, who holds the lock and since
  when; with a timeout (``timeout=`` or the environment's ``GEARSHIFT_LOCK_TIMEOUT`` seconds) the
  wait ends with a ``LockTimeout`` naming the lock and its holder. By default a wait does not
  end: a solve may hold a lock for minutes.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import socket
import sys
import time
from pathlib import Path
from types import TracebackType
from typing import Any

from filelock import FileLock, Timeout

from .atomic import replacing

__all__ = ["REPORT_AFTER_S", "EntryLock", "LockTimeout"]

REPORT_AFTER_S = 3.0  # a wait this long prints who holds the lock
_POLL_S = 0.25


class LockTimeout(TimeoutError):
    """A lock not acquired within its timeout (the message names the lock and its holder)."""


def _timeout_from_environment() -> float | None:
    text = os.environ.get("GEARSHIFT_LOCK_TIMEOUT", "").strip()
    if not text:
        return None
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0 <= value < math.inf:
        raise ValueError(
            f"GEARSHIFT_LOCK_TIMEOUT={text!r}: a number of seconds >= 0 (unset: no time limit)"
        )
    return value


class EntryLock:
    """A re-entrant file lock that records its holder and reports a long wait (see above)."""

    def __init__(self, path: str | Path, timeout: float | None = None) -> None:
        self.path = Path(path)
        self.holder_file = self.path.with_name(self.path.name + ".holder.json")
        self.timeout = timeout
        self._lock = FileLock(str(self.path))

    @property
    def is_locked(self) -> bool:
        """Whether this process holds the lock."""
        return self._lock.is_locked

    def holder(self) -> str:
        """Who holds the lock, as its holder wrote it (or that it did not)."""
        try:
            h = json.loads(self.holder_file.read_text())
            return f"pid {h['pid']} on {h['host']} since {h['since']} ({h['command']})"
        except (OSError, ValueError, KeyError, TypeError):
            return "a process that left no record"

    def acquire(self, timeout: float | None = None) -> None:
        """Wait for the lock: ``timeout`` seconds (None: this lock's, else the environment's,
        else for ever), saying after ``REPORT_AFTER_S`` who holds it."""
        if self._lock.is_locked:  # re-entered by its holder
            self._lock.acquire()
            return
        limit = next((t for t in (timeout, self.timeout) if t is not None), None)
        limit = _timeout_from_environment() if limit is None else limit
        start, reported = time.monotonic(), False
        while True:
            try:
                self._lock.acquire(timeout=_POLL_S if limit is None else min(_POLL_S, limit))
                break
            except Timeout:
                waited = time.monotonic() - start
                if limit is not None and waited >= limit:
                    raise LockTimeout(
                        f"{self.path} not acquired in {limit:g} s: held by {self.holder()}"
                        " (GEARSHIFT_LOCK_TIMEOUT sets the wait)"
                    ) from None
                if not reported and waited >= REPORT_AFTER_S:
                    print(
                        f"gearshift: waiting for {self.path}, held by {self.holder()}",
                        file=sys.stderr,
                        flush=True,
                    )
                    reported = True
        self._record()

    def _record(self) -> None:
        """The holder record, replaced whole (``atomic.replacing``)."""
        record = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "since": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "command": " ".join(sys.argv)[:200],
        }
        with contextlib.suppress(OSError), replacing(self.holder_file) as tmp:
            tmp.write_bytes((json.dumps(record, indent=2) + "\n").encode())  # unwritten: no matter

    def release(self) -> None:
        """Release one level of the lock."""
        self._lock.release()

    def __enter__(self) -> EntryLock:
        self.acquire()
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> Any:
        self.release()
