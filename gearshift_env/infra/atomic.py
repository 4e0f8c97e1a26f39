"""Files replaced whole: a reader, a concurrent writer or a kill sees the old file or the new
one, never half of one.

``replacing(path)`` gives a temporary of a unique name beside the target
(``.<name>.<owner>.<random>.tmp``, ``processes.owner``: ``files.sweep`` removes those of dead
writers), flushed and fsynced when the block ends, then renamed over the target, and the folder
fsynced. ``files.atomic`` adds the manifest's record of a shipped file; this module knows
nothing of manifests, so the manifest and the locks write through it too.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import secrets
from collections.abc import Iterator
from pathlib import Path

from .processes import owner

__all__ = ["digest_file", "replacing"]


def _temp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.{owner()}.{secrets.token_hex(4)}.tmp")


def _fsync_folder(folder: Path) -> None:
    with contextlib.suppress(OSError):  # not every file system lets a folder be opened
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def replacing(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` that replaces ``path`` when the block ends without an
    error (its content flushed to disk first); the parent folder is created. The temporary has
    a unique name, so concurrent writers of one target never share it; the last rename wins."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_name(path)
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
        _fsync_folder(path.parent)
    finally:
        tmp.unlink(missing_ok=True)


def digest_file(path: str | Path) -> str:
    """SHA-256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
