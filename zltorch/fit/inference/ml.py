"""Batched maximum-likelihood (and MAP) fitting of any :class:`~zltorch.fit.models.ChoiceModel`.

Every (start, subject) pair is one independent term, and all terms are optimised in one batch by
a damped (Levenberg-Marquardt) Newton method (:mod:`zltorch.fit.inference.newton`) on the
unconstrained θ of the model's dimensions:
each term accepts or rejects its own step, adapts its own damping and stops on its own (then it
leaves the batch, so late iterations only compute the terms still moving). θ is kept in
[-THETA_BOUND, THETA_BOUND] (a natural value within sigmoid(-10) = 4.5e-5 of its bounds' span);
a term pushing against a bound stops when its projected gradient vanishes.

Gradients come from a ``grad_fn(theta (..., B, k)) -> (ll (..., B), grad (..., B, k))``
(default: one autograd backward pass through the model's trial loop); the Hessian is the
central difference of gradients, all 2k shifted points in the same batch
(:func:`hessian_from_grad`), so one call of ``grad_fn`` per iteration gives every term's
log-likelihood, gradient and Hessian. A faster ``grad_fn`` plugs in there: the closed form of
rw / rw2 / gng, and for ZL the kernel's per-trial scores with the BHHH matrix as the Hessian
(ZLModel.grad_fn_factory).

Why the old ``fit_rw`` took 10-40 s on 20 subjects x 100 trials: its exact Hessian came from
``create_graph`` double backward (three backward passes per iteration through a graph of the
trial loop), and it ran all 100 iterations because its stop rule waited for *every* term's step
to be below 1e-6 at once (terms damped after a rejection never satisfy it); see
docs/group_fitting.md for the timings.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Optional

import torch

from ..data.choices import ChoiceData
from ..models.delta_rule import ChoiceModel
from ..models.zl.model import get_any_model as get_model  # every model by name, ZL's too
from .newton import THETA_BOUND, newton_minimize  # noqa: F401  (re-exported)
from .result import FitResult

__all__ = ["THETA_BOUND", "GradFn", "autograd_grad_fn", "hessian_from_grad", "newton_minimize",
           "FitResult", "HessianFlag", "fit_ml", "hessian_flags", "format_hessian_flags",
           "random_starts", "natural_se"]

GradFn = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]


def autograd_grad_fn(model: ChoiceModel, data: ChoiceData, agent_subject: torch.Tensor,
                     trial_mask: Optional[torch.Tensor] = None) -> GradFn:
    """grad_fn for ``model`` on ``data``: θ (..., B, k) -> (ll (..., B), dll/dθ (..., B, k)), row b
    of the last batch dim playing subject ``agent_subject[b]``."""
    agent_subject = torch.as_tensor(agent_subject, dtype=torch.long)

    def grad_fn(theta):
        lead = theta.shape[:-2]
        B, k = theta.shape[-2:]
        th = theta.detach().reshape(-1, k).clone().requires_grad_(True)
        n_rep = th.shape[0] // B
        agents = agent_subject.repeat(n_rep)
        ll = model.loglik(model.theta_to_values(th), data, agents, trial_mask)
        (g,) = torch.autograd.grad(ll.sum(), th)
        return ll.detach().reshape(*lead, B), g.reshape(*lead, B, k)

    return grad_fn


def loglik_fn(model: ChoiceModel, data: ChoiceData, agent_subject: torch.Tensor,
              trial_mask: Optional[torch.Tensor] = None):
    """θ (..., B, k) -> ll (..., B), no gradient (the model's closed-form forward pass if its
    grad_fn_factory offers one, else its trial_logp)."""
    agent_subject = torch.as_tensor(agent_subject, dtype=torch.long)
    factory = getattr(model, "grad_fn_factory", None)
    if factory is not None:
        gf = factory(model, data, agent_subject, trial_mask)
        if hasattr(gf, "loglik"):
            return gf.loglik

    def f(theta):
        lead = theta.shape[:-2]
        B, k = theta.shape[-2:]
        th = theta.reshape(-1, k)
        agents = agent_subject.repeat(th.shape[0] // B)
        with torch.no_grad():
            ll = model.loglik(model.theta_to_values(th), data, agents, trial_mask)
            return ll.reshape(*lead, B)

    return f


def hessian_from_grad(grad_fn: GradFn, theta: torch.Tensor, h: float = 1e-4,
                      batched: bool = True) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(ll (B,), grad (B, k), Hessian (B, k, k)) of the log-likelihood at θ (B, k), the Hessian
    by central differences of ``grad_fn`` (symmetrised): column j = (g(θ + h e_j) - g(θ - h e_j))
    / 2h. ``batched``: ``grad_fn`` takes a leading dim, so the 2k + 1 points go in one call (else
    2k + 1 calls)."""
    B, k = theta.shape
    E = torch.eye(k, dtype=theta.dtype) * h
    pts = torch.cat([theta[None], theta[None] + E[:, None, :], theta[None] - E[:, None, :]])
    if batched:
        ll, g = grad_fn(pts)  # (2k+1, B), (2k+1, B, k)
    else:
        outs = [grad_fn(p) for p in pts]
        ll = torch.stack([o[0] for o in outs])
        g = torch.stack([o[1] for o in outs])
    H = ((g[1:k + 1] - g[k + 1:]) / (2 * h)).permute(1, 2, 0)  # (B, k_grad, k_shift)
    H = 0.5 * (H + H.transpose(-1, -2))
    return ll[0], g[0], H


def random_starts(model: ChoiceModel, n_starts: int, S: int, generator: torch.Generator,
                  dtype=torch.float64) -> torch.Tensor:
    """(n_starts, S, k) θ: start 0 at the model's defaults, the others uniform on the fitting
    scale in the model's sampling box."""
    vals = model.sample_values(n_starts * S, generator, dtype)
    th = model.values_to_theta(vals, dtype).reshape(n_starts, S, model.k)
    d = model.values_to_theta({n: torch.tensor(float(v), dtype=dtype)
                               for n, v in model.defaults().items()})
    th[0] = d
    return th


@dataclass
class HessianFlag:
    """A subject whose Hessian of -log p (at the fit) is not positive definite: ``parameter`` has
    the largest weight in the eigenvector of the smallest eigenvalue ``min_eig``; ``at_bound``:
    that parameter sits at a bound of its Dimension (θ = ±THETA_BOUND)."""

    subject: str
    index: int
    parameter: str
    min_eig: float
    at_bound: bool
    value: float

    def message(self) -> str:
        where = "at a bound of its range" if self.at_bound else "inside its range"
        return (f"subject {self.subject!r}: the Hessian is not positive definite (smallest "
                f"eigenvalue {self.min_eig:.3g}), mostly along {self.parameter} = "
                f"{self.value:.4g}, {where}; its standard error is not defined (the parameter is "
                f"not identified by this subject's data"
                f"{', or the optimum lies on the bound' if self.at_bound else ''})")


def format_hessian_flags(flags) -> str:
    """One line per flag (empty string if none)."""
    return "\n".join(f.message() for f in flags)


def hessian_flags(model: ChoiceModel, H: torch.Tensor, theta: torch.Tensor, subjects,
                  rel_tol: float = 1e-9) -> list[HessianFlag]:
    """Flags for the subjects whose H (S, k, k) of -log p is not positive definite (smallest
    eigenvalue <= rel_tol * max(1, largest))."""
    ev, vec = torch.linalg.eigh(H)
    bad = ev[:, 0] <= rel_tol * ev[:, -1].abs().clamp(min=1.0)
    names = model.names
    vals = model.theta_to_values(theta)
    out = []
    for s in torch.nonzero(bad).flatten().tolist():
        j = int(vec[s, :, 0].abs().argmax())
        out.append(HessianFlag(subjects[s], s, names[j], float(ev[s, 0]),
                               bool(theta[s, j].abs() >= THETA_BOUND - 1e-6),
                               float(vals[names[j]][s])))
    return out


def natural_se(model: ChoiceModel, theta: torch.Tensor, cov_theta: torch.Tensor) -> dict:
    """Delta-method standard errors of the natural values: |d value / d θ_j| sqrt(cov_jj)."""
    th = theta.detach().clone().requires_grad_(True)
    vals = model.theta_to_values(th)
    out = {}
    var = cov_theta.diagonal(dim1=-2, dim2=-1).clamp(min=0)
    for j, n in enumerate(model.names):
        (d,) = torch.autograd.grad(vals[n].sum(), th, retain_graph=True)
        out[n] = d[:, j].abs() * var[:, j].sqrt()
    return out


def _safe_inv(H: torch.Tensor) -> torch.Tensor:
    """Inverse of PD blocks; NaN for blocks that are not PD."""
    L, info = torch.linalg.cholesky_ex(H)
    ok = info[:, None, None] == 0
    inv = torch.cholesky_inverse(torch.where(ok, L, torch.eye(H.shape[-1], dtype=H.dtype)))
    return torch.where(ok, inv, torch.full_like(inv, math.nan))


def fit_ml(model, data: ChoiceData, n_starts: int = 5, seed: int = 0,
           generator: Optional[torch.Generator] = None,
           train_mask: Optional[torch.Tensor] = None, starts: Optional[torch.Tensor] = None,
           prior: Optional[tuple[torch.Tensor, torch.Tensor]] = None,
           grad_fn_factory=None, max_iter: int = 60, h: float = 1e-4,
           dtype: torch.dtype = torch.float64) -> FitResult:
    """Maximum likelihood (or, with ``prior = (m (k,), precision (k, k))`` on θ, MAP) per subject;
    every subject x start in one batch (module docstring).

    starts: (K, S, k) θ (default: :func:`random_starts` with ``n_starts`` from ``generator`` or
    ``seed``). train_mask (S, T): the trials fitted. grad_fn_factory(model, data, agent_subject,
    train_mask) -> grad_fn (default: the model's ``grad_fn_factory`` if it has one, e.g. the
    closed form of :mod:`zltorch.fit.models.closed_form` for rw / rw2 or the kernel's scores for ZL,
    else :func:`autograd_grad_fn`; a factory returning None falls back to the latter); a
    grad_fn with a ``hessian(theta) -> (ll, g, H)`` attribute skips the central differences."""
    t0 = time.time()
    model = get_model(model)
    model.check_data(data)
    S, k = data.n_subjects, model.k
    if starts is None:
        if n_starts < 1:
            raise ValueError(f"n_starts={n_starts!r} must be >= 1")
        g = generator if generator is not None else torch.Generator().manual_seed(seed)
        starts = random_starts(model, n_starts, S, g, dtype)
        place = getattr(model, "place_starts", None)   # data-dependent starts (zl_rt's clock)
        if place is not None:
            starts = place(starts, data)
    starts = starts.to(dtype)
    K = starts.shape[0]
    agent = torch.arange(S).repeat(K)  # term (j, s) -> row j * S + s
    factory = grad_fn_factory or getattr(model, "grad_fn_factory", None) or autograd_grad_fn
    if prior is not None:
        m, P = (torch.as_tensor(x, dtype=dtype) for x in prior)
        logdetP = torch.logdet(P)
    else:
        m = P = None

    def prior_terms(th):
        if P is None:
            return 0.0, 0.0, 0.0
        d = th - m
        lp = -0.5 * (d @ P * d).sum(-1) + 0.5 * logdetP - 0.5 * k * math.log(2 * math.pi)
        return lp, -(d @ P), P

    def derivs(th, agents):
        gf = factory(model, data, agents, train_mask)
        if gf is None:   # the model's factory cannot serve here (e.g. no compiled kernel)
            gf = autograd_grad_fn(model, data, agents, train_mask)
        if hasattr(gf, "hessian"):  # a closed-form (ll, g, H)
            return gf.hessian(th)
        return hessian_from_grad(gf, th, h)

    def fgh(th, rows):
        ll, gr, H = derivs(th, agent[rows])
        lp, glp, Hlp = prior_terms(th)
        return -(ll + lp), -(gr + glp), -H + Hlp

    theta, f, n_iter, _ = newton_minimize(fgh, starts.reshape(K * S, k), max_iter=max_iter)
    f = f.reshape(K, S)
    best = (-f).argmax(dim=0)
    s_idx = torch.arange(S)
    theta_all = theta.reshape(K, S, k)
    theta_best = theta_all[best, s_idx]
    # log-likelihood and Hessian of -ll at the best start of each subject
    ll, _, Hll = derivs(theta_best, torch.arange(S))
    Hneg = -Hll
    lp, _, Hlp = prior_terms(theta_best)
    Hobj = Hneg + Hlp if P is not None else Hneg
    cov = _safe_inv(Hobj)
    count = data.mask if train_mask is None else (data.mask & train_mask.bool())
    n = count.sum(dim=1)
    nf = n.to(dtype).clamp(min=1)
    values = {kk: v.detach() for kk, v in model.theta_to_values(theta_best).items()}
    all_ll = -f - prior_terms(theta.reshape(K, S, k))[0] if P is not None else -f
    return FitResult(
        model=model.name, choice_model=model, method="ml" if P is None else "map",
        names=model.names, subjects=list(data.subjects), theta=theta_best,
        values=values, loglik=ll, n_trials=n, aic=2 * k - 2 * ll, bic=k * torch.log(nf) - 2 * ll,
        hessian=Hobj, se_theta=cov.diagonal(dim1=-2, dim2=-1).clamp(min=0).sqrt(),
        se=natural_se(model, theta_best, cov),
        at_bound=theta_best.abs() >= THETA_BOUND - 1e-6,
        flags=hessian_flags(model, Hobj, theta_best, data.subjects),
        all_loglik=all_ll, all_theta=theta_all, n_iter=int(n_iter.max()),
        seconds=time.time() - t0, train_mask=train_mask,
        extra={"log_prior": lp if P is not None else None, "n_iter_per_term": n_iter},
    )
