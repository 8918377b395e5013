"""The fitters' fast path for the RT models: log-likelihood, gradient and Hessian on θ in one
pass, all (subject x start) rows at once, with the same numbers as the models' own
``trial_logp`` (tested).

The joint log-likelihood of a trial, L_t = F(x_t) (Eq. D1), depends on the parameters only
through x = (drift, a, t0[, p_outlier]); F is elementwise over trials, so its first and second
derivatives in x come from autograd on the whole (rows, trials) batch at once (one backward pass
and one more per component of x, no trial loop). The drift and its derivatives in the drift's
parameters come in closed form: for the DDM d = v_c (one-hot); for the RL-DDMs d = v ΔQ with
ΔQ = Q(c, upper) - Q(c, lower) and the forward-mode recursion of Q in the learning rates r
(as zltorch.fit.models.closed_form does for rw), for Q(c, a) <- Q + r_k (o - Q), k the rate used,

    dQ_j <- (1 - r_k) dQ_j + [j = k] (o - Q)
    d2Q_ij <- (1 - r_k) d2Q_ij - [i = k] dQ_j - [j = k] dQ_i

so that, with P the drift's parameters (v, r...), the gradient and Hessian in the natural values
are Σ_t F_x J and Σ_t (Jᵀ F_xx J + F_d ∂²d), J = ∂x/∂(a, t0, P), and the chain rule through the
Dimension transforms gives them on θ. The Q recursion runs in numpy (about 1 µs per operation).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ..closed_form import stacked_grad_fn, transform_derivatives
from .wfpt import log_prob_upper, wfpt_derivatives, wfpt_logpdf

__all__ = ["rl_drift_derivatives", "trial_terms", "rt_grad_factory"]


def rl_drift_derivatives(v, rates, cues, resp, fb, valid, q0: float, derivatives: bool = True):
    """(drift (N, T), D (N, T, P), D2 (N, T, P, P)) of the RL-DDM's drift in P = (v, rates...);
    rates (N, R), R = 1 (alpha) or 2 (alpha_pos, alpha_neg: the rate of a positive and of a
    non-positive prediction error). ``derivatives`` False: (drift, None, None), Q alone."""
    N, T = cues.shape
    if not derivatives:
        Q = np.full((N, 3, 2), float(q0))
        rows = np.arange(N)
        dq = np.empty((N, T))
        for t in range(T):
            c, r, m = cues[:, t], resp[:, t], valid[:, t]
            dq[:, t] = Q[rows, c, 1] - Q[rows, c, 0]
            q = Q[rows, c, r]
            pe = fb[:, t] - q
            rate = (rates[:, 0] if rates.shape[1] == 1
                    else np.where(pe > 0, rates[:, 0], rates[:, 1])) * m
            Q[rows, c, r] = q + rate * pe
        return v[:, None] * dq, None, None
    R = rates.shape[1]
    Q = np.full((N, 3, 2), float(q0))
    dQ = np.zeros((N, 3, 2, R))
    d2Q = np.zeros((N, 3, 2, R, R))
    rows = np.arange(N)
    dq = np.empty((N, T))
    dqj = np.empty((N, T, R))
    dqij = np.empty((N, T, R, R))
    eye = np.eye(R)
    for t in range(T):
        c, r, m = cues[:, t], resp[:, t], valid[:, t]
        dq[:, t] = Q[rows, c, 1] - Q[rows, c, 0]
        dqj[:, t] = dQ[rows, c, 1] - dQ[rows, c, 0]
        dqij[:, t] = d2Q[rows, c, 1] - d2Q[rows, c, 0]
        q, g, h = Q[rows, c, r], dQ[rows, c, r], d2Q[rows, c, r]
        pe = fb[:, t] - q
        k = np.zeros(N, dtype=np.int64) if R == 1 else np.where(pe > 0, 0, 1)
        e = eye[k] * m[:, None]
        rate = rates[rows, k] * m
        Q[rows, c, r] = q + rate * pe
        dQ[rows, c, r] = (1 - rate)[:, None] * g + e * pe[:, None]
        d2Q[rows, c, r] = ((1 - rate)[:, None, None] * h - e[:, :, None] * g[:, None, :]
                           - e[:, None, :] * g[:, :, None])
    P = 1 + R
    D = np.empty((N, T, P))
    D[..., 0] = dq
    D[..., 1:] = v[:, None, None] * dqj
    D2 = np.zeros((N, T, P, P))
    D2[..., 0, 1:] = dqj
    D2[..., 1:, 0] = dqj
    D2[..., 1:, 1:] = v[:, None, None, None] * dqij
    return v[:, None] * dq, D, D2


def _logaddexp(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """log(e^x + e^y) with a detached shift: the same value and derivatives of every order as
    torch.logaddexp, whose second derivative is inf / inf = NaN when one term is e^-30000."""
    m = torch.maximum(x, y).detach()
    return m + torch.log(torch.exp(x - m) + torch.exp(y - m))


def trial_parts(x: list, rt, upper, has_rt, mask, log_u: float):
    """(choice, joint) (N, T) log-likelihoods of each trial from x = [drift, a, t0, p] (N, T)
    (broadcasting): choice = log[(1 - p) P(c) + p / 2] (W6), joint = log[(1 - p) f(t, c) + p
    e^log_u] (Eq. D1) where the trial has an RT, else the choice's; 0 on padding."""
    drift, a, t0, p = x
    log_keep, log_p = torch.log1p(-p), torch.log(p)
    lp_c = torch.where(upper, log_prob_upper(drift, a), log_prob_upper(-drift, a))
    choice = _logaddexp(log_keep + lp_c, log_p + math.log(0.5))
    # an RT at or before t0 is the contaminant's alone (no -inf inside the sum)
    ok = rt > t0
    wf = wfpt_logpdf(torch.where(ok, rt, t0 + 1.0), drift, a, 0.5, t0, upper)
    junk = log_p + log_u
    joint = torch.where(ok, _logaddexp(log_keep + wf, junk), junk + torch.zeros_like(wf))
    zero = torch.zeros_like(choice)
    choice = torch.where(mask, choice, zero)
    return choice, torch.where(has_rt, joint, choice)


def trial_terms(x: list, rt, upper, has_rt, mask, log_u: float) -> torch.Tensor:
    """(N, T) joint log-likelihood of each trial (:func:`trial_parts`)."""
    return trial_parts(x, rt, upper, has_rt, mask, log_u)[1]


def _mixture(ell, grad, H, log_keep, log_other):
    """J = log(e^{log_keep + ℓ} + e^{log_other}) and its derivatives from ℓ's: with the weight
    r = e^{log_keep + ℓ - J}, ∇J = r ∇ℓ and ∇²J = r ∇²ℓ + r (1 - r) ∇ℓ ∇ℓᵀ."""
    J = _logaddexp(log_keep + ell, log_other)
    r = torch.exp(log_keep + ell - J)
    gJ = r[..., None] * grad
    HJ = r[..., None, None] * H + (r * (1 - r))[..., None, None] * grad[..., :, None] * \
        grad[..., None, :]
    return J, gJ, HJ


def closed_form_terms(drift, a, t0, p: float, d) -> tuple:
    """(L (N, T), ∇L (N, T, 3), ∇²L (N, T, 3, 3)) in x = (drift, a, t0), fixed p_outlier, in
    closed form: W1's derivatives (wfpt_derivatives) on the trials with an RT after t0, W6's
    (log sigmoid(±drift a)) on the choice-only ones, each through its mixture (Eq. D1)."""
    log_keep, log_p = math.log1p(-p), (math.log(p) if p > 0 else -math.inf)
    ok = d.has_rt & (d.rt > t0)
    ell, g, H = wfpt_derivatives(torch.where(ok, d.rt, t0 + 1.0), drift, a, t0, d.upper)
    g, H = torch.stack(g, -1), torch.stack([torch.stack(row, -1) for row in H], -2)
    J, gJ, HJ = _mixture(ell, g, H, log_keep, torch.full_like(ell, log_p + d.log_u))
    sp = torch.where(d.upper, 1.0, -1.0).to(torch.float64)        # the choice-only trials
    kappa = sp * drift * a
    sig = torch.sigmoid(kappa)
    lpc = torch.nn.functional.logsigmoid(kappa)
    zero = torch.zeros_like(drift)
    gc = torch.stack([(1 - sig) * sp * a, (1 - sig) * sp * drift, zero], -1)
    c_dd = -sig * (1 - sig) * a ** 2
    c_da = (1 - sig) * sp - sig * (1 - sig) * a * drift
    c_aa = -sig * (1 - sig) * drift ** 2
    Hc = torch.stack([torch.stack([c_dd, c_da, zero], -1), torch.stack([c_da, c_aa, zero], -1),
                      torch.stack([zero, zero, zero], -1)], -2)
    C, gC, HC = _mixture(lpc, gc, Hc, log_keep, torch.full_like(lpc, log_p + math.log(0.5)))
    junk = torch.full_like(J, log_p + d.log_u)
    choice_only = d.mask & ~d.has_rt
    L = torch.where(ok, J, torch.where(d.has_rt, junk, torch.where(choice_only, C, zero)))
    gL = torch.where(ok[..., None], gJ, torch.where(choice_only[..., None], gC, 0.0))
    HL = torch.where(ok[..., None, None], HJ, torch.where(choice_only[..., None, None], HC, 0.0))
    return L, gL, HL


class _Data:
    """The per-row arrays of a fit (rows = agent_subject)."""

    def __init__(self, model, data, agent, trial_mask):
        model.check_data(data)
        self.agent = agent
        self.cues = data.cues.numpy()[agent]
        self.resp = data.responses.numpy()[agent]
        self.fb = data.outcomes.to(torch.float64).numpy()[agent]
        self.valid = data.mask.numpy()[agent].astype(np.float64)
        count = data.mask[agent] if trial_mask is None else data.mask[agent] & trial_mask[agent]
        self.count = count.to(torch.float64)
        self.mask = data.mask[agent]
        self.has_rt = data.has_rt[agent]
        rt = data.rt[agent] if data.rt is not None else torch.ones(self.mask.shape)
        self.rt = torch.where(self.has_rt, rt, torch.ones_like(rt)).to(torch.float64)
        self.upper = data.responses[agent] == 1
        self.q0 = 0.5 if data.q_init is None else data.q_init
        self.log_u = model.log_contaminant(data)

    def rows(self, r):
        """The same arrays for the rows r (indices into agent)."""
        out = object.__new__(_Data)
        for k, val in vars(self).items():
            out.__dict__[k] = val[r] if isinstance(val, (np.ndarray, torch.Tensor)) else val
        return out


def _drift(model, nat: dict, d: _Data, derivatives: bool = True):
    """(drift, D, D2, names P) as torch tensors for the rows of d (the model's
    ``drift_derivatives``; D, D2 None without ``derivatives``)."""
    out = model.drift_derivatives(nat, d.cues, d.resp, d.fb, d.valid, d.q0, derivatives)
    return tuple(None if z is None else torch.from_numpy(np.ascontiguousarray(z))
                 for z in out[:3]) + (out[3],)


def _x_inputs(model, nat, drift, shape):
    a = torch.from_numpy(nat["a"])[:, None].expand(shape)
    t0 = torch.from_numpy(nat["t0"])[:, None].expand(shape)
    p = (torch.from_numpy(nat["p_outlier"]) if model.fit_outlier
         else torch.full((shape[0],), model.p_outlier, dtype=torch.float64))[:, None].expand(shape)
    return [drift, a, t0, p]


def rt_grad_factory(model, data, agent_subject, trial_mask=None, chunk: int = 4000):
    """A ``grad_fn`` for fit_ml with ``hessian(theta) -> (ll, g, H)`` on θ and a forward-only
    ``loglik(theta (..., B, k))`` (in chunks of ``chunk`` rows, for the iBIC's samples)."""
    agent = np.asarray(torch.as_tensor(agent_subject, dtype=torch.long))
    full = _Data(model, data, agent, trial_mask)
    names = model.names
    k = len(names)

    def natural(theta_np):
        out = {n: transform_derivatives(model.dims[n], theta_np[:, j])
               for j, n in enumerate(names)}
        return ({n: o[0] for n, o in out.items()}, np.stack([out[n][1] for n in names], 1),
                np.stack([out[n][2] for n in names], 1))

    def hessian(theta: torch.Tensor):
        th = theta.detach().numpy()
        if th.shape[0] != agent.shape[0]:
            raise ValueError("rt grad_fn: theta rows must match agent_subject")
        nat, d1, d2 = natural(th)
        drift, D, D2, p_names = _drift(model, nat, full)
        if model.fit_outlier:   # autograd on the batch for the fitted weight
            x = [z.clone().requires_grad_(True) for z in _x_inputs(model, nat, drift,
                                                                    drift.shape)]
            L = trial_terms(x, full.rt, full.upper, full.has_rt, full.mask, full.log_u)
            g = torch.autograd.grad(L.sum(), x, create_graph=True)
            Hx = torch.stack([torch.stack(torch.autograd.grad(g[i].sum(), x, retain_graph=True),
                                          -1) for i in range(4)], -2).detach()
            gx = torch.stack([gi.detach() for gi in g], -1)
            L, n_x = L.detach(), 4
        else:
            a, t0 = (torch.from_numpy(nat[n])[:, None].expand(drift.shape) for n in ("a", "t0"))
            L, gx, Hx = closed_form_terms(drift, a, t0, model.p_outlier, full)
            n_x = 3
        L, gx, Hx = (L * full.count, gx * full.count[..., None],
                     Hx * full.count[..., None, None])
        N, T = drift.shape
        J = torch.zeros(N, T, n_x, k, dtype=torch.float64)
        for j, n in enumerate(names):
            if n in p_names:
                J[..., 0, j] = D[..., p_names.index(n)]
            else:
                J[..., {"a": 1, "t0": 2, "p_outlier": 3}[n], j] = 1.0
        idx = [names.index(n) for n in p_names]
        D2k = torch.zeros(N, T, k, k, dtype=torch.float64)
        for i, ni in enumerate(idx):
            for j, nj in enumerate(idx):
                D2k[..., ni, nj] = D2[..., i, j]
        G = torch.einsum("ntx,ntxk->nk", gx, J)
        H = (torch.einsum("ntxk,ntxy,ntyl->nkl", J, Hx, J)
             + torch.einsum("nt,ntkl->nkl", gx[..., 0], D2k))
        d1t, d2t = torch.from_numpy(d1), torch.from_numpy(d2)
        Gt = G * d1t
        Ht = H * d1t[:, :, None] * d1t[:, None, :] + torch.diag_embed(G * d2t)
        return L.sum(1), Gt, Ht

    def loglik(theta: torch.Tensor):
        lead = theta.shape[:-2]
        th = theta.detach().reshape(-1, k).numpy()
        reps = th.shape[0] // agent.shape[0]
        rows = np.tile(np.arange(agent.shape[0]), reps)
        out = []
        for i in range(0, th.shape[0], chunk):
            d = full.rows(rows[i:i + chunk])
            nat, _, _ = natural(th[i:i + chunk])
            drift = _drift(model, nat, d, derivatives=False)[0]
            with torch.no_grad():
                L = trial_terms(_x_inputs(model, nat, drift, drift.shape), d.rt, d.upper,
                                d.has_rt, d.mask, d.log_u) * d.count
            out.append(L.sum(1))
        return torch.cat(out).reshape(*lead, -1)

    grad_fn = stacked_grad_fn(hessian, agent.shape[0])
    grad_fn.loglik = loglik
    return grad_fn
