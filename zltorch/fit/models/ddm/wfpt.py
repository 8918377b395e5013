"""The Wiener first-passage time density (Navarro & Fuss 2009, J Math Psychol 53:222-230), in
torch: batched, differentiable by autograd, computed in log space; and a slow per-trial
transcription in plain Python (:func:`wfpt_logpdf_loop`), the reference of the tests and the
benchmark. Equations W1-W5 are numbered in docs/fitting_rt.md.

A diffusion starts at w·a between 0 and a, drifts at v with unit noise (s = 1, HDDM's and
hBayesDM's scale) and ends at the first boundary it reaches; t0 is added. The density of
reaching the LOWER boundary at decision time τ = t - t0 is (W1)

    f(τ | v, a, w) = a^-2 exp(-v a w - v² τ / 2) f(τ / a² | 0, 1, w),

with the standard density f(u | 0, 1, w) by the large-time series (W2)

    f_L(u) = π Σ_{k=1}^{K} k exp(-k² π² u / 2) sin(k π w)

or the small-time series (W3)

    f_S(u) = (2 π u³)^{-1/2} Σ_{k=-⌊(K-1)/2⌋}^{⌈(K-1)/2⌉} (w + 2k) exp(-(w + 2k)² / (2u)),

whichever needs fewer terms for an absolute error ``err`` on f(u | 0, 1, w) (W4, W5: N&F's
bounds, :func:`n_terms`). The UPPER boundary is the lower one of the mirrored process:
v -> -v, w -> 1 - w.

In log space: W3's sum is written as exp(-w²/2u) times a sum whose k = 0 term is w and whose
other terms are below it, W2's as exp(-π²u/2) times a sum whose k = 1 term is sin(π w); so no
term under- or overflows where its series is used. The batch sums each series to the largest
number of terms any of its elements needs (more terms than an element needs only make it more
accurate). τ <= 0 has density 0 (log -inf, with a zero gradient).
"""

from __future__ import annotations

import math

import torch

__all__ = ["DEFAULT_ERR", "n_terms", "wfpt_logpdf", "wfpt_logpdf_loop", "prob_upper",
           "log_prob_upper", "log_std_derivatives", "wfpt_derivatives"]

#: Default absolute error on the standard density f(u | 0, 1, w).
DEFAULT_ERR = 1e-10


def n_terms(u: float, err: float) -> tuple[float, float]:
    """(K_S, K_L): the terms the small-time (W3) and large-time (W2) series need at standard time
    u for an error below ``err`` (N&F 2009, their bounds; W4, W5)."""
    # W5, large time
    if math.pi * u * err < 1:
        kl = math.sqrt(-2 * math.log(math.pi * u * err) / (math.pi ** 2 * u))
        kl = max(kl, 1 / (math.pi * math.sqrt(u)))
    else:
        kl = 1 / (math.pi * math.sqrt(u))
    # W4, small time
    if 2 * math.sqrt(2 * math.pi * u) * err < 1:
        ks = 2 + math.sqrt(-2 * u * math.log(2 * math.sqrt(2 * math.pi * u) * err))
        ks = max(ks, math.sqrt(u) + 1)
    else:
        ks = 2.0
    return ks, kl


def _n_terms_tensor(u: torch.Tensor, err: float) -> tuple[torch.Tensor, torch.Tensor]:
    """W4, W5 elementwise (no gradient): (K_S, K_L) for every u > 0."""
    with torch.no_grad():
        pu = math.pi * u * err
        kl = torch.sqrt((-2 * torch.log(pu.clamp(max=1 - 1e-16)) / (math.pi ** 2 * u)))
        floor_l = 1 / (math.pi * torch.sqrt(u))
        kl = torch.where(pu < 1, torch.maximum(kl, floor_l), floor_l)
        q = 2 * torch.sqrt(2 * math.pi * u) * err
        ks = 2 + torch.sqrt(-2 * u * torch.log(q.clamp(max=1 - 1e-16)))
        ks = torch.where(q < 1, torch.maximum(ks, torch.sqrt(u) + 1), torch.full_like(u, 2.0))
    return ks, kl


def _log_small(u: torch.Tensor, w: torch.Tensor, K: int) -> torch.Tensor:
    """log f_S(u | 0, 1, w) (W3) with K terms, factored around the k = 0 term."""
    k = torch.arange(-((K - 1) // 2), (K - 1) - (K - 1) // 2 + 1, dtype=u.dtype)
    wk = w[..., None] + 2 * k                                    # (..., K)
    expo = -(wk ** 2 - w[..., None] ** 2) / (2 * u[..., None])   # <= 0: k = 0 is the largest
    inner = (wk * torch.exp(expo)).sum(-1)
    inner = inner.clamp(min=1e-300)
    return -0.5 * math.log(2 * math.pi) - 1.5 * torch.log(u) - w ** 2 / (2 * u) + torch.log(inner)


def _log_large(u: torch.Tensor, w: torch.Tensor, K: int) -> torch.Tensor:
    """log f_L(u | 0, 1, w) (W2) with K terms, factored around the k = 1 term."""
    k = torch.arange(1, K + 1, dtype=u.dtype)
    expo = -(k ** 2 - 1) * math.pi ** 2 * u[..., None] / 2       # <= 0
    inner = (k * torch.exp(expo) * torch.sin(k * math.pi * w[..., None])).sum(-1)
    inner = inner.clamp(min=1e-300)
    return math.log(math.pi) - math.pi ** 2 * u / 2 + torch.log(inner)


def wfpt_logpdf(t, v, a, w=0.5, t0=0.0, upper=True, err: float = DEFAULT_ERR) -> torch.Tensor:
    """log density of reaching the upper (``upper`` True) or lower boundary at time ``t`` (s)
    (module docstring); every argument broadcasts (``upper`` a bool tensor too). Differentiable
    in v, a, w, t0 (and t)."""
    t, v, a, w, t0 = (torch.as_tensor(x, dtype=torch.float64) if not torch.is_tensor(x) else x
                      for x in (t, v, a, w, t0))
    t, v, a, w, t0, up = torch.broadcast_tensors(t, v, a, w, t0, torch.as_tensor(upper))
    up = up.bool()
    v_l = torch.where(up, -v, v)                 # the mirrored process for the upper boundary
    w_l = torch.where(up, 1 - w, w)
    tau = t - t0
    valid = tau > 0
    tau_safe = torch.where(valid, tau, torch.ones_like(tau))
    u = tau_safe / a ** 2
    ks, kl = _n_terms_tensor(u.detach(), err)
    small = ks < kl
    log_std = torch.zeros_like(u)
    for branch, K_all, series in ((small, ks, _log_small), (~small, kl, _log_large)):
        if bool(branch.any()):   # each series on its own elements only
            K = int(math.ceil(float(K_all[branch].max())))
            log_std = log_std.masked_scatter(branch, series(u[branch], w_l[branch], K))
    logp = -v_l * a * w_l - v_l ** 2 * tau_safe / 2 - 2 * torch.log(a) + log_std   # W1
    return torch.where(valid, logp, torch.full_like(logp, -math.inf))


def _std_series(u, w, K, small: bool):
    """(log of the common factor, T (..., K), d (..., K), d' (..., K)) of W3 or W2: the terms
    relative to the leading one, and each term's d log / du and d² log / du²."""
    if small:   # W3: T_k ∝ c_k u^-3/2 e^{-c_k² / 2u}
        k = torch.arange(-((K - 1) // 2), (K - 1) - (K - 1) // 2 + 1, dtype=u.dtype)
        c = w[..., None] + 2 * k
        b = c ** 2 / 2
        T = c * torch.exp(-(b - (w ** 2 / 2)[..., None]) / u[..., None])
        d = -1.5 / u[..., None] + b / u[..., None] ** 2
        dd = 1.5 / u[..., None] ** 2 - 2 * b / u[..., None] ** 3
        head = -0.5 * math.log(2 * math.pi) - 1.5 * torch.log(u) - w ** 2 / (2 * u)
    else:       # W2: T_k = k sin(k π w) e^{-k² π² u / 2}
        k = torch.arange(1, K + 1, dtype=u.dtype)
        T = k * torch.sin(k * math.pi * w[..., None]) * torch.exp(
            -(k ** 2 - 1) * math.pi ** 2 * u[..., None] / 2)
        d = (-(k ** 2) * math.pi ** 2 / 2).expand(T.shape)
        dd = torch.zeros_like(T)
        head = math.log(math.pi) - math.pi ** 2 * u / 2
    return head, T, d, dd


def log_std_derivatives(u: torch.Tensor, w: torch.Tensor, err: float = DEFAULT_ERR):
    """(g, g', g'') of g(u) = log f(u | 0, 1, w) (W2 / W3 termwise, no autograd): g' = Σ T d / Σ T
    and g'' = Σ T ((d - g')² + d') / Σ T, the form without cancellation."""
    ks, kl = _n_terms_tensor(u, err)
    small = ks < kl
    out = [torch.zeros_like(u) for _ in range(3)]
    for branch, K_all, is_small in ((small, ks, True), (~small, kl, False)):
        if bool(branch.any()):
            K = int(math.ceil(float(K_all[branch].max())))
            head, T, d, dd = _std_series(u[branch], w[branch], K, is_small)
            f = T.sum(-1).clamp(min=1e-300)
            g1 = (T * d).sum(-1) / f
            g2 = (T * ((d - g1[..., None]) ** 2 + dd)).sum(-1) / f
            for i, val in enumerate((head + torch.log(f), g1, g2)):
                out[i] = out[i].masked_scatter(branch, val)
    return tuple(out)


def wfpt_derivatives(t, v, a, t0, upper, err: float = DEFAULT_ERR):
    """log density ℓ (W1, w = 1/2) and its first (3,) and second (3, 3) derivatives in
    x = (v, a, t0), elementwise, in closed form (t > t0 everywhere): with s = -1 for the upper
    boundary (+1 lower), v_l = s v, τ = t - t0, u = τ / a²,
    ℓ = -v_l a/2 - v_l² τ/2 - 2 log a + g(u). Returns (ℓ, [ℓ_v, ℓ_a, ℓ_t0], H) as tensors."""
    s = torch.where(upper, -1.0, 1.0).to(torch.float64)
    v_l = s * v
    tau = t - t0
    u = tau / a ** 2
    w = torch.full_like(u, 0.5)
    g, g1, g2 = log_std_derivatives(u, w, err)
    ell = -v_l * a / 2 - v_l ** 2 * tau / 2 - 2 * torch.log(a) + g
    du_a, du_t0 = -2 * u / a, -1 / a ** 2
    grad = [s * (-a / 2 - v_l * tau),
            -v_l / 2 - 2 / a + g1 * du_a,
            v_l ** 2 / 2 + g1 * du_t0]
    h_vv = -tau
    h_va = -s / 2
    h_vt = s * v_l
    h_aa = 2 / a ** 2 + g2 * du_a ** 2 + g1 * 6 * u / a ** 2
    h_at = g2 * du_a * du_t0 + g1 * 2 / a ** 3
    h_tt = g2 * du_t0 ** 2
    H = [[h_vv, h_va, h_vt], [h_va, h_aa, h_at], [h_vt, h_at, h_tt]]
    return ell, grad, H


def log_prob_upper(v, a, w=0.5) -> torch.Tensor:
    """log P(upper boundary first) = log[(1 - e^{-2vaw}) / (1 - e^{-2va})] (the integral of W1
    over time for the upper boundary, W6; log sigmoid(v a) for w = 1/2): a choice-only trial's
    likelihood. Stable for either sign of v; near v = 0 its first-order expansion
    log w + v a (1 - w), so that the gradient there is right."""
    v, a, w = (torch.as_tensor(x, dtype=torch.float64) if not torch.is_tensor(x) else x
               for x in (v, a, w))
    v, a, w = torch.broadcast_tensors(v, a, w)
    x, y = 2 * v * a * w, 2 * v * a
    tiny = y.abs() < 1e-10
    y_s = torch.where(tiny, torch.ones_like(y), y)
    x_s = torch.where(tiny, w, x)
    pos = torch.log(-torch.expm1(-x_s.abs())) - torch.log(-torch.expm1(-y_s.abs()))
    val = torch.where(y_s > 0, pos, (y_s - x_s) + pos)   # e^{-x}(e^{x} - 1) form for v < 0
    return torch.where(tiny, torch.log(w) + v * a * (1 - w), val)


def prob_upper(v, a, w=0.5) -> torch.Tensor:
    return torch.exp(log_prob_upper(v, a, w))


def wfpt_logpdf_loop(t: float, v: float, a: float, w: float = 0.5, t0: float = 0.0,
                     upper: bool = True, err: float = DEFAULT_ERR) -> float:
    """One trial's log density by the same equations in plain Python, with each trial's own
    number of terms (N&F 2009's algorithm as published): the slow reference."""
    if upper:
        v, w = -v, 1 - w
    tau = t - t0
    if tau <= 0:
        return -math.inf
    u = tau / a ** 2
    ks, kl = n_terms(u, err)
    if ks < kl:   # W3
        K = int(math.ceil(ks))
        s = sum((w + 2 * k) * math.exp(-((w + 2 * k) ** 2) / (2 * u))
                for k in range(-((K - 1) // 2), (K - 1) - (K - 1) // 2 + 1))
        log_std = math.log(s) - 0.5 * math.log(2 * math.pi * u ** 3)
    else:         # W2
        K = int(math.ceil(kl))
        s = sum(k * math.exp(-k ** 2 * math.pi ** 2 * u / 2) * math.sin(k * math.pi * w)
                for k in range(1, K + 1))
        log_std = math.log(math.pi * s)
    return -v * a * w - v ** 2 * tau / 2 - 2 * math.log(a) + log_std   # W1
