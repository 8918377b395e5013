"""FitResult: the one result type of every fitter of a choice model, per subject.

``fit_ml`` (ML, or MAP with a prior), ``fit_zl`` (the ZL network by Adam or Gauss-Newton) and
``fit_em`` (the MAP under the fitted group prior; :class:`~zltorch.fit.inference.em.EMResult`
adds the prior and the iBIC) all return it, so a caller scores every model the same way: values
and standard errors per subject, log-likelihood, AIC and BIC, the subjects at a bound, the Hessian
flags, and :meth:`FitResult.heldout_loglik` ``(data, mask)``.

The held-out score runs the fitted model's own likelihood at the fitted values (the state runs
through every trial; the mask picks the trials scored). A fitter that computed the per-trial
terms already (fit_zl does, for the data it fitted) leaves them here, so scoring the fitted data
costs nothing more.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Optional

import torch

from ..data.choices import ChoiceData
from ..models.delta_rule import ChoiceModel

__all__ = ["FitResult"]

#: ZLFit's attribute names of zltorch 0.1 -> the FitResult field that holds the same (0.2 keeps
#: them, and ZLFit.trial_logp, as aliases that warn; CHANGELOG.md).
_OLD_NAMES = {"bound": "at_bound", "iters": "n_iter"}


@dataclass(kw_only=True)
class FitResult:
    """The best start per subject of one fit (module docstring).

    model: the model's name; choice_model: the model itself (its likelihood scores held-out
    trials); theta (S, k) unconstrained; values {name: (S,)}; loglik (S,) on the fitted trials;
    n_trials (S,) the fitted trials; aic, bic (S,); se {name: (S,)} and se_theta (S, k) (Laplace,
    delta method; NaN where the Hessian is not positive definite or the fitter has none, as
    fit_zl); at_bound (S, k) bool, each fitter's own test of a value at a bound of its range;
    flags: HessianFlag list; hessian (S, k, k) of the minimised objective on θ or None;
    all_loglik (K, S) and all_theta (K, S, k) of every start (or None); history: the fitter's
    objective after each iteration (fit_zl: summed LL; fit_em: summed Laplace evidence);
    method: "ml", "map", "adam", "gauss-newton" or "em"; train_mask: the fitted trials (S, T) or
    None for every real trial."""

    model: str
    choice_model: ChoiceModel = field(repr=False, compare=False)
    names: tuple
    subjects: list
    theta: torch.Tensor
    values: dict
    loglik: torch.Tensor
    n_trials: torch.Tensor
    aic: torch.Tensor
    bic: torch.Tensor
    se: dict
    se_theta: torch.Tensor
    at_bound: torch.Tensor
    flags: list
    n_iter: int
    seconds: float
    method: str
    hessian: Optional[torch.Tensor] = None
    all_loglik: Optional[torch.Tensor] = None
    all_theta: Optional[torch.Tensor] = None
    history: list = field(default_factory=list)
    train_mask: Optional[torch.Tensor] = None
    extra: dict = field(default_factory=dict)
    #: (data fitted, (S, T) log-probabilities of its trials at the fitted values), if the fitter
    #: computed them
    fitted_trials: Optional[tuple] = field(default=None, repr=False, compare=False)

    @property
    def k(self) -> int:
        return len(self.names)

    def trial_logprobs(self, data: ChoiceData) -> torch.Tensor:
        """(S, T) log-probability of every trial of ``data`` (its subjects those of the fit, in
        order) at the fitted values; 0 on padding."""
        if self.fitted_trials is not None and self.fitted_trials[0] is data:
            return self.fitted_trials[1]
        if data.n_subjects != len(self.subjects):
            raise ValueError(f"the data have {data.n_subjects} subjects, the fit "
                             f"{len(self.subjects)}: score the data the fit was made on")
        with torch.no_grad():
            return self.choice_model.trial_logp(self.values, data).detach()

    def heldout_loglik(self, data: ChoiceData, mask: Optional[torch.Tensor] = None
                       ) -> torch.Tensor:
        """(S,) log-likelihood of the ``mask`` (S, T) trials of ``data`` at the fitted values
        (the network or learner's state runs through every trial)."""
        if isinstance(data, torch.Tensor) and mask is None:   # ZLFit.heldout_loglik(mask), 0.1
            warnings.warn("heldout_loglik(mask) is heldout_loglik(data, mask) since zltorch 0.2",
                          DeprecationWarning, stacklevel=2)
            if self.fitted_trials is None:
                raise ValueError("heldout_loglik(mask): this fit holds no trials; pass the data")
            data, mask = self.fitted_trials[0], data
        if mask is None:
            raise ValueError("heldout_loglik(data, mask): the mask (S, T) of the trials scored")
        lp = self.trial_logprobs(data)
        return (lp * mask.to(lp.dtype)).sum(dim=1)

    def __getattr__(self, name):
        # only reached for names the dataclass does not have: ZLFit's of zltorch 0.1
        if name in _OLD_NAMES:
            new = _OLD_NAMES[name]
            warnings.warn(f"FitResult.{name} is FitResult.{new} since zltorch 0.2",
                          DeprecationWarning, stacklevel=2)
            return getattr(self, new)
        if name == "trial_logp" and self.fitted_trials is not None:
            warnings.warn("FitResult.trial_logp is FitResult.trial_logprobs(data) since zltorch "
                          "0.2", DeprecationWarning, stacklevel=2)
            return self.fitted_trials[1]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")


def no_se(S: int, names, dtype=torch.float64) -> tuple[dict, torch.Tensor]:
    """(se, se_theta) of a fitter without a Hessian: NaN for every subject and parameter."""
    return ({n: torch.full((S,), math.nan, dtype=dtype) for n in names},
            torch.full((S, len(names)), math.nan, dtype=dtype))
