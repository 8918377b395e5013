"""Fused move kernel: the whole move of Table 2 (60 steps of Eqs. 1-9) for B agents in one call.

The kernel is a small C library (``zl_move.c`` + ``zl_move_body.h``, explicitly vectorised over
agents with GCC vector extensions, float32 and float64 variants) compiled on first use with the
system C compiler and cached, loaded with :mod:`ctypes` and called on the tensors' memory.  It
reproduces :func:`zltorch.move.run_move_torch` operation by operation; the pure-torch loop stays
the reference and the path for autograd and recordings.

>>> from zltorch.kernels import fused_available, run_move_fused
>>> fused_available()     # builds once per machine / compiler / source   # doctest: +SKIP
True

Where no compiler is found or the build fails, :func:`fused_available` is False, ONE warning says
why, and :func:`run_move_fused` runs the pure-torch path (same results, slower).

Environment variables:

* ``ZLTORCH_CACHE``      directory of the compiled library (default ``~/.cache/zltorch``);
* ``ZLTORCH_CC``         the C compiler (default ``$CC``, else ``cc`` / ``gcc`` / ``clang``);
* ``ZLTORCH_NO_FUSED=1`` never build or use the kernel (pure-torch path, no warning);
* ``ZLTORCH_THREADS``    threads for one call (default: 1 below 4096 agents, else
  ``min(2, torch.get_num_threads())``); results do not depend on it.

Subnormal floats are flushed to zero inside the kernel (x86 MXCSR FTZ+DAZ, set at entry and
restored at exit); see docs/performance.md, "For docs/model.md".
"""

from __future__ import annotations

import ctypes
import os
import threading
import warnings
import weakref
from pathlib import Path
from typing import Optional

import torch

from ..move import MoveRandom, MoveResult, run_move_torch
from ..network import ZLState
from ..params import KERNEL_PARAMS, ZLParams
from ._build import build_and_load, load_once

__all__ = ["fused_available", "run_move_fused", "run_move_fused_unchecked", "kernel_info",
           "set_kernel_options", "PARAM_ORDER"]

_HERE = Path(__file__).resolve().parent
_SOURCES = ("zl_move.c", "zl_params.h", "zl_move_body.h", "zl_rng.h", "avx_mathfun.h")
_ABI_VERSION = 2

#: Rows of the packed (len(PARAM_ORDER), B) parameter table: zltorch.params.KERNEL_PARAMS, the
#: enum ZP_* of the generated zl_params.h (checked against the compiled library when it is loaded).
PARAM_ORDER = KERNEL_PARAMS

#: Compiler flags.  No -ffast-math (it would break the operation-for-operation equivalence with
#: torch and NaN semantics); -ffp-contract=off: no fused multiply-add, as in torch's element-wise
#: ops.  -march=native is in the cache key (with the compiler's version and the CPU flags).
_BASE_FLAGS = ["-O3", "-std=gnu11", "-fPIC", "-shared", "-pthread", "-ffp-contract=off",
               "-fno-math-errno", "-fno-strict-aliasing"]
_NATIVE_FLAGS = ["-march=native"]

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
    if lib.zl_abi_version() != _ABI_VERSION or lib.zl_param_count() != len(PARAM_ORDER):
        raise OSError("ABI mismatch between the compiled kernel and the loader")
    lib.zl_param_names.restype = ctypes.c_char_p
    if tuple(lib.zl_param_names().decode().split()) != tuple(PARAM_ORDER):
        raise OSError("the kernel's parameter rows (zl_params.h) differ from "
                      "zltorch.params.KERNEL_PARAMS; regenerate it: python -m zltorch.params")
    if lib.zl_args_size() != ctypes.sizeof(_Args):
        raise OSError("zl_args layout mismatch")
    for fn in (lib.zl_move_f32, lib.zl_move_f64):
        fn.argtypes = [ctypes.POINTER(ctypes.c_int64)]
        fn.restype = ctypes.c_int


def _build_and_load() -> tuple[Optional[ctypes.CDLL], Optional[str]]:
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


def _threads_for(B: int) -> int:
    if _options["threads"] is not None:
        return max(1, int(_options["threads"]))
    if _ENV_THREADS is not None:
        return _ENV_THREADS
    return 1 if B < 4096 else max(1, min(2, torch.get_num_threads()))


# ------------------------------------------------------------------------------------------------
# Packed per-agent parameters, cached per ZLParams object
# ------------------------------------------------------------------------------------------------
_param_cache: dict = {}
_PARAM_CACHE_MAX = 16


def _tensor_versions(params: ZLParams) -> tuple:
    return tuple((v, v._version) for name in PARAM_ORDER
                 if isinstance(v := getattr(params, name), torch.Tensor))


def _packed_params(params: ZLParams, B: int, dtype: torch.dtype) -> torch.Tensor:
    """(len(PARAM_ORDER), B) contiguous table of the per-agent parameters, from
    ``params.as_tensors(B, dtype)``; cached while the (frozen) ZLParams object lives and its
    tensors are not modified in place (their version counters are checked)."""
    key = (id(params), B, dtype)
    hit = _param_cache.get(key)
    if hit is not None:
        ref, tvers, table = hit
        if ref() is params and all(t._version == v for t, v in tvers):
            return table
    if B != 1 and params.batch_size() is None:
        # Scalar parameters: every column is the same, so a new batch size (the experiment
        # drops finished agents every few hundred moves) only widens the one-agent table.
        table = _packed_params(params, 1, dtype).expand(-1, B).contiguous()
    else:
        tp = params.as_tensors(B, dtype)
        table = torch.stack([getattr(tp, name).detach().to(dtype)
                             for name in PARAM_ORDER]).contiguous()
    if len(_param_cache) >= _PARAM_CACHE_MAX:
        dead = [k for k, (r, _, _) in _param_cache.items() if r() is None]
        for k in dead or list(_param_cache)[:1]:
            _param_cache.pop(k, None)
    _param_cache[key] = (weakref.ref(params), _tensor_versions(params), table)
    return table


# ------------------------------------------------------------------------------------------------
# The move
# ------------------------------------------------------------------------------------------------
def _c(t: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    if t.dtype != dtype:
        t = t.to(dtype)
    if not t.is_contiguous():
        t = t.contiguous()
    return t


def run_move_fused(params: ZLParams, state: ZLState, cs: torch.Tensor, us_if: torch.Tensor,
                   rand: MoveRandom, aversive: bool = True) -> MoveResult:
    """One move for B agents in one call of the compiled kernel.

    Exactly the semantics of :func:`zltorch.move.run_move_torch` (``record=False``): same trace
    reset, exploration noise and random-response timing, override / force rules, US timing,
    Eq. 9 update of the neuron ``rand.pick`` and W bound.  Returns a NEW :class:`ZLState` (the
    input's tensors are not touched) in the state's dtype (float32 or float64); no gradients
    flow.  ``MoveResult.p`` and ``.y`` are None.  Falls back to the pure-torch path where the
    kernel is unavailable, for other dtypes or devices, or beyond 16 CSs / 8 responses.
    """
    B, n_cs, n_r = state.batch_size, state.n_cs, state.n_responses
    S = params.move_steps
    if _fused_ok(state):
        if cs.shape != (B, n_cs):
            raise ValueError(f"cs has shape {tuple(cs.shape)}; expected ({B}, {n_cs})")
        if us_if.shape != (B, n_r):
            raise ValueError(f"us_if has shape {tuple(us_if.shape)}; expected ({B}, {n_r})")
        if rand.noise.shape != (S, B, n_r) or rand.pick.shape != (S, B):
            raise ValueError(f"rand.noise / rand.pick have shapes {tuple(rand.noise.shape)} / "
                             f"{tuple(rand.pick.shape)}; expected ({S}, {B}, {n_r}) / ({S}, {B})")
        if rand.random_move.shape != (B,) or rand.random_response.shape != (B,):
            raise ValueError(f"rand.random_move / rand.random_response must have shape ({B},)")
    return run_move_fused_unchecked(params, state, cs, us_if, rand, aversive)


def _fused_ok(state: ZLState) -> bool:
    """Whether the kernel can run this state (else the pure-torch fallback)."""
    t = state.t_us
    return (_load() is not None and t.dtype in (torch.float32, torch.float64)
            and state.t_cs.shape[1] <= MAX_CS and state.t_r.shape[1] <= MAX_R
            and t.device.type == "cpu")


def run_move_fused_unchecked(params: ZLParams, state: ZLState, cs: torch.Tensor,
                             us_if: torch.Tensor, rand: MoveRandom,
                             aversive: bool = True) -> MoveResult:
    """:func:`run_move_fused` without the shape checks of its inputs, for a caller that made
    them itself with the right shapes (``zltorch.move.run_move_prepared``, once per move of the
    experiment).  dtypes and layouts are still converted where they differ, and the fallback
    to the pure-torch path is the same."""
    if not _fused_ok(state):
        return run_move_torch(params, state, cs, us_if, rand, aversive=aversive)
    lib = _state["lib"]
    dt = state.t_us.dtype
    B, n_cs, n_r = state.batch_size, state.n_cs, state.n_responses
    long, f = torch.long, dt
    empty = torch.empty
    t_cs, t_us, t_r = empty((B, n_cs), dtype=f), empty(B, dtype=f), empty((B, n_r), dtype=f)
    vx, w = empty((B, n_cs + n_r), dtype=f), empty((B, n_r, 2 + n_cs), dtype=f)
    r_active, r_left = empty(B, dtype=long), empty(B, dtype=long)
    response, response_step = empty(B, dtype=long), empty(B, dtype=long)
    us = empty(B, dtype=torch.bool)
    # converted inputs (copies only where dtype or layout differ), held until the call returns
    ins = (_packed_params(params, B, dt), _c(state.t_cs, f), _c(state.t_us, f),
           _c(state.t_r, f), _c(state.vx, f), _c(state.w, f), _c(state.r_active, long),
           _c(state.r_left, long), _c(cs, f), _c(us_if, f), _c(rand.noise, f),
           _c(rand.pick, long), _c(rand.random_move, torch.bool),
           _c(rand.random_response, long))
    outs = (t_cs, t_us, t_r, vx, w, r_active, r_left, response, response_step, us)
    args = _ArgArray(*_header(params, B, n_cs, n_r, aversive),
                     *[t.data_ptr() for t in ins], *[t.data_ptr() for t in outs], 0)
    fn = lib.zl_move_f64 if dt == torch.float64 else lib.zl_move_f32
    if B > 0 and fn(args) != 0:
        raise RuntimeError("zl_move kernel rejected its arguments")
    new = ZLState(t_cs=t_cs, t_us=t_us, t_r=t_r, vx=vx, w=w, r_active=r_active, r_left=r_left)
    return MoveResult(response=response, response_step=response_step, us=us, state=new,
                      p=None, y=None)


def _header(params: ZLParams, B: int, n_cs: int, n_r: int, aversive: bool) -> tuple:
    """The integer fields of the kernel's arguments (_INT_FIELDS), in order."""
    return (B, n_cs, n_r, params.move_steps, params.cs_steps, params.response_steps,
            params.us_steps, params.explore_noise_step, params.trace_reset == "move",
            params.no_response == "random", params.w_bound == "clip", bool(aversive),
            _options["flush_denormals"], _threads_for(B))
