"""Closed-form log-likelihood, gradient and Hessian of the delta-rule models (``rw``, ``rw2``,
``gng``) in one numpy pass: the fast ``grad_fn`` of :mod:`zltorch.fit.inference.ml`.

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

and the chain rule to θ through the Dimension transforms (linear or log scale). The gng model
(:class:`~zltorch.fit.models.GNG`) carries the same forward-mode derivatives of its three tables
(Q_go, Q_nogo, V) with respect to u = (ep, rhoRew, rhoPun): for x <- (1 - ep) x + ep r with
r = rho_k o,

    x_u <- (1 - ep) x_u + e_ep (r - x) + ep r_u,    r_u = o e_k
    x_uv <- (1 - ep) x_uv + e_ep (r_v - x_v)ᵀ + (r_u - x_u) e_epᵀ

and the choice rule p = (1 - xi) sigmoid(w) + xi / 2, w = Q_go - Q_nogo + b + pi V, by the chain
rule of log p (go) or log (1 - p) (no-go). Checked against autograd in tests/test_models.py.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["delta_rule_derivatives", "gng_derivatives", "delta_rule_loglik", "gng_loglik",
           "fast_grad_factory", "gng_grad_factory", "transform_derivatives"]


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
    one pass (used by :func:`zltorch.fit.inference.ml.fit_ml` instead of central differences)."""
    agent, resp, cues, outc, valid, count = _prepare(data, agent_subject, trial_mask)
    names = model.names
    rate_names = [nm for nm in names if nm != "beta"]
    if rate_names == ["alpha"]:
        rate_index = np.zeros_like(resp)
    elif rate_names == ["alpha_win", "alpha_loss"]:
        rate_index = np.where(outc > 0, 0, 1)
    else:
        raise ValueError(f"fast_grad_factory: model {model.name!r} is not rw or rw2")
    order = [names.index(nm) for nm in rate_names] + [names.index("beta")]
    return _wrap(model, agent, order, lambda nat: delta_rule_derivatives(
        nat[:, :-1], nat[:, -1], rate_index, resp, cues, outc, valid, count, data.n_cues,
        data.n_responses), lambda nat, r: delta_rule_loglik(
        nat[:, :-1], nat[:, -1], rate_index[r], resp[r], cues[r], outc[r], valid[r], count[r],
        data.n_cues, data.n_responses))


def gng_derivatives(nat: np.ndarray, responses, cues, outcomes, valid, count):
    """ll (B,), gradient (B, 6), Hessian (B, 6, 6) of gng_m4 in the natural parameters
    nat (B, 6) = (xi, ep, b, pi, rhoRew, rhoPun)."""
    B, T = responses.shape
    xi, ep, b, pi, rr, rp = (nat[:, i] for i in range(6))
    C = 4
    X = np.zeros((B, 3, C))  # Q_go, Q_nogo, V per cue
    X1 = np.zeros((B, 3, C, 3))  # d / d(ep, rhoRew, rhoPun)
    X2 = np.zeros((B, 3, C, 3, 3))
    U = np.array([1, 4, 5])  # u -> natural index
    ll = np.zeros(B)
    G = np.zeros((B, 6))
    H = np.zeros((B, 6, 6))
    bi = np.arange(B)
    e_ep = np.array([1.0, 0.0, 0.0])
    comb = np.array([1.0, -1.0, 0.0])  # w = Q_go - Q_nogo + pi V + b
    for t in range(T):
        c, y, o = cues[:, t], responses[:, t], outcomes[:, t]
        x, x1, x2 = X[bi, :, c], X1[bi, :, c], X2[bi, :, c]  # (B, 3), (B, 3, 3), (B, 3, 3, 3)
        wc = comb[None, :] + np.stack([np.zeros(B), np.zeros(B), pi], 1)  # table weights
        w = (wc * x).sum(1) + b
        s = 1.0 / (1.0 + np.exp(-np.clip(w, -700, 700)))
        p = (1 - xi) * s + xi / 2
        dw = np.zeros((B, 6))
        dw[:, U] = np.einsum("bk,bku->bu", wc, x1)
        dw[:, 2] = 1.0
        dw[:, 3] = x[:, 2]
        d2w = np.zeros((B, 6, 6))
        d2w[:, U[:, None], U[None, :]] = np.einsum("bk,bkuv->buv", wc, x2)
        d2w[:, 3, U] = x1[:, 2]
        d2w[:, U, 3] = x1[:, 2]
        sw = s * (1 - s)
        p_w = (1 - xi) * sw
        dp = p_w[:, None] * dw
        dp[:, 0] += 0.5 - s
        d2p = (p_w * (1 - 2 * s))[:, None, None] * dw[:, :, None] * dw[:, None, :] \
            + p_w[:, None, None] * d2w
        d2p[:, 0, :] -= sw[:, None] * dw
        d2p[:, :, 0] -= sw[:, None] * dw
        sg = np.where(y == 1, 1.0, -1.0)
        py = np.where(y == 1, p, 1 - p)
        wt = count[:, t]
        ll += wt * np.log(py)
        G += (wt * sg / py)[:, None] * dp
        H += (wt * sg / py)[:, None, None] * d2p \
            - (wt / py ** 2)[:, None, None] * dp[:, :, None] * dp[:, None, :]
        # updates of the tables of the cue shown (real trials only): Q of the action, and V
        v = valid[:, t]
        go = (y == 1) * v
        gate = np.stack([go, v - go, v], 1)  # (B, 3)
        k = np.where(o >= 0, 1, 2)
        r = np.where(o >= 0, rr, rp) * o
        r_u = np.zeros((B, 3))
        r_u[bi, k] = o
        a = ep[:, None] * gate  # (B, 3) rate per table
        X[bi, :, c] = x + a * (r[:, None] - x)
        X1[bi, :, c] = ((1 - a)[:, :, None] * x1 + (gate * (r[:, None] - x))[:, :, None] * e_ep
                        + a[:, :, None] * r_u[:, None, :])
        diff = r_u[:, None, :] - x1  # (B, 3 tables, 3)
        sym = e_ep[None, None, :, None] * diff[:, :, None, :]
        sym = sym + sym.transpose(0, 1, 3, 2)
        X2[bi, :, c] = (1 - a)[:, :, None, None] * x2 + gate[:, :, None, None] * sym
    return ll, G, H


def delta_rule_loglik(rates, beta, rate_index, responses, cues, outcomes, valid, count,
                      n_cues, n_responses):
    """ll (B,) only (no derivatives) of the delta-rule softmax models: the fast forward pass."""
    B, T = responses.shape
    Q = np.zeros((B, n_cues, n_responses))
    ll = np.zeros(B)
    bi = np.arange(B)
    for t in range(T):
        c, a, o = cues[:, t], responses[:, t], outcomes[:, t]
        z = beta[:, None] * Q[bi, c]
        zmax = z.max(axis=1)
        ll += count[:, t] * (z[bi, a] - zmax - np.log(np.exp(z - zmax[:, None]).sum(axis=1)))
        qc = Q[bi, c, a]
        Q[bi, c, a] = qc + rates[bi, rate_index[:, t]] * valid[:, t] * (o - qc)
    return ll


def gng_loglik(nat, responses, cues, outcomes, valid, count):
    """ll (B,) only of gng_m4."""
    B, T = responses.shape
    xi, ep, b, pi, rr, rp = (nat[:, i] for i in range(6))
    X = np.zeros((B, 3, 4))
    ll = np.zeros(B)
    bi = np.arange(B)
    for t in range(T):
        c, y, o = cues[:, t], responses[:, t], outcomes[:, t]
        x = X[bi, :, c]
        w = x[:, 0] - x[:, 1] + b + pi * x[:, 2]
        p = (1 - xi) / (1.0 + np.exp(-np.clip(w, -700, 700))) + xi / 2
        ll += count[:, t] * np.log(np.where(y == 1, p, 1 - p))
        v = valid[:, t]
        go = (y == 1) * v
        gate = np.stack([go, v - go, v], 1)
        r = np.where(o >= 0, rr, rp) * o
        X[bi, :, c] = x + (ep[:, None] * gate) * (r[:, None] - x)
    return ll


def _prepare(data, agent_subject, trial_mask):
    agent = np.asarray(torch.as_tensor(agent_subject, dtype=torch.long))
    resp = data.responses.numpy()[agent]
    cues = data.cues.numpy()[agent]
    outc = data.outcomes.to(torch.float64).numpy()[agent]
    valid = data.mask.numpy()[agent].astype(np.float64)
    count = valid if trial_mask is None else valid * trial_mask.numpy()[agent]
    return agent, resp, cues, outc, valid, count


def _wrap(model, agent, order, natural_fn, natural_ll=None):
    """grad_fn with a ``hessian`` attribute from natural_fn(nat (B, n)) -> (ll, G, H) in the
    natural parameters listed in ``order`` (indices into model.names), and a ``loglik(theta
    (..., B, k)) -> (..., B)`` attribute from natural_ll(nat, rows) (rows: indices into agent)."""
    names = model.names

    def loglik(theta: torch.Tensor):
        lead, k = theta.shape[:-2], theta.shape[-1]
        th = theta.detach().reshape(-1, k).numpy()
        reps = th.shape[0] // agent.shape[0]
        nat = np.stack([transform_derivatives(model.dims[names[j]], th[:, j])[0] for j in order], 1)
        rows = np.tile(np.arange(agent.shape[0]), reps)
        return torch.from_numpy(natural_ll(nat, rows)).reshape(*lead, -1)

    def hessian(theta: torch.Tensor):
        th = theta.detach().numpy()
        if th.shape[0] != agent.shape[0]:
            raise ValueError("closed-form grad_fn: theta rows must match agent_subject")
        out = [transform_derivatives(model.dims[names[j]], th[:, j]) for j in order]
        vals, d1, d2 = (np.stack([o[i] for o in out], 1) for i in range(3))
        ll, G, H = natural_fn(vals)
        Gt = G * d1
        Ht = H * d1[:, :, None] * d1[:, None, :] + np.einsum("bn,nm->bnm", G * d2,
                                                               np.eye(len(order)))
        inv = np.argsort(order)  # back to the model's parameter order
        return (torch.from_numpy(ll), torch.from_numpy(Gt[:, inv]),
                torch.from_numpy(Ht[:, inv][:, :, inv]))

    grad_fn = stacked_grad_fn(hessian, agent.shape[0])
    if natural_ll is not None:
        grad_fn.loglik = loglik
    return grad_fn


def stacked_grad_fn(hessian, n_agents: int):
    """The ``grad_fn`` of the fitters from a per-batch ``hessian(theta (n_agents, k)) -> (ll,
    G, H)``: theta (..., n_agents, k) of any leading shape (starts x agents) is scored block by
    block; returns (ll (...), G (..., k)), with ``grad_fn.hessian`` the per-batch function."""
    def grad_fn(theta: torch.Tensor):
        lead, k = theta.shape[:-2], theta.shape[-1]
        th = theta.reshape(-1, k)
        n = n_agents
        outs = [hessian(th[i * n:(i + 1) * n]) for i in range(th.shape[0] // n)]
        return (torch.cat([o[0] for o in outs]).reshape(*lead, -1),
                torch.cat([o[1] for o in outs]).reshape(*lead, -1, k))

    grad_fn.hessian = hessian
    return grad_fn


def gng_grad_factory(model, data, agent_subject, trial_mask=None):
    """A ``grad_fn`` (with ``hessian``) for the gng model, in closed form."""
    agent, resp, cues, outc, valid, count = _prepare(data, agent_subject, trial_mask)
    order = [model.names.index(n) for n in ("xi", "ep", "b", "pi", "rhoRew", "rhoPun")]
    return _wrap(model, agent, order,
                 lambda nat: gng_derivatives(nat, resp, cues, outc, valid, count),
                 lambda nat, r: gng_loglik(nat, resp[r], cues[r], outc[r], valid[r], count[r]))
