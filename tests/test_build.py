"""zltorch/kernels/_build.py: a compile that fails or times out leaves no file behind, and a
timed-out compiler is killed with its whole process group (no orphaned cc1)."""

import os
import shutil
import time

import pytest

from zltorch.kernels import _build

pytestmark = pytest.mark.skipif(_build.find_compiler() is None, reason="no C compiler")


def test_a_compile_builds_fails_and_times_out_cleanly(tmp_path, monkeypatch):
    cc = _build.find_compiler()
    src = tmp_path / "x.c"
    src.write_text("int f(void) { return 1; }\n")
    ok, msg = _build.compile_library(cc, ["-O1", "-shared", "-fPIC"], src, tmp_path / "a.so")
    assert ok and msg == "" and (tmp_path / "a.so").exists()
    src.write_text("int f(void) { return }\n")
    ok, msg = _build.compile_library(cc, ["-O1", "-shared", "-fPIC"], src, tmp_path / "b.so")
    assert not ok and "failed" in msg
    monkeypatch.setattr(_build, "COMPILE_TIMEOUT_S", 1e-4)
    src.write_text("int f(void) { return 1; }\n")
    ok, msg = _build.compile_library(cc, ["-O1", "-shared", "-fPIC"], src, tmp_path / "c.so")
    assert not ok and "timed out" in msg
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.so", "x.c"]   # no .so.tmp left


def test_the_compiler_is_its_own_process_group(tmp_path, monkeypatch):
    """A 'compiler' that starts a child and hangs: on the timeout both are gone."""
    if shutil.which("sh") is None:
        pytest.skip("no sh")
    pidfile = tmp_path / "child.pid"
    fake = tmp_path / "fakecc"
    fake.write_text(f"#!/bin/sh\nsleep 30 &\necho $! > {pidfile}\nwait\n")
    fake.chmod(0o755)
    monkeypatch.setattr(_build, "COMPILE_TIMEOUT_S", 1.0)
    src = tmp_path / "x.c"
    src.write_text("int f(void) { return 1; }\n")
    ok, msg = _build.compile_library(str(fake), [], src, tmp_path / "d.so")
    assert not ok and "timed out" in msg
    pid = int(pidfile.read_text())
    for _ in range(50):                 # the SIGKILL is delivered, the zombie reaped by init
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    else:
        with open(f"/proc/{pid}/stat") as f:
            assert f.read().split()[2] == "Z", "the compiler's child survived the timeout"
