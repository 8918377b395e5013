"""Fit any choice model and score it on held-out trials, the same way for every model (the one
copy of fitting/fit_choices.py's and gng_compare's fits).

Each model is fitted on all trials (log-likelihood, AIC, BIC) and on the training trials, whose
fit scores the held-out trials (:meth:`FitResult.heldout_loglik`; the state runs through every
trial). With ``em``, the empirical-Bayes EM fit (fit_em: group prior, MAP values, iBIC) is made on
both masks too, each started from the individual fit on the same mask, so that no held-out trial
informs the training fit. The fitter is the model's: fit_zl for the ZL network (both masks in one
batch), fit_ml for every other model.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Optional

import torch

from ..data.choices import ChoiceData
from ..models.zl.model import ZLModel
from .caveats import SubjectCaveat, subject_caveats
from .em import fit_em
from .ml import fit_ml
from .result import FitResult
from .zl_fit import fit_zl

__all__ = ["FitSettings", "HeldOutFit", "ScoredModel", "fit_subjects", "fit_and_score"]


@dataclass(frozen=True)
class FitSettings:
    """The fits' settings (fit_choices.py's defaults). starts: random starts per subject; the
    Newton fits (fit_ml, fit_zl's Gauss-Newton) use 2 x starts. optimizer, iters, lr: the ZL
    fits' ("newton" or "adam"; Adam's step size). em: also the group EM fit, with a ``cov``
    prior, ``em_samples`` iBIC samples and at most ``em_iters`` iterations."""

    starts: int = 5
    optimizer: str = "newton"
    iters: int = 100
    lr: float = 0.1
    seed: int = 0
    em: bool = False
    cov: str = "diag"
    em_samples: int = 1000
    em_iters: int = 30
    progress: bool = False


@dataclass
class HeldOutFit:
    """One fitter's fit of a model on all trials (``full``) and on the training trials
    (``train``); heldout (S,): the held-out LL of the training fit, heldout_lp (S, T) its
    per-trial log-probabilities, caveats: one SubjectCaveat per subject with held-out trials."""

    full: FitResult
    train: FitResult
    heldout: torch.Tensor
    heldout_lp: torch.Tensor
    caveats: list[SubjectCaveat]
    seconds: float


@dataclass
class ScoredModel:
    """A model's individual fits and, with FitSettings.em, its EM fits."""

    individual: HeldOutFit
    group: Optional[HeldOutFit] = None

    @property
    def seconds(self) -> float:
        return self.individual.seconds + (self.group.seconds if self.group else 0.0)


def fit_subjects(model, data: ChoiceData, masks, fs: FitSettings = FitSettings()
                 ) -> list[FitResult]:
    """One FitResult per trial mask (S, T): fit_zl for a ZLModel (every mask in one batch), fit_ml
    for any other model (one fit per mask)."""
    if isinstance(model, ZLModel):
        starts = 2 * fs.starts if fs.optimizer == "newton" else fs.starts
        return fit_zl(data, masks, names=model.names, n_starts=starts, iters=fs.iters, lr=fs.lr,
                      seed=fs.seed, base=model.base, mapping=model.mapping, relax=model.relax,
                      choice_rule=model.rule, progress=fs.progress, optimizer=fs.optimizer)
    return [fit_ml(model, data, n_starts=2 * fs.starts, seed=fs.seed,
                   train_mask=None if m is data.mask else m) for m in masks]


def fit_and_score(model, data: ChoiceData, train: torch.Tensor, test: torch.Tensor,
                  fs: FitSettings = FitSettings()) -> ScoredModel:
    """The individual fits of ``model`` on all trials and on ``train``, the held-out score of
    ``test`` (S, T), and with ``fs.em`` the EM fits on both (module docstring)."""
    t0 = time.time()
    full, tr = fit_subjects(model, data, [data.mask, train], fs)
    ind = _held_out(full, tr, data, test, t0)
    if not fs.em:
        return ScoredModel(ind)
    t0 = time.time()
    kw = dict(cov=fs.cov, seed=fs.seed, max_iter=fs.em_iters, n_samples=fs.em_samples,
              progress=fs.progress, n_starts=2 * fs.starts)
    em = fit_em(model, data, ml=full, **kw)
    em_tr = fit_em(model, data, train_mask=train, ml=tr, **kw)
    return ScoredModel(ind, _held_out(em, em_tr, data, test, t0))


def _held_out(full: FitResult, train: FitResult, data: ChoiceData, test: torch.Tensor,
              t0: float) -> HeldOutFit:
    lp = train.trial_logprobs(data).detach()
    held = (lp * test.to(lp.dtype)).sum(dim=1)
    caveats = subject_caveats(lp, test, data.mask, data.subjects, data.n_responses)
    return HeldOutFit(full, train, held, lp, caveats, time.time() - t0)
