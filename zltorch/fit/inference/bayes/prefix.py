"""The prefix sum of the delta rule without a trial loop (Eq. B1 of loglik.py), shared by the
delta-rule models' batched likelihood (loglik.py) and the RL-DDMs' (rt_loglik.py)."""

from __future__ import annotations

import torch

#: rates above this are clamped (B1 needs log(1 - r) finite; the model's θ keeps r <= 1 - 4.5e-5)
MAX_RATE = 1.0 - 1e-12


#: the log of a zero gain: exp underflows to exactly 0 and logcumsumexp's gradient stays finite
_LOG_ZERO = -1e4


def _signed_prefix(gain: torch.Tensor, L_next: torch.Tensor, L: torch.Tensor) -> torch.Tensor:
    """Eq. B1: sum_{u < t} gain_u exp(L(t) - L_next(u)) along dim -2, in log space."""
    out = 0.0
    for sign in (1.0, -1.0):
        part = sign * gain
        pos = part > 0
        log_part = torch.where(pos, torch.log(torch.where(pos, part, torch.ones_like(part))),
                               torch.full_like(part, _LOG_ZERO))
        inclusive = torch.logcumsumexp(log_part - L_next, dim=-2)    # u <= t
        exclusive = torch.cat([torch.full_like(inclusive[..., :1, :], _LOG_ZERO),
                               inclusive[..., :-1, :]], dim=-2)       # u < t
        out = out + sign * torch.exp(L + exclusive)
    return out
