"""Rescorla-Wagner with softmax choice: the standard 2-parameter baseline for choice data.

The model every fit of the operant network to human choices is compared against (e.g. hBayesDM's
``bandit2arm_delta``; Ahn, Haines & Zhang 2017). For subject s on trial t with cue c_t:

    (RW1)  P(response = j) = softmax_j(beta * Q_t(c_t, .))           beta > 0, inverse temperature
    (RW2)  Q_{t+1}(c_t, a_t) = Q_t(c_t, a_t) + alpha * (o_t - Q_t(c_t, a_t))   alpha in (0, 1)

Q starts at 0; only the chosen response (of the cue shown) is updated. Without a cue column every
trial has cue 0 and this is the plain bandit model.

Everything is vectorised over subjects (and over optimisation starts, as leading dims); only the
trials are a Python loop. The log-likelihood is differentiable in alpha and beta.

Fitting (``fit_rw``) is maximum likelihood per subject, all subjects and starts in one batch, by
the generic :func:`zltorch.fit.inference.ml.fit_ml` on the model ``rw`` of :mod:`zltorch.fit.models`
with its closed-form gradient and Hessian (:mod:`zltorch.fit.models.closed_form`): a batched damped
Newton method in which each (start, subject) accepts or rejects its own steps and stops on its own.
"""

from __future__ import annotations

import math

import torch

from zltorch.fit.data.choices import ChoiceData, choice_data_from_tensors

__all__ = ["rw_loglik", "fit_rw", "split_trials", "heldout_loglik", "simulate_rw"]

# The ranges of the fitted parameters (zltorch.fit.models.RW): alpha in [4.5e-5, 1 - 4.5e-5],
# beta in [1e-3, 100]. Without them a subject who always repeats one response drives beta to
# infinity.
LOGIT_ALPHA_BOUNDS = (-10.0, 10.0)
LOG_BETA_BOUNDS = (math.log(1e-3), math.log(100.0))


def rw_loglik(alpha, beta, data: ChoiceData,
              trial_mask: torch.Tensor | None = None) -> torch.Tensor:
    """Log-likelihood of each subject's responses under RW + softmax (Eqs. RW1-RW2).

    alpha, beta: tensors broadcastable to (..., S) (e.g. (S,) or (K, S) for K starts), or floats.
    trial_mask (S, T) bool: trials whose likelihood is counted (default: all real trials). Trials
    outside it still update Q: the subject saw them. Returns (..., S), in the dtype of alpha/beta.

    >>> d = choice_data_from_tensors(torch.tensor([[0, 1]]), torch.tensor([[1.0, -1.0]]), 2)
    >>> rw_loglik(torch.tensor([0.5]), torch.tensor([1.0]), d)   # ln 0.5 + ln(1/(1+e^0.5))
    tensor([-1.6672])
    """
    alpha = torch.as_tensor(alpha)
    beta = torch.as_tensor(beta)
    dt = alpha.dtype if alpha.is_floating_point() else torch.get_default_dtype()
    alpha, beta = torch.broadcast_tensors(alpha.to(dt), beta.to(dt))
    S, T = data.responses.shape
    if alpha.shape[-1:] != (S,) and alpha.dim() > 0:
        raise ValueError(f"alpha/beta have shape {tuple(alpha.shape)}; the last dim must be S={S}")
    lead = alpha.shape[:-1]
    A, C = data.n_responses, data.n_cues
    valid = data.mask
    count = valid if trial_mask is None else (valid & trial_mask.bool())
    outcomes = data.outcomes.to(dt)
    onehot_a = torch.nn.functional.one_hot(data.responses, A).to(dt)  # (S, T, A)
    onehot_c = torch.nn.functional.one_hot(data.cues, C).to(dt)  # (S, T, C)

    Q = torch.zeros(*lead, S, C, A, dtype=dt)  # (..., S, C, A)
    ll = torch.zeros(*lead, S, dtype=dt)
    a_ = alpha[..., None]  # (..., S, 1)
    b_ = beta[..., None]
    for t in range(T):
        oc, oa = onehot_c[:, t], onehot_a[:, t]  # (S, C), (S, A)
        q_cue = (Q * oc[..., None]).sum(dim=-2)  # (..., S, A) values of the cue shown
        # Eq. RW1: softmax choice
        logp = torch.log_softmax(b_ * q_cue, dim=-1)  # (..., S, A)
        ll = ll + count[:, t].to(dt) * (logp * oa).sum(dim=-1)
        # Eq. RW2: delta rule on the chosen response of the cue shown, real trials only
        q_chosen = (q_cue * oa).sum(dim=-1, keepdim=True)  # (..., S, 1)
        step = a_ * (outcomes[:, t, None] - q_chosen) * valid[:, t, None].to(dt)  # (..., S, 1)
        Q = Q + step[..., None] * oc[..., :, None] * oa[..., None, :]
    return ll


def _old_starts(n_starts: int, S: int, g: torch.Generator,
                dtype) -> tuple[torch.Tensor, torch.Tensor]:
    """The starts of fit_rw since its first version: logit alpha ~ U(-3, 3), log beta ~
    U(log 0.2, log 20) (same draws from the same generator)."""
    u = torch.rand(n_starts, S, 2, generator=g, dtype=dtype)
    alpha = torch.sigmoid(-3.0 + 6.0 * u[..., 0])
    beta = torch.exp(math.log(0.2) + (math.log(20.0) - math.log(0.2)) * u[..., 1])
    return alpha, beta


def fit_rw(
    data: ChoiceData,
    n_starts: int = 10,
    seed: int = 0,
    generator: torch.Generator | None = None,
    train_mask: torch.Tensor | None = None,
    max_iter: int = 100,
    tol: float = 1e-6,
    dtype: torch.dtype = torch.float64,
) -> dict:
    """Maximum-likelihood alpha, beta per subject; all subjects x starts optimised in one batch.

    Starts: logit alpha ~ U(-3, 3), log beta ~ U(log 0.2, log 20), drawn from ``generator`` (or
    ``torch.Generator().manual_seed(seed)``). The fit is :func:`zltorch.fit.inference.ml.fit_ml`
    with the model ``rw`` (zltorch.fit.models.RW: alpha in (0, 1), beta in (1e-3, 100) on a log
    scale) and its closed-form gradient and Hessian (zltorch.fit.models.closed_form): each (start,
    subject) runs damped Newton on its own and stops on its own; the best start per subject is kept.
    train_mask (S, T) bool: trials whose likelihood is fitted (see ``split_trials``). ``tol`` is
    kept for compatibility (the stop rules are those of ``newton_minimize``).

    Returns a dict of (S,) tensors ``alpha, beta, loglik, aic, bic, n_trials, at_bound`` plus
    ``k = 2``, ``subjects``, ``n_iter``, ``se_alpha``, ``se_beta`` (delta method from the
    Hessian; NaN where it is not positive definite), ``flags`` (HessianFlag list) and ``fit``
    (the FitResult); AIC = 2k - 2 logL, BIC = k ln n - 2 logL with n the number of trials fitted
    for that subject.

    >>> fit = fit_rw(load_choices(path), n_starts=10, seed=0)     # doctest: +SKIP
    >>> fit["alpha"].shape                                         # doctest: +SKIP
    torch.Size([20])
    """
    from ..models.delta_rule import RW
    from .ml import fit_ml

    if n_starts < 1:
        raise ValueError(f"n_starts={n_starts!r} must be >= 1")
    g = generator if generator is not None else torch.Generator().manual_seed(seed)
    model = RW()
    alpha0, beta0 = _old_starts(n_starts, data.n_subjects, g, dtype)
    starts = model.values_to_theta({"alpha": alpha0, "beta": beta0}, dtype)
    fit = fit_ml(model, data, starts=starts, train_mask=train_mask, max_iter=max_iter, dtype=dtype)
    k = 2
    return {
        "alpha": fit.values["alpha"],
        "beta": fit.values["beta"],
        "loglik": fit.loglik,
        "aic": fit.aic,
        "bic": fit.bic,
        "n_trials": fit.n_trials,
        "at_bound": fit.at_bound.any(-1),
        "k": k,
        "subjects": list(data.subjects),
        "n_iter": fit.n_iter,
        "se_alpha": fit.se["alpha"],
        "se_beta": fit.se["beta"],
        "flags": fit.flags,
        "fit": fit,
        "all_loglik": fit.all_loglik,  # (K, S), every start, for checking that starts agree
        "all_theta": fit.all_theta,  # (K, S, 2) θ of every start (zltorch.fit.models.RW dims)
    }


def split_trials(data: ChoiceData, holdout: str = "last",
                 frac: float = 0.2) -> tuple[torch.Tensor, torch.Tensor]:
    """Split each subject's real trials into (train_mask, test_mask), both (S, T) bool.

    holdout="last": the last round(frac * n_s) trials of each subject (at least 1, at most n_s - 1)
    are held out, the usual predictive test. holdout="odd": trials 1, 3, 5, ... (in each subject's
    order) are held out; ``frac`` is ignored.
    """
    valid = data.mask
    rank = torch.cumsum(valid.long(), dim=1) - 1  # (S, T) index among the subject's real trials
    n = valid.sum(dim=1, keepdim=True)  # (S, 1)
    if holdout == "last":
        if not 0.0 < frac < 1.0:
            raise ValueError(f"frac={frac!r} must lie in (0, 1)")
        n_test = torch.clamp(torch.round(frac * n.to(torch.float64)).long(), min=1)
        n_test = torch.minimum(n_test, (n - 1).clamp(min=0))
        test = valid & (rank >= n - n_test)
    elif holdout == "odd":
        test = valid & (rank % 2 == 1)
    else:
        raise ValueError(f"holdout={holdout!r} is unknown; expected 'last' or 'odd'")
    return valid & ~test, test


def heldout_loglik(fit_or_alpha, data: ChoiceData, test_mask: torch.Tensor,
                   beta=None) -> torch.Tensor:
    """(S,) log-likelihood of the held-out trials under fitted parameters.

    Pass the dict from ``fit_rw`` (or alpha and ``beta=``). Q is learned through every trial, train
    and test alike, as the subject experienced them; only the test trials are scored.
    """
    if isinstance(fit_or_alpha, dict):
        alpha, beta = fit_or_alpha["alpha"], fit_or_alpha["beta"]
    else:
        alpha = fit_or_alpha
        if beta is None:
            raise ValueError("beta is required when alpha is given directly")
    with torch.no_grad():
        return rw_loglik(alpha, beta, data, trial_mask=test_mask)


def simulate_rw(
    alpha,
    beta,
    reward_probs,
    n_trials: int,
    generator: torch.Generator | None = None,
    win: float = 1.0,
    loss: float = -1.0,
) -> ChoiceData:
    """Simulate RW + softmax subjects on a bandit (for parameter recovery).

    alpha, beta (S,); reward_probs: (A,), (S, A) or (n_trials, S, A), the probability that each
    response is rewarded (schedules with reversals use the last form). The outcome is ``win`` when
    rewarded and ``loss`` otherwise (+1 / -1 as in hBayesDM's bandit2arm). Returns ChoiceData.
    """
    alpha = torch.as_tensor(alpha, dtype=torch.float64)
    beta = torch.as_tensor(beta, dtype=torch.float64)
    S = alpha.shape[0]
    p = torch.as_tensor(reward_probs, dtype=torch.float64)
    if p.dim() == 1:
        p = p.expand(n_trials, S, -1)
    elif p.dim() == 2:
        p = p.expand(n_trials, -1, -1)
    if p.shape[:2] != (n_trials, S):
        raise ValueError(f"reward_probs of shape {tuple(p.shape)} do not fit "
                         f"n_trials={n_trials}, S={S}")
    A = p.shape[-1]
    Q = torch.zeros(S, A, dtype=torch.float64)
    resp = torch.zeros(S, n_trials, dtype=torch.long)
    out = torch.zeros(S, n_trials, dtype=torch.float64)
    s_idx = torch.arange(S)
    for t in range(n_trials):
        probs = torch.softmax(beta[:, None] * Q, dim=-1)  # (S, A)
        u = torch.rand(S, 1, generator=generator, dtype=torch.float64)
        a = (u > probs.cumsum(dim=-1)).sum(dim=-1).clamp(max=A - 1)  # inverse CDF, (S,)
        rewarded = torch.rand(S, generator=generator, dtype=torch.float64) < p[t, s_idx, a]
        o = torch.where(rewarded, win, loss).to(torch.float64)
        Q[s_idx, a] += alpha * (o - Q[s_idx, a])
        resp[:, t], out[:, t] = a, o
    return choice_data_from_tensors(resp, out, A, subjects=[f"sim{i}" for i in range(S)])
