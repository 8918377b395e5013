"""The two scores of issue 23 beyond fit_choices.py's: exact K-fold cross-validation by blocks of
trials, and parameter recovery from a fitted group distribution (docs/fitting.md, "ZL on real
go/no-go data"); for any ChoiceModel, the ZL readings of zltorch.fit.models.zl.gng_variants and
the baselines alike.

**K-fold cross-validation** (:func:`kfold_elpd`). Each subject's trials are cut into k
consecutive blocks (zltorch.fit.data.splits.block_folds); for each block the model is fitted by
ML on the other k - 1 (the learning state still runs through the held-out block, teacher-forced)
and scores the block's trials at those values. Every trial is held out exactly once, so

    elpd_kfold = sum_i log p(y_i | theta_hat_{-b(i)}),    se = sqrt(N var_i(elpd_i))

(Vehtari, Gelman & Gabry 2017, Eqs. 21-23, with the point estimate theta_hat in place of the
posterior: an ML plug-in, not a Bayesian predictive density). It is the exact computation that
PSIS-LOO approximates, at the coarser grain of blocks, which is the grain a learning model's
trials are exchangeable at least over.

**PSIS-LOO** (:func:`svi_loo`, the Bayesian module's; needs the ``bayes`` extra): the hierarchical
model of zltorch.fit.inference.bayes (Eqs. H1-H6, the zltorch prior) fitted by SVI with a
mean-field guide, its draws scored trial by trial, and arviz's PSIS-LOO of them (elpd_loo, p_loo
and the Pareto k of every trial). The draws are the guide's, not a posterior's: a Pareto k above
0.7 says the guide's draws do not stand in for the posterior at that trial, and the K-fold above
is the check.

**Recovery from the group distribution** (:func:`group_recovery`). Generating values are drawn
from the group distribution the EM fitted to the real data, theta ~ N(m, Sigma) on the fitting
scale (not from a box: the recovered spread is the data's), simulated on the go/no-go design at
the data's trial count, refitted by ML; r per parameter on the fitting scale.
"""

from __future__ import annotations

import math
import time

import torch

from ..data.choices import ChoiceData
from ..data.splits import block_folds
from ..models.zl.model import ZLModel
from .ml import fit_ml
from .recovery import pearson, verdict
from .zl_fit import fit_zl

__all__ = ["kfold_elpd", "group_recovery", "svi_loo"]


def _fold_trial_logp(model, data: ChoiceData, trains: list, starts: int, iters: int, seed: int,
                     progress: bool) -> list[torch.Tensor]:
    """(S, T) log p of every trial at each fold's ML values (fitted on its train mask)."""
    if isinstance(model, ZLModel):   # every fold in one batched fit, as fit_choices.py fits ZL
        fits = fit_zl(data, trains, names=model.names, n_starts=starts, iters=iters, seed=seed,
                      base=model.base, mapping=model.mapping, choice_rule=model.rule,
                      progress=progress, optimizer="newton")
    else:
        fits = [fit_ml(model, data, n_starts=starts, seed=seed, train_mask=train)
                for train in trains]
    with torch.no_grad():
        return [f.trial_logprobs(data).detach() for f in fits]


def kfold_elpd(model, data: ChoiceData, k: int = 5, starts: int = 10, iters: int = 100,
               seed: int = 0, progress: bool = False) -> dict:
    """Exact K-fold cross-validation by trial blocks (module docstring): {"elpd", "se", "k",
    "n", "per_fold" (k,), "per_subject" (S,), "pointwise" (S, T) (0 off the real trials),
    "seconds"}."""
    t0 = time.time()
    pairs = block_folds(data, k)
    lps = _fold_trial_logp(model, data, [tr for tr, _ in pairs], starts, iters, seed, progress)
    point = torch.zeros(data.mask.shape, dtype=torch.float64)
    per_fold = []
    for (_, test), lp in zip(pairs, lps):
        part = torch.where(test, lp.to(torch.float64), torch.zeros((), dtype=torch.float64))
        point = point + part
        per_fold.append(float(part.sum()))
    vals = point[data.mask]
    n = int(vals.numel())
    se = math.sqrt(n * float(vals.var(unbiased=True))) if n > 1 else float("nan")
    return {"elpd": float(vals.sum()), "se": se, "k": k, "n": n, "per_fold": per_fold,
            "per_subject": point.sum(dim=1), "pointwise": point, "seconds": time.time() - t0}


def group_recovery(model, mean: torch.Tensor, cov: torch.Tensor, design, n_sets: int,
                   seed: int = 0, starts: int = 3) -> dict:
    """Parameter recovery at a fitted group distribution N(mean, cov) on θ (an EMResult's mean
    and cov; module docstring): {"r" {name: r}, "verdict", "true", "fitted" ({name: (n_sets,)}
    natural values), "n_sets", "n_trials", "seconds"}."""
    t0 = time.time()
    g = torch.Generator().manual_seed(int(seed))
    k = mean.shape[0]
    chol = torch.linalg.cholesky(cov.to(torch.float64) + 1e-12 * torch.eye(k, dtype=torch.float64))
    theta = mean.to(torch.float64) + torch.randn(n_sets, k, generator=g,
                                                 dtype=torch.float64) @ chol.T
    true = model.theta_to_values(theta)
    sim = model.simulate(true, design, g)
    fit = fit_ml(model, sim, n_starts=starts, seed=seed + 1)
    ts, fs = model.fitting_scale(true), model.fitting_scale(fit.values)
    r = {n: pearson(ts[n], fs[n]) for n in model.names}
    return {"r": r, "verdict": {n: verdict(v) for n, v in r.items()},
            "true": {n: v.detach() for n, v in true.items()},
            "fitted": {n: v.detach() for n, v in fit.values.items()},
            "n_sets": n_sets, "n_trials": int(design.n_trials), "seconds": time.time() - t0}


def svi_loo(model, data: ChoiceData, steps: int = 2000, draws: int = 1000, seed: int = 0,
            progress: bool = False) -> dict:
    """PSIS-LOO of ``model`` from a hierarchical SVI fit (module docstring): {"elpd_loo", "se",
    "p_loo", "pareto_k" (counts per bin), "pointwise" (obs,), "final_elbo", "rejected",
    "seconds"}."""
    from .bayes.compare import loo_tables
    from .bayes.engines import SviSpec, run_svi
    from .bayes.hierarchical import HierSpec
    from .bayes.idata import to_inference_data

    t0 = time.time()
    spec = HierSpec(model, data)
    post = run_svi(spec, SviSpec(guide="normal", steps=steps, draws=draws, seed=seed,
                                 progress=progress))
    idata, _ = to_inference_data(spec, post, seed=seed)
    trial = loo_tables(idata)["trial"]
    return {"elpd_loo": trial["elpd_loo"], "se": trial["se"], "p_loo": trial["p_loo"],
            "pareto_k": trial["pareto_k"], "pointwise": trial["pointwise_elpd"].tolist(),
            "final_elbo": post.settings["final_elbo"], "rejected": post.rejected,
            "seconds": time.time() - t0}
