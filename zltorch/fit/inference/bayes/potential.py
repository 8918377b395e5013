"""The potential energy of the hierarchical model (Eqs. H1-H6 of
zltorch.fit.inference.bayes.hierarchical) on Pyro's unconstrained sites, with its gradient in
closed form: what NUTS evaluates at every leapfrog step.

Pyro's own potential traces the model at every step, and autograd through the prior, the
non-centred transform and the likelihood records some sixty small operations whose bookkeeping
costs more than the likelihood on the compiled kernel. Here the energy is evaluated in numpy on
one flat vector of every site (:class:`Layout`), and its gradient is the chain rule written out;
one ``torch.autograd.Function`` hands it to the sampler (a graph of one node). With
U = -(log prior + log-likelihood) and, per copy c, subject s and parameter j,
x = mu + X beta + sigma z (H4), v_j = f_j(x_j) (H5), G = d loglik / d v (the kernel's
forward-mode gradient for rw / rw2, autograd through the likelihood alone otherwise),
g = G f'(x):

    (P1)  dU/dmu_j        =  mu_j / mu_sd_j^2                       - sum_s g_sj
    (P2)  dU/dlog sigma_j =  s_j^2 (HalfNormal) or 2 s_j^2 / (1 + s_j^2) (HalfCauchy), s = sigma /
                             scale, - 1 (the log-Jacobian of sigma = exp(log sigma))
                                                                    - sigma_j sum_s g_sj z_sj
    (P3)  dU/dbeta_pj     =  beta_pj                                - sum_s X_sp g_sj
    (P4)  dU/dz_sj        =  z_sj                                   - sigma_j g_sj

Tested against autograd through Pyro's traced model (tests/test_bayes.py), value and gradient.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from .hierarchical import HierSpec, _sigma_order

__all__ = ["Layout", "Energy", "potential", "flat_potential"]

_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)
#: the unconstrained sites in the flat vector's order (those the model has)
SITES = ("mu", "sigma", "sigma_cauchy", "coef", "z")


class Layout:
    """Where each site lies in the flat vector: {site: (slice, shape)} for C copies."""

    def __init__(self, spec: HierSpec):
        C, S, k, P = spec.stacked, spec.data.n_subjects, spec.model.k, spec.n_covariates
        cauchy = [p.sigma_cauchy for p in spec.priors]
        n_c = sum(cauchy)
        shapes = {"mu": (C, k), "sigma": (C, k - n_c), "sigma_cauchy": (C, n_c),
                  "coef": (C, P, k), "z": (C, S, k)}
        self.sites, start = {}, 0
        for name in SITES:
            size = int(np.prod(shapes[name]))
            if size:
                self.sites[name] = (slice(start, start + size), shapes[name])
                start += size
        self.size = start

    def flatten(self, params: dict) -> torch.Tensor:
        return torch.cat([params[n].reshape(-1) for n in self.sites])

    def unflatten(self, flat) -> dict:
        """{site: (..., *shape)} views of flat (..., size)."""
        lead = flat.shape[:-1]
        return {n: flat[..., sl].reshape(*lead, *shape) for n, (sl, shape) in self.sites.items()}


class Energy:
    """U and dU on the flat vector (numpy, float64): ``energy(flat) -> (U, grad)``."""

    def __init__(self, spec: HierSpec):
        self.spec, self.layout = spec, Layout(spec)
        pri = spec.priors
        self.mu_sd = np.array([p.mu_sd for p in pri])
        self.scale = np.array([p.sigma_scale for p in pri])
        self.cauchy = np.array([p.sigma_cauchy for p in pri])
        self.order = _sigma_order(torch.tensor(self.cauchy)).numpy()
        self.const = -(np.log(self.mu_sd).sum() * spec.stacked)
        self.loglik = spec.loglik_fn()
        self.kernel = getattr(self.loglik, "kernel", None)
        self.X = None if spec.covariates is None else spec.covariates.to(torch.float64).numpy()

    def _loglik(self, values: dict) -> tuple[float, dict]:
        """(summed log-likelihood, {name: d loglik / d value (C, S)}) at values (numpy)."""
        tv = {n: torch.from_numpy(v) for n, v in values.items()}
        if self.kernel is not None:                    # rw / rw2: the kernel's own gradient
            ll, grads = self.kernel.summed_and_grad(tv)
        else:
            leaves = {n: v.requires_grad_(True) for n, v in tv.items()}
            with torch.enable_grad():
                ll = self.loglik(leaves)
                grads = dict(zip(leaves, torch.autograd.grad(ll, list(leaves.values()))))
        return float(ll), {n: g.detach().numpy() for n, g in grads.items()}

    def __call__(self, flat: np.ndarray) -> tuple[float, np.ndarray]:
        p = self.layout.unflatten(flat)
        mu, z, beta = p["mu"], p["z"], p.get("coef")
        logs = [p[k] for k in ("sigma", "sigma_cauchy") if k in p]
        log_sigma = np.concatenate(logs, axis=-1)[..., self.order]
        sigma = np.exp(log_sigma)
        s2 = (sigma / self.scale) ** 2
        lp = self.const - 0.5 * ((mu / self.mu_sd) ** 2).sum() - _HALF_LOG_2PI * mu.size  # H1
        hn = math.log(2) - 0.5 * s2 - _HALF_LOG_2PI - np.log(self.scale)
        hc = math.log(2 / math.pi) - np.log(self.scale) - np.log1p(s2)
        lp += np.where(self.cauchy, hc, hn).sum() + log_sigma.sum()                   # H2
        lp -= 0.5 * (z ** 2).sum() + _HALF_LOG_2PI * z.size
        loc = mu[..., None, :]
        if beta is not None:
            lp -= 0.5 * (beta ** 2).sum() + _HALF_LOG_2PI * beta.size                 # H3
            loc = loc + np.einsum("sp,cpk->csk", self.X, beta)
        x = loc + sigma[..., None, :] * z                                             # H4
        pri = self.spec.priors
        nat = [q.natural_and_slope(self.spec.model, x[..., j]) for j, q in enumerate(pri)]
        ll, G = self._loglik({q.name: v for q, (v, _) in zip(pri, nat)})             # H5-H6
        g = np.stack([G[q.name] * d for q, (_, d) in zip(pri, nat)], axis=-1)         # (C, S, k)
        d_ls = np.where(self.cauchy, 2 * s2 / (1 + s2), s2) - 1 - sigma * (g * z).sum(-2)
        grads = {"mu": mu / self.mu_sd ** 2 - g.sum(-2),                              # P1
                 "sigma": d_ls[..., ~self.cauchy], "sigma_cauchy": d_ls[..., self.cauchy],  # P2
                 "z": z - sigma[..., None, :] * g}                                    # P4
        if beta is not None:
            grads["coef"] = beta - np.einsum("sp,csk->cpk", self.X, g)                # P3
        out = np.concatenate([grads[n].reshape(-1) for n in self.layout.sites])
        return -(lp + ll), out


class _Potential(torch.autograd.Function):
    """U of a flat tensor, its gradient computed with it in ``forward`` and scaled in
    ``backward``."""

    @staticmethod
    def forward(ctx, flat, energy):
        u, grad = energy(flat.detach().numpy())
        ctx.save_for_backward(torch.from_numpy(grad))
        return torch.tensor(u, dtype=torch.float64)

    @staticmethod
    def backward(ctx, g):
        (grad,) = ctx.saved_tensors
        return g * grad, None


def flat_potential(spec: HierSpec):
    """({"flat": (size,)}) -> U, for a sampler on the one flat site (engines' NUTS); the
    :class:`Layout` turns draws back into the model's sites."""
    energy = Energy(spec)
    return lambda params: _Potential.apply(params["flat"], energy)


def potential(spec: HierSpec):
    """params {site: tensor} (Pyro's unconstrained sites: mu, sigma and sigma_cauchy as log
    sigma, coef, z) -> U, differentiable by Eqs. P1-P4 (the same number as Pyro's potential of
    the traced model)."""
    energy = Energy(spec)
    return lambda params: _Potential.apply(energy.layout.flatten(params), energy)
