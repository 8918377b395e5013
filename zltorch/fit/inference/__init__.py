"""How a choice model is fitted: batched damped Newton (newton), ML / MAP with Laplace SEs for
every ChoiceModel (ml), the ZL fit by Adam or Gauss-Newton (zl_fit), group EM with iBIC (em),
each returning the one result type FitResult (result); posterior predictive checks (ppc),
parameter and model recovery (recovery; the ZL model's own, zl_recovery)."""

from .em import EMResult, fit_em
from .ml import fit_ml
from .newton import newton_minimize
from .ppc import posterior_predictive
from .recovery import model_recovery, parameter_recovery
from .result import FitResult
from .zl_fit import fit_zl

__all__ = ["newton_minimize", "FitResult", "fit_ml", "fit_zl", "EMResult", "fit_em",
           "posterior_predictive", "parameter_recovery", "model_recovery"]


def __getattr__(name):   # ZLFit of zltorch 0.1 (one result type since 0.2; it warns)
    if name == "ZLFit":
        from . import zl_fit
        return zl_fit.ZLFit
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
