"""The Bayesian workflow (zltorch.fit.inference.bayes): the loop-free likelihood against the trial
loop, the direct potential against Pyro's, rejection of non-finite draws, a small NUTS / SVI run
through InferenceData, diagnostics, LOO and random-effects model selection."""

import math

import numpy as np
import pytest
import torch

pytest.importorskip("pyro")
pytest.importorskip("arviz")

from pyro.infer.mcmc.util import initialize_model  # noqa: E402

from zltorch.fit.data.designs import BanditDesign, GngDesign, ReversalDesign  # noqa: E402
from zltorch.fit.inference.bayes.compare import loo_tables, model_selection  # noqa: E402
from zltorch.fit.inference.bayes.diagnostics import diagnose  # noqa: E402
from zltorch.fit.inference.bayes.engines import NutsSpec, SviSpec, _Guarded, run_nuts, run_svi  # noqa: E402
from zltorch.fit.inference.bayes.hierarchical import HierSpec, hierarchical_model  # noqa: E402
from zltorch.fit.inference.bayes.idata import to_inference_data  # noqa: E402
from zltorch.fit.inference.bayes.loglik import batched_trial_logp  # noqa: E402
from zltorch.fit.inference.bayes.potential import potential  # noqa: E402
from zltorch.fit.inference.bayes.priors import group_priors, phi_approx  # noqa: E402
from zltorch.fit.models.delta_rule import GNG, RW, RW2  # noqa: E402
from zltorch.fit.models.zl.model import ZLModel  # noqa: E402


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


@pytest.mark.parametrize("model,design", [(RW(), BanditDesign(n_trials=50)),
                                          (RW2(), ReversalDesign(n_trials=60, every=20)),
                                          (RW(), GngDesign(trials_per_cue=10))])
def test_delta_rule_kernel_equals_the_torch_likelihood_and_its_gradient(model, design):
    """The compiled rw / rw2 likelihood (zltorch.fit.models.delta_fused) against the trial loop's
    log-likelihood, and its gradient against autograd through the loop; with padding and a
    K-fold weight per stacked copy (counted trials), which must still update the values."""
    from zltorch.fit.models.delta_fused import DeltaLikelihood, fused_delta_available

    d = _sim(model, design, 5)
    if not fused_delta_available(model, d):
        pytest.skip("the delta-rule kernel cannot be built here")
    d.mask[0, 30:] = False
    g = torch.Generator().manual_seed(4)
    theta = (2 * torch.randn(3, 5, model.k, generator=g, dtype=torch.float64)).requires_grad_()
    weight = torch.rand(3, 5, d.mask.shape[1], generator=g) > 0.3
    values = model.theta_to_values(theta)
    fast = DeltaLikelihood(model, d, weight)(values)
    ref_trials = model.trial_logp({n: v.reshape(-1) for n, v in values.items()}, d,
                                  torch.arange(5).repeat(3)).reshape(3, 5, -1)
    ref = (ref_trials * (weight & d.mask)).sum(-1)
    assert torch.allclose(fast, ref, atol=1e-10, rtol=0)
    (g_fast,) = torch.autograd.grad(fast.sum(), theta, retain_graph=True)
    (g_ref,) = torch.autograd.grad(ref.sum(), theta)
    assert torch.allclose(g_fast, g_ref, atol=1e-8, rtol=1e-8)


def test_fused_potential_equals_the_torch_one_with_its_gradient():
    d = _sim(RW2(), ReversalDesign(n_trials=40, every=20), 4)
    spec = HierSpec(RW2(), d, prior="hbayesdm", stacked=2)
    init, _, _, _ = initialize_model(hierarchical_model, model_args=(spec,))
    z = {k: v.detach().clone().requires_grad_(True) for k, v in init.items()}
    out = []
    for fused in (True, False):
        from dataclasses import replace
        pe = potential(replace(spec, fused=fused))(z)
        out.append((float(pe.detach()), torch.autograd.grad(pe, list(z.values()))))
    assert out[0][0] == pytest.approx(out[1][0], rel=1e-12)
    for a, b in zip(out[0][1], out[1][1]):
        assert torch.allclose(a, b, atol=1e-8, rtol=1e-8)


@pytest.mark.parametrize("model,prior,cov", [(RW(), "hbayesdm", False), (RW(), "zltorch", True),
                                             (RW2(), "zltorch", False),
                                             (GNG(), "hbayesdm", False)])
def test_direct_potential_equals_pyros(model, prior, cov):
    design = GngDesign(trials_per_cue=8) if model.name == "gng" else BanditDesign(n_trials=30)
    d = _sim(model, design, 4)
    X = torch.randn(4, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    spec = HierSpec(model, d, prior=prior, covariates=X if cov else None,
                    covariate_names=("a", "b") if cov else (), stacked=2)
    init, pyro_pe, _, _ = initialize_model(hierarchical_model, model_args=(spec,))
    assert float(potential(spec)(init)) == pytest.approx(float(pyro_pe(init)), rel=1e-12)
    # the closed-form gradient (Eqs. P1-P4) against autograd through Pyro's traced model
    z = {k: v.detach().clone().requires_grad_(True) for k, v in init.items()}
    mine = torch.autograd.grad(potential(spec)(z), list(z.values()))
    ref = torch.autograd.grad(pyro_pe(z), list(z.values()))
    for a, b in zip(mine, ref):
        assert torch.allclose(a, b, atol=1e-8, rtol=1e-8)


@pytest.mark.parametrize("model,prior", [(RW(), "zltorch"), (RW2(), "hbayesdm"),
                                         (GNG(), "hbayesdm"), (ZLModel(), "zltorch")])
def test_prior_slopes_equal_autograd(model, prior):
    """ParamPrior.natural_and_slope (the closed-form potential's transform, numpy) against
    ParamPrior.natural (torch) and its autograd derivative."""
    x = torch.linspace(-3, 3, 13, dtype=torch.float64, requires_grad=True)
    for p in group_priors(model, prior):
        value = p.natural(model, x)
        (ref,) = torch.autograd.grad(value.sum(), x)
        v, d = p.natural_and_slope(model, x.detach().numpy())
        assert np.allclose(v, value.detach().numpy(), rtol=1e-12, atol=1e-14), p.name
        assert np.allclose(d, ref.numpy(), rtol=1e-10, atol=1e-12), p.name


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


def _write(tmp_path, text, name="cov.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_covariates_load_standardised(tmp_path):
    from zltorch.fit.data.covariates import load_covariates

    p = _write(tmp_path, "subject,name,value\na,age,20\nb,age,30\nc,age,40\n"
                         "a,dx,0\nb,dx,1\nc,dx,1\n")
    cov = load_covariates(p, ["a", "b", "c"])
    assert cov.names == ("age", "dx") and cov.X.shape == (3, 2)
    assert torch.allclose(cov.X.mean(0), torch.zeros(2, dtype=torch.float64), atol=1e-12)
    assert float(cov.mean[0]) == 30.0


@pytest.mark.parametrize("text,match", [
    ("subject,name,value\na,age,20\nb,age,30\n", "no value for subject 'c'"),
    ("subject,name,value\na,age,20\nb,age,old\nc,age,3\n", "line 3: .*'old' is not a finite"),
    ("subject,name,value\na,age,2\nb,age,2\nc,age,2\n", "'age' is constant"),
    ("subject,name,value\na,x,1\nb,x,2\nc,x,3\na,y,2\nb,y,4\nc,y,6\n", "collinear"),
    ("subj,what,v\na,x,1\n", "expected the columns subject, name, value"),
])
def test_bad_covariate_files_name_the_problem(tmp_path, text, match):
    from zltorch.fit.data.covariates import load_covariates

    with pytest.raises(ValueError, match=match):
        load_covariates(_write(tmp_path, text), ["a", "b", "c"])


@pytest.mark.slow
def test_svi_recovers_a_covariate_effect():
    """30 simulated RW subjects whose logit-alpha coordinate rises by 0.8 per sd of a covariate:
    the posterior of beta covers it and excludes 0 (SVI, full-rank guide)."""
    m = RW()
    g = torch.Generator().manual_seed(11)
    S = 30
    X = torch.randn(S, 1, generator=g, dtype=torch.float64)
    X = (X - X.mean()) / X.std()
    theta = torch.stack([-0.5 + 0.8 * X[:, 0] + 0.2 * torch.randn(S, generator=g,
                                                                  dtype=torch.float64),
                         torch.full((S,), 0.6, dtype=torch.float64)], 1)
    d = m.simulate(m.theta_to_values(theta), ReversalDesign(n_trials=120), g)
    spec = HierSpec(m, d, covariates=X, covariate_names=("c",))
    post = run_svi(spec, SviSpec("mvn", steps=800, draws=1000, seed=0))
    b = post.samples["coef"][0, :, 0, 0]               # (draws,) effect on alpha's θ
    lo, hi = torch.quantile(b, torch.tensor([0.05, 0.95], dtype=b.dtype))
    assert lo < 0.8 < hi and lo > 0


def test_delta_rule_latents_equal_a_trial_by_trial_transcription():
    from zltorch.fit.inference.bayes.latents import latents

    m = RW2()
    d = _sim(m, ReversalDesign(n_trials=40, every=15), 3, seed=4)
    vals = {"alpha_win": torch.tensor([0.3, 0.6, 0.1]),
            "alpha_loss": torch.tensor([0.2, 0.05, 0.7]), "beta": torch.tensor([2.0, 5.0, 1.0])}
    lat = latents(m, {n: v.double()[None] for n, v in vals.items()}, d)
    for s in range(3):
        Q = [0.0, 0.0]
        for t in range(40):
            a, o = int(d.responses[s, t]), float(d.outcomes[s, t])
            pe = o - Q[a]
            assert float(lat["Q_0"][0, s, t]) == pytest.approx(Q[0], abs=1e-10)
            assert float(lat["PE"][0, s, t]) == pytest.approx(pe, abs=1e-10)
            rate = vals["alpha_win"][s] if o > 0 else vals["alpha_loss"][s]
            Q[a] += float(rate) * pe


def test_zl_latents_have_the_weights_entering_each_trial():
    """ZL's W and V at the MAP (the torch pass's state before each trial): W starts at the
    network's initial weights, V = 2 / (1 + exp(-kappa VX)) - 1 lies in (-1, 1), and learning
    changes W; with several draws only the kernel's latents (no weights)."""
    from zltorch.fit.inference.bayes.latents import latents
    from zltorch.fit.models.zl.likelihood import FITTING_BASE

    m = ZLModel("softmax")
    assert "w_init" not in m.names and float(FITTING_BASE.w_init_sd) == 0
    d = _sim(m, BanditDesign(n_trials=12), 2, seed=3)
    g = torch.Generator().manual_seed(1)
    vals = {n: v.double()[None] for n, v in m.sample_values(2, g).items()}
    lat = latents(m, vals, d)
    W = torch.stack([v[0] for k, v in lat.items() if k.startswith("W_")])    # (n, S, T)
    assert W.shape[1:] == (2, 12) and "W_1_US" in lat and "W_0_CS0" in lat
    assert torch.allclose(W[:, :, 0], torch.full_like(W[:, :, 0], float(FITTING_BASE.w_init)))
    V = torch.stack([v for k, v in lat.items() if k.startswith("V_")])
    assert bool((V.abs() < 1).all())
    assert float((W[..., 1:] - W[..., :-1]).abs().max()) > 0        # the weights learn
    two = latents(m, {n: v.expand(2, -1) for n, v in vals.items()}, d)
    assert "Y_0" in two and not any(k.startswith("W_") for k in two)


def _fit_bayes(argv):
    import importlib.util
    import sys
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "fit_bayes", Path(__file__).parents[1] / "fitting" / "fit_bayes.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["fit_bayes"] = mod          # dataclasses resolve the Args annotations there
    spec.loader.exec_module(mod)
    try:
        return mod.main([str(a) for a in argv])
    except SystemExit as e:
        return e.code


def test_fit_bayes_bad_input_exits_2_naming_it(tmp_path, small_bandit, capsys):
    from zltorch.fit.data.designs import write_choices

    data = write_choices(small_bandit, tmp_path / "d.txt")
    cov = _write(tmp_path, "subject,name,value\nsim0,age,3\n")
    out = tmp_path / "out"
    assert _fit_bayes([data, "--covariates", cov, "--out", out]) == 2
    assert "no value for subject 'sim1'" in capsys.readouterr().err
    assert not out.exists() and not (tmp_path / "out.partial").exists()
    assert _fit_bayes([data, "--models", "rw,nope", "--out", out]) == 2
    assert "unknown model 'nope'" in capsys.readouterr().err


@pytest.mark.slow
def test_kfold_refits_score_the_held_out_trials():
    """Two folds refitted in one NUTS run: each held-out trial gets a finite elpd, and it equals
    the log mean probability of that trial under the fit without it (checked for one)."""
    from zltorch.fit.inference.bayes.compare import kfold_refit

    d = _sim(RW(), BanditDesign(n_trials=20), 3, seed=6)
    spec = HierSpec(RW(), d, prior="hbayesdm")
    obs = np.array([0, 5, 30, 59])
    res = kfold_refit(spec, obs, NutsSpec(draws=15, warmup=15, max_tree_depth=4), folds=2)
    elpd = np.asarray(res["elpd_i"])
    assert elpd.shape == (4,) and np.isfinite(elpd).all() and (elpd < 0).all()
    assert elpd[0] == pytest.approx(math.log(0.5))    # trial 0: Q = 0, p = 1/2 for any draw


def test_constant_log_likelihood_is_exact_not_a_bad_k(small_nuts):
    spec, post = small_nuts
    idata, _ = to_inference_data(spec, post)
    tab = loo_tables(idata)["trial"]
    # every subject's first trial has p = 1/2 in every draw
    assert tab["pareto_k"]["constant (exact)"] >= spec.data.n_subjects
    assert np.isfinite(tab["k"]).all() and sum(tab["pareto_k"].values()) == tab["n"]
