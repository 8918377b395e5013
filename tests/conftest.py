"""Shared test helpers: one way to run a command-line script."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_script(*args, cwd=ROOT, timeout=300) -> subprocess.CompletedProcess:
    """``python <script> <args>`` from the repository root (``cwd``) with this checkout first on
    the path; stdout and stderr captured as text."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout, env=env)
