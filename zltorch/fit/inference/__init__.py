"""How a choice model is fitted: batched damped Newton (newton), ML / MAP with Laplace SEs for
every ChoiceModel (ml), the ZL fit by Adam or Gauss-Newton (zl_fit), group EM with iBIC (em),
posterior predictive checks (ppc), parameter and model recovery (recovery; the ZL model's own,
zl_recovery)."""

from .em import EMResult, fit_em
from .ml import FitResult, fit_ml
from .newton import newton_minimize
from .ppc import posterior_predictive
from .recovery import model_recovery, parameter_recovery
from .zl_fit import ZLFit, fit_zl

__all__ = ["newton_minimize", "FitResult", "fit_ml", "ZLFit", "fit_zl", "EMResult", "fit_em",
           "posterior_predictive", "parameter_recovery", "model_recovery"]
