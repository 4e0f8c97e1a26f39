"""Atomic writes: a result file on disk is the old one or the new one, never half written (an
interrupted run loses nothing it had finished)."""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = ["atomic", "write_json", "write_text"]


@contextmanager
def atomic(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` (same suffix, so writers that go by it still work) that
    replaces ``path`` when the block ends without an error; the parent folder is created."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.stem}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic(path) as tmp:
        tmp.write_text(text)


def write_json(
    path: str | Path, data: Any, indent: int = 2, default: Callable[[Any], Any] | None = None
) -> None:
    """Write ``data`` as JSON to ``path`` atomically (``default`` as in ``json.dumps``)."""
    write_text(path, json.dumps(data, indent=indent, default=default) + "\n")
