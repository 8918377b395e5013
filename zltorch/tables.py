"""Reading a JSON or TOML table from disk, with errors that name the file (one reader for the
parameter files of :mod:`zltorch.paramfile` and the search-space files of
:mod:`zltorch.studies.search_space`)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from zltorch.inputs import read_text


def read_table(path, what: str) -> Any:
    """The parsed content of ``path`` (TOML if it ends in ``.toml``, else JSON; a UTF-8 byte-order
    mark is dropped). ``what`` names the kind of file in the errors: a ValueError saying
    "PATH: cannot read WHAT file (reason)" or "PATH: not valid JSON|TOML: reason"."""
    path = Path(path)
    try:
        text = read_text(path, f"a {what} file")        # NotText: a ValueError naming the file
    except OSError as e:
        raise ValueError(f"{path}: cannot read {what} file ({e.strerror or e})") from None
    toml = path.suffix.lower() == ".toml"
    try:
        if toml:
            import tomllib
            return tomllib.loads(text)
        return json.loads(text)
    except ValueError as e:     # json.JSONDecodeError and tomllib.TOMLDecodeError are ValueErrors
        raise ValueError(f"{path}: not valid {'TOML' if toml else 'JSON'}: {e}") from None
