"""What every test module shares: the one loader of the scripts (fitting/, experiments/) and the
one way to run a script as a command."""

from __future__ import annotations

import importlib.util
import os
import subprocess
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


def run_script(*args, cwd=ROOT, timeout=300) -> subprocess.CompletedProcess:
    """``python <script> <args>`` from the repository root (``cwd``) with this checkout first on
    the path; stdout and stderr captured as text."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout, env=env)
