"""Compile a C source of this folder on first use, cache the shared library, load it with ctypes.

Shared by the ZL move kernel (``zl_move.c``) and the arena kernel (``arena.c``).  The library is
cached under ``$ZLTORCH_CACHE`` (default ``~/.cache/zltorch``) by a hash of the sources, the flags,
the compiler's version and the CPU's flags, so a new source, compiler or machine builds anew and
two processes building at once never see a half-written file (atomic rename).
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import os
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Callable, Optional, Sequence

HERE = Path(__file__).resolve().parent
#: Seconds a compile may take (the fused kernels take about 25 s on an idle 2-core machine, many
#: times that on a loaded one); past it the build is given up and the torch path runs.
COMPILE_TIMEOUT_S = 900


def march_flags() -> list[str]:
    """``-march=`` of the kernels' first build attempt: ``$ZLTORCH_MARCH`` (e.g. ``x86-64-v3``,
    AVX2 without AVX-512, or ``x86-64``, the generic SSE2 code), default ``native``.  The flags
    are in the cache key, so each target has its own library; the tests build the other paths
    with it (tests/test_kernel_isa.py)."""
    return [f"-march={os.environ.get('ZLTORCH_MARCH') or 'native'}"]


def cache_dir() -> Path:
    env = os.environ.get("ZLTORCH_CACHE")
    if env:
        return Path(env).expanduser()
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")).expanduser() / "zltorch"


def find_compiler() -> Optional[str]:
    for cand in (os.environ.get("ZLTORCH_CC"), os.environ.get("CC"), "cc", "gcc", "clang"):
        if not cand:
            continue
        path = shutil.which(cand)
        if path:
            return path
    return None


def cpu_signature() -> str:
    sig = platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith(("flags", "Features", "model name")):
                    sig += "|" + line.strip()
                    if line.startswith(("flags", "Features")):
                        break
    except OSError:
        pass
    return sig


def compile_library(cc: str, flags: Sequence[str], source: Path, out: Path) -> tuple[bool, str]:
    """Compile ``source`` (with this folder on the include path) to ``out``, atomically."""
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=out.stem + ".", suffix=".so.tmp", dir=out.parent)
    os.close(fd)
    cmd = [cc, *flags, "-I", str(source.parent), str(source), "-o", tmp, "-lm"]
    # The compiler runs in a process group of its own: on a timeout the whole group is killed,
    # since killing the driver alone leaves its cc1 running on as an orphan (seen on a loaded
    # machine, where every later build then competed with the orphans).
    try:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                start_new_session=True)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        return False, f"{' '.join(cmd)}: {exc}"
    try:
        _, stderr = proc.communicate(timeout=COMPILE_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(OSError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        Path(tmp).unlink(missing_ok=True)
        return False, f"{' '.join(cmd)}: timed out after {COMPILE_TIMEOUT_S} s"
    if proc.returncode != 0:
        Path(tmp).unlink(missing_ok=True)
        return False, f"{' '.join(cmd)} failed:\n{stderr.strip()[-2000:]}"
    os.replace(tmp, out)   # atomic: concurrent builders do not see half-written files
    return True, ""


def build_and_load(prefix: str, sources: Sequence[str], flag_sets: Sequence[Sequence[str]],
                   abi_version: int, disable_env: str,
                   check: Callable[[ctypes.CDLL], None]) -> tuple[Optional[ctypes.CDLL],
                                                                  Optional[str], dict]:
    """Build (or find in the cache) and load ``sources[0]`` (which includes the others).

    ``flag_sets`` are tried in turn (e.g. with and without -march=native); ``check(lib)`` raises
    OSError or AttributeError where the library does not match its loader (it is then deleted).
    Returns (library or None, the reason it is None, {path, flags, cc})."""
    if os.environ.get(disable_env, "") not in ("", "0"):
        return None, f"{disable_env} is set", {}
    if sys.byteorder != "little":
        return None, "big-endian platform", {}
    cc = find_compiler()
    if cc is None:
        return None, "no C compiler found (set ZLTORCH_CC or CC, or install gcc)", {}
    try:
        version = subprocess.run([cc, "--version"], capture_output=True, text=True,
                                 timeout=60).stdout.strip()
    except (OSError, subprocess.SubprocessError) as exc:
        return None, f"cannot run the C compiler {cc}: {exc}", {}
    src = b"".join((HERE / name).read_bytes() for name in sources)
    errors = []
    for flags in flag_sets:
        key = hashlib.sha256(b"\0".join([src, " ".join(flags).encode(), cc.encode(),
                                         version.encode(), cpu_signature().encode(),
                                         str(abi_version).encode()])).hexdigest()[:20]
        path = cache_dir() / f"{prefix}_{key}.so"
        if not path.exists():
            ok, err = compile_library(cc, flags, HERE / sources[0], path)
            if not ok:
                errors.append(err)
                continue
        try:
            lib = ctypes.CDLL(str(path))
            check(lib)
        except (OSError, AttributeError) as exc:
            errors.append(f"loading {path}: {exc}")
            path.unlink(missing_ok=True)
            continue
        return lib, None, {"path": str(path), "flags": list(flags),
                           "cc": f"{cc} ({version.splitlines()[0]})"}
    return None, f"{sources[0]} could not be built: " + " | ".join(errors), {}


def load_once(state: dict, lock, build: Callable[[], tuple[Optional[ctypes.CDLL], Optional[str]]],
              on_failure: Optional[Callable[[str], None]] = None) -> Optional[ctypes.CDLL]:
    """``build()`` at most once per process (thread-safe), its library or None kept in
    ``state`` (keys lib, reason, tried); ``on_failure(reason)`` is called once where it fails."""
    if not state["tried"]:
        with lock:
            if not state["tried"]:
                try:
                    lib, reason = build()
                except Exception as exc:  # any surprise while building: fall back, say why
                    lib, reason = None, f"{type(exc).__name__}: {exc}"
                state.update(lib=lib, reason=reason, tried=True)
                if lib is None and on_failure is not None:
                    on_failure(reason)
    return state["lib"]
