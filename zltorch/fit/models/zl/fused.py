"""The relaxed ZL choice likelihood on the compiled kernel, as an ordinary differentiable tensor.

:func:`fused_trial_logprobs` computes exactly what
:func:`zltorch.fit.models.zl.likelihood.zl_trial_logprobs` computes on its torch path (the
reference: teacher-forced moves of ``zl_step``, the relaxation, and either choice rule with the
lapse: softmax(Y(t*) / temperature), or ZL's own rule, zltorch.fit.models.zl.rule) in ONE call of
``zl_fit_f64`` (``zltorch/kernels/zl_fit_body.h``) over every trial, with no Python per time step.
Its gradient comes from forward-mode sensitivities carried through the same loop: every state
variable carries its derivative with respect to each parameter that requires grad (at most
``kernels.fit.MAX_TANGENTS``), so memory does not grow with the number of trials.

:class:`ZLChoiceLogProb` is the ``torch.autograd.Function``: its forward returns the (B, T)
log-probabilities and keeps the per-trial scores d log p_t / d(parameter), its backward
contracts them with the incoming gradient.  So ``zl_loglik``, ``fit_zl``, Optuna and a user's own
torch code see an ordinary tensor, and the per-trial scores (for outer-product standard errors
and Gauss-Newton steps) cost no extra pass: :func:`fused_scores`.

What the kernel cannot do raises or falls back, never gives a wrong gradient
(:func:`fused_unsupported` says why): float16 or non-CPU tensors, more CSs or responses than the
kernel holds, gradients with respect to a parameter outside the kernel's table (the CS/US
intensities), the exact pick of Eq. 9 (``mean_field_pick=False``), ``no_response="wasted"``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch

from zltorch import kernels
from zltorch.kernels import fit as fit_kernel
from zltorch.network import Relaxation, initial_state
from zltorch.params import KERNEL_PARAMS, NUMERIC_FIELDS, ZLParams

from ...data.choices import ChoiceData
from .gng_readings import w_init_mask

__all__ = ["fused_unsupported", "fused_trial_logprobs", "fused_scores", "FusedPass",
           "ZLChoiceLogProb", "fused_simulate", "task_inputs", "trial_cs"]

#: the kernel's tangent row of each parameter it differentiates: the table's rows, and w_init,
#: a parameter of W(0) only (its tangent seeded by the kernel's w_seed)
_ROW = {**{name: i for i, name in enumerate(KERNEL_PARAMS)}, "w_init": fit_kernel.ROW_W0}


def _grad_names(params: ZLParams) -> tuple[str, ...]:
    """The per-agent parameters that require grad, in the order of the ZLParams fields."""
    out = []
    for name in NUMERIC_FIELDS:
        v = getattr(params, name)
        if isinstance(v, torch.Tensor) and v.requires_grad:
            out.append(name)
    return tuple(out)


def fused_unsupported(params: ZLParams, data: ChoiceData, mapping, relax: Optional[Relaxation],
                      tensors=(), rule: str = "softmax") -> Optional[str]:
    """Why the kernel cannot compute this likelihood (None: it can)."""
    if not fit_kernel.fit_available():
        return "the compiled kernel is not available"
    for t in tensors:
        if t is None:
            continue
        if t.device.type != "cpu":
            return f"a {t.device.type} tensor (the kernel runs on the CPU)"
        if t.is_floating_point() and t.dtype not in (torch.float32, torch.float64):
            return f"dtype {t.dtype} (the kernel computes float32 and float64 inputs in float64)"
    n_cs, n_r = mapping.n_cs(data.n_cues), data.n_responses
    if data.task == "gng":
        if rule != "zl":
            return "go/no-go with the softmax rule (the network's no-go is not firing: ZL's rule)"
        n_r = 2   # the check below: go and no-go
    if n_cs > kernels.MAX_CS or n_r > kernels.MAX_R:
        return (f"{n_cs} CSs and {n_r} responses (the kernel holds at most {kernels.MAX_CS} and "
                f"{kernels.MAX_R})")
    if relax is None or not relax.mean_field_pick:
        return "the exact pick of Eq. 9 (the kernel computes the mean-field pick)"
    if rule == "zl" and n_r != 2:
        return (f"ZL's choice rule with {n_r} responses (the kernel computes two; the torch "
                f"reference any number)")
    if rule == "zl" and params.cs_steps > 128:
        return f"ZL's choice rule with a CS window of {params.cs_steps} steps (at most 128)"
    if params.no_response != "random":
        return "no_response='wasted' (the choice likelihood needs a response every move)"
    grads = _grad_names(params)
    outside = [n for n in grads if n not in _ROW]
    if outside:
        return f"gradients with respect to {outside} (inputs of the move, not kernel parameters)"
    if len(grads) > fit_kernel.MAX_TANGENTS:
        return f"{len(grads)} parameters require grad (at most {fit_kernel.MAX_TANGENTS})"
    return None


def trial_cs(params: ZLParams, cues: torch.Tensor, n_cues: int, mapping) -> torch.Tensor:
    """(B, T, n_cs) float64 CS intensities of every trial for cues (B, T), as the torch path
    builds them per trial (TaskMapping.cs)."""
    B, T = cues.shape
    tp = params.as_tensors(B, torch.float64)
    cs_int = tp.cs_intensity.detach()[:, None].expand(B, T).reshape(-1)
    cx_int = tp.cx_intensity.detach()[:, None].expand(B, T).reshape(-1)
    return mapping.cs(cues.reshape(-1), n_cues, cs_int, cx_int).reshape(B, T, -1).contiguous()


def task_inputs(params: ZLParams, data: ChoiceData, agent_subject: torch.Tensor, mapping,
                B: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(cs (B, T, n_cs), us_if (B, T, n_r)) float64 of every trial, as the torch path builds them
    per trial (TaskMapping.cs and .us; go/no-go: the US of the subject's outcome under the
    mapping's reading in both columns, zltorch.fit.models.zl.gng_readings)."""
    tp = params.as_tensors(B, torch.float64)
    cues = data.cues[agent_subject]
    T = cues.shape[1]
    cs = trial_cs(params, cues, data.n_cues, mapping)
    outc = data.outcomes[agent_subject].to(torch.float64)
    us_int = tp.us_intensity.detach()[:, None].expand(B, T)
    if data.task == "gng":   # the observed outcome's US in both columns (teacher forcing)
        us = mapping.gng.trial_us(cues, outc, data.responses[agent_subject], us_int)
        return cs, us[:, :, None].expand(B, T, 2).contiguous()
    us = mapping.us(outc.reshape(-1), us_int.reshape(-1)).reshape(B, T)
    return cs, us[:, :, None].expand(B, T, data.n_responses).contiguous()


def _choices(data: ChoiceData, agent_subject: torch.Tensor, mapping) -> dict:
    """The kernel's choice, go/no-go flag and per-trial US mode for the data's task."""
    resp = data.responses[agent_subject]
    if data.task == "gng":
        reading = mapping.gng
        return dict(choice=reading.choices(resp), go_nogo=reading.silent_nogo,
                    trial_aversive=reading.aversive(data.cues[agent_subject]))
    return dict(choice=resp)


def _per_agent(x, B: int) -> Optional[torch.Tensor]:
    """A scalar or (B,) value as a (B,) float64 tensor (None stays None: no lapse)."""
    return None if x is None else torch.as_tensor(x).to(torch.float64).expand(B)


def _ints(params: ZLParams, B: int, T: int, n_cs: int, n_r: int, K: int, aversive: bool,
          simulate: bool, has_lapse: bool, rule: str, go_nogo: bool) -> dict:
    return dict(B=B, T=T, n_cs=n_cs, n_r=n_r, S=params.move_steps, cs_steps=params.cs_steps,
                resp_steps=params.response_steps, us_steps=params.us_steps,
                trace_reset_move=params.trace_reset == "move", clip=params.w_bound == "clip",
                aversive=aversive, K=K, simulate=simulate, has_lapse=has_lapse,
                rule=fit_kernel.RULES[rule], go_nogo=go_nogo)


@dataclass
class FusedPass:
    """What one kernel pass returns: logp (B, T); score (B, T, K + 2) d logp / d(names..., the
    rule's parameter (temperature or noise sd), lapse) (None when not asked); response_step
    (B, T) the firing step; margin (B, T) how close that step came to another (softmax rule: the
    smallest |max_j Y_j - mu| where a response could have been triggered; ZL rule: the log-odds
    of the firing step against the next best); y_star (B, T, n_r) Y at the firing step;
    choice (B, T); with ``neighbours`` (ZL rule, observed firing steps: models.zl.timing)
    nbr_logp (B, T, 2) the terms log S_t q_c(t) of the steps before and after the observed one
    (-inf outside the window or where the step is unknown, no lapse) and nbr_score
    (B, T, 2, K + 2) their scores."""

    names: tuple
    logp: torch.Tensor
    score: Optional[torch.Tensor]
    response_step: torch.Tensor
    margin: torch.Tensor
    y_star: torch.Tensor
    choice: torch.Tensor
    nbr_logp: Optional[torch.Tensor] = None
    nbr_score: Optional[torch.Tensor] = None


def _run(params: ZLParams, names: tuple, rule_param: torch.Tensor, lapse: Optional[torch.Tensor],
         cs: torch.Tensor, us_if: torch.Tensor, choice: torch.Tensor, mask: torch.Tensor,
         n_cs: int, aversive: bool, relax: Relaxation, scores: bool,
         u: Optional[torch.Tensor] = None, rule: str = "softmax",
         fire_step: Optional[torch.Tensor] = None, go_nogo: bool = False,
         trial_aversive: Optional[torch.Tensor] = None, neighbours: bool = False) -> FusedPass:
    B, T, n_u = us_if.shape
    n_r = n_u - int(go_nogo)      # go/no-go: one neuron; us_if's last column is the no-go's
    f64 = torch.float64
    tp = params.as_tensors(B, f64)
    table = torch.stack([getattr(tp, n).detach().to(f64) for n in KERNEL_PARAMS]).contiguous()
    state = initial_state(B, n_cs, n_r, params, dtype=f64)
    # where w_init sits in W(0): trial_aversive is given for go/no-go data, and only for them
    place = w_init_mask(n_r, n_cs, gng=trial_aversive is not None)
    in_w = (state.w * place).detach().contiguous()
    K = len(names)
    w_seed = None
    if "w_init" in names:   # d W(0) / d w_init: the placement, for the tangent of w_init
        w_seed = torch.zeros(K, n_r, 2 + n_cs, dtype=f64)
        w_seed[names.index("w_init")] = place
    out = dict(logp=torch.empty(B, T, dtype=f64),
               score=torch.empty(B, T, K + 2, dtype=f64) if scores else None,
               response_step=torch.empty(B, T, dtype=torch.long),
               margin=torch.empty(B, T, dtype=f64), y_star=torch.empty(B, T, n_r, dtype=f64))
    if neighbours:
        out["nbr_logp"] = torch.empty(B, T, 2, dtype=f64)
        out["nbr_score"] = torch.empty(B, T, 2, K + 2, dtype=f64) if scores else None
    choice = choice.to(torch.long).contiguous().clone()
    tensors = dict(
        tan_rows=torch.tensor([_ROW[n] for n in names] or [0], dtype=torch.long),
        params=table, rule_param=rule_param.detach().to(f64).contiguous(),
        lapse=None if lapse is None else lapse.detach().to(f64).contiguous(),
        in_t_cs=state.t_cs, in_t_us=state.t_us, in_t_r=state.t_r, in_vx=state.vx,
        in_w=in_w, in_r_active=state.r_active, in_r_left=state.r_left, w_seed=w_seed,
        cs=cs.to(f64).contiguous(), us_if=us_if.to(f64).contiguous(), choice=choice,
        mask=mask.to(torch.bool).contiguous(),
        u=None if u is None else u.to(f64).contiguous(),
        fire_step=None if fire_step is None else fire_step.to(torch.long).contiguous(),
        trial_aversive=(None if trial_aversive is None
                        else trial_aversive.to(torch.uint8).contiguous()), **out)
    ints = _ints(params, B, T, n_cs, n_r, K, aversive, u is not None, lapse is not None, rule,
                 go_nogo)
    fit_kernel.fit_pass(ints, relax.omega_temperature, tensors)
    return FusedPass(names=names, choice=choice, **out)


class ZLChoiceLogProb(torch.autograd.Function):
    """(B, T) log-probabilities of the observed choices; differentiable in the parameters that
    require grad (``names``), the choice rule's parameter and the lapse.  Call through
    :func:`fused_trial_logprobs`."""

    @staticmethod
    def forward(ctx, run_kwargs, holder, rule_param, lapse, *param_tensors):
        res = _run(scores=True, rule_param=rule_param, lapse=lapse, **run_kwargs)
        ctx.save_for_backward(res.score)
        ctx.has_lapse = lapse is not None
        holder.append(res)
        return res.logp

    @staticmethod
    def backward(ctx, grad_logp):
        (score,) = ctx.saved_tensors
        g = (grad_logp[:, :, None].to(score.dtype) * score).sum(dim=1)     # (B, K + 2)
        K = score.shape[2] - 2
        grads_params = tuple(g[:, k] for k in range(K))
        return (None, None, g[:, K], g[:, K + 1] if ctx.has_lapse else None) + grads_params


def fused_trial_logprobs(params: ZLParams, rule_param: torch.Tensor, data: ChoiceData,
                         agent_subject: torch.Tensor, *, lapse: Optional[torch.Tensor],
                         mapping, relax: Relaxation, dtype: torch.dtype,
                         rule: str = "softmax", firing_steps: Optional[torch.Tensor] = None,
                         return_pass: bool = False):
    """(B, T) log-probability of each agent's choice on each trial (0 on padding), as
    zl_trial_logprobs computes it on the torch path; differentiable (ZLChoiceLogProb).
    rule_param: the temperature (softmax rule) or the noise sd (``rule="zl"``). The caller has
    checked :func:`fused_unsupported`.  firing_steps (S, T) long: the observed firing step of
    each trial (ZL rule; -1 where unknown).  With ``return_pass`` also the FusedPass (firing
    steps, margins, Y at the firing step, scores)."""
    B = agent_subject.shape[0]
    f64 = torch.float64
    tp = params.as_tensors(B, f64)
    names = _grad_names(params)
    cs, us_if = task_inputs(params, data, agent_subject, mapping, B)
    run_kwargs = dict(params=params, names=names, cs=cs, us_if=us_if,
                      mask=data.mask[agent_subject],
                      n_cs=mapping.n_cs(data.n_cues), aversive=mapping.aversive, relax=relax,
                      rule=rule,
                      fire_step=None if firing_steps is None else firing_steps[agent_subject],
                      **_choices(data, agent_subject, mapping))
    rule_param, lapse = _per_agent(rule_param, B), _per_agent(lapse, B)
    grad_inputs = [getattr(tp, n) for n in names]
    needs = torch.is_grad_enabled() and (rule_param.requires_grad
                                         or (lapse is not None and lapse.requires_grad)
                                         or bool(names))
    if needs:
        holder: list = []
        logp = ZLChoiceLogProb.apply(run_kwargs, holder, rule_param, lapse, *grad_inputs)
        res = holder[0]
    else:
        run_kwargs["names"] = ()
        res = _run(scores=False, rule_param=rule_param, lapse=lapse, **run_kwargs)
        logp = res.logp
    logp = logp.to(dtype)
    if return_pass:
        return logp, res
    return logp


def fused_scores(params: ZLParams, rule_param: torch.Tensor, data: ChoiceData,
                 agent_subject: torch.Tensor, *, lapse: Optional[torch.Tensor], mapping,
                 relax: Relaxation, names: tuple, rule: str = "softmax",
                 firing_steps: Optional[torch.Tensor] = None,
                 neighbours: bool = False) -> FusedPass:
    """One pass that returns each trial's log-probability and its score, d log p_t /
    d(names..., the rule's parameter, lapse) on the natural scale of each parameter (``names``:
    kernel parameters; no autograd involved).  firing_steps: as in fused_trial_logprobs;
    ``neighbours``: also the terms of the steps beside each observed one (FusedPass)."""
    B = agent_subject.shape[0]
    for n in names:
        if n not in _ROW:
            raise ValueError(f"scores for {n!r}: not a kernel parameter ({', '.join(_ROW)})")
    cs, us_if = task_inputs(params, data, agent_subject, mapping, B)
    rule_param, lapse = _per_agent(rule_param, B), _per_agent(lapse, B)
    return _run(params, tuple(names), rule_param, lapse, cs, us_if,
                mask=data.mask[agent_subject], n_cs=mapping.n_cs(data.n_cues),
                aversive=mapping.aversive, relax=relax, scores=True, rule=rule,
                fire_step=None if firing_steps is None else firing_steps[agent_subject],
                neighbours=neighbours, **_choices(data, agent_subject, mapping))


@torch.no_grad()
def fused_simulate(params: ZLParams, rule_param: torch.Tensor, lapse: Optional[torch.Tensor],
                   cs: torch.Tensor, us_if: torch.Tensor, u: torch.Tensor, *, aversive: bool,
                   relax: Relaxation, rule: str = "softmax", go_nogo: bool = False,
                   trial_aversive: Optional[torch.Tensor] = None) -> FusedPass:
    """Simulate B agents through T trials: the choice is drawn from the rule with the uniform
    ``u`` (B, T) (softmax: at the decision step; ZL rule: the firing step and the response
    together); the US is us_if[b, t, choice].  cs (B, T, n_cs), us_if (B, T, n_r).  Returns the
    FusedPass (``choice`` the drawn choices, ``response_step`` their firing steps).  go_nogo:
    one response neuron, us_if (B, T, 2) the US of a go and of a no-go, choice -1 a no-go;
    trial_aversive (B, T) bool: Eq. 9's US mode per trial (zltorch.fit.models.zl.gng)."""
    B, T = us_if.shape[:2]
    rule_param, lapse = _per_agent(rule_param, B), _per_agent(lapse, B)
    return _run(params, (), rule_param, lapse, cs, us_if, torch.zeros(B, T, dtype=torch.long),
                torch.ones(B, T, dtype=torch.bool), cs.shape[2], aversive, relax, scores=False,
                u=u, rule=rule, go_nogo=go_nogo, trial_aversive=trial_aversive)
