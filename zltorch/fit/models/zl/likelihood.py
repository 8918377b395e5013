"""The likelihood of the ZL network on trial-by-trial choice data, differentiable by autograd
(the fit itself: zltorch.fit.inference.zl_fit).

The network is the same :func:`zltorch.network.zl_step` driven by
:func:`zltorch.network_move.run_move` (backend "torch"), not a copy of it. docs/fitting.md
("Fitting choice data by gradient") states every choice made here; in short:

**Task mapping.** Each trial of a subject is one ZL move (Table 2 timing: 60 steps, CS window
25, response 5, US 10). The CSs shown during the CS window are the cue one-hot (intensity
``cs_intensity``) when the data have more than one cue, else one "task" CS of intensity
``cs_intensity`` (1, Table 3), plus the context CX (``cx_intensity`` 0.15, always on). The
responses are the arms (n_r = n_responses). Outcome -> US (``TaskMapping.outcome_us``):

* ``"win_appetitive"`` (default): a win (outcome > 0) is an appetitive US (network
  ``aversive=False``) of intensity ``us_intensity * outcome`` (6 x 1 for hBayesDM's +1); a loss
  (outcome <= 0) is no US;
* ``"loss_aversive"``: a loss (outcome < 0) is an aversive US (``aversive=True``) of intensity
  ``us_intensity * |outcome|``; a win is no US.

**Teacher forcing.** The network executes the subject's own choice: ``MoveRandom`` with
``random_move=True``, ``random_response = choice`` and no exploration noise (``explore_noise=0``,
all noise draws 0). The move driver triggers a response when some Y_j crosses μ, or forces it at
the last CS step, and executes the subject's choice either way; the US of the subject's outcome
follows it.

**Choice rule (the relaxation).** P(choice = j) = (1 - lapse) softmax_j(Y(t*) / temperature)
+ lapse / n_r, with Y(t*) the noise-free activations at the step t* where the response was
triggered (``MoveResult.response_step``). This is the argmax of Y + Gumbel(0, temperature) noise:
a stated stand-in for Eq. 8's Gaussian noise and "the largest Y_j above μ". The timing t* itself
stays the exact, discrete rule (so the likelihood is piecewise smooth in the parameters). Eq. 9
is relaxed by :class:`zltorch.network.Relaxation` (a sigmoid switch at Ω, the mean-field pick).

**Parameters.** :data:`FIT_SPACE` declares every fittable parameter with its bounds and scale;
each is a scaled sigmoid of an unconstrained θ (on the log scale for positive parameters), so
every value is legal for :data:`zltorch.params.RANGES`. Unfitted ones stay at Table 3.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Callable, Optional

import torch

from zltorch.network import Relaxation, initial_state
from zltorch.params import ZLParams

from ...data.choices import ChoiceData
from .backend import BACKENDS, choice_logprobs, choose_backend, torch_trial_move  # noqa: F401
from .fused import fused_trial_logprobs
from .gng import is_gng
from .gng_readings import w_init_mask
from .rule import lapse_mix, zl_rule_move
from .simulate import simulate_zl_bandit  # noqa: F401  (re-exported)
from .spec import (  # noqa: F401  (re-exported: the public names of the choice model)
    DEFAULT_FIT,
    DEFAULT_RELAX,
    FIT_SPACE,
    FITTING_BASE,
    OUTCOME_US,
    FitParam,
    TaskMapping,
    check_names as _check_names,
    default_fit,
    parse_fit_names,
    rule_param as rule_param_name,
    theta_to_values,
    values_to_theta,
    zl_params_from_values,
)

__all__ = [
    "FitParam", "FIT_SPACE", "DEFAULT_FIT", "DEFAULT_RELAX", "TaskMapping", "FITTING_BASE",
    "theta_to_values", "values_to_theta", "zl_params_from_values", "zl_trial_logprobs",
    "zl_loglik", "simulate_zl_bandit",
]



# ------------------------------------------------------------------------------------------------
# The likelihood
# ------------------------------------------------------------------------------------------------
def zl_trial_logprobs(params: ZLParams, rule_param: torch.Tensor, data: ChoiceData,
                      agent_subject: Optional[torch.Tensor] = None, *,
                      lapse: Optional[torch.Tensor] = None, mapping: TaskMapping = TaskMapping(),
                      relax: Optional[Relaxation] = DEFAULT_RELAX,
                      dtype: torch.dtype = torch.float64, backend: str = "auto",
                      choice_rule: str = "softmax", firing_steps: Optional[torch.Tensor] = None,
                      callback: Optional[Callable[[int], None]] = None) -> torch.Tensor:
    """(B, T) log-probability of each subject's choice on each trial (0 on padding).

    params: ZLParams whose per-agent tensors have length B (e.g. from
    :func:`zl_params_from_values`); rule_param (B,): the choice rule's parameter, the softmax
    temperature (``choice_rule="softmax"``: softmax of Y at the decision step, the stand-in) or
    the noise sd s of ZL's own rule (``choice_rule="zl"``: Eq. 8's threshold crossing with
    Gaussian noise, zltorch.fit.models.zl.rule); lapse (B,) or None. firing_steps (S, T) long: with
    the ZL rule, the step of the CS window at which each response was made (response times
    mapped to steps; -1 where unknown): the trial's term is then the joint probability of that
    step and the choice, and the move fires there.
    agent_subject (B,) long: which subject of ``data`` agent b plays (default: agent b = subject
    b), so that one batch holds every subject x start. The network state runs through every real
    trial; pick trials out of the result with a mask (held-out trials, train trials).

    backend: "fused" (the compiled kernel with forward-mode gradients, zltorch.fit.models.zl.fused:
    one call for every trial), "torch" (the reference: a Python loop over the moves of zl_step,
    differentiable by autograd), or "auto" (fused wherever it can run). Both give the same
    numbers (tests/test_fused_likelihood.py). ``callback(t, state)`` before each trial, with the
    ZLState entering it (the weights W its choice is made with): torch path only.
    """
    if dtype not in (torch.float32, torch.float64):
        raise ValueError(f"dtype {dtype}: the choice likelihood is computed in float32 or float64")
    S, T = data.responses.shape
    if agent_subject is None:
        agent_subject = torch.arange(S)
    agent_subject = torch.as_tensor(agent_subject, dtype=torch.long)
    B = agent_subject.shape[0]
    n_r = data.n_responses
    if int(data.responses.max()) >= n_r or int(data.responses.min()) < 0:
        raise ValueError(f"responses outside 0..{n_r - 1}")
    rule_param = torch.as_tensor(rule_param, dtype=dtype).expand(B)
    if lapse is not None:
        lapse = torch.as_tensor(lapse, dtype=dtype).expand(B)
    rule_param_name(choice_rule)   # a known rule
    if firing_steps is not None:
        if choice_rule != "zl":
            raise ValueError("firing_steps (response times) need choice_rule='zl': the softmax "
                             "rule's decision step is deterministic")
        firing_steps = torch.as_tensor(firing_steps, dtype=torch.long)
        if firing_steps.shape != (S, T):
            raise ValueError(f"firing_steps has shape {tuple(firing_steps.shape)}; expected "
                             f"{(S, T)}")
        if int(firing_steps.max()) >= params.cs_steps:
            raise ValueError(f"firing_steps must be < cs_steps={params.cs_steps} (the CS "
                             f"window) or -1 (unknown)")
    # the go/no-go reading (zltorch.fit.models.zl.gng_readings); by default one response neuron
    # whose not firing is the no-go (zltorch.fit.models.zl.gng)
    gng = is_gng(data)
    reading = mapping.gng
    if gng and choice_rule != "zl":
        raise ValueError("go/no-go data need choice_rule='zl': the network's no-go is not "
                         "firing, which the softmax stand-in does not score")
    tensors = (rule_param, lapse, data.outcomes,
               *(v for v in params.numeric().values() if isinstance(v, torch.Tensor)))
    if choose_backend(backend, params, data, mapping, relax, tensors, choice_rule) == "fused":
        return fused_trial_logprobs(params, rule_param, data, agent_subject, lapse=lapse,
                                    mapping=mapping, relax=relax, dtype=dtype, rule=choice_rule,
                                    firing_steps=firing_steps)
    tp = params.as_tensors(B, dtype)
    n_cs = mapping.n_cs(data.n_cues)
    state = initial_state(B, n_cs, reading.n_neurons if gng else n_r, params, dtype=dtype)
    if gng:   # w_init is the go neuron's, on its CS inputs (w_init_mask)
        state = replace(state, w=state.w * w_init_mask(state.n_responses, n_cs, True).to(dtype))
    resp = data.responses[agent_subject]
    outc = data.outcomes[agent_subject].to(dtype)
    cues = data.cues[agent_subject]
    mask = data.mask[agent_subject]
    out = []
    for t in range(T):
        if callback is not None:
            callback(t, state)
        choice = resp[:, t]
        cs = mapping.cs(cues[:, t], data.n_cues, tp.cs_intensity, tp.cx_intensity)
        us = None if gng else mapping.us(outc[:, t], tp.us_intensity)
        if gng:
            log_p, _, new_state = zl_rule_move(params, tp, state, cs,
                                               reading.trial_us(cues[:, t], outc[:, t], choice,
                                                                tp.us_intensity),
                                               reading.choices(choice),
                                               reading.aversive(cues[:, t]), relax, rule_param,
                                               None if firing_steps is None
                                               else firing_steps[agent_subject][:, t],
                                               go_nogo=reading.silent_nogo)
            chosen = lapse_mix(log_p, lapse, 2)
        elif choice_rule == "zl":
            obs = None if firing_steps is None else firing_steps[agent_subject][:, t]
            log_p, _, new_state = zl_rule_move(params, tp, state, cs, us, choice,
                                               mapping.aversive, relax, rule_param, obs)
            chosen = lapse_mix(log_p, lapse, n_r)
        else:
            res, y_star = torch_trial_move(params, state, cs, us, choice, mapping, relax, n_r)
            logp = choice_logprobs(y_star, rule_param, lapse)
            chosen = logp.gather(1, choice[:, None])[:, 0]
            new_state = res.state
        valid = mask[:, t]
        out.append(torch.where(valid, chosen, torch.zeros((), dtype=dtype)))
        state = state.merge(new_state, valid) if not bool(valid.all()) else new_state
    return torch.stack(out, dim=1)


def zl_loglik(values: dict, data: ChoiceData, trial_mask: Optional[torch.Tensor] = None, *,
              base: ZLParams = FITTING_BASE, mapping: TaskMapping = TaskMapping(),
              relax: Optional[Relaxation] = DEFAULT_RELAX, dtype=torch.float64,
              backend: str = "auto", choice_rule: str = "softmax") -> torch.Tensor:
    """(S,) log-likelihood of each subject under per-subject values {name: (S,) or float}
    (the choice rule's parameter among them: "temperature", or "choice_noise" for the ZL rule).

    trial_mask (S, T) bool: trials whose terms are summed (default: every real trial); the state
    runs through all of them.

    >>> from zltorch.fit.data.choices import choice_data_from_tensors
    >>> d = choice_data_from_tensors(torch.tensor([[0]]), torch.tensor([[1.0]]), 2)
    >>> float(zl_loglik({"temperature": 0.3}, d))      # W = 0 at the start: Y = 0, p = 1/2
    -0.6931471805599453
    """
    S = data.n_subjects
    vals = {k: torch.as_tensor(v, dtype=dtype).expand(S) for k, v in values.items()}
    params, rule_param, lapse = zl_params_from_values(vals, base, choice_rule)
    lp = zl_trial_logprobs(params, rule_param, data, lapse=lapse, mapping=mapping, relax=relax,
                           dtype=dtype, backend=backend, choice_rule=choice_rule)
    m = data.mask if trial_mask is None else (data.mask & trial_mask)
    return (lp * m.to(dtype)).sum(dim=1)
