"""The Wiener first-passage time density (zltorch.fit.models.ddm.wfpt, Navarro & Fuss 2009) against
an independent implementation (HDDM's hddm_wfpt, test-only), its own per-trial loop, its
integral and finite differences."""

import math

import numpy as np
import pytest
import torch

from zltorch.fit.models.ddm.wfpt import log_prob_upper, n_terms, wfpt_logpdf, wfpt_logpdf_loop

A = (0.5, 1.0, 1.8, 3.0)
V = (-4.0, -1.0, 0.0, 0.7, 2.5, 5.0)
T0 = (0.1, 0.35)
RT = np.array([0.12, 0.2, 0.36, 0.5, 0.8, 1.3, 2.0, 3.5, 6.0])


def test_agrees_with_hddm_wfpt_to_1e6_relative():
    wfpt = pytest.importorskip("hddm_wfpt").wfpt
    worst = 0.0
    for a in A:
        for v in V:
            for t0 in T0:
                for w in (0.5, 0.3):
                    ok = RT > t0
                    t = RT[ok]
                    for upper in (True, False):
                        ref = wfpt.pdf_array(t if upper else -t, v, 0.0, a, w, 0.0, t0, 0.0,
                                             1e-12, 0)
                        got = torch.exp(wfpt_logpdf(torch.tensor(t), v, a, w, t0, upper))
                        keep = ref > 1e-280   # below that hddm's double underflows
                        rel = np.abs(got.numpy()[keep] / ref[keep] - 1)
                        worst = max(worst, float(rel.max(initial=0)))
    assert worst < 1e-6, worst


def test_batched_equals_per_trial_loop_and_zero_before_t0():
    g = torch.Generator().manual_seed(3)
    n = 300
    t = 0.05 + 4 * torch.rand(n, generator=g, dtype=torch.float64)
    v = -5 + 10 * torch.rand(n, generator=g, dtype=torch.float64)
    a = 0.4 + 3 * torch.rand(n, generator=g, dtype=torch.float64)
    w = 0.2 + 0.6 * torch.rand(n, generator=g, dtype=torch.float64)
    t0 = 0.5 * torch.rand(n, generator=g, dtype=torch.float64)
    up = torch.rand(n, generator=g) < 0.5
    got = wfpt_logpdf(t, v, a, w, t0, up)
    ref = torch.tensor([wfpt_logpdf_loop(*map(float, x), upper=bool(u))
                        for *x, u in zip(t, v, a, w, t0, up)], dtype=torch.float64)
    fin = torch.isfinite(ref)
    assert bool((torch.isinf(got) == ~fin).all()) and int((~fin).sum()) > 0   # t <= t0: -inf
    assert torch.allclose(got[fin], ref[fin], rtol=0, atol=1e-9)


@pytest.mark.parametrize("v, a, w", [(0.0, 1.0, 0.5), (1.5, 2.0, 0.5), (-2.0, 1.2, 0.4),
                                     (4.0, 3.0, 0.5)])
def test_density_integrates_to_the_boundary_probability(v, a, w):
    t = torch.logspace(-5, math.log10(40.0), 20001, dtype=torch.float64)
    up = torch.trapezoid(torch.exp(wfpt_logpdf(t, v, a, w, 0.0, True)), t)
    low = torch.trapezoid(torch.exp(wfpt_logpdf(t, v, a, w, 0.0, False)), t)
    p_up = math.exp(float(log_prob_upper(v, a, w)))
    assert abs(float(up) - p_up) < 1e-6 and abs(float(up + low) - 1) < 1e-6


def test_gradients_match_finite_differences():
    t = torch.tensor([0.3, 0.6, 1.1, 2.4], dtype=torch.float64)
    up = torch.tensor([True, False, True, False])

    def f(v, a, t0):
        return wfpt_logpdf(t, v, a, 0.5, t0, up)

    args = (torch.tensor([1.3, -0.4, 2.0, 0.1], dtype=torch.float64, requires_grad=True),
            torch.tensor([1.5, 2.2, 0.9, 1.7], dtype=torch.float64, requires_grad=True),
            torch.tensor([0.2, 0.25, 0.15, 0.3], dtype=torch.float64, requires_grad=True))
    assert torch.autograd.gradcheck(f, args, eps=1e-6, atol=1e-7)


def test_term_counts_are_the_published_bounds():
    ks, kl = n_terms(0.05, 1e-10)   # small time: few small-time terms, many large-time ones
    assert ks < kl
    ks, kl = n_terms(3.0, 1e-10)
    assert kl < ks and kl >= 1 / (math.pi * math.sqrt(3.0))
