"""Model comparison of hierarchical fits (docs/bayes.md).

* :func:`loo_tables`: PSIS-LOO and WAIC (Vehtari, Gelman & Gabry 2017) pointwise by trial, and by
  subject (each subject's trials summed into one observation: leave one subject's data out),
  with the counts of Pareto k in arviz's bins (good <= 0.5 < ok <= 0.7 < bad <= 1 < very bad);
  an observation with the same log-likelihood in every draw is counted as exact (k = 0);
* :func:`kfold_refit`: exact K-fold elpd of the observations whose k is bad: the folds are
  refitted in ONE NUTS run, each fold a stacked copy of the model with its own fitted-trial mask;
  elpd_i = log mean_n p(y_i | draw n of the fit without fold(i));
* :func:`compare_table`: ``az.compare`` (elpd, se, dse, weight) of several models;
* :func:`model_selection`: random-effects Bayesian model selection (Rigoux et al. 2014, groupBMC)
  from per-subject log evidence (the EM's Laplace evidence, or each subject's elpd): expected
  frequencies, exceedance probabilities (XP), protected XP and the Bayesian omnibus risk (BOR).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import torch

from .engines import NutsSpec, run_nuts
from .hierarchical import HierSpec, derived
from .idata import observed_index

__all__ = ["K_BINS", "loo_tables", "subject_idata", "kfold_refit", "compare_table",
           "model_selection"]

K_BINS = (0.5, 0.7, 1.0)


def _k_counts(k: np.ndarray, constant: np.ndarray) -> dict:
    lo, mid, hi = K_BINS
    k = np.where(constant, 0.0, k)
    return {"constant (exact)": int(constant.sum()),
            "good (k<=0.5)": int((k <= lo).sum() - constant.sum()),
            "ok (0.5<k<=0.7)": int(((k > lo) & (k <= mid)).sum()),
            "bad (0.7<k<=1)": int(((k > mid) & (k <= hi)).sum()),
            "very bad (k>1)": int((k > hi).sum())}


def subject_idata(idata):
    """An InferenceData whose log_likelihood has each subject's trials summed (obs -> subject)."""
    import arviz as az

    ll = idata.log_likelihood["choice"]
    per = ll.groupby(idata.observed_data["obs_subject"].rename("subject")).sum()
    return az.InferenceData(posterior=idata.posterior,
                            log_likelihood=per.to_dataset(name="choice"))


def loo_tables(idata) -> dict:
    """{"trial": {...}, "subject": {...}}: elpd_loo, se, p_loo, elpd_waic, se_waic, Pareto-k counts,
    and the pointwise elpd and k of each observation."""
    import warnings

    import arviz as az

    out = {}
    for level, data in (("trial", idata), ("subject", subject_idata(idata))):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            loo = az.loo(data, pointwise=True)
            waic = az.waic(data, pointwise=True)
        k = np.asarray(loo.pareto_k)
        # an observation whose log-likelihood is the same in every draw (a first trial, equal
        # values: p = 1/2) has uniform importance weights, so its LOO term is exact; arviz's
        # Pareto fit of a constant returns k = inf
        ll = data.log_likelihood["choice"].values
        constant = np.ptp(ll.reshape(-1, ll.shape[-1]), axis=0) < 1e-12
        out[level] = {"elpd_loo": float(loo.elpd_loo), "se": float(loo.se),
                      "p_loo": float(loo.p_loo), "elpd_waic": float(waic.elpd_waic),
                      "se_waic": float(waic.se), "p_waic": float(waic.p_waic),
                      "pareto_k": _k_counts(k, constant), "k": np.where(constant, 0.0, k),
                      "pointwise_elpd": np.asarray(loo.loo_i),
                      "n": int(k.shape[0])}
    return out


def kfold_refit(spec: HierSpec, obs: np.ndarray, nuts: NutsSpec, folds: int = 4) -> dict:
    """Exact elpd of the real-trial observations ``obs`` (indices into the obs dimension) by
    K-fold: ``folds`` refits, one NUTS run with a stacked copy per fold (module docstring).
    {"obs": obs, "elpd_i": (len(obs),), "folds": folds}."""
    s_idx, t_idx = observed_index(spec)
    obs = np.asarray(obs, dtype=np.int64)
    folds = max(1, min(folds, obs.shape[0]))
    fold_of = np.arange(obs.shape[0]) % folds
    mask = spec.data.mask[None].repeat(folds, 1, 1).clone()       # (K, S, T)
    for f in range(folds):
        held = obs[fold_of == f]
        mask[f, s_idx[held], t_idx[held]] = False
    refit = replace(spec, fit_mask=mask)
    post = run_nuts(refit, replace(nuts, chains=folds, stack=True))
    # copy f of every draw is the fit without fold f
    elpd = np.empty(obs.shape[0])
    for f in range(folds):
        samples = {k: v[f] for k, v in post.samples.items()}      # (draws, ...)
        lp = derived(refit, samples)["trial_loglik"]              # (draws, S, T)
        held = np.nonzero(fold_of == f)[0]
        x = lp[:, s_idx[obs[held]], t_idx[obs[held]]]
        elpd[held] = (torch.logsumexp(x, 0) - math.log(x.shape[0])).numpy()
    return {"obs": obs.tolist(), "elpd_i": elpd.tolist(), "folds": folds,
            "seconds": post.seconds, "divergences": int(post.stats["diverging"].sum())}


def compare_table(idatas: dict):
    """``az.compare`` of {model: InferenceData} by PSIS-LOO (a pandas DataFrame)."""
    import warnings

    import arviz as az

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return az.compare(idatas, ic="loo")


def model_selection(log_evidence: dict) -> dict:
    """groupBMC on {model: (S,) per-subject log evidence}: {"models", "frequency",
    "frequency_sd", "xp", "pxp", "bor", "attribution" (S, K)}."""
    from groupBMC.groupBMC import GroupBMC

    names = list(log_evidence)
    L = np.stack([np.asarray(log_evidence[n], dtype=np.float64) for n in names])   # (K, N)
    if not np.isfinite(L).all():
        bad = [n for n, row in zip(names, L) if not np.isfinite(row).all()]
        raise ValueError(f"model selection: non-finite log evidence of {bad}")
    g = GroupBMC(L)
    res = g.get_result()
    bor = float(1.0 / (1.0 + math.exp(g.F1() - g.F0())))
    return {"models": names, "frequency": res.frequency_mean.tolist(),
            "frequency_sd": np.sqrt(res.frequency_var).tolist(),
            "xp": np.asarray(res.exceedance_probability).tolist(),
            "pxp": np.asarray(res.protected_exceedance_probability).tolist(), "bor": bor,
            "attribution": res.attribution.T.tolist()}
