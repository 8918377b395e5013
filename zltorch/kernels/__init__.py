"""Fused move kernel: the whole move of Table 2 (60 steps of Eqs. 1-9) for B agents in one call.

A leaf of the package: it takes arrays and returns arrays and imports nothing of zltorch outside
``kernels/``.  :mod:`zltorch.network_move` owns the choice of backend and the fallback, packs the
parameters (rows in the order of ``zltorch.params.KERNEL_PARAMS``, declared to this module with
:func:`require_param_rows`) and wraps the outputs in a ZLState.

The kernel is a small C library (``zl_move.c`` + ``zl_move_body.h``, explicitly vectorised over
agents with GCC vector extensions, float32 and float64 variants) compiled on first use with the
system C compiler and cached, loaded with :mod:`ctypes` and called on the tensors' memory.  It
reproduces the pure-torch move of :mod:`zltorch.network_move` operation by operation; the
pure-torch loop stays the reference and the path for autograd and recordings.

>>> from zltorch.kernels import fused_available
>>> fused_available()     # builds once per machine / compiler / source   # doctest: +SKIP
True

Where no compiler is found or the build fails, :func:`fused_available` is False, ONE warning says
why, and ``zltorch.network_move.run_move`` runs the pure-torch path (same results, slower).

Environment variables:

* ``ZLTORCH_CACHE``      directory of the compiled library (default ``~/.cache/zltorch``);
* ``ZLTORCH_CC``         the C compiler (default ``$CC``, else ``cc`` / ``gcc`` / ``clang``);
* ``ZLTORCH_MARCH``      the ``-march`` of the build (default ``native``; e.g. ``x86-64-v3`` for
  the AVX2 path, ``x86-64`` for the generic one);
* ``ZLTORCH_NO_FUSED=1`` never build or use the kernel (pure-torch path, no warning);
* ``ZLTORCH_THREADS``    threads for one call (default: 1 below 4096 agents, else
  ``min(2, torch.get_num_threads())``; the experiment loop's moves, :func:`loop_threads`, from
  1,024 agents on); results do not depend on it.

Subnormal floats are flushed to zero inside the kernel (x86 MXCSR FTZ+DAZ, set at entry and
restored at exit); see docs/performance.md, "For docs/model.md".
"""

from __future__ import annotations

import ctypes
import os
import re
import threading
import warnings
from pathlib import Path
from typing import Optional, Sequence

import torch

from ._build import build_and_load, load_once, march_flags

__all__ = ["fused_available", "kernel_info", "set_kernel_options", "require_param_rows",
           "int_args", "move", "MAX_CS", "MAX_R", "loop_threads"]

_HERE = Path(__file__).resolve().parent
_SOURCES = ("zl_move.c", "zl_params.h", "zl_move_body.h", "zl_rng.h", "avx_mathfun.h",
            "zl_fit_body.h", "zl_vec.h", "zl_vec_end.h", "zl_loop_par.h")
_ABI_VERSION = 3

#: Rows of the packed parameter table that the caller packs (require_param_rows), checked against
#: the enum ZP_* of the generated zl_params.h when the library is loaded.
_param_rows: dict = {"names": None}


def require_param_rows(names: Sequence[str]) -> None:
    """Declare the rows of the packed parameter table that the caller will pass (in order);
    the kernel is used only if its zl_params.h lists the same names in the same order."""
    _param_rows["names"] = tuple(names)


#: Compiler flags.  No -ffast-math (it would break the operation-for-operation equivalence with
#: torch and NaN semantics); -ffp-contract=off: no fused multiply-add, as in torch's element-wise
#: ops (the choice likelihood in zl_move.c turns it on for itself with a pragma).
#: -march=native is in the cache key (with the compiler's version and the CPU flags).
_BASE_FLAGS = ["-O3", "-std=gnu11", "-fPIC", "-shared", "-pthread", "-ffp-contract=off",
               "-fno-math-errno", "-fno-strict-aliasing"]
_NATIVE_FLAGS = march_flags()

MAX_CS, MAX_R = 16, 8   # ZL_MAX_CS, ZL_MAX_R in zl_move.c


_INT_FIELDS = ("B", "n_cs", "n_r", "S", "cs_steps", "resp_steps", "us_steps", "explore_step",
               "trace_reset_move", "no_resp_random", "clip", "aversive", "ftz", "nthreads")
_PTR_FIELDS = ("params", "in_t_cs", "in_t_us", "in_t_r", "in_vx", "in_w", "in_r_active",
               "in_r_left", "cs", "us_if", "noise", "pick", "random_move", "random_response",
               "out_t_cs", "out_t_us", "out_t_r", "out_vx", "out_w", "out_r_active",
               "out_r_left", "out_response", "out_response_step", "out_us", "active")


class _Args(ctypes.Structure):
    """Mirror of ``zl_args`` in zl_move.c: 8-byte fields only, so that it is passed as a plain
    array of int64 (cheaper to build than the Structure)."""
    _fields_ = ([(n, ctypes.c_int64) for n in _INT_FIELDS]
                + [(n, ctypes.c_void_p) for n in _PTR_FIELDS])


_ArgArray = ctypes.c_int64 * (len(_INT_FIELDS) + len(_PTR_FIELDS))


# ------------------------------------------------------------------------------------------------
# Build and load
# ------------------------------------------------------------------------------------------------
_lock = threading.Lock()
_state: dict = {"tried": False, "lib": None, "reason": None, "path": None, "flags": None,
                "cc": None}
_options = {"flush_denormals": True, "threads": None}
try:
    _ENV_THREADS = max(1, int(os.environ["ZLTORCH_THREADS"]))
except (KeyError, ValueError):
    _ENV_THREADS = None


def _check(lib: ctypes.CDLL) -> None:
    if lib.zl_abi_version() != _ABI_VERSION:
        raise OSError("ABI mismatch between the compiled kernel and the loader")
    lib.zl_param_names.restype = ctypes.c_char_p
    rows = tuple(lib.zl_param_names().decode().split())
    if _param_rows["names"] is None:
        raise OSError("the parameter rows were not declared (kernels.require_param_rows)")
    if rows != _param_rows["names"] or lib.zl_param_count() != len(rows):
        raise OSError(f"the kernel's parameter rows (zl_params.h: {' '.join(rows)}) differ from "
                      f"zltorch.params.KERNEL_PARAMS; regenerate it: python -m zltorch.params")
    if lib.zl_args_size() != ctypes.sizeof(_Args):
        raise OSError("zl_args layout mismatch")
    for fn in (lib.zl_move_f32, lib.zl_move_f64):
        fn.argtypes = [ctypes.POINTER(ctypes.c_int64)]
        fn.restype = ctypes.c_int


def _header_rows() -> tuple:
    """The rows that zl_params.h (the header the kernel is compiled with) declares."""
    m = re.search(r'#define ZL_PARAM_NAMES "([^"]*)"', (_HERE / "zl_params.h").read_text())
    return tuple(m.group(1).split()) if m else ()


def _build_and_load() -> tuple[Optional[ctypes.CDLL], Optional[str]]:
    # Before compiling: the header must declare the rows the caller packs (a stale header is
    # never compiled; the loaded library is checked again in _check).
    if _param_rows["names"] is not None and _header_rows() != _param_rows["names"]:
        return None, ("zl_params.h does not list zltorch.params.KERNEL_PARAMS; regenerate it: "
                      "python -m zltorch.params")
    lib, reason, info = build_and_load("zl_move", _SOURCES, (_BASE_FLAGS + _NATIVE_FLAGS,
                                                              _BASE_FLAGS),
                                       _ABI_VERSION, "ZLTORCH_NO_FUSED", _check)
    _state.update(info)
    return lib, reason


def _warn_unavailable(reason: str) -> None:
    if os.environ.get("ZLTORCH_NO_FUSED", "") in ("", "0"):   # switched off on purpose: quiet
        warnings.warn(f"zltorch: the fused move kernel is not available ({reason}); "
                      f"the pure-torch path is used instead (same results, about "
                      f"10-100x slower).", RuntimeWarning, stacklevel=5)


def _load() -> Optional[ctypes.CDLL]:
    return load_once(_state, _lock, _build_and_load, _warn_unavailable)


def fused_available() -> bool:
    """Whether the compiled move kernel can be used (builds and loads it on the first call; the
    answer is cached; on failure one warning says why and that the pure-torch path is used)."""
    return _load() is not None


def kernel_info() -> dict:
    """Where the compiled kernel is, with which compiler and flags (or why it is missing)."""
    lib = _load()
    info = {"available": lib is not None, "reason": _state["reason"], "path": _state["path"],
            "compiler": _state["cc"], "flags": _state["flags"], **_options}
    if lib is not None:
        info["group_width_f32"] = lib.zl_group_width(0)
        info["group_width_f64"] = lib.zl_group_width(1)
    return info


_KEEP = object()


def set_kernel_options(flush_denormals: Optional[bool] = None, threads=_KEEP) -> dict:
    """Set kernel options, returning the previous ones.  ``flush_denormals`` (default True):
    flush subnormal floats to zero inside the kernel (off only to measure what it saves);
    ``threads``: threads per call (None: automatic, see the module docstring)."""
    old = dict(_options)
    if flush_denormals is not None:
        _options["flush_denormals"] = bool(flush_denormals)
    if threads is not _KEEP:
        _options["threads"] = None if threads is None else int(threads)
    return old


def _threads_for(B: int, parallel_from: int = 4096) -> int:
    """Threads of one call: the kernel option or ZLTORCH_THREADS where set, else one below
    ``parallel_from`` agents and min(2, torch threads) from there on."""
    if _options["threads"] is not None:
        return max(1, int(_options["threads"]))
    if _ENV_THREADS is not None:
        return _ENV_THREADS
    return 1 if B < parallel_from else max(1, min(2, torch.get_num_threads()))


def loop_threads(B: int) -> int:
    """Threads of the compiled experiment loop's moves for a batch of B agents (zl_loop_par.h):
    as :func:`_threads_for`, from 1,024 agents on (a move of the batch is then over a
    millisecond, far above its five barriers; smaller batches, e.g. the tests', stay on one
    thread, where a shared machine's scheduler cannot stall a barrier)."""
    return _threads_for(B, parallel_from=1024)


# ------------------------------------------------------------------------------------------------
# The call
# ------------------------------------------------------------------------------------------------
def int_args(B: int, n_cs: int, n_r: int, S: int, cs_steps: int, resp_steps: int, us_steps: int,
             explore_step: int, trace_reset_move: bool, no_resp_random: bool, clip: bool,
             aversive: bool) -> tuple:
    """The integer fields of the kernel's arguments (``zl_args``), the kernel options added."""
    return (B, n_cs, n_r, S, cs_steps, resp_steps, us_steps, explore_step, trace_reset_move,
            no_resp_random, clip, aversive, _options["flush_denormals"], _threads_for(B))


def move(ints: tuple, ins: Sequence[torch.Tensor], outs: Sequence[torch.Tensor],
         double: bool) -> None:
    """One move of B agents: ``ints`` from :func:`int_args`; ``ins`` the packed parameter table
    and the inputs, ``outs`` the outputs, in the order of ``zl_args`` (contiguous CPU tensors of
    the right dtypes and shapes: the caller checks them); float64 where ``double``."""
    lib = _state["lib"]
    args = _ArgArray(*ints, *[t.data_ptr() for t in ins], *[t.data_ptr() for t in outs], 0)
    fn = lib.zl_move_f64 if double else lib.zl_move_f32
    if ints[0] > 0 and fn(args) != 0:
        raise RuntimeError("zl_move kernel rejected its arguments")
