"""Fit ZL go/no-go variants and the baselines on one data set and score them the same way as
fitting/fit_choices.py does (issue 23): the individual fit on all trials (LL, BIC) and on the
training trials (held-out LL of the last fraction), and optionally the empirical-Bayes EM fit
(iBIC, and the EM fit on the training trials scoring the held-out trials); the per-cue
posterior predictive table of zltorch.fit.inference.gng_percue.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch

from ..data.choices import ChoiceData
from .comparison import FitSettings, fit_and_score

__all__ = ["FitSettings", "ModelScores", "score_model"]


@dataclass
class ModelScores:
    """One model's scores on one data set; values are the individual (ML) fit's and, with EM,
    em_values the MAP values."""

    name: str
    k: int
    loglik: float
    bic: float
    heldout: float
    values: dict
    ibic: Optional[float] = None
    em_heldout: Optional[float] = None
    em_values: Optional[dict] = None
    seconds: float = 0.0

    def row(self) -> dict:
        return {"model": self.name, "k": self.k, "loglik": self.loglik, "bic": self.bic,
                "heldout_loglik": self.heldout, "ibic": self.ibic,
                "em_heldout_loglik": self.em_heldout, "seconds": round(self.seconds, 1)}


def score_model(name: str, model, data: ChoiceData, train: torch.Tensor, test: torch.Tensor,
                fs: FitSettings = FitSettings()) -> ModelScores:
    """Fit ``model`` (a ZLModel, or a baseline of zltorch.fit.models.delta_rule) as fit_choices.py
    does (zltorch.fit.inference.comparison.fit_and_score)."""
    scored = fit_and_score(model, data, train, test, fs)
    full = scored.individual.full
    out = ModelScores(name, model.k, float(full.loglik.sum()), float(full.bic.sum()),
                      float(scored.individual.heldout.sum()),
                      {n: v.detach() for n, v in full.values.items()}, seconds=scored.seconds)
    if scored.group is not None:
        em = scored.group.full
        out.ibic = float(em.ibic)
        out.em_heldout = float(scored.group.heldout.sum())
        out.em_values = {n: v.detach() for n, v in em.values.items()}
    return out
