"""The batched likelihood of the RL drift-diffusion models (rlddm, rlddm2; docs/fitting_rt.md,
Eqs. D1-D3) for the Bayesian fits, without a loop over trials: every chain x subject in one
call, differentiable by autograd in a few large tensor operations (NUTS and SVI on the 28
subjects of the PST data need that; the models' own trial loop makes a graph of T steps).

The values Q of Eq. D3 are the delta rule of loglik.py's Eq. B1 with the initial value q0 (the
data's ``q_init``, 0.5 by default) instead of 0: slot j = c A + a of the chosen option of trial
u is updated with rate r_u,

    (B2)  Q_j(t) = q0 exp(L_j(t)) + sum_{u < t, j_u = j} r_u o_u exp(L_j(t) - L_j(u + 1)),

(loglik.py's notation; the first term is q0 decayed by every earlier update of the slot).
rlddm2's rate is alpha_pos after a positive prediction error o - Q and alpha_neg otherwise; with
feedback o in {0, 1} and Q in [0, 1] (q0 in [0, 1], rates in [0, 1]) the prediction error is
> 0 only if o = 1, and o = 1 with o - Q = 0 updates by 0 whichever the rate, so the rate is
alpha_pos where o = 1 and alpha_neg where o = 0: a function of the data, as B1 needs. Data
outside that (feedback not in {0, 1}, q0 outside [0, 1]) are refused with a ValueError; the
trial loop (ChoiceModel.trial_logp) serves them. The drift v (Q(c, upper) - Q(c, lower)) of
Eq. D2 then goes through the model's own batched density (``DiffusionModel.trial_parts`` with
the drifts given: W1-W6, the contaminant of D1). tests/test_bayes_rt.py checks it against the
trial loop and its gradient against autograd through that loop.
"""

from __future__ import annotations

from typing import Mapping

import torch

from ...data.choices import ChoiceData
from ...models.ddm.models import RLDDM, RLDDM2, DiffusionModel
from .prefix import MAX_RATE, _signed_prefix

__all__ = ["loop_free_rt", "rl_values", "rt_trial_logp"]


def loop_free_rt(model, data: ChoiceData) -> bool:
    """Whether ``model`` on ``data`` has the loop-free likelihood of this module: a diffusion
    model (the DDM's drifts are a gather already; the RL-DDMs' by B2 where the data allow)."""
    if not isinstance(model, DiffusionModel):
        return False
    if not isinstance(model, RLDDM):
        return True
    q0 = 0.5 if data.q_init is None else data.q_init
    fb = data.outcomes[data.mask]
    return bool(((fb == 0) | (fb == 1)).all()) and 0.0 <= float(q0) <= 1.0


def rl_values(model: RLDDM, values: Mapping, data: ChoiceData) -> torch.Tensor:
    """(C, S, T, A) Q(c_t, .) of the pair shown on each trial, before its update (Eq. B2);
    values {name: (C, S)} float64."""
    if not loop_free_rt(model, data):
        raise ValueError("the loop-free RL-DDM likelihood needs feedback in {0, 1} and q_init in "
                         "[0, 1]; use the model's trial_logp")
    A, C_cues = data.n_responses, data.n_cues
    f64 = torch.float64
    q0 = float(0.5 if data.q_init is None else data.q_init)
    outc = data.outcomes.to(f64)
    valid = data.mask.to(f64)
    slot = data.cues * A + data.responses
    on = torch.nn.functional.one_hot(slot, C_cues * A).to(f64) * valid[..., None]  # (S, T, J)
    if isinstance(model, RLDDM2):
        rate = torch.where(outc > 0, values["alpha_pos"][..., None],
                           values["alpha_neg"][..., None])
    else:
        rate = values["alpha"][..., None].expand(*values["alpha"].shape, outc.shape[-1])
    r = rate.clamp(max=MAX_RATE) * valid                               # (C, S, T)
    lam = torch.log1p(-r)[..., None] * on                               # (C, S, T, J)
    L_next = torch.cumsum(lam, dim=-2)
    L = L_next - lam
    Q = q0 * torch.exp(L) + _signed_prefix((r * outc)[..., None] * on, L_next, L)
    Q = Q.reshape(*Q.shape[:-1], C_cues, A)
    return (Q * torch.nn.functional.one_hot(data.cues, C_cues).to(f64)[..., None]).sum(-2)


def rt_trial_logp(model: DiffusionModel, values: Mapping, data: ChoiceData) -> torch.Tensor:
    """(C, S, T) log p(choice, RT) of each trial (Eq. D1; 0 on padding) for values
    {name: (C, S)}: the drifts without a trial loop, then the model's batched density."""
    first = next(iter(values.values()))
    C, S = first.shape
    flat = {n: v.reshape(C * S) for n, v in values.items()}
    agents = torch.arange(S).repeat(C)
    if isinstance(model, RLDDM):
        q = rl_values(model, values, data)                              # (C, S, T, A)
        drift = (values["v"][..., None] * (q[..., 1] - q[..., 0])).reshape(C * S, -1)
        drift = drift * data.mask[agents].to(drift.dtype)
    else:
        drift = model.drifts(flat, data, agents)
    choice, rt = model.trial_parts(flat, data, agents, drift=drift)
    return (choice + rt).reshape(C, S, -1)
