"""The scripts' one command-line convention: an arguments dataclass, parsed by :func:`parse`.

Every script in ``experiments/``, ``fitting/`` and ``benchmarks/`` declares its options as a
dataclass (CleanRL's ``Args``), one field per option, each with its one-line help in the field's
metadata::

    @dataclass
    class Args:
        reps: int = arg(50, "repetitions, each from a naive agent")
        arena: str = arg("raycast", "arena", choices=("raycast", "grid"))
        quick: bool = arg(False, "a small run that writes every file")
        params: tuple = arg((), "parameter files")

    args = cli.parse(Args, argv, __doc__, check=check)

The option of field ``n_perm`` is ``--n-perm``; a ``bool`` field gives ``--x`` / ``--no-x``; a
``tuple`` field takes any number of values (``nargs="*"``); an ``X | None`` field is an ``X``
defaulting to None; ``choices`` (and ``metavar``, ``nargs``, ``type``, ``positional``) come from
the metadata. ``check`` sees the parsed arguments and raises :class:`ValueError` with a one-line
message for bad input, which becomes argparse's own error: the usage, the message and exit status
2. :func:`parse` creates nothing (no folder, no file).

Each script's ``main`` then reads top to bottom: parse the arguments; derive the run's seeds from
``--seed`` in one line; build; run; write; print a summary.  Three helpers serve the end of that
path the same way everywhere: :func:`staged` writes a result folder whole or not at all,
:func:`fail` and :func:`interrupted` are the one-line messages and exit statuses (2 for an input
that turns out bad once the run starts, 130 for Ctrl-C).
"""

from __future__ import annotations

import argparse
import dataclasses
import shutil
import sys
import types
import typing
from pathlib import Path
from typing import Any, Callable, TypeVar

T = TypeVar("T")

__all__ = ["arg", "parser", "parse", "describe", "staged", "fail", "interrupted"]


def arg(default: Any = dataclasses.MISSING, help: str = "", **meta) -> Any:
    """A dataclass field with its --help line (and optional ``choices``, ``metavar``, ``nargs``,
    ``type``, ``action="append"`` for a tuple, ``aliases`` such as ``("-K",)``,
    ``show_default``; ``positional=True`` for an argument without ``--``, optional
    unless ``nargs`` says otherwise) in its metadata. A list, dict or set default is copied per
    instance (a tuple, immutable, is shared)."""
    if not help:
        raise ValueError("every option needs its one-line help")
    meta = {"help": help, **meta}
    if isinstance(default, (list, dict, set)):
        value = default
        return dataclasses.field(default_factory=lambda: type(value)(value), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def describe(doc: str | None) -> tuple[str, str | None]:
    """A module docstring as (description, epilog): its first paragraph and the rest."""
    doc = (doc or "").strip("\n")
    head, _, rest = doc.partition("\n\n")
    return head, (rest or None)


def _kind(cls, f: dataclasses.Field) -> tuple[type, type]:
    """(container, element) of a field's annotation: (bool, bool), (tuple, str), (int, int) ..."""
    try:
        hint = typing.get_type_hints(cls)[f.name]
    except Exception:  # an annotation that cannot be evaluated: read its text
        hint = {"int": int, "float": float, "str": str, "bool": bool,
                "tuple": tuple, "list": list}.get(str(f.type).split("[")[0], str)
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        hint = next(a for a in typing.get_args(hint) if a is not type(None))  # X | None: X
    origin = typing.get_origin(hint) or hint
    if origin in (tuple, list):
        elems = [a for a in typing.get_args(hint) if a is not Ellipsis]
        return origin, (elems[0] if elems else str)
    return origin, origin


def parser(cls, description: str | None = None, epilog: str | None = None, *,
           prog: str | None = None) -> argparse.ArgumentParser:
    """The argparse parser of the arguments dataclass ``cls``. ``description`` may be a whole
    module docstring: its first paragraph is the description, the rest (if ``epilog`` is None)
    the epilog, which says what the script writes."""
    if epilog is None:
        description, epilog = describe(description)
    p = argparse.ArgumentParser(prog=prog, description=description, epilog=epilog,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    for f in dataclasses.fields(cls):
        meta = dict(f.metadata)
        if "help" not in meta:
            raise ValueError(f"{cls.__name__}.{f.name} has no help in its field metadata")
        text = meta.pop("help")
        show_default = meta.pop("show_default", True)
        positional = meta.pop("positional", False)
        flag = f.name if positional else "--" + f.name.replace("_", "-")
        default = (f.default if f.default is not dataclasses.MISSING
                   else f.default_factory())  # type: ignore[misc]
        container, elem = _kind(cls, f)
        if container is bool:
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=default,
                           help=f"{text} (default: {'--' if default else '--no-'}"
                                f"{f.name.replace('_', '-')})")
            continue
        kw = {"type": meta.pop("type", elem), "default": default}
        if container in (tuple, list):
            if meta.get("action") == "append":    # --x A --x B: one value per use of the option
                kw["default"] = list(default)
            else:
                kw["nargs"] = meta.pop("nargs", "*")
            help_text = text
        elif positional:
            kw["nargs"] = meta.pop("nargs", "?")
            help_text = text
        else:
            help_text = f"{text} (default: {default!r})" if show_default else text
        kw.update(meta)
        aliases = kw.pop("aliases", ())
        p.add_argument(flag, *aliases, help=help_text.replace("%", "%%"), **kw)
    return p


def parse(cls: type[T], argv=None, description: str | None = None, epilog: str | None = None,
          *, prog: str | None = None,
          check: Callable[[T], None] | None = None) -> T:
    """Parse ``argv`` (None: ``sys.argv[1:]``) into ``cls``; ``check(args)`` may refine the
    arguments in place and raises ValueError for bad input (exit status 2 with its message)."""
    p = parser(cls, description, epilog, prog=prog)
    ns = vars(p.parse_args(argv))
    for f in dataclasses.fields(cls):
        container, _ = _kind(cls, f)
        if container is tuple and isinstance(ns[f.name], list):
            ns[f.name] = tuple(ns[f.name])
    args = cls(**ns)
    if check is not None:
        try:
            check(args)
        except ValueError as err:
            p.error(str(err))
    return args


class staged:
    """A new empty folder ``<out>.partial`` to write a run's files into, made at once (so an
    unwritable ``--out`` is an OSError before the run starts)::

        with cli.staged(args.out) as tmp:
            write_files(tmp)

    When the block ends normally the folder replaces ``out`` whole (an older ``out`` is removed
    first); when it raises (Ctrl-C included) it is removed, so no half-written folder can be
    taken for a result."""

    def __init__(self, out: Path | str) -> None:
        self.out = Path(out)
        self.path = self.out.with_name(self.out.name + ".partial")
        shutil.rmtree(self.path, ignore_errors=True)
        self.path.mkdir(parents=True)

    def __enter__(self) -> Path:
        return self.path

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            shutil.rmtree(self.path, ignore_errors=True)
            return
        shutil.rmtree(self.out, ignore_errors=True)
        self.path.replace(self.out)


def fail(prog: str, message: object) -> int:
    """Print ``<prog>: error: <message>`` to stderr; return exit status 2 (argparse's)."""
    print(f"{prog}: error: {message}", file=sys.stderr)
    return 2


def interrupted(prog: str, what: str = "nothing written") -> int:
    """Print ``<prog>: interrupted; <what>`` to stderr; return exit status 130 (Ctrl-C)."""
    print(f"{prog}: interrupted; {what}", file=sys.stderr)
    return 130
