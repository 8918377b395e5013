"""Closed-form log-likelihood, gradient and Hessian of the delta-rule softmax models (``rw``,
``rw2``) in one numpy pass: the fast ``grad_fn`` of :mod:`zltorch.fit.ml`.

The cost of a fit is dominated by per-operation overhead of the Python trial loop, not by the
batch size, so this pass does in numpy (about 1 µs per operation, against about 10 µs for a
torch operation with autograd) what autograd + central differences do in torch: forward-mode
first and second derivatives of Q with respect to the learning rates, carried through the trial
loop. For a trial with cue c, choice a, outcome o and rate index k (the rate used on that
trial), with r = (rates..., beta) and q = Q(c, .):

    z = beta q,  dz/d rate = beta dq/d rate,  dz/d beta = q,  d2z/d rate d beta = dq/d rate,
    d2z/d rate2 = beta d2q/d rate2,  d2z/d beta2 = 0
    d log p_a = dz_a - E_p[dz];   d2 log p_a = d2z_a - E_p[d2z] - Cov_p[dz]
    Q(c, a) <- Q + alpha_k (o - Q):   dQ_j <- (1 - alpha_k) dQ_j + [j = k] (o - Q)
    d2Q_ij <- (1 - alpha_k) d2Q_ij - [i = k] dQ_j - [j = k] dQ_i   (old dQ on the right)

and the chain rule to θ through the Dimension transforms (linear or log scale). Checked against
autograd in tests/test_models.py.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["delta_rule_derivatives", "fast_grad_factory", "transform_derivatives"]


def transform_derivatives(dim, theta: np.ndarray):
    """(value, d value / d θ, d2 value / d θ2) of a Dimension's scaled-sigmoid transform."""
    a, b = dim._ends()
    s = 1.0 / (1.0 + np.exp(-theta))
    w = b - a
    d1 = w * s * (1 - s)
    d2 = d1 * (1 - 2 * s)
    if dim.scale == "linear":
        return a + w * s, d1, d2
    if dim.scale == "log":
        v = np.exp(a + w * s)
        return v, v * d1, v * (d1 * d1 + d2)
    raise ValueError(f"{dim.name}: scale {dim.scale!r} has no closed-form derivatives")


def delta_rule_derivatives(rates: np.ndarray, beta: np.ndarray, rate_index: np.ndarray,
                           responses: np.ndarray, cues: np.ndarray, outcomes: np.ndarray,
                           valid: np.ndarray, count: np.ndarray, n_cues: int, n_responses: int):
    """ll (B,), gradient (B, n) and Hessian (B, n, n) in the natural parameters
    (rates (B, R)..., beta (B,)); rate_index (B, T) which rate each trial's update uses."""
    B, R = rates.shape
    T = responses.shape[1]
    n = R + 1
    A = n_responses
    Q = np.zeros((B, n_cues, A))
    dQ = np.zeros((B, n_cues, A, R))
    d2Q = np.zeros((B, n_cues, A, R, R))
    ll = np.zeros(B)
    G = np.zeros((B, n))
    H = np.zeros((B, n, n))
    bi = np.arange(B)
    eyeR = np.eye(R)
    bb = beta[:, None]
    for t in range(T):
        c, a, o = cues[:, t], responses[:, t], outcomes[:, t]
        q, qr, qrr = Q[bi, c], dQ[bi, c], d2Q[bi, c]  # (B, A), (B, A, R), (B, A, R, R)
        z = bb * q
        z = z - z.max(axis=1, keepdims=True)
        ez = np.exp(z)
        p = ez / ez.sum(axis=1, keepdims=True)
        logp = z[bi, a] - np.log(ez.sum(axis=1))
        Dz = np.concatenate([bb[:, :, None] * qr, q[:, :, None]], axis=2)  # (B, A, n)
        D2z = np.zeros((B, A, n, n))
        D2z[:, :, :R, :R] = beta[:, None, None, None] * qrr
        D2z[:, :, :R, R] = qr
        D2z[:, :, R, :R] = qr
        m = np.einsum("ba,ban->bn", p, Dz)
        g = Dz[bi, a] - m
        h = (D2z[bi, a] - np.einsum("ba,banm->bnm", p, D2z)
             - np.einsum("ba,ban,bam->bnm", p, Dz, Dz) + m[:, :, None] * m[:, None, :])
        w = count[:, t]
        ll += w * logp
        G += w[:, None] * g
        H += w[:, None, None] * h
        # delta-rule update of the chosen entry (real trials only)
        k = rate_index[:, t]
        alpha = rates[bi, k] * valid[:, t]
        qc, dqc, d2qc = q[bi, a], qr[bi, a], qrr[bi, a]  # (B,), (B, R), (B, R, R)
        e = eyeR[k] * valid[:, t, None]  # (B, R)
        pe = o - qc
        Q[bi, c, a] = qc + alpha * pe
        dQ[bi, c, a] = (1 - alpha)[:, None] * dqc + e * pe[:, None]
        d2Q[bi, c, a] = ((1 - alpha)[:, None, None] * d2qc - e[:, :, None] * dqc[:, None, :]
                         - dqc[:, :, None] * e[:, None, :])
    return ll, G, H


def fast_grad_factory(model, data, agent_subject, trial_mask=None):
    """A ``grad_fn`` for ``rw`` / ``rw2`` with a ``hessian`` attribute giving (ll, g, H) on θ in
    one pass (used by :func:`zltorch.fit.ml.fit_ml` instead of central differences)."""
    agent = np.asarray(torch.as_tensor(agent_subject, dtype=torch.long))
    resp = data.responses.numpy()[agent]
    cues = data.cues.numpy()[agent]
    outc = data.outcomes.to(torch.float64).numpy()[agent]
    valid = data.mask.numpy()[agent].astype(np.float64)
    count = valid if trial_mask is None else valid * trial_mask.numpy()[agent]
    names = model.names
    rate_names = [nm for nm in names if nm != "beta"]
    if rate_names == ["alpha"]:
        rate_index = np.zeros_like(resp)
    elif rate_names == ["alpha_win", "alpha_loss"]:
        rate_index = np.where(outc > 0, 0, 1)
    else:
        raise ValueError(f"fast_grad_factory: model {model.name!r} is not rw or rw2")
    order = [names.index(nm) for nm in rate_names] + [names.index("beta")]

    def hessian(theta: torch.Tensor):
        th = theta.detach().numpy()
        B = th.shape[0]
        if B != agent.shape[0]:
            raise ValueError("fast_grad_factory: theta rows must match agent_subject")
        vals, d1, d2 = [], [], []
        for j in order:
            v, a1, a2 = transform_derivatives(model.dims[names[j]], th[:, j])
            vals.append(v)
            d1.append(a1)
            d2.append(a2)
        vals, d1, d2 = np.stack(vals, 1), np.stack(d1, 1), np.stack(d2, 1)
        ll, G, H = delta_rule_derivatives(vals[:, :-1], vals[:, -1], rate_index, resp, cues, outc,
                                          valid, count, data.n_cues, data.n_responses)
        Gt = G * d1
        Ht = H * d1[:, :, None] * d1[:, None, :] + np.einsum("bn,nm->bnm", G * d2, np.eye(len(order)))
        inv = np.argsort(order)  # back to the model's parameter order
        Gt = Gt[:, inv]
        Ht = Ht[:, inv][:, :, inv]
        return (torch.from_numpy(ll), torch.from_numpy(Gt), torch.from_numpy(Ht))

    def grad_fn(theta: torch.Tensor):
        lead = theta.shape[:-2]
        th = theta.reshape(-1, theta.shape[-1])
        reps = th.shape[0] // agent.shape[0]
        outs = [hessian(th[i * agent.shape[0]:(i + 1) * agent.shape[0]]) for i in range(reps)]
        ll = torch.cat([o[0] for o in outs]).reshape(*lead, -1)
        g = torch.cat([o[1] for o in outs]).reshape(*lead, -1, theta.shape[-1])
        return ll, g

    grad_fn.hessian = hessian
    return grad_fn
