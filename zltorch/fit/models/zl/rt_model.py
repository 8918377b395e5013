"""ZL with response times as a :class:`~zltorch.fit.models.ChoiceModel`, ``zl_rt``: the joint
likelihood of choice and RT of :mod:`.timing`, fitted by the same fitters as every model
(zltorch.fit.inference.ml's Newton on the kernel's per-trial scores with the BHHH matrix, the
group EM of zltorch.fit.inference.em), and its simulator (choices and RTs, for recovery and
predictive checks).

Fitted by default: λ_pos, λ_neg, ψ, the noise sd of ZL's rule, t0 and the step duration Δ;
``names`` chooses others (FIT_SPACE's network parameters, ``lapse``, ``t0``, ``rt_step``); the
ones not fitted take :class:`~.timing.TimeSpec`'s stated values (ε = 0.01 unless ``lapse`` is
fitted).

Per-trial scores (Gauss-Newton, standard errors): the kernel gives d(term)/dθ of the observed
step's term and of its two neighbours; the density of timing.time_logp is elementwise in the
trials, so one backward through it gives each trial's partial derivatives in those terms and in
t0, Δ, ε, and the chain rule gives d log p_t / dθ (:func:`time_scores`).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Mapping, Optional, Sequence

import torch

from ...data.choices import ChoiceData
from ...data.designs import BanditDesign, ReversalDesign
from ...data.pst import PSTDesign
from ..ddm.models import RT_FLOOR
from ..delta_rule import ChoiceModel
from .fused import fused_unsupported
from .rt_simulate import simulate_zl_rt_design
from .simulate import simulate_zl_bandit
from .spec import DEFAULT_RELAX, FIT_SPACE, FITTING_BASE, TaskMapping, zl_params_from_values
from .timing import (
    TIME_SPACE,
    TimeSpec,
    check_response_times,
    draw_rt_in_step,
    fused_time_terms,
    rt_positions,
    time_logp,
    time_parts,
    torch_time_terms,
    with_response_times,
)

__all__ = ["ZLTimeModel", "DEFAULT_RT_FIT", "time_scores", "zl_rt_trial_logprobs",
           "simulate_zl_rt"]

#: The default fitted parameters of ``zl_rt``.
DEFAULT_RT_FIT = ("lambda_pos", "lambda_neg", "psi", "choice_noise", "t0", "rt_step")
_TIME_NAMES = ("t0", "rt_step", "lapse")
#: The noise sd as FIT_SPACE declares it (bounds, scale, default), with the sampling box of
#: recovery raised to [0.1, 0.5]: below 0.1 the network rarely crosses μ within the window, so
#: nearly every simulated RT is the forced response at the window's end and carries no timing.
RT_NOISE = replace(FIT_SPACE["choice_noise"], sample_low=0.1)


def _split(values: Mapping, spec: TimeSpec, B: int):
    """(network values incl. the noise sd, t0, Δ, ε (B,) each) from {name: (B,)}."""
    f64 = torch.float64
    net = {n: v for n, v in values.items() if n not in _TIME_NAMES}
    t = {n: torch.as_tensor(values[n], dtype=f64).expand(B) if n in values
         else torch.full((B,), float(getattr(spec, n)), dtype=f64) for n in _TIME_NAMES}
    return net, t["t0"], t["rt_step"], t["lapse"]


def _rt_max(spec: TimeSpec, rt: torch.Tensor) -> float:
    if spec.rt_max is not None:
        top = float(torch.nan_to_num(rt, nan=0.0).max())
        if top > spec.rt_max:
            raise ValueError(f"an RT of {top} s is above TimeSpec.rt_max={spec.rt_max} s (the "
                             f"contaminant's range)")
        return float(spec.rt_max)
    return float(torch.nan_to_num(rt, nan=0.0).max().clamp(min=RT_FLOOR + 1e-3))


def zl_rt_trial_logprobs(values: Mapping, data: ChoiceData, agent_subject: torch.Tensor, *,
                         spec: TimeSpec = TimeSpec(), mapping: TaskMapping = TaskMapping(),
                         base=FITTING_BASE, backend: str = "auto") -> torch.Tensor:
    """(B, T) log p of each trial's choice and RT (0 on padding); values {name: (B,)}.
    backend "torch": the reference (autograd through the torch loop); "fused" / "auto": the
    kernel (differentiable through :func:`time_scores`' per-trial scores)."""
    if backend not in ("auto", "fused", "torch"):
        raise ValueError(f"backend: {backend!r}; expected 'auto', 'fused' or 'torch'")
    rt = check_response_times(data)
    B = agent_subject.shape[0]
    net, t0, dt, eps = _split(values, spec, B)
    params, noise_sd, _ = zl_params_from_values(net, base, "zl")
    why = fused_unsupported(params, data, mapping, DEFAULT_RELAX, (), "zl")
    if backend == "fused" and why is not None:
        raise ValueError(f"the fused likelihood cannot run: {why}; use backend='torch'")
    if backend == "torch" or why is not None:
        rts = rt[agent_subject]
        step, x, inside = rt_positions(rts, t0, dt, params.cs_steps)
        lm, lo, hi, lpc = torch_time_terms(params, noise_sd, data, agent_subject, step,
                                           mapping=mapping)
        lp = time_logp(lm, lo, hi, lpc, x, inside, ~torch.isnan(rts), dt, eps,
                       data.n_responses, _rt_max(spec, rt))
        return torch.where(data.mask[agent_subject], lp, torch.zeros_like(lp))
    names = tuple(values)
    vals = [torch.as_tensor(values[n], dtype=torch.float64).expand(B) for n in names]
    if not (torch.is_grad_enabled() and any(v.requires_grad for v in vals)):
        return time_scores(dict(zip(names, vals)), (), data, agent_subject, spec=spec,
                           mapping=mapping, base=base)[0]     # no tangents to carry
    return _ScoredLogp.apply((names, data, agent_subject, spec, mapping, base), *vals)


class _ScoredLogp(torch.autograd.Function):
    """(B, T) log p from :func:`time_scores`; the backward contracts its per-trial scores."""

    @staticmethod
    def forward(ctx, run, *vals):
        names, data, agent_subject, spec, mapping, base = run
        values = {n: v.detach() for n, v in zip(names, vals)}
        logp, score = time_scores(values, names, data, agent_subject, spec=spec,
                                  mapping=mapping, base=base)
        ctx.save_for_backward(score)
        return logp

    @staticmethod
    def backward(ctx, grad):
        (score,) = ctx.saved_tensors
        g = (grad[:, :, None] * score).sum(dim=1)                       # (B, k)
        return (None,) + tuple(g[:, i] for i in range(g.shape[1]))


def time_scores(values: Mapping, names: Sequence[str], data: ChoiceData,
                agent_subject: torch.Tensor, *, spec: TimeSpec = TimeSpec(),
                mapping: TaskMapping = TaskMapping(), base=FITTING_BASE
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """One kernel pass: (log p (B, T), score (B, T, k) = d log p_t / d(names) on the natural
    scale), 0 on padding. values {name: (B,)} holds every name (and any fixed values)."""
    rt = check_response_times(data)
    B = agent_subject.shape[0]
    f64 = torch.float64
    names = tuple(names)
    for n in names:
        if n not in FIT_SPACE and n not in TIME_SPACE:
            raise ValueError(f"zl_rt: unknown parameter {n!r}")
    net, t0, dt, eps = _split({n: torch.as_tensor(v, dtype=f64).detach()
                               for n, v in values.items()}, spec, B)
    params, noise_sd, _ = zl_params_from_values(net, base, "zl")
    kernel_names = tuple(n for n in names if n not in _TIME_NAMES and n != "choice_noise")
    rts = rt[agent_subject]
    step, _, _ = rt_positions(rts, t0, dt, params.cs_steps)
    terms, scores = fused_time_terms(params, noise_sd, data, agent_subject, step,
                                     names=kernel_names, mapping=mapping)
    # the density's per-trial partial derivatives: elementwise, so one backward of the sum
    T = rts.shape[1]
    with torch.enable_grad():   # also inside an autograd Function's forward
        leaves = [t.detach().clone().requires_grad_(True) for t in terms]
        t0_t, dt_t, eps_t = (v[:, None].expand(B, T).clone().requires_grad_(True)
                             for v in (t0, dt, eps))
        _, _, inside = rt_positions(rts, t0, dt, params.cs_steps)
        u = (rts.nan_to_num(0.0) - t0_t) / dt_t       # x as rt_positions, with per-trial leaves
        x = torch.where(inside, u - torch.floor(u.detach()), torch.full_like(u, 0.5))
        lp = time_logp(*leaves, x, inside, ~torch.isnan(rts), dt_t, eps_t, data.n_responses,
                       _rt_max(spec, rt))
        mask = data.mask[agent_subject]
        lp = torch.where(mask, lp, torch.zeros_like(lp))
        grads = torch.autograd.grad(lp.sum(), [*leaves, t0_t, dt_t, eps_t])
    d_lm, d_lo, d_hi, d_pc, d_t0, d_dt, d_eps = grads
    net_score = ((d_lm + d_pc)[..., None] * scores[0] + d_lo[..., None] * scores[1]
                 + d_hi[..., None] * scores[2])                         # (B, T, K + 1)
    K = len(kernel_names)
    cols = []
    for n in names:
        if n in kernel_names:
            cols.append(net_score[..., kernel_names.index(n)])
        elif n == "choice_noise":
            cols.append(net_score[..., K])
        else:
            cols.append({"t0": d_t0, "rt_step": d_dt, "lapse": d_eps}[n])
    score = torch.stack(cols, dim=2) if cols else torch.zeros(B, T, 0, dtype=f64)
    return lp.detach(), torch.where(mask[..., None], score, torch.zeros_like(score))


class ZLTimeModel(ChoiceModel):
    """ZL's own rule with response times (zltorch.fit.models.zl.timing) as a ChoiceModel."""

    def __init__(self, names: Optional[Sequence[str]] = None, spec: TimeSpec = TimeSpec(),
                 mapping: TaskMapping = TaskMapping(), base=FITTING_BASE):
        names = tuple(names) if names is not None else DEFAULT_RT_FIT
        space = {**FIT_SPACE, **TIME_SPACE, "choice_noise": RT_NOISE}
        unknown = [n for n in names if n not in space or n == "temperature"]
        if unknown:
            raise ValueError(f"zl_rt: cannot fit {unknown}; known: "
                             f"{', '.join(n for n in space if n != 'temperature')}")
        if "choice_noise" not in names:
            raise ValueError("zl_rt fits ZL's rule's noise sd: put 'choice_noise' in names")
        self.name, self.spec, self.mapping, self.base = "zl_rt", spec, mapping, base
        self.tasks = ("bandit", "reversal", "pst")
        self.dims = {n: space[n] for n in names}

    def check_data(self, data: ChoiceData) -> None:
        super().check_data(data)
        check_response_times(data)

    def place_starts(self, starts: torch.Tensor, data: ChoiceData) -> torch.Tensor:
        """fit_ml's starts (K, S, k) θ with the clock set from each subject's RTs: a start
        whose window misses the RTs sees only contaminants, a plateau with no gradient. The
        likelihood is multimodal in t0 and Δ, so the K starts lie on a grid of n x n clocks
        (n = ceil(sqrt(K)); start j at t0 factor j mod n, Δ factor (j div n) mod n): t0 =
        0.8 x the subject's 2 % RT quantile times 1.0 ... 0.4, Δ such that the window ends at
        the 95 % quantile times 0.6 ... 1.6 (geometric, its middle factor, index n div 2, set
        to 1.0); start 0 is (1.0, 1.0). The network's parameters stay random per start."""
        rt = check_response_times(data)
        K = starts.shape[0]
        qs = torch.stack([torch.nanquantile(r[~torch.isnan(r)], torch.tensor([0.02, 0.95],
                                                                           dtype=r.dtype))
                          if bool((~torch.isnan(r)).any()) else torch.tensor([0.4, 1.5],
                                                                             dtype=r.dtype)
                          for r in rt])                                   # (S, 2)
        out = starts.clone()
        n_cells = math.ceil(math.sqrt(K))
        f_t0 = torch.linspace(1.0, 0.4, n_cells) if n_cells > 1 else torch.ones(1)
        f_dt = (torch.logspace(math.log10(0.6), math.log10(1.6), n_cells) if n_cells > 1
                else torch.ones(1))
        f_dt[n_cells // 2] = 1.0   # the middle factor exactly 1: the first start's clock
        n = self.base.cs_steps
        for j in range(K):
            i0, id_ = j % n_cells, (j // n_cells + n_cells // 2) % n_cells
            t0 = (0.8 * qs[:, 0] * float(f_t0[i0])).clamp(0.06, 0.9)
            dt = ((qs[:, 1] - t0) / n * float(f_dt[id_])).clamp(0.006, 0.45)
            if "t0" in self.dims:
                out[j, :, self.names.index("t0")] = self.dims["t0"].to_theta(t0)
            if "rt_step" in self.dims:
                out[j, :, self.names.index("rt_step")] = self.dims["rt_step"].to_theta(dt)
        return out

    def trial_logp(self, values: Mapping, data: ChoiceData,
                   agent_subject: Optional[torch.Tensor] = None,
                   dtype: torch.dtype = torch.float64) -> torch.Tensor:
        self.check_data(data)
        if agent_subject is None:
            agent_subject = torch.arange(data.n_subjects)
        agent_subject = torch.as_tensor(agent_subject, dtype=torch.long)
        v = self._values(values, agent_subject.shape[0], torch.float64)
        return zl_rt_trial_logprobs(v, data, agent_subject, spec=self.spec,
                                    mapping=self.mapping, base=self.base).to(dtype)

    @staticmethod
    def grad_fn_factory(model, data: ChoiceData, agent_subject, trial_mask=None):
        """fit_ml's grad_fn from the kernel's per-trial scores (as ZLModel's): θ -> (ll, g),
        and ``hessian(θ)`` -> (ll, g, H = -Σ_t s_t s_tᵀ); None where the kernel cannot run."""
        if fused_unsupported(model.base, data, model.mapping, DEFAULT_RELAX, (),
                             "zl") is not None:
            return None
        return _TimeGradFn(model, data, torch.as_tensor(agent_subject, dtype=torch.long),
                           trial_mask)

    def trial_parts(self, values: Mapping, data: ChoiceData) -> tuple[torch.Tensor, torch.Tensor]:
        """(choice, RT) log-likelihood parts (S, T) of each trial at ``values`` (S,) per subject
        (timing.time_parts; 0 on padding), on the torch path: the marginal P(c) over the steps
        given the teacher-forced history is a term the kernel does not return."""
        self.check_data(data)
        rt = check_response_times(data)
        S = data.n_subjects
        v = self._values(values, S, torch.float64)
        net, t0, dt, eps = _split(v, self.spec, S)
        params, noise_sd, _ = zl_params_from_values(net, self.base, "zl")
        agents = torch.arange(S)
        with torch.no_grad():
            step, x, inside = rt_positions(rt, t0, dt, params.cs_steps)
            lm, lo, hi, lpc = torch_time_terms(params, noise_sd, data, agents, step,
                                               mapping=self.mapping)
            has = ~torch.isnan(rt)
            joint = time_logp(lm, lo, hi, lpc, x, inside, has, dt, eps, data.n_responses,
                              _rt_max(self.spec, rt))
            choice, rt_part = time_parts(joint, lpc, has, eps, data.n_responses)
        zero = torch.zeros_like(joint)
        return (torch.where(data.mask, choice, zero), torch.where(data.mask, rt_part, zero))

    def simulate(self, values: Mapping, design, generator: Optional[torch.Generator] = None,
                 dtype: torch.dtype = torch.float64) -> ChoiceData:
        """Choices and RTs on ``design``: the PST by the torch simulator of the likelihood's
        generative model, contaminants included (rt_simulate); the bandit and the fixed
        reversal by the kernel's (:func:`simulate_zl_rt`, no contaminants)."""
        S = int(torch.as_tensor(next(iter(values.values()))).reshape(-1).shape[0])
        v = self._values(values, S, torch.float64)
        if isinstance(design, PSTDesign):
            net, t0, dt, eps = _split(v, self.spec, S)
            return simulate_zl_rt_design(net, (t0, dt, eps), design, generator,
                                         rt_max=self.spec.rt_max, mapping=self.mapping,
                                         base=self.base)
        return simulate_zl_rt(v, design, generator, spec=self.spec, mapping=self.mapping,
                              base=self.base)


class _TimeGradFn:
    """ZLTimeModel.grad_fn_factory's grad_fn: rows of θ (..., B, k) play ``agent_subject``."""

    def __init__(self, model: ZLTimeModel, data: ChoiceData, agent_subject: torch.Tensor,
                 trial_mask: Optional[torch.Tensor]):
        mask = data.mask if trial_mask is None else data.mask & trial_mask.bool()
        self.model, self.data, self.agents = model, data, agent_subject
        self.mask = mask[agent_subject].to(torch.float64)

    def _fgh(self, theta: torch.Tensor, reps: int):
        m = self.model
        th = theta.detach().to(torch.float64).requires_grad_(True)
        values = m.theta_to_values(th)
        (dv,) = torch.autograd.grad(sum(v.sum() for v in values.values()), th)
        lp, score = time_scores({n: v.detach() for n, v in values.items()}, m.names, self.data,
                                self.agents.repeat(reps), spec=m.spec, mapping=m.mapping,
                                base=m.base)
        mask = self.mask.repeat(reps, 1)
        s = score * dv[:, None, :] * mask[:, :, None]
        ll = (lp * mask).sum(dim=1)
        return ll, s.sum(dim=1), -torch.einsum("ntk,ntl->nkl", s, s)

    def hessian(self, theta: torch.Tensor):
        return self._fgh(theta, 1)

    def __call__(self, theta: torch.Tensor):
        lead, k = theta.shape[:-2], theta.shape[-1]
        th = theta.reshape(-1, k)
        ll, g, _ = self._fgh(th, th.shape[0] // self.agents.shape[0])
        B = self.agents.shape[0]
        return ll.reshape(*lead, B), g.reshape(*lead, B, k)


@torch.no_grad()
def simulate_zl_rt(values: Mapping, design, generator: Optional[torch.Generator], *,
                   spec: TimeSpec = TimeSpec(), mapping: TaskMapping = TaskMapping(),
                   base=FITTING_BASE) -> ChoiceData:
    """B simulated subjects of ZL with response times on a bandit or fixed reversal design:
    the kernel draws each trial's firing step and choice (simulate_zl_bandit, ZL's rule), one
    teacher-forced pass at those steps gives each step's term and its neighbours', and the RT
    is drawn within the step from the density's shape (timing.draw_rt_in_step): rt =
    t0 + (k + x) Δ. No contaminants are drawn (ε only enters the likelihood). Draws: the
    outcomes and choices (as simulate_zl_bandit), then (B, T, 4) uniforms for the RTs."""
    if not isinstance(design, (BanditDesign, ReversalDesign)) or (
            isinstance(design, ReversalDesign) and design.criterion is not None):
        raise ValueError("zl_rt simulates the bandit and fixed-schedule reversal designs")
    B = int(next(iter(values.values())).shape[0])
    net, t0, dt, _ = _split(values, spec, B)
    sim, steps = simulate_zl_bandit(net, design.probs(B), design.n_trials, generator=generator,
                                    base=base, mapping=mapping, win=design.win, loss=design.loss,
                                    choice_rule="zl", return_steps=True)
    sim.task = design.task
    params, noise_sd, _ = zl_params_from_values(net, base, "zl")
    if fused_unsupported(params, sim, mapping, DEFAULT_RELAX, (), "zl") is None:
        (lm, lo, hi, _), _ = fused_time_terms(params, noise_sd, sim, torch.arange(B), steps,
                                              names=(), mapping=mapping)
    else:
        lm, lo, hi, _ = torch_time_terms(params, noise_sd, sim, torch.arange(B), steps,
                                         mapping=mapping)
    u = torch.rand(B, design.n_trials, 4, generator=generator, dtype=torch.float64)
    x = draw_rt_in_step(lm, lo, hi, u)
    rt = t0[:, None] + (steps.to(torch.float64) + x) * dt[:, None]
    return with_response_times(sim, rt)

