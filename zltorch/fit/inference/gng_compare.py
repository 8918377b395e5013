"""Fit ZL go/no-go variants and the baselines on one data set and score them the same way as
fitting/fit_choices.py does (issue 23): the individual fit on all trials (LL, BIC) and on the
training trials (held-out LL of the last fraction), and optionally the empirical-Bayes EM fit
(iBIC, and the EM fit on the training trials scoring the held-out trials); the per-cue
posterior predictive table of zltorch.fit.inference.gng_percue.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Optional

import torch

from ..data.choices import ChoiceData
from ..models.zl.model import ZLModel
from .em import fit_em
from .ml import fit_ml
from .zl_fit import fit_zl

__all__ = ["FitSettings", "ModelScores", "score_model"]


@dataclass(frozen=True)
class FitSettings:
    """The fits' settings (fit_choices.py's defaults: Newton with 2 x starts, 100 iterations,
    a diagonal prior, 1000 iBIC samples, 30 EM iterations)."""

    starts: int = 5
    iters: int = 100
    seed: int = 0
    em: bool = False
    em_iters: int = 30
    em_samples: int = 1000
    progress: bool = False


@dataclass
class ModelScores:
    """One model's scores on one data set; values are the individual (ML) fit's and, with EM,
    em_values the MAP values and em_mean, em_cov the fitted group distribution on θ."""

    name: str
    k: int
    loglik: float
    bic: float
    heldout: float
    values: dict
    ibic: Optional[float] = None
    em_heldout: Optional[float] = None
    em_values: Optional[dict] = None
    em_mean: Optional[torch.Tensor] = None
    em_cov: Optional[torch.Tensor] = None
    seconds: float = 0.0

    def row(self) -> dict:
        return {"model": self.name, "k": self.k, "loglik": self.loglik, "bic": self.bic,
                "heldout_loglik": self.heldout, "ibic": self.ibic,
                "em_heldout_loglik": self.em_heldout, "seconds": round(self.seconds, 1)}


def score_model(name: str, model, data: ChoiceData, train: torch.Tensor, test: torch.Tensor,
                fs: FitSettings = FitSettings()) -> ModelScores:
    """Fit ``model`` (a ZLModel, or a baseline of zltorch.fit.models.delta_rule) as fit_choices.py
    does."""
    t0 = time.time()
    starts = 2 * fs.starts
    if isinstance(model, ZLModel):
        full, tr = fit_zl(data, [data.mask, train], names=model.names, n_starts=starts,
                          iters=fs.iters, seed=fs.seed, base=model.base, mapping=model.mapping,
                          choice_rule=model.rule, progress=fs.progress, optimizer="newton")
        held = tr.heldout_loglik(test)
        values, theta = full.values, model.values_to_theta(full.values)
        ll, bic = full.loglik, full.bic
    else:
        full = fit_ml(model, data, n_starts=starts, seed=fs.seed)
        tr = fit_ml(model, data, n_starts=starts, seed=fs.seed, train_mask=train)
        held = tr.heldout_loglik(data, test)
        values, theta, ll, bic = full.values, full.theta, full.loglik, full.bic
    out = ModelScores(name, model.k, float(ll.sum()), float(bic.sum()), float(held.sum()),
                      {n: v.detach() for n, v in values.items()})
    if fs.em:
        kw = dict(cov="diag", seed=fs.seed, max_iter=fs.em_iters, n_samples=fs.em_samples,
                  progress=fs.progress)
        zl = isinstance(model, ZLModel)
        if zl:   # start from the individual fit, as fit_choices.py does
            kw["ml"] = SimpleNamespace(theta=theta.clamp(-10, 10), flags=[])
        em = fit_em(model, data, n_starts=starts, **kw)
        if zl:
            kw["ml"] = SimpleNamespace(theta=em.theta, flags=[])
        else:
            kw.pop("ml", None)
        em_tr = fit_em(model, data, n_starts=starts, train_mask=train, **kw)
        with torch.no_grad():
            out.em_heldout = float(model.loglik(em_tr.values, data, trial_mask=test).sum())
        out.ibic = float(em.ibic)
        out.em_values = {n: v.detach() for n, v in em.values.items()}
        out.em_mean, out.em_cov = em.mean.detach(), em.cov.detach()   # the group distribution
    out.seconds = time.time() - t0
    return out
