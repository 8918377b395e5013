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
import contextlib
import dataclasses
import json
import os
import re
import shutil
import sys
import tempfile
import time
import types
import typing
from pathlib import Path
from typing import Any, Callable, TypeVar

from zltorch.inputs import check_text_file

T = TypeVar("T")

__all__ = ["arg", "parser", "parse", "describe", "staged", "check_out", "check_file_out",
           "owned_file", "read_manifest", "OutputRefused", "MANIFEST", "given", "quick_sizes",
           "check_last", "check_paths", "fail", "interrupted"]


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
        meta.pop("output", None), meta.pop("input", None)    # read by parse, not argparse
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
        if check is not None:
            check(args)
        check_paths(args, p.prog)
    except ValueError as err:
        p.error(str(err))
    return args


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


MANIFEST = ".zltorch-manifest.json"
#: Files a command may leave in its own --out while it runs (tune.py's resumable study).
_STAGING = ".partial"


class OutputRefused(ValueError):
    """An --out that would overwrite or delete files the command did not write."""


def _files(folder: Path) -> list[str]:
    """Every file under ``folder`` (hidden ones too), as sorted relative POSIX paths."""
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*")
                  if not p.is_dir() or p.is_symlink())


def read_manifest(folder: Path) -> dict | None:
    """The manifest of a folder a zltorch command wrote, or None (none, or not one of ours)."""
    try:
        doc = json.loads((Path(folder) / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    ok = (isinstance(doc, dict) and doc.get("format") == "zltorch-manifest/1"
          and isinstance(doc.get("files"), list))
    return doc if ok else None


def _command_name(command: str) -> str:
    return Path(command).name


def _probe(folder: Path, out: Path) -> None:
    """Create and remove a file in ``folder`` (or its nearest existing ancestor): an --out that
    cannot be written is an error before the run, not after it."""
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    try:
        fd, name = tempfile.mkstemp(prefix=".zltorch-probe-", dir=folder)
        os.close(fd)
        os.unlink(name)
    except OSError as e:
        raise OutputRefused(f"cannot write to --out {out}: {e.strerror or e} ({folder})") from None


def check_out(out, command: str, inputs=()) -> Path:
    """``out`` if a result folder of ``command`` may be written there, else OutputRefused (a
    ValueError, one line naming the folder and one foreign file). Accepted: a folder that does
    not exist, an empty one, or one that holds exactly an earlier result of the same command
    (every file listed in its manifest). Refused: the current folder or one of its ancestors,
    a folder that holds one of ``inputs`` (or is one), a file, anything else. Creates nothing:
    the probe of the parent's writability is removed at once."""
    out = Path(out)
    if out.name in ("", ".", ".."):
        raise OutputRefused(f"--out {out}: give a folder of its own, not '.' or '..'")
    where = out.resolve()
    cwd = Path.cwd().resolve()
    if where == cwd or where in cwd.parents:
        raise OutputRefused(f"--out {out} is the current folder or one of its parents; give a "
                            f"folder of its own")
    for item in inputs:
        if item in (None, ""):
            continue
        src = Path(item).resolve()
        if where == src or where in src.parents:
            raise OutputRefused(f"--out {out} holds the input {item}; give a folder of its own "
                                f"(it would be replaced whole)")
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise OutputRefused(f"--out {out} exists and is not a folder")
    if out.is_dir():
        present = _files(out)
        if present:
            doc = read_manifest(out)
            if doc is None:
                raise OutputRefused(f"--out {out} holds files zltorch did not write (e.g. "
                                    f"{present[0]}); give a new or empty folder")
            if _command_name(doc.get("command", "")) != _command_name(command):
                raise OutputRefused(f"--out {out} holds a result of {doc.get('command')}, not "
                                    f"of {_command_name(command)}; give another folder")
            listed = set(doc["files"]) | {MANIFEST}
            foreign = [f for f in present if f not in listed]
            if foreign:
                raise OutputRefused(f"--out {out} holds {foreign[0]}, which its manifest "
                                    f"({MANIFEST}) does not list; move it or give another folder")
    _probe(out.parent, out)
    return out


def owned_file(path, command: str) -> bool:
    """Whether ``path`` is a file ``command`` wrote: its provenance names the command (a
    ``# command: python <command> ...`` line, or a JSON ``"command": "python <command> ..."``
    field, as make_reference.py's curves and search.py's parameter files carry)."""
    try:
        head = Path(path).read_bytes()[:1 << 20].decode("utf-8", errors="replace")
    except OSError:
        return False
    cmd = re.escape(f"python {command}")
    return re.search(rf'(^#\s*command:\s*{cmd}\b|"command":\s*"{cmd}\b)', head,
                     re.MULTILINE) is not None


def check_file_out(path, command: str, inputs=(), owned: Callable | None = None) -> Path:
    """``path`` if ``command`` may write that single file, else OutputRefused: an existing file
    it did not write (:func:`owned_file`, or ``owned(path)`` where a command's older files carry
    another mark), an input of the run, a folder, an unwritable place."""
    path = Path(path)
    for item in inputs:
        if item not in (None, "") and Path(item).resolve() == path.resolve():
            raise OutputRefused(f"--out {path} is the input {item}")
    if path.is_dir():
        raise OutputRefused(f"--out {path} is a folder; give a file name")
    if path.exists() and not (owned_file(path, command) or (owned and owned(path))):
        raise OutputRefused(f"{path} exists and was not written by {command} (no '# command: "
                            f"python {command}' provenance line); remove it or give another name")
    _probe(path.parent, path)
    return path


def _remove_listed(folder: Path, doc: dict) -> None:
    """Delete the files ``folder``'s manifest lists (and the manifest), then the folders left
    empty; anything else stays where it is."""
    for name in [*doc["files"], MANIFEST]:
        target = folder / name
        if target.is_file() or target.is_symlink():
            target.unlink()
    for d in sorted((p for p in folder.rglob("*") if p.is_dir()), key=lambda p: -len(p.parts)):
        with contextlib.suppress(OSError):
            d.rmdir()
    with contextlib.suppress(OSError):
        folder.rmdir()


class staged:
    """The one way a script writes its result folder: a new empty folder beside ``out`` to write
    the run's files into, made at once, after :func:`check_out` (so a bad or unwritable ``--out``
    is an OutputRefused, a ValueError, before the run starts)::

        with cli.staged(args.out, PROG, inputs=[args.data]) as tmp:
            write_files(tmp)

    When the block ends normally a manifest (``.zltorch-manifest.json``: the command, its
    arguments, zltorch's version, the time, every file) is written into the folder, and the folder
    replaces ``out`` whole: the old ``out`` (checked again: still only files of its manifest) is
    renamed away, the new one renamed in, the old one's listed files removed. When the block raises
    (Ctrl-C included) the new folder is removed, so no half-written folder can be taken for a
    result. ``carry`` names files the command keeps in ``out`` itself while it runs (tune.py's
    study.db, resumed by the next run): they are listed in ``out``'s manifest at once and moved
    into the new folder at the end."""

    def __init__(self, out: Path | str, command: str = "", inputs=(), carry=()) -> None:
        self.command = command or Path(sys.argv[0]).name
        self.out = check_out(out, self.command, inputs)
        self.inputs, self.carry = tuple(inputs), tuple(carry)
        parent = self.out.parent
        self._made = [p for p in (parent, *parent.parents) if not p.exists()]
        parent.mkdir(parents=True, exist_ok=True)
        self.path = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.", suffix=_STAGING,
                                          dir=parent))
        if self.carry and read_manifest(self.out) is None:
            self.out.mkdir(exist_ok=True)            # check_out: absent or empty
            self._write_manifest(self.out, list(self.carry))

    def __enter__(self) -> Path:
        return self.path

    def _write_manifest(self, folder: Path, files: list[str]) -> None:
        doc = {"format": "zltorch-manifest/1", "command": self.command, "argv": sys.argv[1:],
               "zltorch": _version(), "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
               "files": sorted(files),
               "note": "written by zltorch; a later run of the same command replaces this "
                       "folder whole (and refuses a folder with any file not listed here)"}
        (folder / MANIFEST).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            shutil.rmtree(self.path, ignore_errors=True)    # a folder this run made
            for p in self._made:                            # and the parents it made, if empty
                with contextlib.suppress(OSError):
                    p.rmdir()
            return
        try:
            check_out(self.out, self.command, self.inputs)  # nothing foreign arrived meanwhile
        except OutputRefused as e:
            raise OutputRefused(f"{e}; this run's files are in {self.path}") from None
        for name in self.carry:
            if (self.out / name).is_file():
                os.replace(self.out / name, self.path / name)
        self._write_manifest(self.path, [f for f in _files(self.path) if f != MANIFEST])
        old = None
        if self.out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.", suffix=".old",
                                        dir=self.out.parent))
            os.rmdir(old)                                   # a free name, to rename onto
            doc = read_manifest(self.out) or {"files": []}  # empty or listed: check_out
            os.rename(self.out, old)
        os.rename(self.path, self.out)
        if old is not None:
            _remove_listed(old, doc)


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("zltorch")
    except PackageNotFoundError:
        return "unknown"


def fail(prog: str, message: object) -> int:
    """Print ``<prog>: error: <message>`` to stderr; return exit status 2 (argparse's)."""
    print(f"{prog}: error: {message}", file=sys.stderr)
    return 2


def interrupted(prog: str, what: str = "nothing written") -> int:
    """Print ``<prog>: interrupted; <what>`` to stderr; return exit status 130 (Ctrl-C)."""
    print(f"{prog}: interrupted; {what}", file=sys.stderr)
    return 130
