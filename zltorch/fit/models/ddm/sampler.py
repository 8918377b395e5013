"""Exact-to-interpolation sampling of the unbiased (w = 1/2) Wiener diffusion: the choice and
the response time of many trials in one batched call, for the simulators of the RT models.

With the start halfway between the boundaries, the first-passage time does not depend on which
boundary is reached (the two conditional densities of W1 are equal), so a trial is sampled in
two independent parts:

* the boundary: upper with probability sigmoid(v a) (W6 at w = 1/2);
* the decision time τ = a² U, U the standard first-passage time of a unit-boundary process with
  drift κ = |v| a (W1's scaling), by the inverse of its distribution function: the distribution
  function from the density :func:`~zltorch.fit.models.ddm.wfpt.wfpt_logpdf` on a grid of κ (0 ..
  KAPPA_MAX by KAPPA_STEP) x u (log-spaced, 1e-5 .. 5), inverted once at N_Q probabilities even
  in logit(q) (dense in both tails), and interpolated bilinearly in (κ, logit q) per draw.

A |v| a above KAPPA_MAX (40: the decision takes under 1/40 of a² on average) is sampled at
KAPPA_MAX. Tested against the closed-form mean decision time (a / 2v) tanh(a v / 2) and the
density's distribution function.
"""

from __future__ import annotations

import functools

import torch

from .wfpt import wfpt_logpdf

__all__ = ["KAPPA_MAX", "KAPPA_STEP", "sample_wiener", "decision_time_table"]

KAPPA_MAX = 40.0
KAPPA_STEP = 0.1


#: The quantile table's probabilities: logit(q) on an even grid, dense in both tails.
Z_MAX, N_Q = 16.0, 4001


@functools.lru_cache(maxsize=1)
def decision_time_table(n_u: int = 2000) -> torch.Tensor:
    """(K, N_Q) quantiles of the standard first-passage time per κ (rows) at the probabilities
    sigmoid(z), z on an even grid over [-Z_MAX, Z_MAX] (columns)."""
    u = torch.logspace(-5, torch.log10(torch.tensor(5.0)).item(), n_u, dtype=torch.float64)
    kappa = torch.arange(0, KAPPA_MAX + KAPPA_STEP / 2, KAPPA_STEP, dtype=torch.float64)
    # the density of the time at either boundary: f_up + f_low = f_up (1 + e^-κ) = f_up / P(up)
    dens = torch.exp(wfpt_logpdf(u[None, :], kappa[:, None], 1.0, 0.5, 0.0, True)
                     + torch.log1p(torch.exp(-kappa))[:, None])
    steps = 0.5 * (dens[:, 1:] + dens[:, :-1]) * (u[1:] - u[:-1])
    cdf = torch.cat([torch.zeros(kappa.shape[0], 1, dtype=torch.float64),
                     steps.cumsum(dim=1)], dim=1)
    cdf = cdf / cdf[:, -1:]
    q = torch.sigmoid(torch.linspace(-Z_MAX, Z_MAX, N_Q, dtype=torch.float64))
    q = q.expand(kappa.shape[0], -1).contiguous()
    j = torch.searchsorted(cdf, q).clamp(1, n_u - 1)
    c0, c1 = cdf.gather(1, j - 1), cdf.gather(1, j)
    f = ((q - c0) / (c1 - c0).clamp(min=1e-300)).clamp(0, 1)
    return u[j - 1] + f * (u[j] - u[j - 1])


def sample_wiener(v: torch.Tensor, a: torch.Tensor, t0: torch.Tensor,
                  generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """(upper (N,) bool, rt (N,) seconds) of N trials with drift v, boundary a, non-decision time
    t0 and w = 1/2 (module docstring)."""
    v, a, t0 = (x.to(torch.float64) for x in torch.broadcast_tensors(v, a, t0))
    table = decision_time_table()
    p_up = torch.sigmoid(v * a)
    upper = torch.rand(v.shape, generator=generator, dtype=torch.float64) < p_up
    pos = (v.abs() * a).clamp(max=KAPPA_MAX) / KAPPA_STEP
    k0 = pos.floor().long().clamp(max=table.shape[0] - 2)
    fk = pos - k0
    q = torch.rand(v.shape, generator=generator, dtype=torch.float64).clamp(1e-300, 1 - 1e-16)
    z = (torch.logit(q).clamp(-Z_MAX, Z_MAX) + Z_MAX) / (2 * Z_MAX) * (N_Q - 1)
    j0 = z.floor().long().clamp(max=N_Q - 2)
    fz = z - j0
    std = ((1 - fk) * ((1 - fz) * table[k0, j0] + fz * table[k0, j0 + 1])
           + fk * ((1 - fz) * table[k0 + 1, j0] + fz * table[k0 + 1, j0 + 1]))
    return upper, t0 + a ** 2 * std
