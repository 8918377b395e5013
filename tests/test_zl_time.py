"""ZL with response times (zltorch.fit.models.zl.timing and rt_model): the density over
seconds, the kernel against the torch reference, the simulator against the likelihood, the
model's fit and its bad input."""

import math

import pytest
import torch

from zltorch.fit.data.choices import choice_data_from_tensors
from zltorch.fit.data.designs import BanditDesign
from zltorch.fit.models.zl.fused import fused_unsupported
from zltorch.fit.models.zl.rt_model import ZLTimeModel, time_scores, zl_rt_trial_logprobs
from zltorch.fit.models.zl.spec import DEFAULT_RELAX, FITTING_BASE, TaskMapping
from zltorch.fit.models.zl.timing import TimeSpec, rt_positions, time_logp, with_response_times

kernel = pytest.mark.skipif(
    fused_unsupported(FITTING_BASE, choice_data_from_tensors(torch.zeros(1, 1, dtype=torch.long),
                                                             torch.zeros(1, 1), 2),
                      TaskMapping(), DEFAULT_RELAX, (), "zl") is not None,
    reason="the compiled kernel is not available")


def _net_density(masses, r, t0, dt):
    """p_net(r, c) (C, R) on RTs r from a (C, n) table of masses, through time_logp (ε tiny)."""
    C, n = masses.shape
    R = r.shape[0]
    lm_tab = torch.cat([torch.full((C, 1), -math.inf), masses.log(),
                        torch.full((C, 1), -math.inf)], dim=1)
    rt = r[None].expand(C, R).contiguous()
    step, x, inside = rt_positions(rt, torch.full((C,), t0), torch.full((C,), dt), n)
    k = step + 1
    lm, lo, hi = (lm_tab.gather(1, (k + d).clamp(0, n + 1)) for d in (0, -1, 1))
    eps = torch.full((C,), 1e-300)
    lp = time_logp(lm, lo, hi, torch.zeros_like(lm), x, inside, torch.ones_like(inside),
                   torch.full((C,), dt), eps, C, 10.0)
    return lp.exp()


def test_density_holds_each_step_mass_and_is_continuous():
    g = torch.Generator().manual_seed(3)
    m = torch.rand(2, 6, generator=g, dtype=torch.float64) ** 3
    m[1, 2] = 0.0                                     # a step that cannot fire
    m = m / m.sum()
    t0, dt = 0.3, 0.1
    # every interval holds its step's mass (midpoint rule, 4000 points per step)
    for k in range(6):
        r = t0 + (k + (torch.arange(4000, dtype=torch.float64) + 0.5) / 4000) * dt
        mass = _net_density(m, r, t0, dt).mean(dim=1) * dt
        assert torch.allclose(mass, m[:, k], rtol=1e-6, atol=1e-12)
    # continuous across every boundary, 0 at the window's edges, nothing outside it
    for k in range(7):
        b = t0 + k * dt
        left, right = _net_density(m, torch.tensor([b - 1e-9, b + 1e-9]), t0, dt).unbind(1)
        assert torch.allclose(left, right, atol=1e-6)
        if k in (0, 6):
            assert float(right.max() if k == 0 else left.max()) < 1e-5
    out = _net_density(m, torch.tensor([t0 - 0.05, t0 + 6 * dt + 0.01]), t0, dt)
    assert float(out.max()) < 1e-250


def _data(S=3, T=14, seed=0):
    g = torch.Generator().manual_seed(seed)
    resp = torch.randint(0, 2, (S, T), generator=g)
    outc = torch.where(torch.rand(S, T, generator=g) < 0.6, 1.0, -1.0)
    d = choice_data_from_tensors(resp, outc, 2)
    rt = 0.25 + 1.6 * torch.rand(S, T, generator=g, dtype=torch.float64)
    rt[0, 3] = math.nan                               # a choice-only trial
    rt[1, 5] = 0.12                                   # before t0: contaminant only
    rt[2, 7] = 4.0                                    # after the window
    return with_response_times(d, rt)


VALUES = {"lambda_pos": 0.3, "lambda_neg": 0.8, "psi": 0.999, "choice_noise": 0.15,
          "eta_i": 0.5, "t0": 0.2, "rt_step": 0.07, "lapse": 0.03}


@kernel
def test_kernel_and_torch_agree_on_logp_and_gradients():
    d = _data()
    names = tuple(VALUES)
    B = d.n_subjects
    agents = torch.arange(B)
    g = torch.Generator().manual_seed(5)
    vals = {n: torch.as_tensor(v, dtype=torch.float64)
            * (1 + 0.05 * torch.rand(B, generator=g, dtype=torch.float64)) for n, v in
            VALUES.items()}
    vals["psi"] = torch.full((B,), 0.999, dtype=torch.float64)
    leaf = {n: v.clone().requires_grad_(True) for n, v in vals.items()}
    ref = zl_rt_trial_logprobs(leaf, d, agents, backend="torch")
    grads = torch.autograd.grad(ref.sum(), [leaf[n] for n in names])
    lp, score = time_scores(vals, names, d, agents)
    assert torch.isfinite(ref).all()
    assert torch.allclose(lp, ref.detach(), rtol=0, atol=1e-12)
    for i, n in enumerate(names):
        fused_g = score[:, :, i].sum(dim=1)
        assert torch.allclose(fused_g, grads[i], rtol=1e-8, atol=1e-10), n
    # the autograd Function of the fused path gives the same gradient
    leaf2 = {n: v.clone().requires_grad_(True) for n, v in vals.items()}
    lp2 = zl_rt_trial_logprobs(leaf2, d, agents, backend="fused")
    g2 = torch.autograd.grad(lp2.sum(), [leaf2[n] for n in names])
    for a, b in zip(g2, grads):
        assert torch.allclose(a, b, rtol=1e-8, atol=1e-10)


@kernel
def test_simulated_rts_follow_the_likelihood():
    """First trial of identical agents: the simulated (choice, RT bin) frequencies against the
    likelihood's probabilities of those bins (the density integrated over each bin)."""
    B = 4000
    model = ZLTimeModel(spec=TimeSpec(lapse=1e-12))
    vals = {"lambda_pos": 0.2, "lambda_neg": 1.0, "psi": 0.999, "choice_noise": 0.25,
            "t0": 0.25, "rt_step": 0.06}
    v = {n: torch.full((B,), x, dtype=torch.float64) for n, x in vals.items()}
    sim = model.simulate(v, BanditDesign(n_trials=2), torch.Generator().manual_seed(1))
    rt = sim.rt[:, 0]
    edges = torch.linspace(0.25, 0.25 + 25 * 0.06, 26)
    # the likelihood of each bin from the density on a grid (trial 0 only: first-trial state)
    grid = edges[:-1, None] + (torch.arange(200, dtype=torch.float64) + 0.5) / 200 * 0.06
    for c in (0, 1):
        n = grid.numel()
        probe = with_response_times(
            choice_data_from_tensors(torch.full((n, 1), c), torch.ones(n, 1), 2),
            grid.reshape(n, 1))
        lp = model.trial_logp({k: torch.full((n,), x, dtype=torch.float64)
                               for k, x in vals.items()}, probe)[:, 0]
        p_bin = lp.exp().reshape(25, 200).mean(dim=1) * 0.06
        sel = sim.responses[:, 0] == c
        counts = torch.histc(rt[sel], bins=25, min=0.25, max=0.25 + 25 * 0.06)
        expected = p_bin * B
        big = expected > 40
        z = (counts[big] - expected[big]) / expected[big].sqrt()
        assert big.sum() >= 8
        assert float(z.abs().max()) < 4.5, (counts, expected)


def test_bad_response_times():
    d = _data()
    d.rt[1, 2] = 0.01
    with pytest.raises(ValueError, match="subject 's1', trial 2: RT 0.01"):
        zl_rt_trial_logprobs({n: torch.full((3,), v) for n, v in VALUES.items()}, d,
                             torch.arange(3), backend="torch")
    plain = choice_data_from_tensors(torch.zeros(2, 3, dtype=torch.long), torch.ones(2, 3), 2)
    with pytest.raises(ValueError, match="no response times"):
        ZLTimeModel().check_data(plain)
    with pytest.raises(ValueError, match="cannot fit"):
        ZLTimeModel(names=("lambda_pos", "temperature"))


@kernel
def test_fit_ml_reaches_the_truths_likelihood():
    """fit_ml (Newton on the kernel's scores, data-dependent starts of the clock) reaches the
    likelihood of the true parameters on most subjects: the likelihood is multimodal (the firing
    steps jump with t0 and Δ), so not on all of them with 3 starts."""
    from zltorch.fit.inference.ml import fit_ml

    model = ZLTimeModel()
    g = torch.Generator().manual_seed(2)
    truth = model.sample_values(6, g)
    sim = model.simulate(truth, BanditDesign(n_trials=100), g)
    fit = fit_ml(model, sim, n_starts=3, seed=0, max_iter=40)
    ll_true = model.loglik(truth, sim)
    reached = fit.loglik > ll_true - model.k / 2
    assert int(reached.sum()) >= 4, (fit.loglik, ll_true)
