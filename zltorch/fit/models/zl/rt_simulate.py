"""ZL with response times simulated on any design of zltorch.fit.data.designs (the PST with its
three pairs, a bandit, a reversal), contaminants included: the generative model of the
likelihood of :mod:`.timing`, trial by trial in torch (the kernel's simulator draws the firing
step itself and cannot be made to fire a contaminant's response at its step).

Each trial, for every agent (module timing's notation):

1. every option's outcome is drawn from the design (``run.outcome(t, a)`` for each a), and the
   network's event (firing step k, response c) from ZL's rule (zl_rule_draw: Eq. 8 with its
   noise, the forced response of R18 merged into step L);
2. with probability ε (``lapse``) the trial is a contaminant instead: c uniform over the n_r
   responses and the RT r uniform on (RT_FLOOR, R] (R = TimeSpec.rt_max, or SIM_RT_MAX where it
   is None), and the network fires c at the step of r, clamped into 0..L, as the likelihood
   reads such a trial;
3. the move is run teacher-forced at (k, c) (zl_rule_move with the observed step), which gives
   the state after the trial and the terms log m_c(k-1), log m_c(k), log m_c(k+1); a network
   trial's RT is then drawn within its step from the density's shape (timing.draw_rt_in_step):
   r = t0 + (k + x) Δ.

So the simulated (c, r) of a trial has the density time_logp gives it given the history, and
the state that follows is the one the likelihood's teacher-forced pass computes
(tests/test_zl_rt_pst.py checks both). Draws per trial, in order: the options' outcomes, the
event's uniform, then (S, 7) uniforms: contaminant or not, its response, its RT, and the four
of the in-step draw.
"""

from __future__ import annotations

import math
from typing import Mapping, Optional

import torch

from ....network import initial_state
from ...data.choices import ChoiceData, choice_data_from_tensors
from ..ddm.models import RT_FLOOR, SIM_RT_MAX
from .rule import zl_rule_draw, zl_rule_move
from .spec import DEFAULT_RELAX, FITTING_BASE, TaskMapping, zl_params_from_values
from .timing import draw_rt_in_step

__all__ = ["simulate_zl_rt_design"]


def _at(terms: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """terms (S, n) at steps k (S,), -inf beyond the window (k = -1 or n)."""
    n = terms.shape[1]
    inside = (k >= 0) & (k < n)
    got = terms.gather(1, k.clamp(0, n - 1)[:, None])[:, 0]
    return torch.where(inside, got, torch.full_like(got, -math.inf))


@torch.no_grad()
def simulate_zl_rt_design(net: Mapping, times: tuple, design, generator: Optional[torch.Generator],
                          *, rt_max: Optional[float] = None, mapping: TaskMapping = TaskMapping(),
                          base=FITTING_BASE) -> ChoiceData:
    """S agents of ZL with response times on ``design`` (module docstring). net: the network's
    values {name: (S,)} with the noise sd ``choice_noise``; times: (t0, Δ, ε), each (S,)
    float64. Returns ChoiceData of the design's task with ``rt`` in seconds (NaN on padding:
    trials beyond an agent's count where the design has ``mask``)."""
    t0, dt, eps = times
    S, T = t0.shape[0], design.n_trials
    A, C = design.n_responses, design.n_cues
    R = SIM_RT_MAX if rt_max is None else float(rt_max)
    f64 = torch.float64
    params, noise_sd, _ = zl_params_from_values(dict(net), base, "zl")
    tp = params.as_tensors(S, f64)
    L = params.cs_steps - 1
    run = design.start(S, generator)
    mask = design.mask(S) if hasattr(design, "mask") else torch.ones(S, T, dtype=torch.bool)
    state = initial_state(S, mapping.n_cs(C), A, params, dtype=f64)
    resp = torch.zeros(S, T, dtype=torch.long)
    outc = torch.zeros(S, T, dtype=f64)
    rts = torch.full((S, T), math.nan, dtype=f64)
    ar = torch.arange(S)
    for t in range(T):
        cs = mapping.cs(run.cues[:, t], C, tp.cs_intensity, tp.cx_intensity)
        arm_o = torch.stack([run.outcome(t, torch.full((S,), a, dtype=torch.long)).to(f64)
                             for a in range(A)], dim=1)                   # (S, A)
        arm_us = mapping.us(arm_o, tp.us_intensity[:, None])
        u_event = torch.rand(S, generator=generator, dtype=f64)
        c_net, k_net, _ = zl_rule_draw(params, tp, state, cs, arm_us, u_event, mapping.aversive,
                                       DEFAULT_RELAX, noise_sd)
        u = torch.rand(S, 7, generator=generator, dtype=f64)
        junk = u[:, 0] < eps
        c_junk = (u[:, 1] * A).floor().long().clamp(max=A - 1)
        r_junk = R - (R - RT_FLOOR) * u[:, 2]                             # (RT_FLOOR, R]
        k_junk = torch.floor((r_junk - t0) / dt).clamp(0, L).long()
        c = torch.where(junk, c_junk, c_net)
        k = torch.where(junk, k_junk, k_net)
        _, _, new_state, terms = zl_rule_move(params, tp, state, cs, arm_us[ar, c], c,
                                              mapping.aversive, DEFAULT_RELAX, noise_sd, k,
                                              return_terms=True)
        x = draw_rt_in_step(_at(terms, k)[:, None], _at(terms, k - 1)[:, None],
                            _at(terms, k + 1)[:, None], u[:, None, 3:])[:, 0]
        r_net = t0 + (k.to(f64) + x) * dt
        live = mask[:, t]
        state = state.merge(new_state, live) if not bool(live.all()) else new_state
        resp[:, t] = c
        outc[:, t] = arm_o[ar, c]
        rts[:, t] = torch.where(junk, r_junk, r_net)
    rts[~mask] = math.nan
    data = choice_data_from_tensors(resp * mask, outc * mask, A, cues=run.cues * mask, mask=mask,
                                    subjects=[f"sim{i}" for i in range(S)], task=design.task,
                                    n_cues=C)
    data.rt = rts
    return data
