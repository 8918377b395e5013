"""Maximum-likelihood fitting of the ZL network to trial-by-trial choice data, by autograd.

The network is the same :func:`zltorch.network.zl_step` driven by :func:`zltorch.move.run_move`
(backend "torch"), not a copy of it. docs/fitting.md ("Fitting choice data by gradient") states
every choice made here; in short:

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

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import torch

from ..network import Relaxation, initial_state
from ..params import ZLParams
from .choices import ChoiceData
from .fused import fused_trial_logprobs, fused_unsupported
from .zl_backend import BACKENDS, choice_logprobs, choose_backend, torch_trial_move  # noqa: F401
from .zl_gng import is_gng
from .zl_rule import lapse_mix, zl_rule_move
from .zl_simulate import simulate_zl_bandit  # noqa: F401  (re-exported)
from .zl_space import (  # noqa: F401  (re-exported: the public names of the choice model)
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
    "zl_loglik", "ZLFit", "fit_zl", "simulate_zl_bandit",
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
    Gaussian noise, zltorch.fit.zl_rule); lapse (B,) or None. firing_steps (S, T) long: with
    the ZL rule, the step of the CS window at which each response was made (response times
    mapped to steps; -1 where unknown): the trial's term is then the joint probability of that
    step and the choice, and the move fires there.
    agent_subject (B,) long: which subject of ``data`` agent b plays (default: agent b = subject
    b), so that one batch holds every subject x start. The network state runs through every real
    trial; pick trials out of the result with a mask (held-out trials, train trials).

    backend: "fused" (the compiled kernel with forward-mode gradients, zltorch.fit.fused: one
    call for every trial), "torch" (the reference: a Python loop over the moves of zl_step,
    differentiable by autograd), or "auto" (fused wherever it can run). Both give the same
    numbers (tests/test_fused_likelihood.py). ``callback(t)`` after each trial: torch path only.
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
    gng = is_gng(data)   # the go/no-go reading (zltorch.fit.gonogo.readings): by default one
    reading = mapping.gng   # response neuron whose not firing is the no-go (zltorch.fit.zl_gng)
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
    resp = data.responses[agent_subject]
    outc = data.outcomes[agent_subject].to(dtype)
    cues = data.cues[agent_subject]
    mask = data.mask[agent_subject]
    out = []
    for t in range(T):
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
        if callback is not None:
            callback(t)
    return torch.stack(out, dim=1)


def zl_loglik(values: dict, data: ChoiceData, trial_mask: Optional[torch.Tensor] = None, *,
              base: ZLParams = FITTING_BASE, mapping: TaskMapping = TaskMapping(),
              relax: Optional[Relaxation] = DEFAULT_RELAX, dtype=torch.float64,
              backend: str = "auto", choice_rule: str = "softmax") -> torch.Tensor:
    """(S,) log-likelihood of each subject under per-subject values {name: (S,) or float}
    (the choice rule's parameter among them: "temperature", or "choice_noise" for the ZL rule).

    trial_mask (S, T) bool: trials whose terms are summed (default: every real trial); the state
    runs through all of them.

    >>> from zltorch.fit.choices import choice_data_from_tensors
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


# ------------------------------------------------------------------------------------------------
# Batched fitting
# ------------------------------------------------------------------------------------------------
@dataclass
class ZLFit:
    """The best start per subject for one trial mask.

    values {name: (S,)}, loglik (S,) on the fitted trials, aic, bic (S,), n_trials (S,),
    trial_logp (S, T) log choice probabilities of every trial at the fitted values (held-out
    scores: sum over a test mask), all_loglik (K, S) best log-likelihood of every start,
    at_bound (S,) bool some fitted value within 1% of a bound (on the fitting scale)."""

    names: tuple[str, ...]
    subjects: list[str]
    values: dict[str, torch.Tensor]
    loglik: torch.Tensor
    aic: torch.Tensor
    bic: torch.Tensor
    n_trials: torch.Tensor
    trial_logp: torch.Tensor
    all_loglik: torch.Tensor
    at_bound: torch.Tensor
    k: int
    seconds: float
    iters: int
    history: list = field(default_factory=list)

    def heldout_loglik(self, test_mask: torch.Tensor) -> torch.Tensor:
        return (self.trial_logp * test_mask.to(self.trial_logp.dtype)).sum(dim=1)


def fit_zl(data: ChoiceData, masks: Optional[Sequence[torch.Tensor]] = None, *,
           names: Sequence[str] = DEFAULT_FIT, n_starts: int = 5, iters: int = 60, lr: float = 0.1,
           seed: int = 0, base: ZLParams = FITTING_BASE, mapping: TaskMapping = TaskMapping(),
           relax: Optional[Relaxation] = DEFAULT_RELAX, dtype: torch.dtype = torch.float64,
           progress: bool = False, init_values: Optional[dict] = None,
           backend: str = "auto", choice_rule: str = "softmax",
           firing_steps: Optional[torch.Tensor] = None, optimizer: str = "adam"
           ) -> list[ZLFit]:
    """Fit the named parameters per subject by maximum likelihood, for each trial mask.

    One batched run holds every (mask, start, subject) as an agent, B = len(masks) x n_starts x S:
    the summed negative log-likelihood separates, so its gradient is each agent's own. Start 0 is
    Table 3 (each parameter's ``default``, or ``init_values``), the others are uniform on the
    fitting scale between the bounds (the middle 80% of the sigmoid range), from ``seed``. Each
    iteration's forward pass scores the current θ; the best θ seen per agent is kept (the
    likelihood is piecewise smooth, so Adam's last iterate is not always its best). Returns one
    :class:`ZLFit` per mask (default: one mask, every real trial).

    optimizer: "adam" (``iters`` steps of size ``lr``) or "newton": damped Gauss-Newton on the
    per-trial scores of the compiled kernel (:mod:`zltorch.fit.zl_newton`; at most ``iters``
    iterations, each agent stopping when it has converged; needs the kernel).
    """
    if optimizer not in ("adam", "newton"):
        raise ValueError(f"optimizer={optimizer!r}; expected 'adam' or 'newton'")
    if names is DEFAULT_FIT:
        names = default_fit(choice_rule)
    names = _check_names(names, choice_rule)
    if n_starts < 1:
        raise ValueError(f"n_starts={n_starts!r}; expected >= 1")
    if iters < 0:
        raise ValueError(f"iters={iters!r}; expected >= 0")
    S, T = data.responses.shape
    if masks is None:
        masks = [data.mask]
    masks = [m.bool() & data.mask for m in masks]
    M, K, k = len(masks), n_starts, len(names)
    B = M * K * S
    g = torch.Generator().manual_seed(int(seed))
    u = 0.1 + 0.8 * torch.rand(K, S, k, generator=g, dtype=torch.float64)
    theta0 = torch.log(u) - torch.log1p(-u)
    init = {n: FIT_SPACE[n].default for n in names}
    if init_values:
        init.update(init_values)
    for i, n in enumerate(names):
        start = torch.as_tensor(init[n], dtype=torch.float64).expand(S)
        theta0[0, :, i] = FIT_SPACE[n].to_theta(start)
    theta0 = theta0[None].expand(M, K, S, k).reshape(B, k).to(dtype)
    agent_subject = torch.arange(S).repeat(M * K)
    agent_mask = torch.stack(masks)[:, None].expand(M, K, S, T).reshape(B, T).to(dtype)
    t0 = time.time()
    run = dict(names=names, agent_subject=agent_subject, agent_mask=agent_mask, base=base,
               mapping=mapping, relax=relax, choice_rule=choice_rule, firing_steps=firing_steps)
    if optimizer == "newton":
        if backend == "torch":
            raise ValueError("optimizer='newton' needs the compiled kernel's per-trial scores; "
                             "backend='torch' goes with optimizer='adam'")
        params0, rp0, lapse0 = zl_params_from_values(theta_to_values(theta0, names), base,
                                                     choice_rule)
        why = fused_unsupported(params0, data, mapping, relax, (rp0, lapse0), choice_rule)
        if why is not None:
            raise ValueError(f"optimizer='newton' needs the compiled kernel, which cannot run "
                             f"here ({why}); use optimizer='adam'")
        best_theta, history = _newton(data, theta0, iters, progress, **run)
        iters_done = len(history)
    else:
        best_theta, history = _adam(data, theta0, iters, lr, progress, dtype, backend, **run)
        iters_done = iters
    with torch.no_grad():   # the trial terms at the fitted θ (held-out scores)
        params, rule_param, lapse = zl_params_from_values(theta_to_values(best_theta, names),
                                                          base, choice_rule)
        best_lp = zl_trial_logprobs(params, rule_param, data, agent_subject, lapse=lapse,
                                    mapping=mapping, relax=relax, dtype=dtype, backend=backend,
                                    choice_rule=choice_rule, firing_steps=firing_steps)
        best_ll = (best_lp * agent_mask).sum(dim=1)
    seconds = time.time() - t0

    fits = []
    for m in range(M):
        sl = slice(m * K * S, (m + 1) * K * S)
        ll_ks = best_ll[sl].reshape(K, S)
        best = ll_ks.argmax(dim=0)
        idx = m * K * S + best * S + torch.arange(S)
        th = best_theta[idx]
        vals = {n: v.detach() for n, v in theta_to_values(th, names).items()}
        unit = torch.sigmoid(th)
        at_bound = ((unit < 0.01) | (unit > 0.99)).any(dim=1)
        n = masks[m].sum(dim=1).to(dtype)
        ll_s = best_ll[idx]
        fits.append(ZLFit(names=names, subjects=list(data.subjects), values=vals, loglik=ll_s,
                          aic=2 * k - 2 * ll_s, bic=k * torch.log(n) - 2 * ll_s, n_trials=n.long(),
                          trial_logp=best_lp[idx], all_loglik=ll_ks, at_bound=at_bound, k=k,
                          seconds=seconds, iters=iters_done, history=history))
    return fits


def _adam(data, theta0, iters, lr, progress, dtype, backend, *, names, agent_subject,
          agent_mask, base, mapping, relax, choice_rule, firing_steps):
    """Adam on the summed negative log-likelihood; the best θ seen per agent (the likelihood
    is piecewise smooth, so the last iterate is not always the best)."""
    B = theta0.shape[0]
    theta = theta0.clone().requires_grad_(True)
    opt = torch.optim.Adam([theta], lr=lr)
    best_ll = torch.full((B,), -math.inf, dtype=dtype)
    best_theta = theta0.clone()
    history = []
    bar = _bar(progress, iters + 1, B, "Adam")
    for it in range(iters + 1):
        last = it == iters
        with torch.set_grad_enabled(not last):
            values = theta_to_values(theta, names)
            params, rule_param, lapse = zl_params_from_values(values, base, choice_rule)
            lp = zl_trial_logprobs(params, rule_param, data, agent_subject, lapse=lapse,
                                   mapping=mapping, relax=relax, dtype=dtype, backend=backend,
                                   choice_rule=choice_rule, firing_steps=firing_steps)
            ll = (lp * agent_mask).sum(dim=1)
        with torch.no_grad():
            better = ll.detach() > best_ll
            best_ll = torch.where(better, ll.detach(), best_ll)
            best_theta = torch.where(better[:, None], theta.detach(), best_theta)
        history.append(float(best_ll.sum()))
        if not last:
            opt.zero_grad()
            (-ll.sum()).backward()
            opt.step()
        if bar is not None:
            bar.update(1)
            bar.set_postfix(sumLL=f"{float(ll.detach().sum()):.1f}")
    if bar is not None:
        bar.close()
    return best_theta, history


def _newton(data, theta0, iters, progress, *, names, agent_subject, agent_mask, base, mapping,
            relax, choice_rule, firing_steps):
    """Damped Gauss-Newton (BHHH) from the kernel's per-trial scores (zltorch.fit.zl_newton);
    history: the summed log-likelihood after each iteration."""
    from .newton import newton_minimize
    from .zl_newton import score_fgh

    fgh = score_fgh(data, names, agent_subject, agent_mask, base=base, mapping=mapping,
                    relax=relax, choice_rule=choice_rule, firing_steps=firing_steps)
    bar = _bar(progress, iters, theta0.shape[0], "Gauss-Newton")
    history = []

    def on_iter(it, f, n_active):
        history.append(float(-f.sum()))
        if bar is not None:
            bar.update(1)
            bar.set_postfix(sumLL=f"{history[-1]:.1f}", moving=n_active)

    theta, _, _, _ = newton_minimize(fgh, theta0.to(torch.float64), max_iter=iters,
                                     callback=on_iter)
    if bar is not None:
        bar.close()
    return theta.to(theta0.dtype), history


def _bar(progress, total, B, what):
    if not progress:
        return None
    from tqdm import tqdm
    return tqdm(total=total, desc=f"ZL fit, {what} (B={B})", unit="it")
