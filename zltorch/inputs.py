"""Input files read as text: UTF-8 or a one-line ValueError naming the file.

Every loader of a user's file (choice data, reference curves, parameter files, search spaces)
reads it through :func:`read_text`, so a Latin-1 export, a spreadsheet saved as binary or a
file given in place of another answers with the file's name and what was expected, never with
the codec's own ``'utf-8' codec can't decode byte 0xe9 in position 10``.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["read_text", "check_text_file"]


def read_text(path, what: str = "the file") -> str:
    """The contents of ``path`` as text; ValueError (one line, naming ``path``) for a file that
    is not UTF-8 text (undecodable bytes, or a NUL byte: a binary file). ``what`` names the
    input in the message (``"DATA"``, ``"--reference"``)."""
    path = Path(path)
    raw = path.read_bytes()
    return decode(raw, path, what)


def decode(raw: bytes, path, what: str = "the file") -> str:
    """``raw`` (the bytes of ``path``) as text, or the ValueError of :func:`read_text`."""
    nul = raw.find(b"\0")
    if nul >= 0:
        raise ValueError(f"{path}: a binary file (a NUL byte at offset {nul}); {what} must be "
                         f"UTF-8 text")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[:e.start].count(b"\n") + 1
        raise ValueError(f"{path}: line {line} is not UTF-8 (byte 0x{raw[e.start]:02x}; a "
                         f"Latin-1 or binary file?); {what} must be UTF-8 text") from None
    return text[1:] if text.startswith("\ufeff") else text      # a UTF-8 byte-order mark


def check_text_file(path, what: str = "the file") -> None:
    """ValueError unless ``path`` is an existing UTF-8 text file (see :func:`read_text`); a
    missing file is left to the loader, which says what it looked for."""
    path = Path(path)
    if path.is_file():
        read_text(path, what)
