"""The group priors of the hierarchical models (docs/bayes.md): how a subject's raw coordinate
x_s (unconstrained, one per parameter) becomes its natural value, and the hyperpriors.

Both are non-centred (the "Matt trick"): x_s = mu + sigma z_s with z_s ~ N(0, 1), so the sampler
moves on (mu, sigma, z), whose geometry does not narrow as sigma shrinks.

* ``"zltorch"``: x is the model's own fitting coordinate θ (:class:`Dimension`'s scaled sigmoid on
  the fitting scale, the θ of the ML fit and of the group EM), natural = Dimension.to_natural(x);
  mu ~ N(0, 2^2) (θ = 0 is the middle of the bounds on the fitting scale; ±2 spans 12-88 % of the
  range), sigma ~ HalfNormal(1); every ChoiceModel, ZL's too.
* ``"hbayesdm"``: hBayesDM's own parameterisation, for the models it shares (rw =
  bandit2arm_delta, rw2 = prl_rp, gng = gng_m4): natural = Phi_approx(x) * upper for rates and
  inverse temperatures (Phi_approx(x) = inv_logit(0.07056 x^3 + 1.5976 x)), x for gng's biases,
  exp(x) for its sensitivities; mu ~ N(0, 1) (N(0, 10^2) for the biases), sigma ~ HalfNormal(0.2)
  (HalfCauchy(1) for the biases): so that posteriors compare number for number.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.special import expit

from ...models.delta_rule import ChoiceModel

__all__ = ["ParamPrior", "PRIORS", "group_priors", "phi_approx"]

PRIORS = ("zltorch", "hbayesdm")


def phi_approx(x: torch.Tensor) -> torch.Tensor:
    """Stan's Phi_approx: inv_logit(0.07056 x^3 + 1.5976 x) (Bowling et al. 2009)."""
    return torch.sigmoid(0.07056 * x ** 3 + 1.5976 * x)


@dataclass(frozen=True)
class ParamPrior:
    """One parameter's group prior: mu ~ N(0, mu_sd^2), sigma ~ HalfNormal(sigma_scale) (or
    HalfCauchy with ``sigma_cauchy``), natural value from x by ``transform``: "theta" (the model's
    Dimension), "phi" (Phi_approx(x) * upper), "linear" or "exp"."""

    name: str
    transform: str
    mu_sd: float
    sigma_scale: float
    sigma_cauchy: bool = False
    upper: float = 1.0

    def natural(self, model: ChoiceModel, x: torch.Tensor) -> torch.Tensor:
        if self.transform == "theta":
            return model.dims[self.name].to_natural(x)
        if self.transform == "phi":
            return phi_approx(x) * self.upper
        if self.transform == "exp":
            return torch.exp(x)
        return x

    def natural_and_slope(self, model: ChoiceModel, x: np.ndarray) -> tuple[np.ndarray,
                                                                             np.ndarray]:
        """(natural value, d natural / d x) of x, elementwise in numpy (the closed-form potential's
        transform; :meth:`natural` in torch is the reference). "theta": y = a + (b - a) s,
        s = sigmoid(x), the value y, exp(y) or 1 - exp(y) by the Dimension's fitting scale, so
        the slope (b - a) s (1 - s) times 1, exp(y) or -exp(y); "phi": u = 0.07056 x^3 + 1.5976 x,
        value upper sigmoid(u), slope upper sigmoid'(u) (0.21168 x^2 + 1.5976); "exp": exp(x)
        twice; "linear": x and 1."""
        if self.transform == "theta":
            dim = model.dims[self.name]
            a, b = dim._ends()
            sg = expit(x)
            d = (b - a) * sg * (1 - sg)
            y = a + (b - a) * sg
            if dim.scale == "linear":
                return y, d
            ey = np.exp(y)
            return (ey, d * ey) if dim.scale == "log" else (1 - ey, -d * ey)
        if self.transform == "phi":
            sg = expit(0.07056 * x ** 3 + 1.5976 * x)
            return self.upper * sg, self.upper * sg * (1 - sg) * (0.21168 * x ** 2 + 1.5976)
        if self.transform == "exp":
            e = np.exp(x)
            return e, e
        return x, np.ones_like(x)


#: hBayesDM's parameterisation (its stan_files: bandit2arm_delta, prl_rp, gng_m4) by model
_HBAYESDM = {
    "rw": (("alpha", "phi", 1.0), ("beta", "phi", 5.0)),
    "rw2": (("alpha_win", "phi", 1.0), ("alpha_loss", "phi", 1.0), ("beta", "phi", 10.0)),
    "gng": (("xi", "phi", 1.0), ("ep", "phi", 1.0), ("b", "linear", 0.0),
            ("pi", "linear", 0.0), ("rhoRew", "exp", 0.0), ("rhoPun", "exp", 0.0)),
}


def group_priors(model: ChoiceModel, prior: str = "zltorch") -> tuple[ParamPrior, ...]:
    """The ParamPrior of each of the model's parameters, in the model's order."""
    if prior == "zltorch":
        return tuple(ParamPrior(n, "theta", 2.0, 1.0) for n in model.names)
    if prior != "hbayesdm":
        raise ValueError(f"prior {prior!r} is unknown; expected one of {PRIORS}")
    if model.name not in _HBAYESDM:
        raise ValueError(f"prior 'hbayesdm' exists for the models hBayesDM shares "
                         f"({', '.join(_HBAYESDM)}), not for {model.name!r}")
    out = {}
    for name, transform, upper in _HBAYESDM[model.name]:
        bias = transform == "linear"
        out[name] = ParamPrior(name, transform, 10.0 if bias else 1.0, 1.0 if bias else 0.2,
                               sigma_cauchy=bias, upper=upper)
    if set(out) != set(model.names):
        raise ValueError(f"prior 'hbayesdm' of {model.name!r} covers {sorted(out)}, the model "
                         f"fits {sorted(model.names)}")
    return tuple(out[n] for n in model.names)
