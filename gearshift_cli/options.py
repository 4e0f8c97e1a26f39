"""Command-line options derived from the configuration: each flag's default, type, choices and
help come from the dataclass field (or function parameter) it sets, so a default exists once.

A command lists its options as ``Opt`` rows naming fields of a frozen dataclass (``TrainConfig``,
``OcpOptions``, ...) or parameters of the function it calls; ``add`` turns them into argparse
arguments, ``values`` reads the parsed values back as keyword arguments of that dataclass or
function. Help text is the field's comment (the trailing ``# ...`` of its line, else the
comment block above it) unless the row gives one. Why not ``tyro``: docs/decisions.md.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import io
import textwrap
import tokenize
import types
import typing
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

_UNSET: Any = object()


@dataclass(frozen=True)
class Opt:
    """One flag setting one field (or parameter) ``name`` of the command's configuration."""

    name: str
    flag: str | None = None  # default: --name with dashes
    help: str | None = None  # default: the field's comment
    choices: Sequence[Any] | None = None
    parse: Callable[[str], Any] | None = None  # text to value, where not the field's type
    default: Any = _UNSET  # the command's own default, where it differs from the field's
    metavar: str | None = None

    @property
    def dest(self) -> str:
        return self.name


def _defaults(source: Any) -> dict[str, Any]:
    """Field (or parameter) name to its default (``_UNSET`` where it has none)."""
    if dataclasses.is_dataclass(source):
        out = {}
        for f in dataclasses.fields(source):
            if f.default is not dataclasses.MISSING:
                out[f.name] = f.default
            elif f.default_factory is not dataclasses.MISSING:
                out[f.name] = f.default_factory()
            else:
                out[f.name] = _UNSET
        return out
    return {
        n: _UNSET if p.default is inspect.Parameter.empty else p.default
        for n, p in inspect.signature(source).parameters.items()
    }


def _types(source: Any) -> dict[str, Any]:
    hints = typing.get_type_hints(source)
    return {k: v for k, v in hints.items() if k != "return"}


@functools.cache
def field_help(source: Any) -> dict[str, str]:
    """The comment of each field of a dataclass: its line's trailing comment, else the comment
    lines right above it (one line of text each, joined)."""
    if not dataclasses.is_dataclass(source):
        return {}
    code = textwrap.dedent(inspect.getsource(source))  # type: ignore[arg-type]
    comments: dict[int, str] = {}
    for tok in tokenize.generate_tokens(io.StringIO(code).readline):
        if tok.type == tokenize.COMMENT:
            comments[tok.start[0]] = tok.string.lstrip("#").strip()
    lines = code.splitlines()
    cls = ast.parse(code).body[0]
    assert isinstance(cls, ast.ClassDef)
    out = {}
    for node in cls.body:
        if not (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)):
            continue
        line = node.lineno
        if line in comments and not lines[line - 1].lstrip().startswith("#"):
            out[node.target.id] = comments[line]
            continue
        above: list[str] = []
        k = line - 1
        while k in comments and lines[k - 1].lstrip().startswith("#"):
            above.insert(0, comments[k])
            k -= 1
        if above:
            out[node.target.id] = " ".join(above)
    return out


def _plain(hint: Any) -> tuple[Any, bool]:
    """The type a flag parses to, and whether the field takes None."""
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return (args[0] if len(args) == 1 else str), True
    return hint, False


def add(parser: argparse.ArgumentParser, source: Any, opts: Sequence[Opt]) -> None:
    """Add one argument per row of ``opts`` for fields of ``source`` (a dataclass or function)."""
    defaults, hints, docs = _defaults(source), _types(source), field_help(source)
    for o in opts:
        if o.name not in defaults:
            raise TypeError(f"{source.__name__} has no field {o.name!r}")
        default = defaults[o.name] if o.default is _UNSET else o.default
        if default is _UNSET:
            raise TypeError(f"{source.__name__}.{o.name} has no default")
        kind, _ = _plain(hints.get(o.name, str))
        text = o.help if o.help is not None else docs.get(o.name, "")
        flag = o.flag or "--" + o.name.replace("_", "-")
        if kind is bool and o.parse is None:
            action = "store_false" if default else "store_true"
            parser.add_argument(flag, dest=o.dest, action=action, default=default, help=text)
            continue
        parser.add_argument(
            flag,
            dest=o.dest,
            type=o.parse or (kind if kind in (int, float, str) else str),
            default=default,
            choices=o.choices,
            metavar=o.metavar or flag.lstrip("-").replace("-", "_").upper(),
            help=text,
        )


def values(args: argparse.Namespace, opts: Sequence[Opt]) -> dict[str, Any]:
    """The parsed values of ``opts`` as keyword arguments of their dataclass or function."""
    return {o.name: getattr(args, o.dest) for o in opts}
