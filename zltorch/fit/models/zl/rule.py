"""ZL's own choice rule as a likelihood (Eq. 8 with Gaussian noise), the torch reference.

Eq. 8 fires the largest response neuron whose Y_j + noise crosses μ, at the first step that any
does. Before a response fires, Y(t) is deterministic given the state: the noise only decides the
firing (the mean-field pick of the relaxation removes the only other random number). So, with
noise of standard deviation s on each Y_j and each step (``choice_noise``, fitted), the
probability of each response follows exactly:

* at step t of the CS window, with nothing fired before, response c fires with
  q_c(t) = P(Y_c + s e_c > μ and Y_c + s e_c > Y_o + s e_o)
         = L((μ - Y_c) / s, (Y_o - Y_c) / (s √2); ρ = 1/√2),
  L(h, k; ρ) = P(X1 > h, X2 > k) for standard normals of correlation ρ (the bivariate normal
  orthant, computed by the Drezner-Wesolowsky integral with 12-point Gauss-Legendre,
  :func:`bvn_upper`, accurate to about 1e-15);
* nothing fires at t with probability Φ((μ - Y_0)/s) Φ((μ - Y_1)/s); S_t is the product over the
  steps before t;
* if nothing fired by the last CS step L, a uniformly random response is forced (reading R18,
  ``no_response="random"``): S_{L+1} / n_r each;
* P(c) = Σ_t S_t q_c(t) + S_{L+1} / n_r, mixed with the lapse as in the softmax rule.

**The state after the move** follows from the observed choice through the one approximation
left: the move fires at the most probable step given the choice, argmax_t of the terms above
(the forced response counted at step L), and runs on from there. docs/fitting.md states this.

**Go/no-go** (one response neuron, the go; the extension of docs/model.md): it fires at step t
with q(t) = Φ((Y - μ)/s); nothing is forced at the end of the window, and not firing is the
no-go, of probability S_{L+1}; a no-go's US starts when a response at the last CS step would
have had it.

More than two responses (a k-armed bandit): q_c is the one-dimensional integral of
:func:`zl_rule_terms_k`; this reference computes it (the kernel does not: the likelihood falls
back to this path with one warning).

Two responses (the bandit and reversal tasks) or one (go/no-go); the kernel (``rule = 1`` in
``zltorch/kernels/zl_fit_body.h``) computes the same terms with forward-mode derivatives, and
``tests/test_zl_rule.py`` checks the two against each other and :func:`bvn_upper` against SciPy.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np
import torch

from zltorch.network import StepRandom, ZLState, zl_step
from zltorch.network_move import MoveRandom, torch_move
from zltorch.params import ZLParams

__all__ = ["bvn_upper", "zl_rule_terms", "zl_rule_terms_k", "zl_rule_move", "zl_rule_draw",
           "lapse_mix"]

_GL_X = (0.1252334085114689, 0.3678314989981802, 0.5873179542866175, 0.7699026741943047,
         0.9041172563704749, 0.9815606342467192)
_GL_W = (0.2491470458134028, 0.2334925365383548, 0.2031674267230659, 0.1600783285433462,
         0.1069393259953184, 0.0471753363865118)


def _nodes(dtype) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """sin θ_i, 1 / (2 cos² θ_i) and w_i / 2π of the 12 nodes on θ in [0, asin(1/√2)]."""
    x = torch.tensor([-v for v in reversed(_GL_X)] + list(_GL_X), dtype=torch.float64)
    w = torch.tensor(list(reversed(_GL_W)) + list(_GL_W), dtype=torch.float64)
    half = math.pi / 8
    th = half * (x + 1)
    return (torch.sin(th).to(dtype), (1 / (2 * torch.cos(th) ** 2)).to(dtype),
            (w * half / (2 * math.pi)).to(dtype))


def _Phi(x: torch.Tensor) -> torch.Tensor:
    return 0.5 * torch.special.erfc(-x / math.sqrt(2))


def bvn_upper(h: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """P(X1 > h, X2 > k) for standard normals of correlation 1/√2 (Drezner & Wesolowsky 1990,
    the form Genz 2004 uses for |ρ| < 0.925): Φ(-h) Φ(-k) + (1/2π) ∫_0^{asin ρ}
    exp(-(h² + k² - 2hk sin θ) / (2 cos² θ)) dθ, 12-point Gauss-Legendre."""
    s, c, w = _nodes(h.dtype)
    hh = (h * h + k * k)[..., None]
    hk = (h * k)[..., None]
    return _Phi(-h) * _Phi(-k) + (w * torch.exp(-(hh - 2 * s * hk) * c)).sum(-1)


#: Gauss-Legendre nodes of q_c for more than two responses (zl_rule_terms_k), on [a_c, Z_TOP].
_K_NODES = 64
_K_GL = tuple(torch.from_numpy(v) for v in np.polynomial.legendre.leggauss(_K_NODES))
Z_TOP = 9.0     # φ(9) = 1e-18: the integrand beyond is below rounding


def zl_rule_terms_k(y: torch.Tensor, mu: torch.Tensor, s: torch.Tensor,
                    choice: torch.Tensor) -> torch.Tensor:
    """q_c (B,) for any number of responses: response c fires when its noisy Y_c + s e_c crosses
    μ and is the largest, so with z = e_c,

        q_c = ∫_{a_c}^{∞} φ(z) Π_{o≠c} Φ(z + (Y_c - Y_o)/s) dz,   a_c = (μ - Y_c)/s,

    a one-dimensional integral (64-point Gauss-Legendre on [a_c, 9]; the bivariate orthant of
    :func:`bvn_upper` is its two-response case, tests/test_zl_rule.py compares them: 1e-15, and
    the probabilities of three or five responses and of none sum to 1 within 1e-10, the worst
    at a noise sd of 0.01 where the factors Φ are steep steps)."""
    x, w = (v.to(y.dtype) for v in _K_GL)
    yc = y.gather(1, choice[:, None])                                    # (B, 1)
    a = ((mu[:, None] - yc) / s[:, None]).clamp(max=Z_TOP)               # (B, 1)
    half = (Z_TOP - a) / 2
    z = a + half * (x + 1)                                               # (B, n)
    d = (yc - y) / s[:, None]                                            # (B, n_r): 0 at c
    others = torch.nn.functional.one_hot(choice, y.shape[1]).to(torch.bool).logical_not()
    log_phi = torch.special.log_ndtr(z[:, :, None] + d[:, None, :])      # (B, n, n_r)
    log_prod = (log_phi * others[:, None, :]).sum(dim=2)
    dens = torch.exp(-0.5 * z * z + log_prod) / math.sqrt(2 * math.pi)
    return half[:, 0] * (dens * w).sum(dim=1)


def zl_rule_terms(y: torch.Tensor, mu: torch.Tensor, s: torch.Tensor, choice: torch.Tensor
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """One step of the rule for B agents: (log q_c, log of the probability that nothing fires),
    each (B,). y (B, n_r), mu, s (B,), choice (B,) long. One response: q is that of firing,
    whatever ``choice``; two: the bivariate orthant; more: :func:`zl_rule_terms_k`."""
    a = (mu[:, None] - y) / s[:, None]                                   # (B, n_r)
    log_none = torch.special.log_ndtr(a).sum(dim=1)
    if y.shape[1] == 1:
        return torch.special.log_ndtr(-a[:, 0]), log_none
    if y.shape[1] > 2:
        q = zl_rule_terms_k(y, mu, s, choice)
        log_q = torch.where(q > 1e-300, torch.log(q.clamp(min=1e-300)), -math.inf)
        return log_q, log_none
    yc = y.gather(1, choice[:, None])[:, 0]
    yo = y.gather(1, (1 - choice)[:, None])[:, 0]
    h = (mu - yc) / s
    k = (yo - yc) / (s * math.sqrt(2))
    q = bvn_upper(h, k)
    # a probability below 1e-300 counts as 0 (its log -inf, no gradient), as in the kernel
    log_q = torch.where(q > 1e-300, torch.log(q.clamp(min=1e-300)), -math.inf)
    return log_q, log_none


def _window(params: ZLParams, tp, state: ZLState, cs: torch.Tensor, aversive, relax):
    """Pass 1 of a trial: the output of zl_step at each step of the CS window with no response
    allowed (Y(t) before anything fires)."""
    B, n_r = state.batch_size, state.n_responses
    dt = state.t_us.dtype
    s1 = state.reset_traces() if params.trace_reset == "move" else state
    rand = StepRandom(noise=torch.zeros(B, n_r, dtype=dt), pick=torch.zeros(B, dtype=torch.long))
    never = torch.zeros(B, dtype=torch.bool)
    no_us = torch.zeros(B, dtype=dt)
    for _ in range(params.cs_steps):
        out, s1 = zl_step(tp, aversive, cs.to(dt), no_us, s1, rand, 0.0, never, None, None, relax)
        yield out


def zl_rule_move(params: ZLParams, tp, state: ZLState, cs: torch.Tensor, us: torch.Tensor,
                 choice: torch.Tensor, aversive, relax, noise_sd: torch.Tensor,
                 fire_obs: Optional[torch.Tensor] = None, go_nogo: bool = False,
                 return_terms: bool = False):
    """One trial for B agents: (log P(choice) (B,), the firing step (B,), the state after the
    move). Pass 1 runs the CS window with nothing fired (zl_step with no response allowed);
    pass 2 the move, firing ``choice`` at the most probable step given it, or where
    ``fire_obs`` (B,) long is >= 0 at that observed step (a response time), whose joint
    probability with the choice is then the likelihood. ``go_nogo``: one response neuron,
    ``choice`` 0 (go) or -1 (no-go: nothing fires, firing step -1). aversive: a bool, or (B,)
    bool tensor of the trial's US mode. ``return_terms``: also the terms log S_t q_c(t) of every
    step (B, L + 1), the forced response merged into step L (models.zl.timing reads them)."""
    B, n_r = state.batch_size, state.n_responses
    if (n_r == 1) != go_nogo:
        raise ValueError(f"the ZL choice rule: one response neuron goes with go_nogo and only "
                         f"with it (got {n_r}, go_nogo={go_nogo})")
    dt = state.t_us.dtype
    L = params.cs_steps - 1
    log_surv, log_terms = torch.zeros(B, dtype=dt), []
    for out in _window(params, tp, state, cs, aversive, relax):
        log_q, log_none = zl_rule_terms(out.y, tp.mu, noise_sd, choice)
        log_terms.append(log_surv + log_q)
        log_surv = log_surv + log_none
    if not go_nogo:
        forced = log_surv - math.log(n_r)
        log_terms[L] = torch.logaddexp(log_terms[L], forced)
    terms = torch.stack(log_terms, dim=1)                                # (B, L + 1)
    log_p = torch.logsumexp(terms, dim=1)
    fire_at = terms.detach().argmax(dim=1)
    if fire_obs is not None:
        known = fire_obs >= 0
        joint = terms.gather(1, fire_obs.clamp(min=0)[:, None])[:, 0]
        log_p = torch.where(known, joint, log_p)
        fire_at = torch.where(known, fire_obs, fire_at)
    if go_nogo:
        nogo = choice < 0
        log_p = torch.where(nogo, log_surv, log_p)
        fire_at = torch.where(nogo, torch.full_like(fire_at, -1), fire_at)
    us_if = us.to(dt)[:, None].expand(B, n_r)
    rand_move = MoveRandom(noise=torch.zeros(params.move_steps, B, n_r, dtype=dt),
                           pick=torch.zeros(params.move_steps, B, dtype=torch.long),
                           random_move=torch.ones(B, dtype=torch.bool),
                           random_response=choice.clamp(min=0))
    res = torch_move(params, state, cs, us_if, rand_move, aversive=aversive, relax=relax,
                      fire_at=fire_at, us_no_response=us.to(dt) if go_nogo else None)
    if return_terms:
        return log_p, fire_at, res.state, terms
    return log_p, fire_at, res.state


@torch.no_grad()
def zl_rule_draw(params: ZLParams, tp, state: ZLState, cs: torch.Tensor, arm_us: torch.Tensor,
                 u: torch.Tensor, aversive, relax, noise_sd: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor, ZLState]:
    """One simulated trial of the rule for B agents, any number of responses (the kernel's draw
    for two): pass 1 gives q_j(t) of every response and step; the uniform ``u`` (B,) picks the
    event (step, response) in that order, and past the window the forced response uniformly from
    the remaining mass (R18); the move then fires it there, with its US ``arm_us`` (B, n_r).
    Returns (choice (B,), firing step (B,), state after the move)."""
    B, n_r = state.batch_size, state.n_responses
    dt = state.t_us.dtype
    L = params.cs_steps - 1
    surv, cum = torch.ones(B, dtype=dt), torch.zeros(B, dtype=dt)
    done = torch.zeros(B, dtype=torch.bool)
    step = torch.full((B,), L, dtype=torch.long)
    choice = torch.zeros(B, dtype=torch.long)
    for t, out in enumerate(_window(params, tp, state, cs, aversive, relax)):
        q = torch.stack([zl_rule_terms_k(out.y, tp.mu, noise_sd, torch.full((B,), j))
                         if n_r > 2 else zl_rule_terms(out.y, tp.mu, noise_sd,
                                                       torch.full((B,), j))[0].exp()
                         for j in range(n_r)], dim=1)                     # (B, n_r)
        for j in range(n_r):
            cum = cum + surv * q[:, j]
            hit = ~done & (u < cum)
            step = torch.where(hit, t, step)
            choice = torch.where(hit, j, choice)
            done = done | hit
        surv = surv * (1 - q.sum(dim=1)).clamp(min=0)
    rest = (u - cum) / torch.where(surv > 0, surv, torch.ones_like(surv))
    forced = (rest * n_r).floor().long().clamp(0, n_r - 1)
    choice = torch.where(done, choice, forced)
    rand_move = MoveRandom(noise=torch.zeros(params.move_steps, B, n_r, dtype=dt),
                           pick=torch.zeros(params.move_steps, B, dtype=torch.long),
                           random_move=torch.ones(B, dtype=torch.bool), random_response=choice)
    res = torch_move(params, state, cs, arm_us.to(dt), rand_move, aversive=aversive,
                      relax=relax, fire_at=step)
    return choice, step, res.state


def lapse_mix(log_p: torch.Tensor, lapse: Optional[torch.Tensor], n_r: int) -> torch.Tensor:
    """log[(1 - lapse) p + lapse / n_r] (log_p itself without a lapse); lapse broadcasts
    against log_p (e.g. (B, 1) against the (B, n_r) log-probabilities of every response)."""
    if lapse is None:
        return log_p
    return torch.logaddexp(torch.log1p(-lapse) + log_p, torch.log(lapse) - math.log(n_r))
