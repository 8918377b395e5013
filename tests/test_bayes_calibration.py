"""Calibration of the hierarchical posteriors (zltorch.fit.inference.bayes.calibration, issue 20
item 8): simulation-based calibration of the hierarchical RW and ZL models with a uniformity
test of the rank histograms, 90 % interval coverage on simulated groups, and NUTS against the
group EM's Laplace approximation where the posterior is near normal. The SBC runs are slow
(minutes); the uniformity test itself is checked to reject non-uniform ranks."""

import numpy as np
import pytest
import torch

pytest.importorskip("pyro")
pytest.importorskip("arviz")

from zltorch.fit.data.designs import BanditDesign  # noqa: E402
from zltorch.fit.inference.bayes.calibration import SbcSpec, run_sbc, uniformity_p  # noqa: E402
from zltorch.fit.inference.bayes.engines import NutsSpec, run_nuts  # noqa: E402
from zltorch.fit.inference.bayes.hierarchical import HierSpec, sigma_of, subject_x  # noqa: E402
from zltorch.fit.inference.em import fit_em  # noqa: E402
from zltorch.fit.models import RW  # noqa: E402
from zltorch.fit.models.zl.model import get_any_model  # noqa: E402

#: a quantity's ranks fail at p below this (about 0.01 over the quantities of one model)
P_MIN = 0.002


def test_uniformity_test_accepts_uniform_and_rejects_shifted_ranks():
    g = np.random.default_rng(0)
    assert uniformity_p(g.integers(0, 101, 200), 100, 5) > 0.01
    assert uniformity_p(g.integers(0, 61, 200), 100, 5) < 1e-6      # a posterior biased high
    # too narrow a posterior: the truth falls in the tails
    tails = np.concatenate([g.integers(0, 15, 100), g.integers(86, 101, 100)])
    assert uniformity_p(tails, 100, 5) < 1e-6


def _check_sbc(res, min_coverage=0.85):
    bad = {k: p for k, p in res.p.items() if p < P_MIN}
    assert not bad, (bad, res.p)
    assert res.coverage90 >= min_coverage, res.coverage90


@pytest.mark.slow
def test_sbc_hierarchical_rw():
    """20 replications of 4 subjects x 50 trials, NUTS 100 + 100, 4 bins: the run recorded in
    docs/bayes.md ("Calibration"; fitting/calibrate_bayes.py with the same settings)."""
    res = run_sbc(RW(), SbcSpec(replications=20, subjects=4, trials=50, prior="hbayesdm",
                                warmup=100, draws=100, thin=1, bins=4))
    _check_sbc(res)


@pytest.mark.slow
def test_sbc_hierarchical_zl():
    """20 replications of 4 subjects x 50 trials of ZL's own rule (its fitted parameters),
    NUTS 150 + 150 (thinned to 75 draws), 4 bins."""
    res = run_sbc(get_any_model("zl"), SbcSpec(replications=20, subjects=4, trials=50, warmup=150,
                                         draws=150, bins=4))
    _check_sbc(res, min_coverage=0.8)


@pytest.mark.slow
def test_nuts_agrees_with_em_laplace_where_near_normal():
    """RW, 12 subjects x 150 trials (the likelihood dominates): NUTS's posterior of each
    subject's θ against the EM MAP and its Laplace standard error (the zltorch prior is on θ,
    the EM's coordinate)."""
    m = RW()
    g = torch.Generator().manual_seed(7)
    theta = torch.tensor([-0.3, 0.9], dtype=torch.float64) + torch.tensor(
        [0.4, 0.2], dtype=torch.float64) * torch.randn(12, 2, generator=g, dtype=torch.float64)
    data = m.simulate(m.theta_to_values(theta), BanditDesign(n_trials=150), g)
    spec = HierSpec(m, data)
    post = run_nuts(spec, NutsSpec(chains=2, draws=400, warmup=400, seed=1, stack=True))
    flat = post.flat()
    x = subject_x(spec, flat["mu"], sigma_of(spec, flat), flat["z"])     # (N, S, k)
    em = fit_em(m, data, n_samples=0)
    mean, sd = x.mean(0), x.std(0)
    z = (mean - em.theta) / sd
    ratio = sd / em.se_theta
    assert float(z.abs().median()) < 0.3 and float(z.abs().max()) < 1.0, z
    assert float(ratio.median()) == pytest.approx(1.0, abs=0.25), ratio
    assert float(ratio.min()) > 0.5 and float(ratio.max()) < 2.0, ratio
