"""Loader of the delta-rule likelihood kernel (``delta_fit.c``): the log-likelihood of rw / rw2
and its gradient in the natural parameters for B agents in one call.

A leaf like the rest of ``kernels/``: contiguous CPU tensors in, outputs filled;
:mod:`zltorch.fit.models.delta_fused` wraps it in a ``torch.autograd.Function`` and keeps the
torch likelihood as the reference. Compiled on first use and cached as the other kernels
(``ZLTORCH_CACHE``, ``ZLTORCH_CC``); ``ZLTORCH_NO_DELTA_C=1`` never builds or uses it (the
callers then run the torch path, no warning).
"""

from __future__ import annotations

import ctypes
import threading
import warnings
from typing import Optional

from ._build import build_and_load, load_once

__all__ = ["delta_kernel_available", "delta_kernel_info", "delta_pass", "MAX_CUES",
           "MAX_RESPONSES", "MAX_RATES"]

_SOURCE = "delta_fit.c"
_ABI_VERSION = 1
#: IEEE arithmetic as written (no fused multiply-add), so the results do not depend on -march
_BASE_FLAGS = ["-O2", "-std=gnu11", "-fPIC", "-shared", "-ffp-contract=off", "-fno-math-errno"]
MAX_CUES, MAX_RESPONSES, MAX_RATES = 8, 4, 4

_lock = threading.Lock()
_state: dict = {"tried": False, "lib": None, "reason": None, "path": None, "flags": None,
                "cc": None}


def _check(lib: ctypes.CDLL) -> None:
    i64, ptr = ctypes.c_int64, ctypes.c_void_p
    for name in ("df_abi_version", "df_max_cues", "df_max_resp", "df_max_rates"):
        getattr(lib, name).restype = i64
    if lib.df_abi_version() != _ABI_VERSION:
        raise OSError("ABI mismatch between the compiled delta-rule kernel and the loader")
    if (lib.df_max_cues(), lib.df_max_resp(), lib.df_max_rates()) != (MAX_CUES, MAX_RESPONSES,
                                                                      MAX_RATES):
        raise OSError("the delta-rule kernel's table sizes differ from the loader's")
    lib.delta_fit_f64.argtypes = [i64] * 5 + [ptr] * 12
    lib.delta_fit_f64.restype = i64


def _build() -> tuple[Optional[ctypes.CDLL], Optional[str]]:
    lib, reason, info = build_and_load("delta_fit", (_SOURCE,), (_BASE_FLAGS,), _ABI_VERSION,
                                       "ZLTORCH_NO_DELTA_C", _check)
    _state.update(info)
    return lib, reason


def _warn(reason: str) -> None:
    if "ZLTORCH_NO_DELTA_C" not in reason:
        warnings.warn(f"zltorch: the delta-rule kernel is not available ({reason}); the torch "
                      f"likelihood is used instead (same results, slower).", RuntimeWarning,
                      stacklevel=5)


def delta_kernel_available() -> bool:
    """Whether the compiled kernel can be used (built and loaded on the first call)."""
    return load_once(_state, _lock, _build, _warn) is not None


def delta_kernel_info() -> dict:
    """Where the library is, its flags and compiler (after :func:`delta_kernel_available`)."""
    return {k: _state[k] for k in ("path", "flags", "cc", "reason")}


def delta_pass(sizes: tuple, tensors: dict) -> None:
    """One call of ``delta_fit_f64``: sizes (B, T, n_cues, n_responses, R); tensors rates (B, R),
    beta (B,) float64, agent_subject (B,) int64, cues, responses, rate_index (S, T) int64,
    outcomes, valid (S, T) and weight (B, T) float64, outputs ll (B,), grad (B, R + 1) and
    trial_logp (B, T) or None; contiguous CPU tensors (the caller checks)."""
    names = ("rates", "beta", "agent_subject", "cues", "responses", "rate_index", "outcomes",
             "valid", "weight", "ll", "grad", "trial_logp")
    ptrs = [None if tensors.get(n) is None else tensors[n].data_ptr() for n in names]
    code = _state["lib"].delta_fit_f64(*[int(x) for x in sizes], *ptrs)
    if code != 0:
        raise RuntimeError(f"delta_fit kernel rejected its sizes {sizes} (code {code})")
