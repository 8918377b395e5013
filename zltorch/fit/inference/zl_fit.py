"""The ZL choice model's maximum-likelihood fit per subject: batched Adam on the autograd
likelihood, or damped Gauss-Newton on the compiled kernel's per-trial scores
(docs/fitting.md, "Fitting choice data by gradient"; the likelihood is
:mod:`zltorch.fit.models.zl.likelihood`)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Optional, Sequence

import torch

from zltorch.network import Relaxation
from zltorch.params import ZLParams

from ..data.choices import ChoiceData
from ..models.zl.fused import fused_unsupported
from ..models.zl.likelihood import zl_trial_logprobs
from ..models.zl.model import ZLModel
from ..models.zl.scores import score_fgh
from ..models.zl.spec import (
    DEFAULT_FIT,
    DEFAULT_RELAX,
    FIT_SPACE,
    FITTING_BASE,
    TaskMapping,
    ZLChoiceSpec,
    check_names,
    default_fit,
    theta_to_values,
)
from .newton import newton_minimize
from .result import FitResult, no_se

__all__ = ["fit_zl"]


def __getattr__(name):   # ZLFit of zltorch 0.1: one result type, FitResult, since 0.2
    if name == "ZLFit":
        import warnings
        warnings.warn("zltorch.fit.inference.zl_fit.ZLFit is "
                      "zltorch.fit.inference.result.FitResult since zltorch 0.2",
                      DeprecationWarning, stacklevel=2)
        return FitResult
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def fit_zl(data: ChoiceData, masks: Optional[Sequence[torch.Tensor]] = None, *,
           names: Sequence[str] = DEFAULT_FIT, n_starts: int = 5, iters: int = 60, lr: float = 0.1,
           seed: int = 0, base: ZLParams = FITTING_BASE, mapping: TaskMapping = TaskMapping(),
           relax: Optional[Relaxation] = DEFAULT_RELAX, dtype: torch.dtype = torch.float64,
           progress: bool = False, init_values: Optional[dict] = None,
           backend: str = "auto", choice_rule: str = "softmax",
           firing_steps: Optional[torch.Tensor] = None, optimizer: str = "adam"
           ) -> list[FitResult]:
    """Fit the named parameters per subject by maximum likelihood, for each trial mask.

    One batched run holds every (mask, start, subject) as an agent, B = len(masks) x n_starts x S:
    the summed negative log-likelihood separates, so its gradient is each agent's own. Start 0 is
    Table 3 (each parameter's ``default``, or ``init_values``), the others are uniform on the
    fitting scale between the bounds (the middle 80% of the sigmoid range), from ``seed``. Each
    iteration's forward pass scores the current θ; the best θ seen per agent is kept (the
    likelihood is piecewise smooth, so Adam's last iterate is not always its best). Returns one
    :class:`~zltorch.fit.inference.result.FitResult` per mask (default: one mask, every real
    trial): no Hessian, so its standard errors are NaN; ``at_bound`` (S, k): a fitted value
    within 1% of a bound (on the fitting scale); the per-trial terms of ``data`` at the fitted
    values are kept (``heldout_loglik(data, mask)`` on the fitted data costs nothing).

    optimizer: "adam" (``iters`` steps of size ``lr``) or "newton": damped Gauss-Newton on the
    per-trial scores of the compiled kernel (:mod:`zltorch.fit.models.zl.scores`; at most ``iters``
    iterations, each agent stopping when it has converged; needs the kernel).
    """
    if optimizer not in ("adam", "newton"):
        raise ValueError(f"optimizer={optimizer!r}; expected 'adam' or 'newton'")
    if names is DEFAULT_FIT:
        names = default_fit(choice_rule)
    names = check_names(names, choice_rule)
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
    run = _Run(ZLChoiceSpec(names, base, mapping, relax, choice_rule), agent_subject,
               agent_mask, firing_steps, dtype, backend, progress)
    if optimizer == "newton":
        if backend == "torch":
            raise ValueError("optimizer='newton' needs the compiled kernel's per-trial scores; "
                             "backend='torch' goes with optimizer='adam'")
        params0, rp0, lapse0 = run.spec.network(theta_to_values(theta0, names))
        why = fused_unsupported(params0, data, mapping, relax, (rp0, lapse0), choice_rule)
        if why is not None:
            raise ValueError(f"optimizer='newton' needs the compiled kernel, which cannot run "
                             f"here ({why}); use optimizer='adam'")
        best_theta, history = _newton(data, theta0, run, iters)
        iters_done = len(history)
    else:
        best_theta, history = _adam(data, theta0, run, iters, lr)
        iters_done = iters
    with torch.no_grad():   # the trial terms at the fitted θ (held-out scores)
        best_lp = run.trial_logprobs(data, best_theta)
        best_ll = (best_lp * agent_mask).sum(dim=1)
    seconds = time.time() - t0

    model = ZLModel(choice_rule, names, mapping=mapping, base=base, relax=relax)
    se, se_theta = no_se(S, names, dtype)
    method = "gauss-newton" if optimizer == "newton" else "adam"
    fits = []
    for m in range(M):
        sl = slice(m * K * S, (m + 1) * K * S)
        ll_ks = best_ll[sl].reshape(K, S)
        best = ll_ks.argmax(dim=0)
        idx = m * K * S + best * S + torch.arange(S)
        th = best_theta[idx]
        vals = {n: v.detach() for n, v in theta_to_values(th, names).items()}
        unit = torch.sigmoid(th)
        n = masks[m].sum(dim=1).to(dtype)
        ll_s = best_ll[idx]
        fits.append(FitResult(
            model=model.name, choice_model=model, method=method, names=names,
            subjects=list(data.subjects), theta=th.detach(), values=vals, loglik=ll_s,
            n_trials=n.long(), aic=2 * k - 2 * ll_s, bic=k * torch.log(n) - 2 * ll_s, se=se,
            se_theta=se_theta, at_bound=(unit < 0.01) | (unit > 0.99), flags=[],
            n_iter=iters_done, seconds=seconds, all_loglik=ll_ks, history=history,
            train_mask=masks[m], fitted_trials=(data, best_lp[idx])))
    return fits


@dataclass(frozen=True)
class _Run:
    """What both optimisers of one fit_zl call share: the model, which subject and trials each
    agent b of the batch plays, and how the likelihood is computed."""

    spec: ZLChoiceSpec
    agent_subject: torch.Tensor     # (B,) long
    agent_mask: torch.Tensor        # (B, T) float: the trials whose terms are summed
    firing_steps: Optional[torch.Tensor]
    dtype: torch.dtype
    backend: str
    progress: bool

    def trial_logprobs(self, data: ChoiceData, theta: torch.Tensor) -> torch.Tensor:
        """(B, T) log choice probabilities at θ (B, k)."""
        spec = self.spec
        params, rule_param, lapse = spec.network(theta_to_values(theta, spec.names))
        return zl_trial_logprobs(params, rule_param, data, self.agent_subject, lapse=lapse,
                                 mapping=spec.mapping, relax=spec.relax, dtype=self.dtype,
                                 backend=self.backend, choice_rule=spec.choice_rule,
                                 firing_steps=self.firing_steps)


def _adam(data, theta0, run: _Run, iters, lr):
    """Adam on the summed negative log-likelihood; the best θ seen per agent (the likelihood
    is piecewise smooth, so the last iterate is not always the best)."""
    B = theta0.shape[0]
    theta = theta0.clone().requires_grad_(True)
    opt = torch.optim.Adam([theta], lr=lr)
    best_ll = torch.full((B,), -math.inf, dtype=run.dtype)
    best_theta = theta0.clone()
    history = []
    bar = _bar(run.progress, iters + 1, B, "Adam")
    for it in range(iters + 1):
        last = it == iters
        with torch.set_grad_enabled(not last):
            ll = (run.trial_logprobs(data, theta) * run.agent_mask).sum(dim=1)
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


def _newton(data, theta0, run: _Run, iters):
    """Damped Gauss-Newton (BHHH) from the kernel's per-trial scores (zltorch.fit.models.zl.scores);
    history: the summed log-likelihood after each iteration."""
    fgh = score_fgh(data, run.spec, run.agent_subject, run.agent_mask, run.firing_steps)
    bar = _bar(run.progress, iters, theta0.shape[0], "Gauss-Newton")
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
