"""The ZL network as a choice model: its specification (spec: the fitted parameters and their
transforms, the relaxation, the base parameters, the task mapping), the choice rules (rule: ZL's
own Eq. 8 with noise; the softmax stand-in), go/no-go (gng), the likelihood on both backends
(likelihood, the torch reference; fused, the compiled kernel; backend, the choice between them;
scores, the kernel's per-trial scores for Gauss-Newton), simulation (simulate) and the model
beside rw, rw2 and gng (model)."""

from .likelihood import zl_loglik, zl_trial_logprobs
from .model import ZLModel, simulate_zl_gng
from .simulate import simulate_zl_bandit
from .spec import (
    DEFAULT_FIT,
    DEFAULT_RELAX,
    FIT_SPACE,
    FITTING_BASE,
    TaskMapping,
    theta_to_values,
    zl_params_from_values,
)

__all__ = [
    "FIT_SPACE", "DEFAULT_FIT", "DEFAULT_RELAX", "FITTING_BASE", "TaskMapping",
    "theta_to_values", "zl_params_from_values", "zl_trial_logprobs", "zl_loglik",
    "simulate_zl_bandit", "simulate_zl_gng", "ZLModel",
]
