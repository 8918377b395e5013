"""Input files read as text: UTF-8 or a one-line ValueError naming the file.

Every loader of a user's file (choice data, reference curves, parameter files, search spaces)
reads it through :func:`read_text`, so a Latin-1 export, a spreadsheet saved as binary or a
file given in place of another answers with the file's name and what was expected, never with
the codec's own ``'utf-8' codec can't decode byte 0xe9 in position 10``.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["NotText", "read_text", "decode", "check_text_file"]


class NotText(ValueError):
    """A file that is not UTF-8 text: ``"PATH, line N: PROBLEM"`` (the loaders' own error
    classes take ``line`` and ``problem`` to say it their way)."""

    def __init__(self, path, line: int | None, problem: str):
        where = f"{path}" + (f", line {line}" if line is not None else "")
        super().__init__(f"{where}: {problem}")
        self.path, self.line, self.problem = path, line, problem


def read_text(path, what: str = "the file") -> str:
    """The contents of ``path`` as text (a UTF-8 byte-order mark dropped); :class:`NotText`
    (a ValueError naming ``path`` and the line) for a file that is not UTF-8 text: undecodable
    bytes, or a NUL byte (a binary file). ``what`` names the input in the message (``"DATA"``,
    ``"--reference"``). OSError as ``Path.read_bytes`` raises it."""
    path = Path(path)
    return decode(path.read_bytes(), path, what)


def decode(raw: bytes, path, what: str = "the file") -> str:
    """``raw`` (the bytes of ``path``) as text, or the :class:`NotText` of :func:`read_text`."""
    nul = raw.find(b"\0")
    if nul >= 0:
        raise NotText(path, raw[:nul].count(b"\n") + 1,
                      f"a binary file (a NUL byte at offset {nul}); {what} must be UTF-8 text")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise NotText(path, raw[:e.start].count(b"\n") + 1,
                      f"not UTF-8 (byte 0x{raw[e.start]:02x} at offset {e.start}: a Latin-1 or "
                      f"binary file?); {what} must be UTF-8 text") from None
    return text[1:] if text.startswith("\ufeff") else text


def check_text_file(path, what: str = "the file") -> None:
    """:class:`NotText` unless ``path`` is UTF-8 text; a path that is not an existing file is
    left to the loader, which says what it looked for."""
    path = Path(path)
    if path.is_file():
        read_text(path, what)
