"""Group-level fitting: empirical-Bayes expectation-maximisation (Huys et al. 2011, PLoS Comput
Biol 7:e1002028; the emfit / pyEM procedure), for any :class:`~zltorch.fit.models.ChoiceModel`.

Prior: θ_s ~ N(m, Σ) on the unconstrained fitting coordinate θ of the model's dimensions, Σ
diagonal (``cov="diag"``) or full (``cov="full"``). Each iteration:

* E-step: the MAP θ̂_s of every subject under the current prior (all subjects x starts in one
  batch, :func:`zltorch.fit.inference.ml.fit_ml` with ``prior=``; starts: the previous MAP and the
  prior mean), and the Laplace approximation with H_s = -∇² log p(D_s, θ | m, Σ) at θ̂_s:
  ``log p(D_s | m, Σ) ≈ log p(D_s | θ̂_s) + log N(θ̂_s; m, Σ) + k/2 log 2π - 1/2 log det H_s``;
* M-step: ``m = mean_s θ̂_s``, ``Σ = mean_s (θ̂_s θ̂_sᵀ + H_s⁻¹) - m mᵀ`` (its diagonal for
  "diag"; variances floored at ``var_floor``);

until the summed Laplace evidence improves by less than ``tol`` (the reported prior is the one of
the last E-step). Then the integrated BIC (Huys et al. 2011):
``iBIC = -2 Σ_s log p(D_s | m, Σ) + k_group ln(n_trials)``, with log p(D_s | m, Σ) estimated by
sampling ``n_samples`` θ from the prior (the same samples for every subject, one batch), k_group
the number of prior parameters (2k for "diag", k + k(k+1)/2 for "full") and n_trials the total
number of fitted trials. ``ibic_laplace`` is the same with the Laplace evidence.

Per subject: the MAP values, standard errors from H_s⁻¹ (on θ, and on the natural scale by the
delta method), the ML fit beside (``ml``: per-subject BIC; its Hessian flags), and
:meth:`FitResult.heldout_loglik` (an EMResult is a FitResult).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Optional

import torch

from ..data.choices import ChoiceData
from ..models.delta_rule import ChoiceModel
from ..models.zl.model import get_any_model as get_model  # every model by name, ZL's too
from .ml import THETA_BOUND, fit_ml, hessian_flags, loglik_fn, natural_se
from .result import FitResult

__all__ = ["EMResult", "fit_em", "sampled_log_evidence", "laplace_log_evidence"]


def _psd_logdet_inv(H: torch.Tensor, floor: float = 1e-10):
    """log det and inverse of symmetric blocks, eigenvalues floored (for blocks not PD)."""
    ev, vec = torch.linalg.eigh(0.5 * (H + H.transpose(-1, -2)))
    ev = ev.clamp(min=floor)
    inv = vec @ torch.diag_embed(1.0 / ev) @ vec.transpose(-1, -2)
    return torch.log(ev).sum(-1), inv


def laplace_log_evidence(loglik: torch.Tensor, log_prior: torch.Tensor,
                         H: torch.Tensor) -> torch.Tensor:
    """(S,) Laplace log p(D_s | m, Σ) from ll and log prior at the MAP and H = -∇² log posterior."""
    k = H.shape[-1]
    logdet, _ = _psd_logdet_inv(H)
    return loglik + log_prior + 0.5 * k * math.log(2 * math.pi) - 0.5 * logdet


def sampled_log_evidence(model: ChoiceModel, data: ChoiceData, mean: torch.Tensor,
                         cov: torch.Tensor, n_samples: int = 2000,
                         generator: Optional[torch.Generator] = None,
                         train_mask: Optional[torch.Tensor] = None,
                         max_batch: int = 40000) -> torch.Tensor:
    """(S,) log p(D_s | m, Σ) = log mean_n p(D_s | θ_n), θ_n ~ N(m, Σ) (the same n_samples for
    every subject; batches of at most ``max_batch`` agents, no gradient)."""
    S, k = data.n_subjects, mean.shape[0]
    L = torch.linalg.cholesky(cov + 1e-12 * torch.eye(k, dtype=cov.dtype))
    z = torch.randn(n_samples, k, generator=generator, dtype=mean.dtype)
    theta = mean + z @ L.T  # (N, k)
    per = max(1, max_batch // S)
    lls = []
    for i in range(0, n_samples, per):
        th = theta[i:i + per]  # (n, k)
        n = th.shape[0]
        f = loglik_fn(model, data, torch.arange(S), train_mask)
        lls.append(f(th[:, None, :].expand(n, S, k)))  # (n, S)
    ll = torch.cat(lls)
    return torch.logsumexp(ll, dim=0) - math.log(n_samples)


@dataclass(kw_only=True)
class EMResult(FitResult):
    """The empirical-Bayes fit (module docstring): a :class:`FitResult` of the MAP values under
    the fitted prior (theta, values, loglik, aic, bic at the MAP; hessian (S, k, k) of -log
    posterior; se from its inverse; flags: subjects whose posterior Hessian is not PD, the ML
    fit's own flags are in ``ml.flags``; history: summed Laplace evidence per iteration), with the
    group beside it.

    mean (k,), cov (k, k): the prior on θ; group_values: the natural values at the prior mean;
    log_evidence (S,) Laplace; log_evidence_sampled (S,); ibic, ibic_laplace, k_group,
    n_trials_total; ml: the per-subject ML fit that started it (BIC per subject)."""

    cov_type: str
    mean: torch.Tensor
    cov: torch.Tensor
    group_values: dict
    log_evidence: torch.Tensor
    log_evidence_sampled: torch.Tensor
    ibic: float
    ibic_laplace: float
    k_group: int
    n_trials_total: int
    converged: bool
    ml: FitResult
    stopped: str

    def summary(self) -> str:
        g = ", ".join(f"{n}={float(v):.4g}" for n, v in self.group_values.items())
        sd = ", ".join(f"{n}={float(s):.3g}" for n, s in
                       zip(self.names, self.cov.diagonal().sqrt()))
        return (f"{self.model}: group mean {g}; prior sd on θ {sd}; iBIC {self.ibic:.1f} "
                f"(Laplace {self.ibic_laplace:.1f}); {self.n_iter} EM iterations "
                f"({self.stopped})")


def fit_em(model, data: ChoiceData, cov: str = "diag", n_starts: int = 5, seed: int = 0,
           max_iter: int = 100, tol: float = 1e-2, train_mask: Optional[torch.Tensor] = None,
           n_samples: int = 2000, var_floor: float = 1e-4, ml: Optional[FitResult] = None,
           dtype: torch.dtype = torch.float64, progress: bool = False) -> EMResult:
    """Empirical-Bayes EM with a Gaussian prior on θ (module docstring).

    n_starts, seed: the ML fit that starts it (``ml`` to reuse one: any FitResult of the model,
    e.g. fit_zl's; its θ is clamped to ±THETA_BOUND); it also initialises the prior (m = mean of
    the ML θ, Σ = diag(max(var, 1))). cov: "diag" or "full". n_samples: prior samples
    of the iBIC (0: skip). train_mask (S, T): the fitted trials.

    Stops when the summed Laplace evidence changes by less than ``tol`` (converged), when it
    falls by more (the Laplace approximation makes EM non-monotone: the best iteration is kept and
    ``converged`` is False) or after ``max_iter`` iterations; ``stopped`` says which.
    progress: a progress bar over the EM iterations."""
    t0 = time.time()
    model = get_model(model)
    if cov not in ("diag", "full"):
        raise ValueError(f"cov={cov!r}; expected 'diag' or 'full'")
    S, k = data.n_subjects, model.k
    if ml is None:
        ml = fit_ml(model, data, n_starts=n_starts, seed=seed, train_mask=train_mask, dtype=dtype)
    theta = ml.theta.clamp(-THETA_BOUND, THETA_BOUND)
    m = theta.mean(0)
    Sigma = (torch.diag(theta.var(0, unbiased=False).clamp(min=1.0)) if S > 1
             else torch.eye(k, dtype=dtype))
    history: list[float] = []
    best = None
    converged = False
    stopped = f"not converged in {max_iter} iterations"
    it = 0
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=max_iter, desc=f"EM {model.name}", unit="it", leave=False)
    for it in range(1, max_iter + 1):
        P = torch.linalg.inv(Sigma)
        starts = torch.stack([theta, m.expand(S, k)])
        fit = fit_ml(model, data, starts=starts, prior=(m, P), train_mask=train_mask, dtype=dtype)
        lp = fit.extra["log_prior"]
        ev = laplace_log_evidence(fit.loglik, lp, fit.hessian)
        total = float(ev.sum())
        history.append(total)
        if best is None or total > best[0]:
            best = (total, fit, ev, m.clone(), Sigma.clone())
        if bar is not None:
            bar.update(1)
            bar.set_postfix(evidence=f"{total:.1f}")
        if len(history) > 1 and abs(total - history[-2]) < tol:
            converged, stopped = True, "converged"
            break
        if len(history) > 1 and total < history[-2]:
            stopped = (f"stopped: the Laplace evidence fell from {history[-2]:.1f} to "
                       f"{total:.1f}; the best iteration is kept")
            break
        # M-step
        theta = fit.theta
        _, Hinv = _psd_logdet_inv(fit.hessian)
        m = theta.mean(0)
        second = (theta[:, :, None] * theta[:, None, :] + Hinv).mean(0) - m[:, None] * m[None, :]
        second = 0.5 * (second + second.T)
        if cov == "diag":
            Sigma = torch.diag(second.diagonal().clamp(min=var_floor))
        else:
            ev_, vec = torch.linalg.eigh(second)
            Sigma = vec @ torch.diag(ev_.clamp(min=var_floor)) @ vec.T
    if bar is not None:
        bar.close()
    total, fit, ev, m, Sigma = best
    _, Hinv = _psd_logdet_inv(fit.hessian)
    count = data.mask if train_mask is None else (data.mask & train_mask.bool())
    n_total = int(count.sum())
    k_group = 2 * k if cov == "diag" else k + k * (k + 1) // 2
    g = torch.Generator().manual_seed(seed + 1)
    if n_samples:
        ev_s = sampled_log_evidence(model, data, m, Sigma, n_samples, g, train_mask)
        ibic = float(-2 * ev_s.sum() + k_group * math.log(n_total))
    else:
        ev_s, ibic = torch.full((S,), math.nan, dtype=dtype), math.nan
    return EMResult(
        model=model.name, choice_model=model, method="em", names=model.names,
        subjects=list(data.subjects), n_trials=fit.n_trials, aic=fit.aic, bic=fit.bic,
        at_bound=fit.at_bound, all_loglik=fit.all_loglik, all_theta=fit.all_theta,
        train_mask=train_mask, cov_type=cov,
        mean=m, cov=Sigma, group_values={n: v for n, v in model.theta_to_values(m).items()},
        theta=fit.theta, values=fit.values, loglik=fit.loglik, hessian=fit.hessian,
        se_theta=Hinv.diagonal(dim1=-2, dim2=-1).clamp(min=0).sqrt(),
        se=natural_se(model, fit.theta, Hinv), log_evidence=ev, log_evidence_sampled=ev_s,
        ibic=ibic, ibic_laplace=float(-2 * ev.sum() + k_group * math.log(n_total)),
        k_group=k_group, n_trials_total=n_total, history=history, n_iter=it,
        converged=converged, flags=hessian_flags(model, fit.hessian, fit.theta, data.subjects),
        ml=ml, stopped=stopped, seconds=time.time() - t0,
    )
