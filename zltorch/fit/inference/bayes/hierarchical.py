"""The hierarchical model of any ChoiceModel as a Pyro model (docs/bayes.md).

For C stacked copies (chains run in one batched potential; C = 1 otherwise), S subjects, k
parameters and P covariates (standardised columns of X, (S, P)):

    (H1)  mu_c ~ N(0, diag(mu_sd^2))                       (k,)   group means of x
    (H2)  sigma_c ~ HalfNormal(sigma_scale) (HalfCauchy for hBayesDM's gng biases)   (k,)
    (H3)  beta_c ~ N(0, 1)                                 (P, k) covariate effects on x
                                                           (the site "coef")
    (H4)  z_cs ~ N(0, I),  x_cs = mu_c + X_s beta_c + sigma_c z_cs   (non-centred)
    (H5)  value_csj = transform_j(x_csj)                   (zltorch.fit.inference.bayes.priors)
    (H6)  log p(D | values) = sum_{s, t} log p(a_st | values_cs), one batched call
          (zltorch.fit.inference.bayes.loglik: rw / rw2 on the compiled kernel of
          zltorch.fit.models.delta_fused where it is available and ``fused``), a
          ``pyro.factor``.

The natural values of each subject and the group's (transform_j(mu_cj), the value at the group
mean of x) are ``pyro.deterministic`` sites; :func:`derived` recomputes them, and the per-trial
log-likelihood, from the samples (the same functions, no second transcription).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch

from ...data.choices import ChoiceData
from ...models.delta_rule import ChoiceModel
from .loglik import batched_trial_logp, summed_loglik_fn
from .priors import group_priors

__all__ = ["HierSpec", "hierarchical_model", "subject_x", "natural", "derived"]


@dataclass(frozen=True)
class HierSpec:
    """What a hierarchical fit is of: the model, the data, the prior ("zltorch" or "hbayesdm"),
    the covariates X (S, P) float64 standardised (None: none) with their names, and the number
    of stacked chains C of one potential; fit_mask: the trials whose likelihood is fitted
    (:meth:`loglik_fn`); fused: rw / rw2's likelihood on the compiled kernel where it is
    available (False: the torch likelihood, the reference)."""

    model: ChoiceModel
    data: ChoiceData
    prior: str = "zltorch"
    covariates: Optional[torch.Tensor] = None
    covariate_names: tuple = ()
    stacked: int = 1
    fit_mask: Optional[torch.Tensor] = None
    fused: bool = True

    def loglik_fn(self):
        """values {name: (C, S)} -> the log-likelihood (Eq. H6) summed over the trials it counts:
        every real trial, or those of ``fit_mask`` ((S, T), or (C, S, T): one held-out set per
        stacked copy, the batched refits of K-fold cross-validation)."""
        return summed_loglik_fn(self.model, self.data, self.fit_mask, self.fused)

    @property
    def priors(self):
        return group_priors(self.model, self.prior)

    @property
    def n_covariates(self) -> int:
        return 0 if self.covariates is None else self.covariates.shape[1]


def subject_x(spec: HierSpec, mu, sigma, z, beta=None) -> torch.Tensor:
    """Eq. H4: x (..., S, k) from mu, sigma (..., k), z (..., S, k), beta (..., P, k)."""
    loc = mu[..., None, :]
    if beta is not None and spec.n_covariates:
        loc = loc + torch.einsum("sp,...pk->...sk", spec.covariates.to(mu.dtype), beta)
    return loc + sigma[..., None, :] * z


def natural(spec: HierSpec, x: torch.Tensor) -> dict[str, torch.Tensor]:
    """Eq. H5: {name: (...)} natural values of x (..., k)."""
    return {p.name: p.natural(spec.model, x[..., j]) for j, p in enumerate(spec.priors)}


def _sigma(spec: HierSpec, C: int, k: int, dtype) -> torch.Tensor:
    import pyro
    import pyro.distributions as dist

    pri = spec.priors
    scale = torch.tensor([p.sigma_scale for p in pri], dtype=dtype)
    cauchy = torch.tensor([p.sigma_cauchy for p in pri])
    parts = []
    if bool((~cauchy).any()):
        parts.append(pyro.sample("sigma", dist.HalfNormal(scale[~cauchy]).expand(
            [C, int((~cauchy).sum())]).to_event(2)))
    if bool(cauchy.any()):
        parts.append(pyro.sample("sigma_cauchy", dist.HalfCauchy(scale[cauchy]).expand(
            [C, int(cauchy.sum())]).to_event(2)))
    return torch.cat(parts, dim=-1)[..., _sigma_order(cauchy)]


def _sigma_order(cauchy: torch.Tensor) -> torch.Tensor:
    """The columns of cat(sigma, sigma_cauchy) in the model's parameter order."""
    idx = torch.cat([torch.nonzero(~cauchy).flatten(), torch.nonzero(cauchy).flatten()])
    return torch.argsort(idx)


def hierarchical_model(spec: HierSpec) -> None:
    """The Pyro model of Eqs. H1-H6 (module docstring)."""
    import pyro
    import pyro.distributions as dist

    f64 = torch.float64
    C, S, k, P = spec.stacked, spec.data.n_subjects, spec.model.k, spec.n_covariates
    pri = spec.priors
    mu_sd = torch.tensor([p.mu_sd for p in pri], dtype=f64)
    mu = pyro.sample("mu", dist.Normal(torch.zeros(k, dtype=f64), mu_sd).expand(
        [C, k]).to_event(2))                                                     # H1
    sigma = _sigma(spec, C, k, f64)                                              # H2
    beta = None
    if P:
        beta = pyro.sample("coef", dist.Normal(torch.zeros((), dtype=f64), 1.0).expand(
            [C, P, k]).to_event(3))                                              # H3
    z = pyro.sample("z", dist.Normal(torch.zeros((), dtype=f64), 1.0).expand(
        [C, S, k]).to_event(3))
    values = natural(spec, subject_x(spec, mu, sigma, z, beta))                  # H4, H5
    for name, v in values.items():   # "subject_": a ZL parameter may be called mu or sigma
        pyro.deterministic(f"subject_{name}", v)
    for name, v in natural(spec, mu).items():
        pyro.deterministic(f"mu_{name}", v)
    pyro.factor("loglik", spec.loglik_fn()(values))                              # H6


def sigma_of(spec: HierSpec, samples: dict) -> torch.Tensor:
    """(..., k) sigma from the samples' "sigma" / "sigma_cauchy" sites (Eq. H2's split)."""
    pri = spec.priors
    cauchy = torch.tensor([p.sigma_cauchy for p in pri])
    parts = [samples[k] for k in ("sigma", "sigma_cauchy") if k in samples]
    return torch.cat(parts, dim=-1)[..., _sigma_order(cauchy)]


@torch.no_grad()
def derived(spec: HierSpec, samples: dict, max_batch: int = 400) -> dict:
    """From samples {site: (N, ...)} (N draws, one chain copy each): {"values": {name: (N, S)},
    "group": {name: (N,)}, "x": (N, S, k), "trial_loglik": (N, S, T)}; the likelihood in batches
    of ``max_batch`` draws."""
    sigma = sigma_of(spec, samples)
    x = subject_x(spec, samples["mu"], sigma, samples["z"], samples.get("coef"))
    values = natural(spec, x)
    group = natural(spec, samples["mu"])
    N = x.shape[0]
    parts = [batched_trial_logp(spec.model, {n: v[i:i + max_batch] for n, v in values.items()},
                                spec.data) for i in range(0, N, max_batch)]
    return {"values": values, "group": group, "x": x, "sigma": sigma,
            "trial_loglik": torch.cat(parts)}
