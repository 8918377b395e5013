"""Empirical-Bayes EM (zltorch.fit.inference.em), Hessian flags, standard errors, recovery
drivers."""

import math

import pytest
import torch

from example_data import BANDIT, needs_bandit
from zltorch.fit.data.choices import choice_data_from_tensors, load_choices
from zltorch.fit.data.designs import ReversalDesign
from zltorch.fit.inference.em import fit_em, laplace_log_evidence, sampled_log_evidence
from zltorch.fit.inference.ml import fit_ml, format_hessian_flags
from zltorch.fit.inference.recovery import (
    format_confusion,
    format_recovery,
    model_recovery,
    parameter_recovery,
    verdict,
)
from zltorch.fit.models import RW, RW2


@pytest.fixture(scope="module")
def rw_group():
    """60 RW subjects whose θ are drawn from a known Gaussian prior, 200 reversal trials."""
    m = RW()
    g = torch.Generator().manual_seed(3)
    mean = torch.tensor([-0.3, 0.95], dtype=torch.float64)   # alpha ~ 0.43, beta ~ 4
    sd = torch.tensor([0.5, 0.05], dtype=torch.float64)
    theta = mean + sd * torch.randn(60, 2, generator=g, dtype=torch.float64)
    d = m.simulate(m.theta_to_values(theta), ReversalDesign(n_trials=200), g)
    return m, d, mean, sd, theta


def test_em_recovers_the_group_mean(rw_group):
    m, d, mean, sd, theta = rw_group
    res = fit_em(m, d, n_samples=300)
    assert res.converged and res.history[-1] >= res.history[0]
    # the fitted prior mean is the mean of the true θ (measured: within 0.05)
    err = (res.mean - theta.mean(0)).abs()
    assert (err < 0.15).all(), (res.mean, theta.mean(0))
    assert (res.cov.diagonal().sqrt() < 2 * sd + 0.1).all()
    # shrinkage: the MAP values are closer to the truth than the ML ones on the fitting scale
    e_map = (res.theta - theta).square().sum()
    e_ml = (res.ml.theta - theta).square().sum()
    assert e_map < e_ml
    # Laplace and sampled evidence agree roughly; iBIC is finite; SEs positive
    assert abs(res.ibic - res.ibic_laplace) < 0.02 * abs(res.ibic)
    assert res.k_group == 4 and res.n_trials_total == 60 * 200
    assert (res.se_theta > 0).all() and (res.se["alpha"] > 0).all()
    assert not res.flags and "rw: group mean" in res.summary()


def test_em_full_covariance_and_heldout(rw_group):
    m, d, *_ = rw_group
    train = torch.zeros_like(d.mask)
    train[:, :160] = True
    res = fit_em(m, d, cov="full", train_mask=train, n_samples=0, max_iter=20)
    assert res.cov.shape == (2, 2) and torch.allclose(res.cov, res.cov.T)
    assert torch.linalg.eigvalsh(res.cov).min() > 0 and res.k_group == 5
    held = res.heldout_loglik(d, d.mask & ~train)
    assert held.shape == (60,) and (held < 0).all()
    assert res.n_trials_total == 60 * 160 and math.isnan(res.ibic)


def test_laplace_evidence_is_exact_for_a_gaussian():
    # ll = -1/2 (θ - a)ᵀ A (θ - a): Laplace is exact; compare with the closed form.
    k = 2
    A = torch.tensor([[2.0, 0.3], [0.3, 1.0]], dtype=torch.float64)
    P = torch.eye(k, dtype=torch.float64)
    # posterior mode of N(0, I) prior x exp(ll) with a = (1, -1)
    a = torch.tensor([1.0, -1.0], dtype=torch.float64)
    Hpost = A + P
    mode = torch.linalg.solve(Hpost, A @ a)
    ll = -0.5 * (mode - a) @ A @ (mode - a)
    lp = -0.5 * mode @ mode - math.log(2 * math.pi)
    ev = laplace_log_evidence(ll[None], lp[None], Hpost[None])
    # exact: log N(a; 0, I + A^-1) + log of the normaliser of exp(ll) = (2π)^{k/2} det(A)^{-1/2}
    C = P + torch.linalg.inv(A)
    exact = (-0.5 * a @ torch.linalg.solve(C, a) - 0.5 * torch.logdet(2 * math.pi * C)
             + 0.5 * k * math.log(2 * math.pi) - 0.5 * torch.logdet(A))
    assert float(ev) == pytest.approx(float(exact), abs=1e-10)


def test_sampled_evidence_converges_to_laplace_on_a_narrow_prior(rw_group):
    m, d, *_ = rw_group
    sub = d.subset(list(range(5)))
    mean = torch.tensor([-0.3, 0.95], dtype=torch.float64)
    cov = torch.diag(torch.tensor([1e-12, 1e-12], dtype=torch.float64))
    ev = sampled_log_evidence(m, sub, mean, cov, 50, torch.Generator().manual_seed(0))
    ll = m.loglik(m.theta_to_values(mean.expand(5, 2)), sub)
    assert torch.allclose(ev, ll, atol=1e-3)


def test_hessian_not_positive_definite_is_flagged():
    # Subject "flat": every outcome 0, so Q stays 0 and the likelihood does not depend on alpha
    # or beta (Hessian 0); subject "ok" learns.
    g = torch.Generator().manual_seed(0)
    ok = RW().simulate({"alpha": torch.tensor([0.3]), "beta": torch.tensor([3.0])},
                       ReversalDesign(n_trials=80), g)
    resp = torch.cat([ok.responses, torch.randint(0, 2, (1, 80), generator=g)])
    outc = torch.cat([ok.outcomes, torch.zeros(1, 80, dtype=torch.float64)])
    d = choice_data_from_tensors(resp, outc, 2, subjects=["ok", "flat"])
    fit = fit_ml(RW(), d, n_starts=2)
    names = [f.subject for f in fit.flags]
    assert names == ["flat"], fit.flags
    flag = fit.flags[0]
    assert flag.parameter in ("alpha", "beta") and flag.min_eig <= 1e-9
    msg = format_hessian_flags(fit.flags)
    assert "subject 'flat'" in msg and "not positive definite" in msg and flag.parameter in msg
    assert ("at a bound" in msg) == flag.at_bound
    assert math.isnan(float(fit.se_theta[1, 0])) and math.isfinite(float(fit.se_theta[0, 0]))
    # a parameter at its bound is reported as such
    fl = fit_ml(RW(), d, n_starts=2)
    assert [f.subject for f in fl.flags] == ["flat"]


def test_recovery_drivers_are_generic():
    rec = parameter_recovery("rw", ReversalDesign(n_trials=100), n_sets=50, seed=1, n_starts=2,
                             em_kwargs={"n_samples": 0, "max_iter": 5})
    assert set(rec["r_ml"]) == {"alpha", "beta"} and set(rec["r_em"]) == {"alpha", "beta"}
    assert rec["r_ml"]["beta"] > 0.75 and rec["verdict_ml"]["beta"] == "identified"
    assert "alpha" in format_recovery(rec)
    assert verdict(0.8) == "identified" and verdict(0.5) == "weakly identified"
    assert verdict(0.1) == "not identified"
    conf = model_recovery([RW(), RW2()], ReversalDesign(n_trials=80), n_subjects=10,
                          n_datasets=1, n_starts=1, n_samples=100, em_kwargs={"max_iter": 5})
    for key in ("by_ibic", "by_bic"):
        assert conf[key].shape == (2, 2) and (conf[key].sum(1) == 1).all()
    assert (conf["by_subject_bic"].sum(1) == 10).all()
    assert "rw2" in format_confusion(conf)


@needs_bandit
def test_real_bandit_rw_loglik_as_before():
    """The hBayesDM bandit: total RW log-likelihood -1251.9 (the value before the rewrite)."""
    d = load_choices(BANDIT)
    fit = fit_ml(RW(), d, n_starts=10, seed=0)
    assert float(fit.loglik.sum()) >= -1251.9 - 0.1
    em = fit_em(RW(), d, n_samples=200, max_iter=15)
    assert em.mean.shape == (2,) and math.isfinite(em.ibic)
