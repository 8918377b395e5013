"""Simulation of the relaxed ZL network on a bandit (with a reversal schedule or not), with the
choice rule the fit uses: the softmax stand-in or ZL's own rule (zltorch.fit.models.zl.likelihood).

The moves run in the compiled kernel (one call for every trial,
zltorch.fit.models.zl.fused.fused_simulate) or, where it cannot run, in torch: the same numbers for
the softmax rule; for ZL's own rule with more than two responses (which the kernel does not compute)
the torch path draws the firing step and the response from the rule's probabilities
(zltorch.fit.models.zl.rule.zl_rule_draw).
"""

from __future__ import annotations

from typing import Optional

import torch

from zltorch.network import Relaxation, initial_state
from zltorch.params import ZLParams

from .backend import choice_logprobs, choose_backend, torch_trial_move
from .fused import fused_simulate, trial_cs
from .rule import zl_rule_draw
from .spec import (
    DEFAULT_RELAX,
    FIT_SPACE,
    FITTING_BASE,
    TaskMapping,
    rule_param as rule_param_name,
    zl_params_from_values,
)

__all__ = ["simulate_zl_bandit"]


@torch.no_grad()
def simulate_zl_bandit(values: dict, reward_probs=(0.7, 0.3), n_trials: int = 100, *,
                       generator: Optional[torch.Generator] = None, base: ZLParams = FITTING_BASE,
                       mapping: TaskMapping = TaskMapping(),
                       relax: Optional[Relaxation] = DEFAULT_RELAX,
                       win: float = 1.0, loss: float = -1.0, dtype=torch.float64,
                       progress: bool = False, backend: str = "auto",
                       choice_rule: str = "softmax", return_steps: bool = False):
    """Simulate B relaxed-ZL agents on a bandit; values {name: (B,)} as :func:`fit_zl` returns.

    reward_probs: (n_r,) for every trial, or (n_trials, B, n_r) (a reversal schedule). Each
    trial: every arm's outcome is drawn (win with its reward probability, else loss); the move
    runs to the decision step t* (Y(t*) does not depend on the choice: before t* nothing is
    executing); the choice is drawn from the same relaxed rule the fit uses, softmax(Y(t*) /
    temperature) with the lapse, by the inverse CDF of a uniform; the move goes on with that
    choice executed and its outcome's US. The draws are made trial by trial (outcomes, then the
    uniform) from ``generator``; the moves run in the compiled kernel (one call for every trial,
    zltorch.fit.models.zl.fused.fused_simulate) or, with backend="torch" or where it cannot run, in
    torch (the same numbers). With ``choice_rule="zl"`` the firing step is drawn with the response
    (Eq. 8 with Gaussian noise of sd ``choice_noise``; in the kernel for two responses, by
    :func:`~zltorch.fit.models.zl.rule.zl_rule_draw` in torch for more). Returns ChoiceData
    (subjects "sim0"...), with ``return_steps`` also the (B, n_trials) firing steps."""
    from ...data.choices import choice_data_from_tensors

    B = next(iter(values.values())).shape[0]
    vals = {k: torch.as_tensor(v, dtype=dtype).expand(B) for k, v in values.items()}
    own = rule_param_name(choice_rule)
    if own not in vals:
        vals[own] = torch.full((B,), FIT_SPACE[own].default, dtype=dtype)
    params, temp, lapse = zl_params_from_values(vals, base, choice_rule)
    if choice_rule == "zl" and lapse is not None:
        raise ValueError("simulating ZL's own rule with a lapse is not implemented (the draw of "
                         "the firing step has no lapse); fit the lapse with the softmax rule, or "
                         "leave it out")
    p = torch.as_tensor(reward_probs, dtype=torch.float64)
    n_r = p.shape[-1]
    if p.dim() == 1:
        p = p.expand(n_trials, B, n_r)
    arm_outcome = torch.empty(n_trials, B, n_r, dtype=dtype)
    u = torch.empty(n_trials, B, dtype=torch.float64)
    for t in range(n_trials):  # the draws only, in the order of the per-trial loop
        wins = torch.rand(B, n_r, generator=generator, dtype=torch.float64) < p[t]
        arm_outcome[t] = torch.where(wins, win, loss).to(dtype)
        u[t] = torch.rand(B, 1, generator=generator, dtype=torch.float64)[:, 0]
    shape = choice_data_from_tensors(torch.zeros(1, 1, dtype=torch.long), torch.zeros(1, 1), n_r)
    tp = params.as_tensors(B, dtype)
    path = choose_backend(backend, params, shape, mapping, relax, (temp, lapse), choice_rule)
    if path == "fused":
        cs = trial_cs(params, torch.zeros(B, n_trials, dtype=torch.long), 1, mapping)
        us_int = tp.us_intensity[:, None, None].expand(B, n_trials, n_r)
        us_if = mapping.us(arm_outcome.permute(1, 0, 2), us_int)
        res = fused_simulate(params, temp, lapse, cs, us_if, u.T, aversive=mapping.aversive,
                             relax=relax, rule=choice_rule)
        resp = res.choice
        outc = arm_outcome.permute(1, 0, 2).gather(2, resp[:, :, None])[:, :, 0]
        sim = choice_data_from_tensors(resp, outc, n_r, subjects=[f"sim{i}" for i in range(B)])
        return (sim, res.response_step) if return_steps else sim
    state = initial_state(B, mapping.n_cs(1), n_r, params, dtype=dtype)
    cs = mapping.cs(torch.zeros(B, dtype=torch.long), 1, tp.cs_intensity, tp.cx_intensity)
    resp = torch.zeros(B, n_trials, dtype=torch.long)
    outc = torch.zeros(B, n_trials, dtype=dtype)
    rng = range(n_trials)
    if progress:
        from tqdm import tqdm
        rng = tqdm(rng, desc=f"simulate ZL (B={B})", unit="trial")
    ar = torch.arange(B)
    steps = torch.full((B, n_trials), -1, dtype=torch.long)
    for t in rng:
        if choice_rule == "zl":   # ZL's own rule: the firing step and the response drawn
            us_arms = mapping.us(arm_outcome[t], tp.us_intensity[:, None])
            choice, steps[:, t], state = zl_rule_draw(params, tp, state, cs, us_arms, u[t],
                                                      mapping.aversive, relax, temp)
            resp[:, t], outc[:, t] = choice, arm_outcome[t, ar, choice]
            continue
        dummy = torch.zeros(B, dtype=torch.long)
        no_us = torch.zeros(B, dtype=dtype)
        _, y_star = torch_trial_move(params, state, cs, no_us, dummy, mapping, relax, n_r)
        probs = choice_logprobs(y_star, temp, lapse).exp()
        choice = (u[t][:, None] > probs.cumsum(dim=1)).sum(dim=1).clamp(max=n_r - 1)
        o = arm_outcome[t, ar, choice]
        us = mapping.us(o, tp.us_intensity)
        res, _ = torch_trial_move(params, state, cs, us, choice, mapping, relax, n_r)
        state = res.state
        resp[:, t], outc[:, t] = choice, o
    sim = choice_data_from_tensors(resp, outc, n_r, subjects=[f"sim{i}" for i in range(B)])
    return (sim, steps) if return_steps else sim
