"""How an error is quoted inside another message: its first line."""

from __future__ import annotations

__all__ = ["first_line"]


def first_line(error: BaseException | str) -> str:
    """The first non-empty line of an error's message (the exception's type if it has none)."""
    text = str(error).strip()
    name = type(error).__name__ if isinstance(error, BaseException) else "error"
    return (text.splitlines() or [name])[0]
