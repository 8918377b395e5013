"""Fused move kernel (placeholder until the compiled kernel lands): always unavailable."""


def fused_available() -> bool:
    return False


def run_move_fused(*args, **kwargs):
    raise RuntimeError("the fused move kernel is not built in this version; use backend='torch'")
