"""The store: how every cache entry and result file is written, checked, locked and built.

* **Writes** (``atomic``, ``write_bytes``, ``write_text``, ``write_json``): a temporary file of
  a unique name in the target's folder, flushed and fsynced, then renamed over the target (and
  the folder fsynced), so that a reader, a concurrent writer or a kill sees the old file or the
  new one, never half of one. A writer that appends its own suffix to a path (NumPy's ``.npz``,
  SB3's ``.zip``) is given an open file instead of a path.
* **Entries** (``Store``): a cache entry is a file with a sidecar ``<name>.sha256.json`` recording
  its SHA-256, its size and the key it was made for. ``Store.load`` checks both before the file
  is used (before ``dlopen`` for a library); a corrupt, truncated or foreign entry is reported
  by its path, moved aside as ``<name>.corrupt-<time>`` and treated as missing, so that the
  caller rebuilds or re-solves it (in a folder of shipped results, an error instead: nothing
  shipped is moved or rebuilt by a read). ``Store.get`` does that under the entry's lock.
  The sidecar detects damage (a truncated, zeroed or flipped file), not tampering: whoever can
  write the cache can write a matching sidecar (shipped results have ``infra.manifest``).
* **Locks** (``Store.lock``): one ``infra.locks.EntryLock`` per entry under ``<root>/.locks``:
  one process builds an entry while the others wait for it and then reuse it. The lock is the
  kernel's ``flock``, released when its process dies, so a lock of a dead process is broken; a
  long wait names the holder, ``GEARSHIFT_LOCK_TIMEOUT`` bounds it.
* **Builds** (``run_build``): a compiler runs in a process group of its own, watched by a small
  process that kills the group when its parent dies (a ``kill -9`` of the parent leaves no
  compiler running); the temporaries of dead processes (``.<name>.<owner>.<tag>.tmp`` files and
  ``.build-<owner>-*`` folders, the owner a PID and its PID namespace, ``infra.processes.owner``)
  are removed by ``sweep``, which every ``Store`` runs on its folder once per process.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import IO, Any, Literal, TypeVar

from . import manifest
from .atomic import digest_file, replacing
from .locks import EntryLock
from .messages import first_line
from .processes import is_dead, owner

__all__ = [
    "CorruptEntry",
    "Store",
    "atomic",
    "build_folder",
    "digest_file",
    "run_build",
    "sweep",
    "write_bytes",
    "write_json",
    "write_text",
    "write_with",
]

T = TypeVar("T")
_SIDECAR = ".sha256.json"


class CorruptEntry(Exception):
    """A cache entry that failed its check (the message names the file)."""


@contextlib.contextmanager
def atomic(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` that replaces ``path`` when the block ends without an
    error (``atomic.replacing``: its content flushed to disk first, the parent folder
    created, a unique name per writer); under a manifest of shipped results the new file's
    hash is recorded in it."""
    with replacing(path) as tmp:
        yield tmp
    _record_shipped(Path(path))


def _record_shipped(path: Path) -> None:
    """A file written (or removed) under a manifest of shipped results is recorded in it."""
    if path.name != manifest.MANIFEST and manifest.governing(path) is not None:
        manifest.record([path])


def write_with(path: str | Path, dump: Callable[[IO[bytes]], Any]) -> None:
    """Write ``path`` atomically by ``dump(file)`` on an open binary file."""
    with atomic(path) as tmp, open(tmp, "wb") as f:
        dump(f)


def write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    write_with(path, lambda f: f.write(data))


def write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    write_bytes(path, text.encode())


def write_json(
    path: str | Path, data: Any, indent: int = 2, default: Callable[[Any], Any] | None = None
) -> None:
    """Write ``data`` as JSON to ``path`` atomically (``default`` as in ``json.dumps``)."""
    write_text(path, json.dumps(data, indent=indent, default=default) + "\n")


# -- temporaries of dead processes ---------------------------------------------------------
_SWEPT: set[Path] = set()


def sweep(folder: str | Path) -> list[Path]:
    """Remove what dead processes left in ``folder``: temporaries of ``atomic`` and build
    folders of ``build_folder``. Returns what was removed."""
    folder = Path(folder)
    removed: list[Path] = []
    if not folder.is_dir():
        return removed
    for p in folder.iterdir():
        parts = p.name.split(".")
        if p.name.startswith(".") and p.name.endswith(".tmp") and len(parts) >= 5:
            writer = parts[-3]
        elif p.name.startswith(".build-"):
            writer = p.name[len(".build-") :].rpartition("-")[0]  # .build-<owner>-<random>
        else:
            continue
        if is_dead(writer, p):
            if p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)
            removed.append(p)
    return removed


@contextlib.contextmanager
def build_folder(parent: str | Path) -> Iterator[Path]:
    """A scratch folder for a build under ``parent``, named by this process (``sweep`` removes
    it if the process dies before it could), removed when the block ends."""
    parent = Path(parent)
    parent.mkdir(parents=True, exist_ok=True)
    folder = Path(tempfile.mkdtemp(prefix=f".build-{owner()}-", dir=parent))
    try:
        yield folder
    finally:
        shutil.rmtree(folder, ignore_errors=True)


# The watchdog of a build: polls whether its parent is still there; once the parent has gone
# (it is re-parented), it kills the build's process group and exits.
_WATCHDOG = """
import os, signal, sys, time
parent, group = int(sys.argv[1]), int(sys.argv[2])
while os.getppid() == parent:
    time.sleep(0.2)
try:
    os.killpg(group, signal.SIGKILL)
except (ProcessLookupError, PermissionError):
    pass
"""


def run_build(cmd: Sequence[str], cwd: str | Path | None = None) -> subprocess.CompletedProcess:
    """Run a build command (a compiler) in a process group of its own that is killed, compiler
    children included, if this process dies first; output captured as text."""
    proc = subprocess.Popen(
        list(cmd),
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    watchdog = subprocess.Popen(
        [sys.executable, "-c", _WATCHDOG, str(os.getpid()), str(proc.pid)],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        out, err = proc.communicate()
    except BaseException:  # Ctrl-C: take the compiler down with us
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, 9)
        proc.wait()
        raise
    finally:
        watchdog.kill()
        watchdog.wait()
    return subprocess.CompletedProcess(list(cmd), proc.returncode, out, err)


# -- checked entries -----------------------------------------------------------------------
_LOCKS: dict[str, EntryLock] = {}


class Store:
    """A folder of checked cache entries (see the module docstring).

    A folder of shipped results (``results/jstar``, governed by ``results/SHA256SUMS``,
    ``gearshift_env.infra.manifest``) is ``shipped``: its entries are checked against the
    manifest too, and one that fails is an ``AlteredShippedFile`` naming it and its repair,
    left where it is: a read never moves or rewrites a shipped file, nor re-solves it.
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.shipped = manifest.governing(self.root / "entry") is not None
        if self.root not in _SWEPT:
            _SWEPT.add(self.root)
            sweep(self.root)

    def path(self, name: str) -> Path:
        """Where the entry ``name`` lives."""
        return self.root / name

    def lock(self, name: str) -> EntryLock:
        """The lock of entry ``name`` (``with store.lock(name): ...``; its holder is named to
        whoever waits, ``infra.locks``)."""
        folder = self.root / ".locks"
        folder.mkdir(parents=True, exist_ok=True)
        path = str(folder / f"{name}.lock")
        if path not in _LOCKS:  # one object per file: re-entrant within the process
            _LOCKS[path] = EntryLock(path)
        return _LOCKS[path]

    def exists(self, name: str) -> bool:
        """Whether an entry of that name is present (not whether it is intact)."""
        return self.path(name).exists()

    def has_record(self, name: str) -> bool:
        """Whether entry ``name`` has a checksum record (entries the store wrote do)."""
        path = self.path(name)
        return path.with_name(path.name + _SIDECAR).exists()

    def check(self, name: str, key: str | None = None) -> Path:
        """The entry's path if its content matches its sidecar (and ``key``), else raise
        ``CorruptEntry``; ``FileNotFoundError`` if there is no such entry."""
        path = self.path(name)
        if not path.exists():
            raise FileNotFoundError(path)
        side = path.with_name(path.name + _SIDECAR)
        try:
            record = json.loads(side.read_text())
            want, size, entry_key = record["sha256"], int(record["size"]), record.get("key")
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise CorruptEntry(f"{path}: no valid checksum record ({side.name}: {exc})") from exc
        if key is not None and entry_key != key:
            raise CorruptEntry(f"{path}: made for key {entry_key!r}, not {key!r}")
        actual = path.stat().st_size
        if actual != size:
            raise CorruptEntry(f"{path}: {actual} bytes where {size} were written (truncated?)")
        if digest_file(path) != want:
            raise CorruptEntry(f"{path}: its content does not match its checksum (altered?)")
        if self.shipped:
            try:
                manifest.check(path)
            except manifest.AlteredShippedFile as exc:
                raise CorruptEntry(str(exc)) from exc
        return path

    def load(
        self,
        name: str,
        read: Callable[[Path], T],
        key: str | None = None,
        damaged: Literal["discard", "raise"] = "discard",
    ) -> T | None:
        """``read(path)`` of an intact entry; None if it is missing. A read that fails (its
        check, or a file the reader cannot parse) is tried again under the entry's lock (which
        writers hold: it may have raced with one) before the entry is called damaged; then it
        is reported and moved aside (``damaged="discard"``; in a shipped folder an
        ``AlteredShippedFile``) and None returned, or the failure raised (``"raise"``: the
        caller names it, nothing is moved)."""
        if damaged not in ("discard", "raise"):
            raise ValueError(f"damaged={damaged!r}: 'discard' or 'raise'")
        try:
            return read(self.check(name, key))
        except FileNotFoundError:
            return None
        except Exception:  # a failed check, or a file the reader cannot parse
            pass
        with self.lock(name):
            try:
                return read(self.check(name, key))
            except FileNotFoundError:
                return None
            except Exception as exc:
                if damaged == "raise":
                    raise
                self.discard(name, str(exc))
                return None

    def discard(self, name: str, reason: str) -> None:
        """Report an entry as unusable and move it (and its sidecar) aside; in a shipped folder
        raise ``AlteredShippedFile`` instead (nothing moved)."""
        path = self.path(name)
        if self.shipped:
            raise manifest.AlteredShippedFile(
                f"the shipped {path} is unusable ({first_line(reason)}): restore it "
                f"(`git checkout -- {path}`), or solve it again into another folder"
            )
        warnings.warn(f"cache entry {path} is unusable and is rebuilt: {reason}", stacklevel=3)
        if not path.exists():
            return
        stamp = time.strftime("%Y%m%dT%H%M%S")
        for p in (path, path.with_name(path.name + _SIDECAR)):
            if p.exists():
                os.replace(p, p.with_name(f"{p.name}.corrupt-{stamp}-{os.getpid()}"))

    def remove(self, name: str) -> None:
        """Delete an entry and its sidecar."""
        path = self.path(name)
        for p in (path, path.with_name(path.name + _SIDECAR)):
            p.unlink(missing_ok=True)
            _record_shipped(p)

    def put(self, name: str, write: Callable[[Path], Any], key: str | None = None) -> Path:
        """Make entry ``name`` by ``write(tmp_path)`` (which creates the file), then record its
        checksum; the entry is renamed into place, then its sidecar. Call under the lock."""
        path = self.path(name)
        with atomic(path) as tmp:
            write(tmp)
            record = {"sha256": digest_file(tmp), "size": tmp.stat().st_size, "key": key}
        write_json(path.with_name(path.name + _SIDECAR), record)
        return path

    def put_with(self, name: str, dump: Callable[[IO[bytes]], Any], key: str | None = None) -> Path:
        """``put`` by ``dump(file)`` on an open binary file (as ``write_with``)."""

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as f:
                dump(f)

        return self.put(name, write, key)

    def get(
        self,
        name: str,
        make: Callable[[Path], Any],
        read: Callable[[Path], T],
        key: str | None = None,
    ) -> T:
        """The entry read by ``read``, made first by ``make(tmp_path)`` (under the entry's lock,
        so that concurrent callers make it once) if it is missing or unusable."""
        found = self.load(name, read, key)
        if found is not None:
            return found
        with self.lock(name):
            found = self.load(name, read, key)  # made by another process meanwhile?
            if found is not None:
                return found
            self.put(name, make, key)
        return read(self.check(name, key))
