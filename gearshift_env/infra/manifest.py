"""The manifest of shipped results: the SHA-256 of every file under ``results/``, committed
with them, so that a shipped number is read only if its file is the one the repository ships.

The manifest is ``results/SHA256SUMS`` in ``sha256sum``'s format (``cd results && sha256sum
-c SHA256SUMS`` checks it without this package). It governs every file below its folder:

* **Reads** of a governed file (``check``: optima, gains, policies, evaluation summaries) verify
  it first; a file that differs from its line is an ``AlteredShippedFile`` naming it and how to
  restore it. Nothing is moved or rewritten by a read.
* **Writes** through ``gearshift_env.infra.files`` (a deliberate ``gearshift jstar --jstar-cache
  results/jstar``, a refresh) record the new hash (``record``), so the manifest changes with
  the files, and both are committed together; a file changed by anything else (an editor, a
  disk error, a hand) no longer matches.
* ``verify`` (``gearshift verify``) lists every altered, missing and unlisted file of a folder.

A ``SHA256SUMS`` is this project's manifest only where the project put it: beside it lies the
marker ``.gearshift-manifest`` (committed in ``results/``; ``start`` makes both). Any other
``SHA256SUMS`` (a download's in a home folder) governs nothing and is never written.

What it protects against: damage and edits behind the tools' back, even where a cache entry's
checksum sidecar was recomputed. What it does not: someone who can write the checkout can
rewrite the manifest too; ``git diff results/SHA256SUMS`` shows that, and nothing here can.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from filelock import FileLock

from .atomic import digest_file, replacing

__all__ = [
    "MANIFEST",
    "MARKER",
    "AlteredShippedFile",
    "Problem",
    "check",
    "governing",
    "record",
    "rewrite",
    "start",
    "verify",
]

MANIFEST = "SHA256SUMS"
MARKER = ".gearshift-manifest"  # beside a SHA256SUMS: the project's manifest, not a stranger's
_MARKER_TEXT = (
    "The SHA256SUMS beside this file is gearshift's manifest of shipped results "
    "(gearshift_env/infra/manifest.py).\n"
)


class AlteredShippedFile(RuntimeError):
    """A shipped file that is not the one its manifest lists (the message says how to restore)."""


@dataclass(frozen=True)
class Problem:
    """One file of a ``verify``: ``kind`` is "altered", "missing" or "unlisted"."""

    path: Path
    kind: str

    def __str__(self) -> str:
        return f"{self.kind}: {self.path}"


def governing(path: str | Path) -> Path | None:
    """The manifest that governs ``path`` (the nearest ``SHA256SUMS`` above it with the
    project's marker beside it), or None."""
    path = Path(path).absolute()
    for folder in path.parents:
        candidate = folder / MANIFEST
        if candidate.is_file() and (folder / MARKER).is_file():
            return candidate
    return None


def start(folder: str | Path) -> Path:
    """Make ``folder`` a folder of shipped results: the marker and an empty manifest (one
    already there is kept); returns the manifest."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if not (folder / MARKER).is_file():
        with replacing(folder / MARKER) as tmp:
            tmp.write_text(_MARKER_TEXT)
    if not (folder / MANIFEST).is_file():
        _write(folder / MANIFEST, "")
    return folder / MANIFEST


def _parse(manifest: Path) -> dict[str, str]:
    stat = manifest.stat()
    return _parse_cached(manifest, stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=8)
def _parse_cached(manifest: Path, mtime_ns: int, size: int) -> dict[str, str]:
    entries: dict[str, str] = {}
    for number, line in enumerate(manifest.read_text().splitlines(), 1):
        digest, sep, rest = line.partition(" ")  # "HASH  name" (text mode) or "HASH *name"
        if not sep or len(digest) != 64 or rest[:1] not in (" ", "*") or len(rest) < 2:
            raise AlteredShippedFile(f"{manifest}:{number}: not a sha256sum line: {line!r}")
        entries[rest[1:]] = digest
    return entries


def _restore_hint(path: Path) -> str:
    return (
        f"restore it (`git checkout -- {path}`) or, if you changed it on purpose, "
        f"`gearshift verify --record {path.parent}`"
    )


def check(path: str | Path) -> Path:
    """``path``, verified against its manifest where one governs it (else unchecked): an
    ``AlteredShippedFile`` if its content is not the one listed, or it is not listed."""
    path = Path(path)
    manifest = governing(path)
    if manifest is None:
        return path
    name = path.absolute().relative_to(manifest.parent).as_posix()
    want = _parse(manifest).get(name)
    if want is None:
        raise AlteredShippedFile(f"{path} is not in {manifest}: {_restore_hint(path)}")
    if digest_file(path) != want:
        raise AlteredShippedFile(
            f"{path} is not the file {manifest} lists (altered or damaged): {_restore_hint(path)}"
        )
    return path


def _governed(root: Path) -> Iterator[Path]:
    """The files a manifest at ``root`` lists or should: everything below it except dotfiles,
    dot folders (locks, temporaries) and files moved aside as corrupt."""
    for path in sorted(root.rglob("*")):
        if path.is_file() and _listed(path.relative_to(root)):
            yield path


def _listed(rel: Path) -> bool:
    """Whether a file (relative to its manifest's folder) belongs in the manifest."""
    hidden = any(part.startswith(".") for part in rel.parts)
    return not hidden and rel.name != MANIFEST and ".corrupt-" not in rel.name


def verify(folder: str | Path) -> list[Problem]:
    """Every file of ``folder`` that is altered, missing or unlisted in its manifest (a
    ``FileNotFoundError`` if no manifest governs it)."""
    folder = Path(folder).absolute()
    manifest = _of_folder(folder)
    if manifest is None:
        raise FileNotFoundError(f"no gearshift {MANIFEST} (with {MARKER}) in {folder} or above it")
    root, entries = manifest.parent, _parse(manifest)
    inside = {n: d for n, d in entries.items() if (root / n).is_relative_to(folder)}
    problems = []
    for path in _governed(folder):
        want = inside.pop(path.relative_to(root).as_posix(), None)
        if want is None:
            problems.append(Problem(path, "unlisted"))
        elif digest_file(path) != want:
            problems.append(Problem(path, "altered"))
    problems += [Problem(root / name, "missing") for name in inside]
    return sorted(problems, key=lambda p: str(p.path))


@contextlib.contextmanager
def _locked(manifest: Path) -> Iterator[None]:
    locks = manifest.parent / ".locks"
    locks.mkdir(exist_ok=True)
    with FileLock(str(locks / f"{MANIFEST}.lock")):
        yield


def record(paths: Iterable[str | Path], manifest: Path | None = None) -> None:
    """Write the current hash of each path into its manifest (a path that no longer exists
    leaves it); paths no manifest governs are ignored."""
    by_manifest: dict[Path, list[Path]] = {}
    for p in paths:
        found = manifest or governing(p)
        if found is not None and Path(p).name != MANIFEST:
            by_manifest.setdefault(found, []).append(Path(p).absolute())
    for found, files in by_manifest.items():
        with _locked(found):
            entries = dict(_parse(found))
            for path in files:
                name = path.relative_to(found.parent).as_posix()
                if not _listed(Path(name)):
                    continue
                if path.is_file():
                    entries[name] = digest_file(path)
                else:
                    entries.pop(name, None)
            text = "".join(f"{entries[n]}  {n}\n" for n in sorted(entries))
            _write(found, text)


def _write(manifest: Path, text: str) -> None:
    with replacing(manifest) as tmp:
        tmp.write_bytes(text.encode())


def _of_folder(folder: Path) -> Path | None:
    return governing(folder / MANIFEST)  # the folder's own, else the nearest above it


def rewrite(folder: str | Path) -> list[Problem]:
    """Make the manifest list ``folder``'s files as they are now (``gearshift verify
    --record``, after a deliberate change by hand), only inside a folder of the project's
    shipped results (a ``FileNotFoundError`` elsewhere: no manifest is planted); returns what
    it changed."""
    folder = Path(folder).absolute()
    if not folder.is_dir():
        raise FileNotFoundError(f"no folder {folder}")
    manifest = _of_folder(folder)
    if manifest is None:
        raise FileNotFoundError(
            f"no gearshift manifest governs {folder} (a {MANIFEST} with {MARKER} beside it, "
            "as in the repository's results/); nothing recorded"
        )
    problems = verify(folder)
    record((p.path for p in problems), manifest)
    return problems
