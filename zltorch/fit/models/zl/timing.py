"""ZL with response times: the joint likelihood of a choice and its response time (RT) from ZL's
first passage, in seconds (an extension of the paper, which models no response times:
docs/model.md, "Response times: ZL's first passage in seconds"; docs/fitting.md, "ZL with
response times").

**Steps to seconds.** ZL's own rule (zltorch.fit.models.zl.rule) gives, for each step t of the CS
window (t = 0..L, L = cs_steps - 1) and response c, the probability m_c(t) = S_t q_c(t) that
response c fires first at step t (Eq. 8 with Gaussian noise), with R18's forced random response
S_{L+1} / n_r merged into step L (the network executes it there). Two stated parameters map
steps to seconds: the step duration Δ (``rt_step``, seconds per network step) and the
non-decision time t0 (``t0``, seconds of encoding and motor time outside the network). Step t
covers I_t = [t0 + t Δ, t0 + (t + 1) Δ): an RT r lies at u = (r - t0) / Δ steps, in step
k = floor(u), at x = u - k of it.

**The density (continuous in r, t0 and Δ).** Each step's mass m_c(k) stays in its own interval
(so the state after the move, which depends on the firing step, follows the observed RT
exactly: the move fires at k), shaped by its neighbours so that the density is continuous from
one interval to the next:

    p_net(r, c) = m_c(k) g(x) / Δ,
    g(x) = β₋ (1 - x) + β₊ x + (6 - 3 (β₋ + β₊)) x (1 - x),
    β₋ = m_c(k-1) / (m_c(k-1) + m_c(k)),  β₊ = m_c(k+1) / (m_c(k) + m_c(k+1))

(m_c(-1) = m_c(L+1) = 0). ∫₀¹ g = 1 and g ≥ 0 (β₋, β₊ ≤ 1), so each interval holds m_c(k)
exactly; at the boundary of I_k and I_{k+1} both sides equal m_c(k) m_c(k+1) /
((m_c(k) + m_c(k+1)) Δ), so the density is continuous, and it falls to 0 at the window's edges.
Uniform spreading (g = 1) would be exact too, but piecewise constant in t0 and Δ (zero gradient),
so neither could be fitted by gradient. The RT is a draw from this same density given the step
(:func:`draw_rt_in_step`), so the simulator and the likelihood agree.

**Contaminants** (as HDDM's ``p_outlier``, and the same as the drift-diffusion models' Eq. D1,
zltorch.fit.models.ddm.models): with probability ε (``lapse``, 0.05 by default as their
P_OUTLIER) a trial is a contaminant, its choice uniform and its RT uniform on (r_lo, R]
(r_lo = RT_FLOOR = 0.05 s, the lowest RT the data may hold; R = ``TimeSpec.rt_max``, default
the data's largest RT):

    RT in the window:       p(r, c) = (1 - ε) p_net(r, c) + ε / (n_r (R - r_lo))
    RT outside the window:  p(r, c) = ε / (n_r (R - r_lo))   (the network fires at the nearest
                                                              step: 0, L)
    no RT (NaN):            p(c)    = (1 - ε) P(c) + ε / n_r   (the choice likelihood, as before)

The choice part of a trial with an RT is its marginal over r, (1 - ε) P(c) + ε / n_r (P(c) =
Σ_k m_c(k)), and its RT part log p(r, c) - log p(c) (:func:`time_parts`).

Both paths: the torch reference (:func:`torch_time_terms`, zl_rule_move's terms of every step,
autograd) and the compiled kernel (``nbr_logp`` of zl_fit_body.h: the observed step's term and
its two neighbours with forward-mode scores, :func:`fused_time_terms`); the density on top of
them is this module's :func:`time_logp`, tests/test_zl_time.py compares the two paths.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import torch

from ....network import initial_state
from ....params import ZLParams
from ...data.choices import ChoiceData
from ..ddm.models import P_OUTLIER, RT_FLOOR
from .fused import fused_scores
from .rule import zl_rule_move
from .spec import DEFAULT_RELAX, FitParam, TaskMapping

__all__ = ["TIME_SPACE", "TimeSpec", "response_times", "with_response_times", "rt_positions",
           "time_logp", "time_parts", "torch_time_terms", "fused_time_terms", "draw_rt_in_step",
           "check_response_times"]

#: The two parameters of time: the step duration and the non-decision time (seconds).
TIME_SPACE: dict[str, FitParam] = {
    "rt_step": FitParam("rt_step", 0.005, 0.5, True, default=0.08, sample_low=0.04,
                        sample_high=0.12, doc="seconds per network time step (Δ)"),
    "t0": FitParam("t0", 0.05, 1.0, False, default=0.2, sample_low=0.1, sample_high=0.4,
                   doc="non-decision time in seconds (t0)"),
}


@dataclass(frozen=True)
class TimeSpec:
    """The stated values of the time parameters that are not fitted: ``rt_step`` Δ (s per step),
    ``t0`` (s), ``lapse`` ε (the contaminant weight); ``rt_max`` R (s) the contaminant's range
    (0, R] (None: the data's largest RT)."""

    rt_step: float = 0.08
    t0: float = 0.2
    lapse: float = P_OUTLIER
    rt_max: Optional[float] = None


def response_times(data: ChoiceData) -> Optional[torch.Tensor]:
    """ChoiceData.rt (S, T) float64 seconds, NaN where a trial has none, or None (no RT column):
    the field of /work/coord/RT_INTERFACE.md (branch i21); read with getattr so that this
    module runs on either side of that merge."""
    return getattr(data, "rt", None)


def with_response_times(data: ChoiceData, rt: torch.Tensor) -> ChoiceData:
    """``data`` with its ``rt`` set to (S, T) seconds (NaN on padding)."""
    rt = torch.as_tensor(rt, dtype=torch.float64)
    if rt.shape != data.responses.shape:
        raise ValueError(f"rt has shape {tuple(rt.shape)}; expected {tuple(data.responses.shape)}")
    data.rt = torch.where(data.mask, rt, torch.full_like(rt, math.nan))
    return data


def check_response_times(data: ChoiceData) -> torch.Tensor:
    """The (S, T) RTs of ``data``, checked: a ValueError naming the subject and trial of an RT
    that is not finite and above the lowest non-decision time (TIME_SPACE["t0"].low)."""
    rt = response_times(data)
    if rt is None:
        raise ValueError("the data have no response times (ChoiceData.rt is None); fit 'zl'")
    has = data.mask & ~torch.isnan(rt)
    lo = TIME_SPACE["t0"].low
    bad = has & ~(torch.isfinite(rt) & (rt > lo))
    if bool(bad.any()):
        s, t = (int(i) for i in torch.nonzero(bad)[0])
        raise ValueError(f"subject {data.subjects[s]!r}, trial {int(data.trials[s, t])}: RT "
                         f"{float(rt[s, t])!r} s; expected a finite RT above {lo} s (the lowest "
                         f"non-decision time)")
    return rt


def rt_positions(rt: torch.Tensor, t0: torch.Tensor, rt_step: torch.Tensor, n_steps: int
                 ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Where each RT lies on the network's clock: (step (B, T) long, the firing step of the
    move: floor(u) clamped into 0..n_steps-1, -1 where there is no RT; x (B, T) = u - floor(u),
    differentiable in t0 and rt_step (B,); inside (B, T) bool, 0 <= u < n_steps)."""
    has = ~torch.isnan(rt)
    # no NaN enters u: it would reach the gradient of rt_step through the unused branch
    u = (torch.where(has, rt, torch.zeros_like(rt)) - t0[:, None]) / rt_step[:, None]
    fl = torch.floor(u.detach())
    inside = has & (fl >= 0) & (fl < n_steps)
    step = torch.where(has, fl.clamp(0, n_steps - 1), torch.full_like(fl, -1)).long()
    x = torch.where(inside, u - fl, torch.full_like(u, 0.5))
    return step, x, inside


def time_logp(lm: torch.Tensor, lm_prev: torch.Tensor, lm_next: torch.Tensor,
              log_pc: torch.Tensor, x: torch.Tensor, inside: torch.Tensor, has_rt: torch.Tensor,
              rt_step: torch.Tensor, lapse: torch.Tensor, n_r: int, rt_max: float
              ) -> torch.Tensor:
    """(B, T) log p of each trial (module docstring): lm, lm_prev, lm_next (B, T) the terms
    log m_c(k), log m_c(k -/+ 1) of the observed step k (-inf beyond the window); log_pc (B, T)
    log P(c) (the trials without an RT); x, inside, has_rt as :func:`rt_positions` gives them;
    rt_step, lapse (B,) or (B, T). Elementwise in (B, T), so one backward gives every trial's
    partial derivatives (zltorch.fit.models.zl.rt_model uses that for the per-trial scores)."""
    dt = rt_step if rt_step.dim() == 2 else rt_step[:, None]
    eps = lapse if lapse.dim() == 2 else lapse[:, None]
    use = inside & torch.isfinite(lm)
    zero = torch.zeros_like(lm)
    # inputs made harmless where they are not used, so that no inf or nan reaches a gradient
    lm_s = torch.where(use, lm, zero)
    lo_s = torch.where(use, lm_prev, zero)
    hi_s = torch.where(use, lm_next, zero)
    x_s = torch.where(use, x, zero + 0.5)
    b_lo = torch.exp(lo_s - torch.logaddexp(lo_s, lm_s))          # β₋ (0 if m(k-1) = 0)
    b_hi = torch.exp(hi_s - torch.logaddexp(hi_s, lm_s))          # β₊
    g = b_lo * (1 - x_s) + b_hi * x_s + (6 - 3 * (b_lo + b_hi)) * x_s * (1 - x_s)
    log_net = lm_s + torch.log(g.clamp(min=1e-300)) - torch.log(dt)
    log_cont_rt = torch.log(eps) - math.log(n_r * (rt_max - RT_FLOOR))   # a contaminant
    log_keep = torch.log1p(-eps)
    with_rt = torch.where(use, torch.logaddexp(log_keep + log_net, log_cont_rt),
                          log_cont_rt.expand_as(lm))
    pc_s = torch.where(has_rt, zero, log_pc)
    choice_only = torch.logaddexp(log_keep + pc_s, torch.log(eps) - math.log(n_r))
    return torch.where(has_rt, with_rt, choice_only)


def time_parts(joint: torch.Tensor, log_pc: torch.Tensor, has_rt: torch.Tensor,
               lapse: torch.Tensor, n_r: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(choice, RT) parts (B, T) of each trial's log p ``joint`` (time_logp's): the choice part
    log((1 - ε) P(c) + ε / n_r) from log_pc (B, T) log P(c), the marginal over the steps; the
    RT part joint - choice where the trial has an RT, else 0 (module docstring)."""
    eps = lapse if lapse.dim() == 2 else lapse[:, None]
    choice = torch.logaddexp(torch.log1p(-eps) + log_pc, torch.log(eps) - math.log(n_r))
    return choice, torch.where(has_rt, joint - choice, torch.zeros_like(joint))


def _gather_step(terms: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
    """terms (B, n) at step (B,) (-1 or n: -inf, beyond the window)."""
    n = terms.shape[1]
    pad = torch.full_like(terms[:, :1], -math.inf)
    padded = torch.cat([pad, terms, pad], dim=1)                       # index 0 = step -1
    return padded.gather(1, (step.clamp(-1, n) + 1)[:, None])[:, 0]


def torch_time_terms(params: ZLParams, noise_sd: torch.Tensor, data: ChoiceData,
                     agent_subject: torch.Tensor, step: torch.Tensor, *,
                     mapping: TaskMapping = TaskMapping(), dtype=torch.float64
                     ) -> tuple[torch.Tensor, ...]:
    """The torch reference (a Python loop over the trials of zl_rule_move, differentiable by
    autograd): (lm, lm_prev, lm_next, log_pc), each (B, T), for firing steps ``step`` (B, T)
    (-1: no RT, the move fires at the most probable step). Padding: 0."""
    B = agent_subject.shape[0]
    tp = params.as_tensors(B, dtype)
    state = initial_state(B, mapping.n_cs(data.n_cues), data.n_responses, params, dtype=dtype)
    resp, cues = data.responses[agent_subject], data.cues[agent_subject]
    outc = data.outcomes[agent_subject].to(dtype)
    mask = data.mask[agent_subject]
    cols: list[list[torch.Tensor]] = [[], [], [], []]
    zero = torch.zeros(B, dtype=dtype)
    for t in range(resp.shape[1]):
        cs = mapping.cs(cues[:, t], data.n_cues, tp.cs_intensity, tp.cx_intensity)
        us = mapping.us(outc[:, t], tp.us_intensity)
        k = step[:, t]
        log_p, _, new_state, terms = zl_rule_move(params, tp, state, cs, us, resp[:, t],
                                                  mapping.aversive, DEFAULT_RELAX, noise_sd,
                                                  k, return_terms=True)
        known = k >= 0
        valid = mask[:, t]
        found = (torch.where(known, _gather_step(terms, k), zero),
                 torch.where(known, _gather_step(terms, k - 1), zero),
                 torch.where(known, _gather_step(terms, k + 1), zero),
                 torch.logsumexp(terms, dim=1))
        for col, v in zip(cols, found):
            col.append(torch.where(valid, v, zero))
        state = state.merge(new_state, valid) if not bool(valid.all()) else new_state
    return tuple(torch.stack(c, dim=1) for c in cols)


def fused_time_terms(params: ZLParams, noise_sd: torch.Tensor, data: ChoiceData,
                     agent_subject: torch.Tensor, step: torch.Tensor, *, names: tuple,
                     mapping: TaskMapping = TaskMapping()):
    """The same terms from one kernel pass, with their scores: (lm, lm_prev, lm_next, log_pc)
    (B, T) and (score, score_prev, score_next) (B, T, K + 1): d(term) / d(names..., noise sd) on
    the natural scale (0 where the term is -inf). log_pc is log P(c) only where step is -1 (the
    kernel's marginal over steps); the trials with an RT do not use it."""
    B = agent_subject.shape[0]
    # the kernel takes firing steps per subject row; each agent is its own row here
    rows = _agent_rows(data, agent_subject)
    res = fused_scores(params, noise_sd, rows, torch.arange(B), lapse=None, mapping=mapping,
                       relax=DEFAULT_RELAX, names=names, rule="zl", firing_steps=step,
                       neighbours=True)
    K1 = len(names) + 1
    lm, lm_prev, lm_next = res.logp, res.nbr_logp[..., 0], res.nbr_logp[..., 1]

    def finite(score, term):
        return torch.where(torch.isfinite(term)[..., None], score[..., :K1],
                           torch.zeros_like(score[..., :K1]))

    scores = (finite(res.score, lm), finite(res.nbr_score[:, :, 0], lm_prev),
              finite(res.nbr_score[:, :, 1], lm_next))
    return (lm, lm_prev, lm_next, lm), scores


def _agent_rows(data: ChoiceData, agent_subject: torch.Tensor) -> ChoiceData:
    """``data`` with one row per agent (agent b's subject), for per-agent firing steps."""
    idx = agent_subject
    return ChoiceData(responses=data.responses[idx], outcomes=data.outcomes[idx],
                      cues=data.cues[idx], trials=data.trials[idx], mask=data.mask[idx],
                      subjects=[data.subjects[i] for i in idx.tolist()],
                      n_responses=data.n_responses, n_cues=data.n_cues, task=data.task)


def draw_rt_in_step(lm: torch.Tensor, lm_prev: torch.Tensor, lm_next: torch.Tensor,
                    u: torch.Tensor) -> torch.Tensor:
    """x in [0, 1) drawn from the shape g of the module docstring, given the terms of the
    firing step and its neighbours (B, T), from uniforms u (B, T, 4): g is the mixture
    (β₋/2) 2(1 - x) + (β₊/2) 2x + (1 - (β₋ + β₊)/2) 6x(1 - x), so u[..., 0] picks the component,
    and x = 1 - sqrt(u1), sqrt(u1) or the median of u1, u2, u3 (Beta(2, 2))."""
    b_lo = torch.exp(lm_prev - torch.logaddexp(lm_prev, lm)).nan_to_num(0.0)
    b_hi = torch.exp(lm_next - torch.logaddexp(lm_next, lm)).nan_to_num(0.0)
    w_lo, w_hi = b_lo / 2, b_hi / 2
    v = u[..., 1]
    beta22 = u[..., 1:4].median(dim=-1).values
    x = torch.where(u[..., 0] < w_lo, 1 - torch.sqrt(v),
                    torch.where(u[..., 0] < w_lo + w_hi, torch.sqrt(v), beta22))
    return x.clamp(1e-9, 1 - 1e-9)
