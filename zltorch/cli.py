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
import sys
import types
import typing
from pathlib import Path
from typing import Any, Callable, TypeVar

from zltorch.inputs import check_text_file
from zltorch.outputs import (
    MANIFEST,
    OutputRefused,
    check_file_out,
    check_out,
    owned_file,
    read_manifest,
    staged,
)

T = TypeVar("T")

__all__ = ["arg", "size", "SIZES", "parser", "parse", "describe", "staged", "check_out",
           "check_file_out", "owned_file", "read_manifest", "OutputRefused", "MANIFEST", "given",
           "check_sizes", "quick_sizes", "check_last", "check_paths", "fail", "interrupted"]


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


#: The run-size fields, each declared once for every script that takes it: its --help text and
#: the least value :func:`parse` accepts (None: any).
SIZES: dict[str, tuple[str, int | None]] = {
    "reps": ("repetitions, each from a naive agent", 1),
    "trials": ("trials per repetition", 1),
    "moves": ("moves per trial, unless a collision ends it first", 1),
    "last": ("trials at the end that are scored", 1),
    "travel_cells": ("a collision-free trial travels when it visits >= this many coverage cells",
                     0),
    "seed": ("one seed fixes every random number of the run", None),
}


def size(name: str, default: Any, note: str = "", **meta) -> Any:
    """The run-size field ``name`` of :data:`SIZES` (its help and its least value, checked by
    :func:`parse`); ``note`` adds the script's own words in parentheses, e.g. "§4.3: 50"."""
    text, least = SIZES[name]
    return arg(default, f"{text} ({note})" if note else text, size=least, **meta)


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
        meta.pop("output", None), meta.pop("input", None)    # read by parse, not argparse
        meta.pop("size", None)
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
    explicit = parser(cls, description, epilog, prog=prog)
    for action in explicit._actions:       # an option left out is then absent, not a default
        action.default = argparse.SUPPRESS
    args.__dict__["_cli_given"] = frozenset(vars(explicit.parse_args(argv)))
    try:
        threads = getattr(args, "threads", None)     # every script's --threads, one rule
        if isinstance(threads, int) and threads < 1:
            raise ValueError(f"--threads {threads}: expected a number of threads >= 1")
        check_sizes(args)
        if check is not None:
            check(args)
        check_paths(args, p.prog)
    except ValueError as err:
        p.error(str(err))
    return args


def check_sizes(args) -> None:
    """Every run-size field (:func:`size`) at least its least value: ValueError, one line."""
    for f in dataclasses.fields(args):
        least, value = f.metadata.get("size"), getattr(args, f.name)
        if least is not None and isinstance(value, int) and value < least:
            raise ValueError(f"--{f.name.replace('_', '-')} {value}: expected >= {least}")


def given(args) -> frozenset:
    """The names of the fields of ``args`` (parsed by :func:`parse`) that the command line set
    explicitly: an explicit size wins over --quick's."""
    return args.__dict__.get("_cli_given", frozenset())


def quick_sizes(args, sizes: dict) -> None:
    """--quick: set each field of ``sizes`` (name: small value) the command line did not set."""
    for name, value in sizes.items():
        if name not in given(args):
            setattr(args, name, value)


def check_last(args) -> None:
    """``--last`` within ``--trials``: an explicit --last larger is an error; the default one
    is cut to the trials (a --quick run, a short --trials)."""
    if args.trials is None or args.last <= args.trials:
        return
    if "last" in given(args):
        raise ValueError(f"--last {args.last} exceeds --trials {args.trials}")
    args.last = args.trials


def check_paths(args, command: str) -> None:
    """The paths of ``args`` that its fields' metadata mark: ``input="text"`` (a file, or a
    tuple of files, that must be UTF-8 text), ``input=True`` (an input the output may not hold),
    ``output="folder"`` (:func:`check_out`) or ``output="file"`` (:func:`check_file_out`).
    ValueError, one line, for the first bad one; an output of None or "" (a default chosen
    later) is checked by :class:`staged` then."""
    inputs, outputs = [], []
    for f in dataclasses.fields(args):
        value, kind = getattr(args, f.name), f.metadata.get("input")
        flag = "DATA" if f.metadata.get("positional") else "--" + f.name.replace("_", "-")
        values = [v for v in (value if isinstance(value, (tuple, list)) else (value,))
                  if v not in (None, "")]
        if kind:
            inputs += [v for v in values if Path(v).exists()]   # a layout name is no path
        if kind == "text":
            for v in values:
                check_text_file(v, flag)
        if f.metadata.get("output") and values:
            outputs.append((f.metadata["output"], values[0]))
    for kind, value in outputs:
        (check_out if kind == "folder" else check_file_out)(value, command, inputs)


def fail(prog: str, message: object) -> int:
    """Print ``<prog>: error: <message>`` to stderr; return exit status 2 (argparse's)."""
    print(f"{prog}: error: {message}", file=sys.stderr)
    return 2


def interrupted(prog: str, what: str = "nothing written") -> int:
    """Print ``<prog>: interrupted; <what>`` to stderr; return exit status 130 (Ctrl-C)."""
    print(f"{prog}: interrupted; {what}", file=sys.stderr)
    return 130
