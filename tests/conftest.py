"""What every test module shares: the one loader of the scripts (fitting/, experiments/) and the
one way to run a script as a command."""

from __future__ import annotations

import glob
import importlib.util
import os
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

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


# ------------------------------------------------------------------------------------------------
# A PostgreSQL server for the tests of several workers on one storage: $ZLTORCH_TEST_POSTGRES_URL
# (set by `.ci/postgres.sh start`), or a throwaway cluster of its own, or a skip with the reason.
# Never the kept server of experiments/studies_server.sh.
def _pg_bin():
    for d in sorted(glob.glob("/usr/lib/postgresql/*/bin"), reverse=True):
        if os.access(f"{d}/initdb", os.X_OK) and os.access(f"{d}/pg_ctl", os.X_OK):
            return d
    d = shutil.which("initdb")
    return os.path.dirname(d) if d else None


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def postgres_url():
    url = os.environ.get("ZLTORCH_TEST_POSTGRES_URL")
    if importlib.util.find_spec("psycopg") is None and importlib.util.find_spec("psycopg2") is None:
        pytest.skip("no PostgreSQL driver for Python: pip install 'psycopg[binary]' "
                    "(the lead's 'postgres' extra)")
    if url:
        yield url
        return
    bindir = _pg_bin()
    if bindir is None:
        pytest.skip("no PostgreSQL server binaries (initdb/pg_ctl): apt-get install postgresql, "
                    "or run `eval \"$(bash .ci/postgres.sh start)\"`")
    pre = []
    if os.geteuid() == 0:
        try:
            import pwd
            pwd.getpwnam("postgres")
        except KeyError:
            pytest.skip("running as root and no 'postgres' user to run the server as")
        pre = ["runuser", "-u", "postgres", "--"]
    d = tempfile.mkdtemp(prefix="zltorch-pg-")
    if os.geteuid() == 0:
        shutil.chown(d, "postgres")
    port = _free_port()
    def run(*a):
        return subprocess.run(pre + list(a), capture_output=True, text=True, timeout=120)

    # SQL_ASCII (what initdb makes in the C locale): open_storage must cope with it (its text
    # comes back as bytes unless the client encoding is set; it once failed intermittently)
    r = run(f"{bindir}/initdb", "-D", f"{d}/data", "-A", "trust", "-U", "tuner", "-E", "SQL_ASCII",
            "--locale=C")
    if r.returncode:
        shutil.rmtree(d, ignore_errors=True)
        pytest.skip(f"initdb failed: {r.stderr.strip()[-300:]}")
    r = run(f"{bindir}/pg_ctl", "-D", f"{d}/data", "-l", f"{d}/log", "-w", "-t", "30", "-o",
            f"-p {port} -k {d} -c listen_addresses=127.0.0.1 -c fsync=off", "start")
    if r.returncode:
        log = Path(f"{d}/log").read_text()[-300:] if Path(f"{d}/log").exists() else ""
        shutil.rmtree(d, ignore_errors=True)
        pytest.skip(f"PostgreSQL server did not start: {r.stderr.strip()[-200:]} {log}")
    try:
        r = run(f"{bindir}/createdb", "-h", "127.0.0.1", "-p", str(port), "-U", "tuner", "optuna")
        assert r.returncode == 0, r.stderr
        yield f"postgresql://tuner@127.0.0.1:{port}/optuna"
    finally:
        run(f"{bindir}/pg_ctl", "-D", f"{d}/data", "-m", "fast", "-w", "stop")
        shutil.rmtree(d, ignore_errors=True)

