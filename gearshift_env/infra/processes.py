"""Who a writer is, and whether it is gone.

A writer (of a temporary file, a build folder, a lock's holder record) is named by its PID
*and* its PID namespace (``owner``: a container sharing the cache has PIDs of its own).
``is_dead`` judges a writer of this namespace by its PID, and one of another namespace, whose
PID means nothing here, dead only when its file has not changed for ``FOREIGN_STALE_S``.
"""

from __future__ import annotations

import hashlib
import os
import socket
import time
from pathlib import Path

__all__ = ["FOREIGN_STALE_S", "NAMESPACE", "is_dead", "owner", "pid_alive"]

FOREIGN_STALE_S = 24 * 3600.0  # a temporary of another PID namespace untouched this long is dead


def _namespace() -> str:
    """This process's PID namespace, short: the host and the namespace's inode."""
    try:
        ns = os.readlink("/proc/self/ns/pid")
    except OSError:  # no /proc (not Linux): the host alone
        ns = ""
    return hashlib.sha256(f"{socket.gethostname()}|{ns}".encode()).hexdigest()[:8]


NAMESPACE = _namespace()


def owner() -> str:
    """This process as the writer of a temporary: ``<namespace>-<pid>``."""
    return f"{NAMESPACE}-{os.getpid()}"


def pid_alive(pid: int) -> bool:
    """Whether a process of this PID namespace runs as ``pid``."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def is_dead(writer: str, path: Path) -> bool:
    """Whether the writer ``writer`` (an ``owner()``, or a bare PID of an older release) of
    ``path`` is gone: by its PID in this namespace, by the file's age in another."""
    namespace, _, pid = writer.rpartition("-")
    if not pid.isdigit():
        return False
    if namespace and namespace != NAMESPACE:
        try:
            return time.time() - path.stat().st_mtime > FOREIGN_STALE_S
        except OSError:
            return False
    return not pid_alive(int(pid))
