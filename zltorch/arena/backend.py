"""The backend choice of :class:`~zltorch.arena.raycast.RaycastArena`: the compiled C path
(``zltorch/kernels/arena.c``) or the batched torch reference, and when a call can take the C path.

``backend="auto"`` uses C where it builds and otherwise torch with one warning per process;
``"c"`` raises when C does not build; ``"torch"`` never loads it.  Both compute the same thing
(docs/arena.md, "Fast path").
"""

from __future__ import annotations

import os
import warnings

import torch

from .state import ArenaState

BACKENDS = ("auto", "torch", "c")
_warned_fallback = False


def c_kernel(arena, backend: str):
    """The compiled fast path for ``arena`` (an ArenaKernel), or None for the torch path."""
    global _warned_fallback
    if backend == "torch":
        return None
    try:
        from ..kernels.arena_kernel import ArenaKernel, unavailable_reason
        reason = unavailable_reason()
        if reason is None:
            return ArenaKernel(arena)
    except Exception as exc:  # import / build / layout surprises: fall back and say why
        reason = f"{type(exc).__name__}: {exc}"
    if backend == "c":
        raise RuntimeError(f"RaycastArena(backend='c'): the C arena kernel is not available "
                           f"({reason})")
    if not _warned_fallback and os.environ.get("ZLTORCH_NO_ARENA_C", "") in ("", "0"):
        _warned_fallback = True
        warnings.warn(f"zltorch: the C arena kernel is not available ({reason}); RaycastArena uses "
                      f"the pure-torch path instead (same results, about 20x slower).",
                      RuntimeWarning, stacklevel=3)
    return None


def fast_inputs(kernel, dtype: torch.dtype, state: ArenaState):
    """x, y, heading as contiguous CPU tensors of the arena ``dtype`` for the C path, or None
    (no ``kernel``, other devices, or tensors that require grad: the torch path)."""
    if kernel is None:
        return None
    out = []
    for t in (state.x, state.y, state.heading):
        if t.device.type != "cpu" or t.requires_grad:
            return None
        if t.dtype != dtype:
            t = t.to(dtype)
        out.append(t if t.is_contiguous() else t.contiguous())
    return out


def counters_fit_c(state: ArenaState, dtype: torch.dtype) -> bool:
    """Whether the state's distance and move counters are what the C step writes in place of:
    CPU ``dtype`` distance, long counters (else the step takes the torch path)."""
    return (state.distance.dtype == dtype and state.n_forward.dtype == torch.long
            and state.n_moves.dtype == torch.long and state.distance.device.type == "cpu")
