"""ArviZ ``InferenceData`` of a hierarchical fit (docs/bayes.md): arviz 0.23 (the release the
index serves for Python 3.11; arviz 1.x needs Python >= 3.12).

Groups: ``posterior`` (the group value ``mu_<name>`` on the natural scale, i.e. the value at the
group mean of x, the group sd ``sigma_<name>`` of x, each subject's ``<name>`` (subject), and
``beta_<name>`` (covariate) with covariates); ``log_likelihood`` ``choice`` (obs): one entry per
real trial (its subject and trial are ``observed_data``'s ``obs_subject`` and ``obs_trial``);
``posterior_predictive`` ``choice`` (obs): a response drawn from each trial's one-step-ahead
predictive distribution (the model's probabilities given the subject's observed history, as
hBayesDM's ``y_pred``);
``observed_data`` ``choice`` and ``outcome`` (obs); ``sample_stats`` (NUTS: ``diverging``,
``energy``, ``tree_depth``, ``n_steps``).
"""

from __future__ import annotations

import numpy as np
import torch

from .engines import Posterior
from .hierarchical import HierSpec, derived

__all__ = ["to_inference_data", "observed_index"]


def observed_index(spec: HierSpec) -> tuple[np.ndarray, np.ndarray]:
    """(subject, trial) index arrays of the real trials, subject-major."""
    s, t = torch.nonzero(spec.data.mask, as_tuple=True)
    return s.numpy(), t.numpy()


def _predictive(spec: HierSpec, trial_loglik: torch.Tensor, seed: int) -> np.ndarray:
    """(N, obs) one-step-ahead predictive responses: for two responses, the observed one with
    its probability, the other otherwise (more responses: the probabilities of the others need
    the model's full distribution, so the draw is left at -1)."""
    s, t = observed_index(spec)
    lp = trial_loglik[:, s, t]                                            # (N, obs)
    obs = spec.data.responses[s, t]
    if spec.data.n_responses != 2:
        return np.full(lp.shape, -1, dtype=np.int64)
    g = torch.Generator().manual_seed(seed)
    keep = torch.rand(lp.shape, generator=g, dtype=lp.dtype) < torch.exp(lp)
    return torch.where(keep, obs, 1 - obs).numpy()


def to_inference_data(spec: HierSpec, post: Posterior, seed: int = 0):
    """The InferenceData of ``post`` (module docstring) and the derived quantities (Eqs. H4-H6)."""
    import arviz as az

    C, D = post.shape
    der = derived(spec, post.flat())
    shape = lambda x: x.reshape(C, D, *x.shape[1:]).numpy()   # noqa: E731
    names = spec.model.names
    subjects = list(spec.data.subjects)
    posterior = {}
    for j, n in enumerate(names):
        posterior[f"mu_{n}"] = shape(der["group"][n])
        posterior[f"sigma_{n}"] = shape(der["sigma"][..., j])
        posterior[n] = shape(der["values"][n])
    dims = {n: ["subject"] for n in names}
    if spec.n_covariates:
        beta = post.flat()["coef"]
        for j, n in enumerate(names):
            posterior[f"beta_{n}"] = shape(beta[..., j])
            dims[f"beta_{n}"] = ["covariate"]
    s, t = observed_index(spec)
    ll = der["trial_loglik"]
    obs_dims = {"choice": ["obs"], "outcome": ["obs"], "obs_subject": ["obs"],
                "obs_trial": ["obs"]}
    coords = {"subject": subjects, "obs": np.arange(s.shape[0])}
    if spec.n_covariates:
        coords["covariate"] = list(spec.covariate_names)
    stats = {k: v.numpy() for k, v in post.stats.items()}
    idata = az.from_dict(
        posterior=posterior,
        log_likelihood={"choice": shape(ll[:, s, t])},
        posterior_predictive={"choice": shape(torch.from_numpy(_predictive(spec, ll, seed)))},
        observed_data={"choice": spec.data.responses[s, t].numpy(),
                       "outcome": spec.data.outcomes[s, t].to(torch.float64).numpy(),
                       "obs_subject": np.asarray(subjects)[s], "obs_trial": t},
        sample_stats=stats or None, coords=coords,
        dims={**dims, "choice": ["obs"], **obs_dims},
        attrs={"model": spec.model.name, "prior": spec.prior, "method": post.method,
               "rejected_draws": post.rejected, "seconds": post.seconds})
    return idata, der
