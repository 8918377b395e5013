"""Trial-by-trial latent variables for model-based fMRI / EEG regressors (hBayesDM's
``modelRegressor``; docs/bayes.md), at given values (the EM's MAP) or averaged over posterior
draws.

Per subject and trial (before the trial's update, padding 0):

* rw, rw2: ``Q_<response>`` the value of each response of the cue shown, ``Q_chosen``,
  ``PE = o_t - Q_chosen`` (the prediction error of Eq. RW2), ``p_choice`` the probability of the
  observed response (Eqs. B1, RW1);
* zl, zl_softmax: ``Y_<response>`` the response units' output Y at the firing step (Eq. 8's
  input to the choice rule), ``firing_step``, ``p_choice`` (one pass of the compiled kernel);
  and, from a forward pass of the torch likelihood (the kernel does not return the weights),
  the state entering the trial: ``W_<response>_<input>`` the response weights of Eq. 8
  (inputs P, US, CS<i>) and ``V_<input>`` the prediction neuron's bounded weights of Eq. 7
  (V = 2 / (1 + exp(-kappa VX)) - 1; inputs CS<i>, R<j>). The torch pass is one Python loop over
  the trials and moves, so :func:`latents` gives the weights only for a single set of values (the
  MAP: C = 1), not averaged over posterior draws. The prediction P itself varies within a move
  and is not exported (its weights V are);
* other models: ``p_choice``.
"""

from __future__ import annotations

from typing import Mapping

import torch

from ...data.choices import ChoiceData
from ...models.delta_rule import ChoiceModel
from .loglik import batched_trial_logp, delta_rule_values, loop_free

__all__ = ["latents", "posterior_mean_latents"]


def _zl_pass(model, values: Mapping, data: ChoiceData) -> dict:
    from ...models.zl.fused import fused_trial_logprobs, fused_unsupported
    from ...models.zl.likelihood import DEFAULT_RELAX, zl_params_from_values

    C, S = next(iter(values.values())).shape
    flat = {n: v.reshape(C * S) for n, v in values.items()}
    params, rule_param, lapse = zl_params_from_values(flat, model.base, model.rule)
    why = fused_unsupported(params, data, model.mapping, DEFAULT_RELAX, (), model.rule)
    if why is not None:
        raise ValueError(f"ZL latents need the compiled kernel, which cannot run here ({why})")
    logp, res = fused_trial_logprobs(params, rule_param, data, torch.arange(S).repeat(C),
                                     lapse=lapse, mapping=model.mapping, relax=DEFAULT_RELAX,
                                     dtype=torch.float64, rule=model.rule, return_pass=True)
    out = {"p_choice": torch.exp(logp).reshape(C, S, -1),
           "firing_step": res.response_step.to(torch.float64).reshape(C, S, -1)}
    for j in range(res.y_star.shape[-1]):
        out[f"Y_{j}"] = res.y_star[..., j].reshape(C, S, -1)
    if C == 1:
        out.update(_zl_weights(model, params, rule_param, lapse, data))
    return out


def _zl_weights(model, params, rule_param, lapse, data: ChoiceData) -> dict:
    """{W_<r>_<input>, V_<input>: (1, S, T)} the weights entering each trial (module docstring),
    from the torch likelihood's pass (its callback sees the state before every trial)."""
    from ...models.zl.likelihood import DEFAULT_RELAX, zl_trial_logprobs

    seen = []
    zl_trial_logprobs(params, rule_param, data, lapse=lapse, mapping=model.mapping,
                      relax=DEFAULT_RELAX, dtype=torch.float64, backend="torch",
                      choice_rule=model.rule,
                      callback=lambda t, state: seen.append((state.w, state.vx)))
    w = torch.stack([x[0] for x in seen], dim=1)                   # (S, T, n_r, 2 + n_cs)
    kappa = torch.as_tensor(params.kappa, dtype=torch.float64).reshape(-1, 1, 1)
    v = 2.0 / (1.0 + torch.exp(-kappa * torch.stack([x[1] for x in seen], dim=1))) - 1.0  # Eq. 7
    n_r, n_in = w.shape[2], w.shape[3]
    inputs = ["P", "US"] + [f"CS{i}" for i in range(n_in - 2)]
    out = {f"W_{r}_{q}": w[:, :, r, i][None] for r in range(n_r) for i, q in enumerate(inputs)}
    n_cs = n_in - 2
    for i in range(v.shape[-1]):
        out[f"V_{'CS' if i < n_cs else 'R'}{i if i < n_cs else i - n_cs}"] = v[..., i][None]
    return out


@torch.no_grad()
def latents(model: ChoiceModel, values: Mapping, data: ChoiceData) -> dict:
    """{name: (C, S, T)} latents (module docstring) for values {name: (C, S)} float64."""
    valid = data.mask.to(torch.float64)
    if loop_free(model):
        q = delta_rule_values(model, values, data)                       # (C, S, T, A)
        chosen = torch.nn.functional.one_hot(data.responses, data.n_responses).to(q.dtype)
        q_chosen = (q * chosen).sum(-1)
        out = {f"Q_{j}": q[..., j] * valid for j in range(q.shape[-1])}
        out["Q_chosen"] = q_chosen * valid
        out["PE"] = (data.outcomes.to(q.dtype) - q_chosen) * valid
        out["p_choice"] = torch.exp(batched_trial_logp(model, values, data)) * valid
        return out
    if hasattr(model, "rule") and hasattr(model, "mapping"):
        return {k: v * valid for k, v in _zl_pass(model, values, data).items()}
    return {"p_choice": torch.exp(batched_trial_logp(model, values, data)) * valid}


def posterior_mean_latents(model: ChoiceModel, draws: Mapping, data: ChoiceData,
                           max_draws: int = 200, batch: int = 50) -> dict:
    """{name: (S, T)}: the latents averaged over at most ``max_draws`` posterior draws
    {name: (N, S)} (evenly spaced), in batches of ``batch`` draws."""
    N = next(iter(draws.values())).shape[0]
    pick = torch.linspace(0, N - 1, min(N, max_draws)).round().long()
    total: dict = {}
    for i in range(0, pick.shape[0], batch):
        part = latents(model, {n: v[pick[i:i + batch]] for n, v in draws.items()}, data)
        for k, v in part.items():
            total[k] = total.get(k, 0) + v.sum(0)
    return {k: v / pick.shape[0] for k, v in total.items()}
