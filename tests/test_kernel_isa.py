"""The kernels' three vector paths give the same numbers: the libraries built for this machine
(AVX-512 where it has it), for AVX2 (``ZLTORCH_MARCH=x86-64-v3``) and for generic x86-64
(``x86-64``: SSE2, the scalar random-normal transform, hence the torch draws) each run the same
multi-layout search block, on one and two threads, in a fresh process; the records must be equal
bit for bit. Slow: each target is a build of its own (cached)."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

BLOCK = r"""
import hashlib, random, sys, torch
sys.path.insert(0, "benchmarks")
from bench_loop import sample
from zltorch import kernels
from zltorch.search.evaluate import ZL_SPACE, Q_SPACE, Candidate, evaluate, params_from_values
from zltorch.search.layouts import TrainingRooms
assert kernels.fused_available(), kernels.kernel_info()["reason"]
rng = random.Random(5)
cands = [Candidate(f"z{i}", "zl", params_from_values("zl", sample(ZL_SPACE, rng)))
         for i in range(6)]
cands += [Candidate(f"q{i}", "q4", params_from_values("q", {**sample(Q_SPACE, rng),
                                                          "lr_power": 1.0})) for i in range(2)]
rooms = TrainingRooms("paper,sparse:1,corridors:0")
h = hashlib.sha256()
for threads in (1, 2):
    kernels.set_kernel_options(threads=threads)
    rec, *_ = evaluate(cands, rooms.n * 3, 6, 80, rooms.arena(3), seed=2)
    for name in sorted(rec):
        for f in ("success", "moves", "forward", "cells", "distance"):
            h.update(getattr(rec[name], f).numpy().tobytes())
print(kernels.kernel_info()["group_width_f32"], h.hexdigest())
"""


def _run(march):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    if march:
        env["ZLTORCH_MARCH"] = march
    r = subprocess.run([sys.executable, "-c", BLOCK], capture_output=True, text=True, cwd=ROOT,
                       env=env, timeout=1800)
    assert r.returncode == 0, r.stderr[-2000:]
    width, digest = r.stdout.split()[-2:]
    return int(width), digest


@pytest.mark.slow
@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"), reason="x86 targets")
def test_avx512_avx2_and_generic_paths_agree():
    native = _run(None)
    avx2 = _run("x86-64-v3")
    generic = _run("x86-64")
    assert avx2[0] == 8 and generic[0] == 8           # 32-byte groups without AVX-512
    assert avx2[1] == native[1] and generic[1] == native[1], (native, avx2, generic)
