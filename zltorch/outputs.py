"""Result folders and files a command writes, and the one rule that protects the user's files:
no command deletes or overwrites a file it did not write (docs/architecture.md, "Outputs").

* :class:`staged`: THE way a script writes its result folder: into a new folder beside ``out``,
  with a manifest (:data:`MANIFEST`) listing what it wrote, then swapped in whole; an interrupted
  run leaves nothing that looks finished;
* :func:`check_out`: whether ``out`` may be written (absent, empty, or an earlier result of the
  same command), else :class:`OutputRefused` naming the folder and one foreign file;
* :func:`check_file_out` / :func:`owned_file`: the same for a single file (its provenance line).

:mod:`zltorch.cli` re-exports these names; scripts use them as ``cli.staged`` and so on.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

__all__ = ["staged", "check_out", "check_file_out", "owned_file", "read_manifest",
           "OutputRefused", "MANIFEST"]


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
