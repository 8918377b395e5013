"""What every test module shares: the one loader of the scripts (fitting/, experiments/)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def load_script(path: str | Path):
    """The module of a script, e.g. ``load_script("fitting/fit_choices.py")`` (a path relative to
    the repository, or absolute), loaded afresh under its own name (so ``main`` runs with the
    code as it is now) and registered in sys.modules under that name, as ``import`` would: a
    dataclass with string annotations (``from __future__ import annotations``) looks its module
    up there."""
    path = Path(path)
    if not path.is_absolute():
        path = ROOT / path
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[path.stem] = mod
    spec.loader.exec_module(mod)
    return mod
