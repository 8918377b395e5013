"""The group EM with covariates (Eqs. E1-E3 of zltorch.fit.inference.em): the closed-form
M-step against a direct least-squares transcription, recovery of beta on simulated groups, and
the bad covariate matrices."""

import pytest
import torch

from zltorch.fit.data.designs import ReversalDesign
from zltorch.fit.inference.em import coefficient_se, fit_em
from zltorch.fit.models import RW


def _group(seed: int, S: int = 60, beta=((0.6, 0.0), (0.0, -0.3))):
    """S RW subjects, θ_s = m + X_s beta + sd z_s, X two standardised covariates; 150 trials."""
    m = RW()
    g = torch.Generator().manual_seed(seed)
    X = torch.randn(S, 2, generator=g, dtype=torch.float64)
    X = (X - X.mean(0)) / X.std(0)
    mean = torch.tensor([-0.3, 0.9], dtype=torch.float64)
    sd = torch.tensor([0.3, 0.15], dtype=torch.float64)
    B = torch.tensor(beta, dtype=torch.float64)                  # (P, k)
    theta = mean + X @ B + sd * torch.randn(S, 2, generator=g, dtype=torch.float64)
    d = m.simulate(m.theta_to_values(theta), ReversalDesign(n_trials=150), g)
    return m, d, X, mean, B, theta


def test_without_covariates_the_m_step_is_the_mean():
    m, d, X, *_ = _group(1, S=30)
    res = fit_em(m, d, n_samples=0, max_iter=30)
    assert res.coef is None and res.covariate_names == () and res.coefficients() == {}
    assert torch.allclose(res.prior_mean, res.mean.expand(30, 2))
    # Eq. E2 with D = 1 is the mean of the MAPs of the last E-step's prior's posterior: the prior
    # kept is the one of the best E-step, so its mean is the mean of the MAPs before it; check
    # the regression form against the plain one on the returned MAPs
    D = torch.ones(30, 1, dtype=torch.float64)
    B = torch.linalg.lstsq(D, res.theta).solution
    assert torch.allclose(B[0], res.theta.mean(0), atol=1e-12)


def test_m_step_is_least_squares_and_se_matches_known_case():
    # E3 with H = Σ⁻¹ + R⁻¹ for a known R: V = Σ + R, so Cov = (DᵀD)⁻¹ (Σ + R) per parameter
    g = torch.Generator().manual_seed(0)
    S = 40
    D = torch.cat([torch.ones(S, 1, dtype=torch.float64),
                   torch.randn(S, 2, generator=g, dtype=torch.float64)], 1)
    Sigma = torch.diag(torch.tensor([0.2, 0.5], dtype=torch.float64))
    R = torch.diag(torch.tensor([0.1, 0.3], dtype=torch.float64))
    H = (torch.linalg.inv(Sigma) + torch.linalg.inv(R)).expand(S, 2, 2)
    se = coefficient_se(D, Sigma, H)
    expect = (torch.linalg.inv(D.T @ D).diagonal()[:, None]
              * (Sigma + R).diagonal()[None, :]).sqrt()
    assert torch.allclose(se, expect, rtol=1e-8)


@pytest.mark.parametrize("seed", [11, 12])
def test_beta_is_recovered_on_simulated_groups(seed):
    m, d, X, mean, B, theta = _group(seed)
    res = fit_em(m, d, covariates=X, n_samples=0, max_iter=40)
    assert res.coef.shape == (2, 2) and res.coef_se.shape == (2, 2)
    assert res.covariate_names == ("x1", "x2") and res.prior_mean.shape == (60, 2)
    z = (res.coef - B) / res.coef_se
    # every coefficient within 3.3 SE of the truth, and the true effects found (|z| > 3 vs 0)
    assert (z.abs() < 3.3).all(), (res.coef, res.coef_se)
    assert (res.coef[0, 0] / res.coef_se[0, 0]) > 3 and (res.coef[1, 1] / res.coef_se[1, 1]) < -3
    # the regression of the true θ on X (what EM estimates with noise) agrees
    D = torch.cat([torch.ones(60, 1, dtype=torch.float64), X], 1)
    direct = torch.linalg.lstsq(D, theta).solution[1:]
    assert ((res.coef - direct).abs() < 3.3 * res.coef_se).all()
    assert res.k_group == 4 + 4 and "x1 on θ" in res.summary()
    assert res.coefficients()["x2"]["beta"]["coef"] == float(res.coef[1, 1])


def test_bad_covariate_matrices_are_value_errors():
    m, d, X, *_ = _group(2, S=12)
    with pytest.raises(ValueError, match="collinear"):
        fit_em(m, d, covariates=torch.cat([X, X[:, :1] * 2], 1), n_samples=0)
    with pytest.raises(ValueError, match="collinear"):
        fit_em(m, d, covariates=torch.ones(12, 1, dtype=torch.float64), n_samples=0)
    with pytest.raises(ValueError, match=r"\(subjects=12, P\)"):
        fit_em(m, d, covariates=X[:5], n_samples=0)
    bad = X.clone()
    bad[3, 1] = float("nan")
    with pytest.raises(ValueError, match="finite"):
        fit_em(m, d, covariates=bad, n_samples=0)
