"""What every test module shares: the one loader of the scripts (fitting/, experiments/)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def load_script(path: str | Path):
    """The module of a script, e.g. ``load_script("fitting/fit_choices.py")`` (a path relative to
    the repository, or absolute), loaded afresh under its own name (so ``main`` runs with the
    code as it is now)."""
    path = Path(path)
    if not path.is_absolute():
        path = ROOT / path
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
