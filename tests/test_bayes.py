"""The Bayesian workflow (zltorch.fit.bayes): the loop-free likelihood against the trial loop,
the direct potential against Pyro's, rejection of non-finite draws, a small NUTS / SVI run
through InferenceData, diagnostics, LOO and random-effects model selection."""

import math

import numpy as np
import pytest
import torch

pytest.importorskip("pyro")
pytest.importorskip("arviz")

from pyro.infer.mcmc.util import initialize_model  # noqa: E402

from zltorch.fit.bayes.compare import loo_tables, model_selection  # noqa: E402
from zltorch.fit.bayes.diagnostics import diagnose  # noqa: E402
from zltorch.fit.bayes.engines import NutsSpec, SviSpec, _Guarded, run_nuts, run_svi  # noqa: E402
from zltorch.fit.bayes.hierarchical import HierSpec, hierarchical_model, potential  # noqa: E402
from zltorch.fit.bayes.idata import to_inference_data  # noqa: E402
from zltorch.fit.bayes.loglik import batched_trial_logp  # noqa: E402
from zltorch.fit.bayes.priors import group_priors, phi_approx  # noqa: E402
from zltorch.fit.models import GNG, RW, RW2  # noqa: E402
from zltorch.fit.tasks import BanditDesign, GngDesign, ReversalDesign  # noqa: E402
from zltorch.fit.zl_model import ZLModel  # noqa: E402


def _sim(model, design, S, seed=0):
    g = torch.Generator().manual_seed(seed)
    return model.simulate(model.sample_values(S, g), design, g)


@pytest.fixture(scope="module")
def small_bandit():
    return _sim(RW(), BanditDesign(n_trials=40), 6, seed=1)


@pytest.mark.parametrize("model,design", [(RW(), BanditDesign(n_trials=50)),
                                          (RW2(), ReversalDesign(n_trials=60, every=20)),
                                          (RW(), GngDesign(trials_per_cue=10))])
def test_loop_free_delta_rule_equals_the_trial_loop(model, design):
    d = _sim(model, design, 5)
    d.mask[0, 30:] = False                         # padding: no update, no term
    g = torch.Generator().manual_seed(2)
    theta = 2 * torch.randn(3, 5, model.k, generator=g, dtype=torch.float64)
    theta[0, 0, 0] = 9.0                           # a rate near 1
    values = model.theta_to_values(theta)
    fast = batched_trial_logp(model, values, d)
    ref = model.trial_logp({n: v.reshape(-1) for n, v in values.items()}, d,
                           torch.arange(5).repeat(3)).reshape(3, 5, -1)
    assert torch.allclose(fast, ref, atol=1e-10, rtol=0)


@pytest.mark.parametrize("model,prior,cov", [(RW(), "hbayesdm", False), (RW(), "zltorch", True),
                                             (GNG(), "hbayesdm", False)])
def test_direct_potential_equals_pyros(model, prior, cov):
    design = GngDesign(trials_per_cue=8) if model.name == "gng" else BanditDesign(n_trials=30)
    d = _sim(model, design, 4)
    X = torch.randn(4, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    spec = HierSpec(model, d, prior=prior, covariates=X if cov else None,
                    covariate_names=("a", "b") if cov else (), stacked=2)
    init, pyro_pe, _, _ = initialize_model(hierarchical_model, model_args=(spec,))
    assert float(potential(spec)(init)) == pytest.approx(float(pyro_pe(init)), rel=1e-12)


def test_priors_are_stated_and_checked():
    assert [p.transform for p in group_priors(RW(), "hbayesdm")] == ["phi", "phi"]
    assert group_priors(RW(), "hbayesdm")[1].upper == 5.0       # bandit2arm_delta's tau
    assert [p.sigma_cauchy for p in group_priors(GNG(), "hbayesdm")] == [False, False, True,
                                                                        True, False, False]
    assert float(phi_approx(torch.tensor(0.0))) == 0.5
    with pytest.raises(ValueError, match="hBayesDM shares"):
        group_priors(ZLModel("zl"), "hbayesdm")
    with pytest.raises(ValueError, match="unknown"):
        group_priors(RW(), "flat")


def test_a_non_finite_potential_is_rejected_with_a_zero_gradient():
    guarded = _Guarded(lambda p: p["x"].sum() * math.nan)
    x = torch.ones(3, requires_grad=True)
    pe = guarded({"x": x})
    (g,) = torch.autograd.grad(pe, x)
    assert math.isinf(float(pe)) and guarded.rejected == 1 and bool((g == 0).all())


@pytest.fixture(scope="module")
def small_nuts(small_bandit):
    spec = HierSpec(RW(), small_bandit, prior="hbayesdm")
    post = run_nuts(spec, NutsSpec(chains=2, draws=12, warmup=12, max_tree_depth=3, seed=3,
                                   stack=True))
    return spec, post


def test_nuts_to_inference_data_and_diagnostics(small_nuts):
    spec, post = small_nuts
    assert post.shape == (2, 12) and post.rejected == 0
    idata, der = to_inference_data(spec, post)
    assert set(idata.groups()) >= {"posterior", "log_likelihood", "posterior_predictive",
                                   "observed_data", "sample_stats"}
    assert idata.posterior["alpha"].shape == (2, 12, 6)
    assert idata.log_likelihood["choice"].shape == (2, 12, int(spec.data.mask.sum()))
    a = idata.posterior["alpha"].values
    assert ((a > 0) & (a < 1)).all() and ((idata.posterior["beta"].values < 5)).all()
    diag = diagnose(idata, max_tree_depth=3)
    # 24 draws cannot give a bulk ESS of 400: a warning naming the parameter and subject
    assert any(w.startswith("bulk ESS of alpha[") for w in diag["warnings"])
    assert set(diag) >= {"rhat", "ess_bulk", "ess_tail", "divergences", "ebfmi",
                         "tree_depth_saturated"}
    tables = loo_tables(idata)
    assert tables["trial"]["n"] == int(spec.data.mask.sum()) and tables["subject"]["n"] == 6
    assert tables["trial"]["elpd_loo"] < 0


def test_same_seed_same_draws(small_bandit):
    spec = HierSpec(RW(), small_bandit, prior="zltorch")
    a = run_svi(spec, SviSpec(steps=30, draws=20, seed=5))
    b = run_svi(spec, SviSpec(steps=30, draws=20, seed=5))
    assert torch.equal(a.samples["mu"], b.samples["mu"])


def test_model_selection_prefers_the_model_with_the_evidence():
    g = np.random.default_rng(0)
    L = {"good": g.normal(-50, 1, 20), "bad": g.normal(-58, 1, 20)}
    res = model_selection(L)
    assert res["pxp"][0] > 0.95 and res["frequency"][0] > 0.8 and 0 <= res["bor"] < 0.05
    with pytest.raises(ValueError, match="non-finite"):
        model_selection({"a": [0.0, math.nan], "b": [0.0, 0.0]})
