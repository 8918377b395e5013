"""The batched likelihood of the Bayesian fits: every chain x subject in one call, on the natural
values, differentiable (docs/bayes.md).

:func:`batched_trial_logp` returns the (C, S, T) log-probability of each observed response for
values {name: (C, S)} (C chains or draws, S subjects):

* ``rw`` and ``rw2``: :func:`delta_rule_trial_logp`, the delta rule written without a loop over
  trials (below), so that autograd differentiates a few large tensor operations instead of a
  graph of T steps; checked against :meth:`ChoiceModel.trial_logp` (the trial loop, the
  reference) in tests/test_bayes.py;
* every other model (gng, zl, zl_softmax): the model's own :meth:`ChoiceModel.trial_logp` with
  the C x S agents in one batch (ZL's runs on the compiled kernel with its forward-mode gradient,
  the ``torch.autograd.Function`` of :mod:`zltorch.fit.models.zl.fused`).

:func:`summed_loglik_fn` is what the potentials use: the summed log-likelihood of the counted
trials, for rw / rw2 on the compiled kernel of :mod:`zltorch.fit.models.delta_fused` (its
forward-mode gradient, about 20 times faster than autograd through B1) where it is available,
else the sum of :func:`batched_trial_logp`.

The delta rule without a trial loop (Eqs. RW1-RW2 of docs/group_fitting.md). Number the
(cue, response) entries of Q as slots j = c A + a; trial u updates slot j_u with rate r_u
(alpha, or rw2's alpha_win / alpha_loss by the sign of o_u; 0 on padding):
Q_j <- (1 - r_u) Q_j + r_u o_u. Unrolled, with Q_0 = 0,

    (B1)  Q_j(t) = sum_{u < t, j_u = j} r_u o_u exp(L_j(t) - L_j(u + 1)),
          L_j(t) = sum_{v < t, j_v = j} log(1 - r_v)

(Q_j(t) is the value before trial t's update). Written as a prefix sum,
Q_j(t) = exp(L_j(t)) sum_{u < t} g_{u, j} exp(-L_j(u + 1)) with g_{u, j} = r_u o_u [j_u = j], it
is evaluated in log space (:func:`torch.logcumsumexp` of the positive and the negative gains, so
exp(-L) never overflows; rates are kept at most 1 - 1e-12 so that log(1 - r) is finite); then
(RW1) log p_t = log_softmax(beta Q(c_t, .))[a_t].
"""

from __future__ import annotations

from typing import Mapping

import torch

from ...data.choices import ChoiceData
from ...models.delta_fused import DeltaLikelihood, fused_delta_available
from ...models.delta_rule import RW, RW2, ChoiceModel

__all__ = ["delta_rule_values", "delta_rule_trial_logp", "batched_trial_logp", "loop_free",
           "summed_loglik_fn"]

#: rates above this are clamped (B1 needs log(1 - r) finite; the model's θ keeps r <= 1 - 4.5e-5)
MAX_RATE = 1.0 - 1e-12


def loop_free(model: ChoiceModel) -> bool:
    """Whether ``model`` has the loop-free likelihood (B1) (rw and rw2)."""
    return type(model) in (RW, RW2)


def _rates(model: ChoiceModel, values: Mapping, outcomes: torch.Tensor) -> torch.Tensor:
    """(C, S, T) learning rate of each trial's update."""
    if type(model) is RW2:
        return torch.where(outcomes > 0, values["alpha_win"][..., None],
                           values["alpha_loss"][..., None])
    return values["alpha"][..., None].expand(*values["alpha"].shape, outcomes.shape[-1])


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


def delta_rule_values(model: ChoiceModel, values: Mapping, data: ChoiceData) -> torch.Tensor:
    """(C, S, T, A) Q(c_t, .) of the cue shown on each trial, before its update (Eq. B1), under
    rw / rw2; values {name: (C, S)} float64."""
    A, C_cues = data.n_responses, data.n_cues
    f64 = torch.float64
    outc = data.outcomes.to(f64)                                      # (S, T)
    valid = data.mask.to(f64)
    slot = data.cues * A + data.responses                             # (S, T)
    on = torch.nn.functional.one_hot(slot, C_cues * A).to(f64) * valid[..., None]  # (S, T, J)
    r = _rates(model, values, outc).clamp(max=MAX_RATE) * valid        # (C, S, T)
    lam = torch.log1p(-r)[..., None] * on                             # (C, S, T, J)
    L_next = torch.cumsum(lam, dim=-2)                                # L_j(u + 1)
    L = L_next - lam                                                  # L_j(t)
    gain = (r * outc)[..., None] * on                                 # g_{u, j}
    Q = _signed_prefix(gain, L_next, L)                               # (C, S, t, J)
    Q = Q.reshape(*Q.shape[:-1], C_cues, A)
    return (Q * torch.nn.functional.one_hot(data.cues, C_cues).to(f64)[..., None]).sum(-2)


def delta_rule_trial_logp(model: ChoiceModel, values: Mapping, data: ChoiceData) -> torch.Tensor:
    """(C, S, T) log p of each observed response under rw / rw2 (Eqs. B1, RW1; 0 on padding);
    values {name: (C, S)} float64."""
    q_cue = delta_rule_values(model, values, data)
    logp = torch.log_softmax(values["beta"][..., None, None] * q_cue, dim=-1)   # (C, S, T, A)
    chosen = torch.nn.functional.one_hot(data.responses, data.n_responses).to(torch.float64)
    return (logp * chosen).sum(-1) * data.mask.to(torch.float64)


def batched_trial_logp(model: ChoiceModel, values: Mapping, data: ChoiceData) -> torch.Tensor:
    """(C, S, T) log p of each observed response for values {name: (C, S)} (module docstring)."""
    if loop_free(model):
        return delta_rule_trial_logp(model, values, data)
    first = next(iter(values.values()))
    C, S = first.shape
    flat = {n: v.reshape(C * S) for n, v in values.items()}
    lp = model.trial_logp(flat, data, torch.arange(S).repeat(C))
    return lp.reshape(C, S, -1)


def summed_loglik_fn(model: ChoiceModel, data: ChoiceData, fit_mask=None, fused: bool = True):
    """values {name: (C, S)} -> the log-likelihood summed over the counted trials (every real
    trial, or those of fit_mask (S, T) or (C, S, T)); differentiable (module docstring)."""
    if fused and fused_delta_available(model, data):
        like = DeltaLikelihood(model, data, fit_mask)

        def on_kernel(values):
            return like(values).sum()

        on_kernel.kernel = like          # its summed_and_grad serves the closed-form potential
        return on_kernel

    def summed(values):
        lp = batched_trial_logp(model, values, data)
        return lp.sum() if fit_mask is None else (lp * fit_mask.to(lp.dtype)).sum()

    return summed
