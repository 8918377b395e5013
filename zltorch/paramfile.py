"""Parameter files: a tuned (or hand-written) ZL or Q parameter set on disk, with its provenance.

One format, written by the controller search (``fitting/search.py``) and read by the experiments
(``experiments/avoid.py --zl-params FILE --q-params FILE``)::

    {"format": "zltorch-params/1",
     "family": "zl",                       # "zl" (ZLParams) or "q" (QParams)
     "label": "zl_tuned_paper",            # how the set is shown: a tuned set is never "zl"
     "arena": "raycast:paper",             # where it was tuned (null: not tuned in an arena)
     "fields": ["beta", "epsilon", ...],   # the parameter fields of the code that wrote it
     "params": {"mu": 0.41, ...},          # every field
     "provenance": {"command": "...", "study": "...", "n_sets": 1024, ...}}

Also read: the ``best_params.json`` of ``fitting/tune.py`` (its ``params`` and ``arena``), and a
plain JSON or TOML table of fields (``{"mu": 0.4, "w_max": 3}``: the other fields keep their
defaults). Every problem is a :class:`ParamFileError` naming the file and the field.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Union

from .agents.qlearning import QParams
from .params import ZLParams
from .tables import read_table

FORMAT = "zltorch-params/1"
FAMILIES = {"zl": ZLParams, "q": QParams}
ParamsType = Union[ZLParams, QParams]


#: Fields added after files of the format were written: extensions of the paper whose default is
#: the paper (docs/model.md, "Extensions"). A file without them was written before they existed
#: and means the paper there; the field keeps its default. Any other missing field is an error.
ADDED_FIELDS = {"zl": frozenset({"turn_us"}), "q": frozenset({"turn_punishment"})}


class ParamFileError(ValueError):
    """A parameter file that cannot be used: the message names the file and what is wrong."""


@dataclass
class ParamFile:
    """A loaded parameter file: ``params`` is a scalar ZLParams or QParams."""

    path: Optional[Path]
    family: str
    label: str
    arena: Optional[str]
    params: ParamsType
    provenance: dict = field(default_factory=dict)

    def describe(self) -> dict:
        """What a summary records of the file: where it is, what it says, every value."""
        return {"file": str(self.path) if self.path else None, "family": self.family,
                "label": self.label, "tuned_in": self.arena, "params": params_dict(self.params),
                "provenance": self.provenance}


def params_dict(params: ParamsType) -> dict[str, Any]:
    """Every field of a scalar parameter set, JSON-ready."""
    return {f.name: getattr(params, f.name) for f in dataclasses.fields(params)}


def save(path, family: str, params: ParamsType, label: str, arena: Optional[str],
         provenance: Optional[dict] = None) -> Path:
    """Write ``params`` as a parameter file (atomically: a temporary file renamed)."""
    if family not in FAMILIES or not isinstance(params, FAMILIES[family]):
        raise ValueError(f"save: family {family!r} does not match {type(params).__name__}")
    path = Path(path)
    doc = {"format": FORMAT, "family": family, "label": label, "arena": arena,
           "fields": [f.name for f in dataclasses.fields(params)],
           "params": params_dict(params), "provenance": provenance or {}}
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:                                   # a name of its own: no other file is touched
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(json.dumps(doc, indent=2, default=float) + "\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _read(path: Path) -> dict:
    try:
        data = read_table(path, "parameter")
    except ValueError as e:
        raise ParamFileError(str(e)) from None
    if not isinstance(data, dict):
        raise ParamFileError(f"{path}: expected a JSON object / TOML table of parameters")
    return data


def family_of(path) -> str:
    """The family a parameter file declares ("zl" or "q"); a plain table of fields is "zl"."""
    path = Path(path)
    data = _read(path)
    family = data.get("family", "zl") if data.get("format") == FORMAT else "zl"
    if family not in FAMILIES:
        raise ParamFileError(f"{path}: family {family!r}; expected one of {sorted(FAMILIES)}")
    return family


def load(path, family: str) -> ParamFile:
    """Read a parameter file of ``family`` ("zl" or "q"); see the module docstring for formats."""
    path = Path(path)
    cls = FAMILIES[family]
    data = _read(path)
    known = [f.name for f in dataclasses.fields(cls)]
    label, arena, provenance = f"{family}_file", None, {}
    if "format" in data and data["format"] != FORMAT:
        raise ParamFileError(f"{path}: field 'format' is {data['format']!r}; this zltorch reads "
                             f"{FORMAT!r} files")
    if data.get("format") == FORMAT:
        if data.get("family") != family:
            raise ParamFileError(f"{path}: field 'family' is {data.get('family')!r}: a "
                                 f"{data.get('family')!r} parameter file, where a {family!r} one "
                                 f"is expected")
        written = list(data.get("fields") or [])
        if written != known and written != [k for k in known if k not in ADDED_FIELDS[family]]:
            missing = sorted(set(known) - set(written))
            extra = sorted(set(written) - set(known))
            raise ParamFileError(
                f"{path}: written for a {cls.__name__} with other fields than this zltorch's "
                f"(fields this code has and the file lacks: {missing or 'none'}; fields the file "
                f"has and this code lacks: {extra or 'none'}); re-run the search that made it")
        values, label = data.get("params"), str(data.get("label") or label)
        arena, provenance = data.get("arena"), dict(data.get("provenance") or {})
    elif "params" in data and "objective" in data:            # fitting/tune.py's best_params.json
        values = data["params"]
        if values is None:
            raise ParamFileError(f"{path}: the study had no completed trial: no parameters to use")
        a = data.get("arena")      # tune.py: a raycast layout name or JSON path, or "grid"
        arena = None if a is None else arena_id(a)
        label = f"{family}_tuned"
        provenance = {k: data.get(k) for k in ("study_name", "objective", "best_value",
                                               "n_complete") if k in data}
    else:
        values = data
    if not isinstance(values, dict):
        raise ParamFileError(f"{path}: 'params' must be a table of field: value")
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ParamFileError(f"{path}: unknown field(s) {unknown} for {cls.__name__}; known: "
                             f"{', '.join(known)}")
    conv = {k: (math.inf if v in ("inf", "Infinity") else v) for k, v in values.items()}
    try:
        params = cls(**conv)
    except (ValueError, TypeError) as e:
        raise ParamFileError(f"{path}: {e}") from None
    if params.batch_size() is not None:
        raise ParamFileError(f"{path}: per-agent lists are not a parameter set; give one number "
                             f"per field")
    return ParamFile(path, family, label, arena, params, provenance)


def arena_id(arena: str, layout: str = "") -> str:
    """How parameter files name an arena: "raycast:<layout stem>" or "grid:<layout stem>".

    ``arena`` is "raycast", "grid", or (as the search scripts take it) a raycast layout name or
    path; the layout defaults to "paper"."""
    if arena not in ("raycast", "grid"):
        arena, layout = "raycast", arena
    return f"{arena}:{Path(layout).stem if layout else 'paper'}"


def check_arena(pf: ParamFile, arena: str, allow_other: bool = False) -> None:
    """Raise ParamFileError if ``pf`` was tuned in another arena than ``arena`` (e.g.
    "raycast:paper", "grid:paper"), unless ``allow_other`` (a deliberate transfer test)."""
    if pf.arena is None or pf.arena == arena or allow_other:
        return
    raise ParamFileError(f"{pf.path}: tuned in {pf.arena}, but this run is in {arena}; pass "
                         f"--allow-other-arena to test the set where it was not tuned")
