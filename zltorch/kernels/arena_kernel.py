"""Loader of the C fast path of :class:`zltorch.arena.RaycastArena` (``arena.c``, docs/arena.md).

``arena.c`` is compiled on first use with the system C compiler and cached (the compiler lookup,
the cache directory and the CPU signature are the ZL move kernel's helpers of
:mod:`zltorch.kernels`; the cache key here is the hash of ``arena.c`` + flags + compiler + CPU),
loaded with :mod:`ctypes` and called on the tensors' memory.

>>> from zltorch.kernels.arena_kernel import arena_kernel_available
>>> arena_kernel_available()      # builds once per machine / compiler / source  # doctest: +SKIP
True

Environment: ``ZLTORCH_CACHE``, ``ZLTORCH_CC`` as for the move kernel; ``ZLTORCH_NO_ARENA_C=1``
never builds or uses it (``RaycastArena(backend="auto")`` then runs the torch path, no warning).
"""

from __future__ import annotations

import ctypes
import math
import threading
from pathlib import Path
from typing import Optional

import numpy as np
import torch

from ._build import build_and_load, load_once, march_flags

__all__ = ["arena_kernel_available", "arena_kernel_info", "ArenaKernel"]

_HERE = Path(__file__).resolve().parent
_SOURCE = _HERE / "arena.c"
_ABI_VERSION = 2
#: No -ffast-math and no fused multiply-add: IEEE arithmetic operation for operation as torch's
#: element-wise ops (the equivalence tests in tests/test_arena_fast.py rely on it).
_BASE_FLAGS = ["-O3", "-std=gnu11", "-fPIC", "-shared", "-ffp-contract=off", "-fno-math-errno",
               "-fno-strict-aliasing"]
_NATIVE_FLAGS = march_flags()
#: Segments farther than the shape (cone reach, swept rectangle, turning disc) + this margin (cm)
#: from it are culled before the exact tests: far beyond float rounding, so no result changes.
CULL_MARGIN = 0.1

_lock = threading.Lock()
_state: dict = {"tried": False, "lib": None, "reason": None, "path": None, "flags": None,
                "cc": None}


class _Geom(ctypes.Structure):
    """Mirror of ``arena_geom`` in arena.c."""
    _fields_ = [
        ("n_cells", ctypes.c_int64), ("n_rays", ctypes.c_int64),
        ("angles", ctypes.c_void_p), ("cell_off", ctypes.c_void_p), ("segs", ctypes.c_void_p),
        *[(n, ctypes.c_double) for n in (
            "cell_size", "reach", "threshold", "energy_scale", "ray_width", "half", "step",
            "half_step", "radius", "turn", "cos_turn", "sin_turn", "two_pi", "trav_fwd",
            "trav_turn")],
        ("sp", (ctypes.c_double * 2) * 5),
        *[(n, ctypes.c_double) for n in ("cull_sense", "cull_rect_start", "cull_rect_fwd",
                                         "cull_turn")],
        ("cos_ang", ctypes.c_void_p), ("sin_ang", ctypes.c_void_p),
        ("cone_cs", (ctypes.c_double * 4) * 5), ("cull_margin", ctypes.c_double),
    ]


def _check(lib: ctypes.CDLL) -> None:
    if lib.arena_abi_version() != _ABI_VERSION:
        raise OSError("ABI mismatch between the compiled arena kernel and the loader")
    if lib.arena_geom_size() != ctypes.sizeof(_Geom):
        raise OSError("arena_geom layout mismatch")
    i64, ptr = ctypes.c_int64, ctypes.c_void_p
    for sfx in ("f32", "f64"):
        fn = getattr(lib, f"arena_sense_{sfx}")
        fn.argtypes, fn.restype = [ptr, i64, ptr, ptr, ptr, ptr, ptr, ptr], i64
        fn = getattr(lib, f"arena_outcomes_{sfx}")
        fn.argtypes, fn.restype = [ptr, i64, ptr, ptr, ptr, ptr, ptr], i64
        fn = getattr(lib, f"arena_step_{sfx}")
        fn.argtypes, fn.restype = [ptr, i64] + [ptr] * 17, i64
    lib.arena_max_candidates.restype = lib.arena_max_rays.restype = i64


def _build_and_load() -> tuple[Optional[ctypes.CDLL], Optional[str]]:
    lib, reason, info = build_and_load("arena", ("arena.c",), (_BASE_FLAGS + _NATIVE_FLAGS,
                                                               _BASE_FLAGS),
                                       _ABI_VERSION, "ZLTORCH_NO_ARENA_C", _check)
    _state.update(info)
    return lib, reason


def _load() -> Optional[ctypes.CDLL]:
    return load_once(_state, _lock, _build_and_load)


def arena_kernel_available() -> bool:
    """Whether the compiled arena kernel can be used (builds and loads it on the first call)."""
    return _load() is not None


def arena_kernel_info() -> dict:
    """Where the compiled arena kernel is, compiler and flags, or why it is missing."""
    lib = _load()
    return {"available": lib is not None, "reason": _state["reason"], "path": _state["path"],
            "compiler": _state["cc"], "flags": _state["flags"]}


def unavailable_reason() -> Optional[str]:
    _load()
    return _state["reason"]


def _ptr(t) -> Optional[int]:
    return None if t is None else t.data_ptr()


class ArenaKernel:
    """The constants of one :class:`RaycastArena` laid out for arena.c, and the three calls.

    Built from the arena's own tensors: the per-cell candidate table ``arena._cells`` becomes CSR
    arrays (its far-away padding rows dropped, order kept), the ray angles ``arena._angles`` are
    used as they are (arena dtype), and every Python-float constant is passed as a double that the
    C code rounds to the dtype where torch does.
    """

    def __init__(self, arena) -> None:
        lib = _load()
        if lib is None:
            raise RuntimeError(f"the C arena kernel is not available: {_state['reason']}")
        self.lib = lib
        self.dtype = arena.dtype
        sfx = "f64" if arena.dtype == torch.float64 else "f32"
        self._sense = getattr(lib, f"arena_sense_{sfx}")
        self._outcomes = getattr(lib, f"arena_outcomes_{sfx}")
        self._step = getattr(lib, f"arena_step_{sfx}")
        cells = arena._cells  # (C, K, 5) ax, ay, dx, dy, 1/len; padding rows at 1e4 + size
        far = 1e4 + arena.size
        real = cells[..., 0] < far
        counts = real.sum(1)
        # padding rows are at the end of each cell's list
        assert bool((real == (torch.arange(cells.shape[1])[None, :] < counts[:, None])).all())
        if int(counts.max()) > lib.arena_max_candidates():
            raise RuntimeError(f"a cell has {int(counts.max())} candidate segments; arena.c "
                               f"handles at most {lib.arena_max_candidates()}")
        self._segs = cells[real].contiguous()                      # (nnz, 5) arena dtype
        self._cell_off = torch.cat([torch.zeros(1, dtype=torch.long),
                                    counts.cumsum(0)]).contiguous()
        if arena.n_rays > lib.arena_max_rays():
            raise RuntimeError(f"n_rays={arena.n_rays}: arena.c handles at most "
                               f"{lib.arena_max_rays()}")
        self._angles = arena._angles.contiguous()                  # (5, R) arena dtype
        a64 = self._angles.double()
        self._cos_ang, self._sin_ang = torch.cos(a64).contiguous(), torch.sin(a64).contiguous()
        # libm's values, not torch's: they feed a double-precision angle addition in arena.c
        self._cos_ang.copy_(torch.from_numpy(np.cos(a64.numpy())))
        self._sin_ang.copy_(torch.from_numpy(np.sin(a64.numpy())))
        g = _Geom()
        g.n_cells, g.n_rays = arena._n_cells, arena.n_rays
        g.angles, g.cell_off, g.segs = (self._angles.data_ptr(), self._cell_off.data_ptr(),
                                        self._segs.data_ptr())
        h, st = arena.robot_size / 2, arena.step_length
        r, d = arena.turning_radius, arena.turn_angle
        g.cell_size, g.reach, g.threshold = arena._cell_size, arena.reach, arena.threshold
        g.energy_scale, g.ray_width = arena.energy_scale, arena.ray_width
        g.half, g.step, g.half_step, g.radius, g.turn = h, st, 0.5 * st, r, d
        g.cos_turn, g.sin_turn, g.two_pi = math.cos(d), math.sin(d), 2 * math.pi
        # torch.where(a == 0, st, r * turn) is a float32 tensor, then .to(distance.dtype)
        g.trav_fwd, g.trav_turn = float(np.float32(st)), float(np.float32(r * d))
        for k, (pf, pl) in enumerate(arena.sensor_positions.tolist()):
            g.sp[k][0], g.sp[k][1] = pf, pl
        m = CULL_MARGIN
        g.cull_sense = arena.reach + m
        g.cull_rect_start = math.hypot(h, h) + m
        g.cull_rect_fwd = math.hypot(h + 0.5 * st, h) + m
        g.cull_turn = math.hypot(h, h + r) + m
        g.cos_ang, g.sin_ang = self._cos_ang.data_ptr(), self._sin_ang.data_ptr()
        half = arena.cone_angle / 2
        for k, face in enumerate(arena.sensor_angles.tolist()):
            for q, v in enumerate((math.cos(face), math.sin(face), math.cos(half), math.sin(half))):
                g.cone_cs[k][q] = v
        g.cull_margin = m
        self._geom = g
        self._gp = ctypes.addressof(g)

    # every tensor argument must be contiguous CPU memory of the right dtype; RaycastArena checks.
    # layout: None (one layout) or (B,) long, each agent's block of the candidate table (multi.py)
    def energy(self, x, y, th, layout=None) -> torch.Tensor:
        B = x.shape[0]
        e = torch.empty((B, 5), dtype=self.dtype)
        self._sense(self._gp, B, _ptr(layout), x.data_ptr(), y.data_ptr(), th.data_ptr(),
                    e.data_ptr(), None)
        return e

    def sense(self, x, y, th, layout=None) -> torch.Tensor:
        B = x.shape[0]
        bits = torch.empty((B, 5), dtype=torch.bool)
        self._sense(self._gp, B, _ptr(layout), x.data_ptr(), y.data_ptr(), th.data_ptr(), None,
                    bits.data_ptr())
        return bits

    def outcomes(self, x, y, th, layout=None) -> torch.Tensor:
        B = x.shape[0]
        out = torch.empty((B, 3), dtype=torch.bool)
        self._outcomes(self._gp, B, _ptr(layout), x.data_ptr(), y.data_ptr(), th.data_ptr(),
                       out.data_ptr())
        return out

    def step(self, x, y, th, layout, dist, nfwd, nmov, actions, outcomes):
        """Returns ``(bad_index, (x, y, th, dist), (n_forward, n_moves), collided, bits)``;
        bad_index >= 0 is the first action not in {0, 1, 2} (then the outputs are garbage)."""
        B = x.shape[0]
        fl = torch.empty((4, B), dtype=self.dtype)   # x, y, heading, distance
        lg = torch.empty((2, B), dtype=torch.long)   # n_forward, n_moves
        bo = torch.empty(6 * B, dtype=torch.bool)    # collided, then the (B, 5) sensors
        # the output blocks: base pointers, and the byte strides of their rows
        fp, nf = fl.data_ptr(), B * fl.element_size()
        lp, nl, bp = lg.data_ptr(), 8 * B, bo.data_ptr()
        bad = self._step(self._gp, B, _ptr(layout), x.data_ptr(), y.data_ptr(), th.data_ptr(),
                         dist.data_ptr(),
                         nfwd.data_ptr(), nmov.data_ptr(), actions.data_ptr(),
                         None if outcomes is None else outcomes.data_ptr(),
                         fp, fp + nf, fp + 2 * nf, fp + 3 * nf, lp, lp + nl, bp, bp + B)
        return bad, fl.unbind(0), lg.unbind(0), bo[:B], bo[B:].view(B, 5)
