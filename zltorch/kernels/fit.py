"""The choice-likelihood kernel: every trial of a choice data set for B agents in one call, with
forward-mode sensitivities (``zl_fit_body.h``, compiled into the move kernel's library).

A leaf like the rest of ``kernels/``: it takes contiguous CPU tensors and fills the outputs;
:mod:`zltorch.fit.models.zl.fused` builds the inputs from a ZLParams and a ChoiceData, wraps the
call in a
``torch.autograd.Function`` and keeps the torch path (zltorch.fit.models.zl.likelihood) as the
reference.
"""

from __future__ import annotations

import ctypes
from typing import Mapping, Optional

import torch

from . import _options, _state, _threads_for, fused_available

__all__ = ["fit_available", "fit_pass", "MAX_TANGENTS", "ROW_W0", "RULES"]

#: The choice rules of the kernel, by their ``rule`` code (zl_fit_body.h).
RULES = {"softmax": 0, "zl": 1}

_INT_FIELDS = ("B", "T", "n_cs", "n_r", "S", "cs_steps", "resp_steps", "us_steps",
               "trace_reset_move", "clip", "aversive", "K", "simulate", "has_lapse", "rule",
               "go_nogo", "ftz", "nthreads")
_PTR_FIELDS = ("tan_rows", "params", "rule_param", "lapse", "in_t_cs", "in_t_us", "in_t_r",
               "in_vx", "in_w", "in_r_active", "in_r_left", "cs", "us_if", "choice", "mask", "u",
               "fire_step", "trial_aversive",
               "logp", "score", "response_step", "margin", "y_star", "out_t_cs", "out_t_us",
               "out_t_r", "out_vx", "out_w", "out_r_active", "out_r_left",
               "nbr_logp", "nbr_score", "w_seed")

#: Tangents one call carries (ZF_MAX_K in zl_fit_body.h).
MAX_TANGENTS = 16

#: ``tan_rows`` of a tangent of the initial weights W(0) only, seeded by ``w_seed``
#: (ZF_ROW_W0 in zl_fit_body.h).
ROW_W0 = -1


class _FitArgs(ctypes.Structure):
    """Mirror of ``zf_args`` in zl_fit_body.h."""
    _fields_ = ([(n, ctypes.c_int64) for n in _INT_FIELDS]
                + [("omega_temperature", ctypes.c_double)]
                + [(n, ctypes.c_void_p) for n in _PTR_FIELDS])


_checked = {"ok": None}


#: A pass over a data set is ~10^4 steps per agent, so threads pay off from a few groups on.
_PARALLEL_FROM = 16


def fit_available() -> bool:
    """Whether the compiled likelihood kernel can be used (the move kernel's library, built on
    first use; False where it is unavailable, with the move kernel's one warning)."""
    if _checked["ok"] is None:
        ok = fused_available()
        if ok:
            lib = _state["lib"]
            ok = (lib.zl_fit_args_size() == ctypes.sizeof(_FitArgs)
                  and lib.zl_fit_max_k() == MAX_TANGENTS)
            lib.zl_fit_f64.argtypes = [ctypes.POINTER(_FitArgs)]
            lib.zl_fit_f64.restype = ctypes.c_int
        _checked["ok"] = bool(ok)
    return _checked["ok"]


def fit_pass(ints: Mapping[str, int], omega_temperature: float,
             tensors: Mapping[str, Optional[torch.Tensor]]) -> None:
    """One call of ``zl_fit_f64``.  ``ints``: the integer fields but ``ftz`` and ``nthreads``
    (added here from the kernel options); ``tensors``: every pointer field, a contiguous CPU
    tensor of the documented dtype and shape, or None (NULL) where the field is optional.  The
    caller checks shapes and dtypes (zltorch.fit.models.zl.fused does)."""
    args = _FitArgs(**{n: int(ints[n]) for n in _INT_FIELDS if n not in ("ftz", "nthreads")},
                    ftz=int(_options["flush_denormals"]),
                    nthreads=_threads_for(int(ints["B"]), _PARALLEL_FROM),
                    omega_temperature=float(omega_temperature))
    for n in _PTR_FIELDS:
        t = tensors.get(n)
        setattr(args, n, None if t is None else t.data_ptr())
    code = _state["lib"].zl_fit_f64(ctypes.byref(args))
    if code != 0:
        raise RuntimeError(f"zl_fit kernel rejected its arguments (code {code})")
