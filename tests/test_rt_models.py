"""The drift-diffusion models (zltorch.fit.models.ddm.models): the RL-DDM against HDDM's own
likelihood (hddm_wfpt.wiener_like_rlddm, test-only), the fast derivatives against autograd,
the choice / RT split, the PST simulator and the bad input of issue 21."""

import math

import numpy as np
import pytest
import torch

from zltorch.fit.data.pst import PSTDesign
from zltorch.fit.inference.ml import autograd_grad_fn, fit_ml, hessian_from_grad
from zltorch.fit.models.ddm.models import DDM, RLDDM, RLDDM2, RT_FLOOR
from zltorch.fit.models.ddm.sampler import sample_wiener


def _sim(model, S=3, per_pair=20, seed=0, **values):
    vals = {n: torch.full((S,), float(values.get(n, d.default)), dtype=torch.float64)
            for n, d in model.dims.items()}
    return model.simulate(vals, PSTDesign(trials_per_pair=per_pair),
                          torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("dual", [False, True])
def test_rlddm_equals_hddm_wiener_like_rlddm(dual):
    wfpt = pytest.importorskip("hddm_wfpt").wfpt
    model = RLDDM2(p_outlier=0.05) if dual else RLDDM(p_outlier=0.05)
    data = _sim(model, S=2, per_pair=25, v=3.0, alpha=0.3, alpha_pos=0.4, alpha_neg=0.15)
    vals = {"a": 1.6, "t0": 0.2, "v": 2.5, "alpha": 0.35, "alpha_pos": 0.45, "alpha_neg": 0.2}
    lp = model.trial_logp({n: torch.tensor([vals[n]] * 2, dtype=torch.float64)
                           for n in model.names}, data)
    w_out = math.exp(model.log_contaminant(data))
    logit = lambda p: math.log(p / (1 - p))  # noqa: E731  (HDDM's rates are on the logit scale)
    for s in range(2):
        n = int(data.n_trials[s])
        first = torch.zeros(n, dtype=torch.bool)   # HDDM does not score a pair's first trial
        for c in range(3):
            first[int(torch.nonzero(data.cues[s, :n] == c)[0])] = True
        mine = float(lp[s, :n][~first].sum())
        resp = data.responses[s, :n].numpy().astype(np.int64)
        x = data.rt[s, :n].numpy() * np.where(resp == 1, 1, -1)
        ref = wfpt.wiener_like_rlddm(
            x, resp, data.outcomes[s, :n].numpy().astype(np.float64),
            data.cues[s, :n].numpy().astype(np.int64), 0.5,
            logit(vals["alpha_neg"] if dual else vals["alpha"]),
            logit(vals["alpha_pos"]) if dual else 100.0, vals["v"], 0.0, vals["a"], 0.5, 0.0,
            vals["t0"], 0.0, 1e-12, p_outlier=0.05, w_outlier=w_out)
        assert mine == pytest.approx(ref, rel=1e-6)


@pytest.mark.parametrize("model", [DDM(), RLDDM(), RLDDM2(), RLDDM(p_outlier="fit")],
                         ids=lambda m: m.name + ("_fit_p" if m.fit_outlier else ""))
def test_fast_derivatives_match_autograd(model):
    data = _sim(model, S=3, per_pair=8, seed=1)
    data.rt[0, 3] = math.nan                      # a choice-only trial
    data.rt[1, 5] = 0.07                          # before t0: the contaminant's alone
    agents = torch.tensor([0, 1, 2, 1])
    train = torch.rand(data.mask.shape, generator=torch.Generator().manual_seed(2)) < 0.8
    th = 0.4 * torch.randn(4, model.k, generator=torch.Generator().manual_seed(3),
                           dtype=torch.float64)
    fast = model.grad_fn_factory(model, data, agents, train)
    ll, g, H = fast.hessian(th)
    ll2, g2, H2 = hessian_from_grad(autograd_grad_fn(model, data, agents, train), th, 1e-5)
    assert torch.allclose(ll, ll2, rtol=0, atol=1e-9)
    assert torch.allclose(g, g2, rtol=1e-9, atol=1e-8)
    assert torch.allclose(H, H2, rtol=1e-4, atol=1e-4 * float(H2.abs().max()))
    assert torch.allclose(fast.loglik(th[None])[0], ll, rtol=0, atol=1e-9)


def test_choice_and_rt_parts():
    model = RLDDM()
    data = _sim(model, S=2, per_pair=10, seed=4)
    data.rt[1, :] = math.nan                      # a subject with no RT: its choices only
    vals = {n: torch.full((2,), d.default, dtype=torch.float64) for n, d in model.dims.items()}
    choice, rt = model.trial_parts(vals, data)
    assert torch.allclose(choice + rt, model.trial_logp(vals, data))
    assert float(rt[1].abs().sum()) == 0.0 and float(rt[0].abs().sum()) > 0
    drift = model.drifts(model._values(vals, 2, torch.float64), data, torch.arange(2))
    p_c = torch.sigmoid(torch.where(data.responses == 1, 1.0, -1.0) * drift * 1.5)
    assert torch.allclose(choice[data.mask], torch.log(0.95 * p_c + 0.025)[data.mask])


def test_pst_design_and_simulator():
    model = DDM(p_outlier=0.0)
    S = 400
    vals = {"a": torch.full((S,), 1.5, dtype=torch.float64),
            "t0": torch.full((S,), 0.3, dtype=torch.float64),
            "v_AB": torch.full((S,), 1.2, dtype=torch.float64),
            "v_CD": torch.full((S,), 0.4, dtype=torch.float64),
            "v_EF": torch.zeros(S, dtype=torch.float64)}
    d = model.simulate(vals, PSTDesign(trials_per_pair=10), torch.Generator().manual_seed(5))
    assert d.task == "pst" and d.n_cues == 3 and bool(d.has_rt.eq(d.mask).all())
    for c, v in enumerate((1.2, 0.4, 0.0)):
        sel = d.cues == c
        assert int(sel.sum()) == 10 * S
        p = float(d.responses[sel].double().mean())
        assert abs(p - 1 / (1 + math.exp(-v * 1.5))) < 4 * math.sqrt(0.25 / (10 * S))
        mean_dt = 1.5 ** 2 / 4 if v == 0 else 1.5 / (2 * v) * math.tanh(1.5 * v / 2)
        assert abs(float(d.rt[sel].mean()) - 0.3 - mean_dt) < 0.02
    # feedback follows the pair's probability for the better option
    better = (d.cues == 0) & (d.responses == 1)
    assert abs(float(d.outcomes[better].mean()) - 0.8) < 0.03
    design = PSTDesign.from_data(d.subset([0, 1]))
    assert torch.equal(design.cues(4)[2], d.cues[0]) and bool(design.mask(2).all())


def test_sampler_mean_decision_time():
    g = torch.Generator().manual_seed(6)
    N = 100000
    for v, a in ((0.0, 1.2), (2.0, 1.8), (-1.0, 2.5)):
        up, rt = sample_wiener(torch.full((N,), v), torch.full((N,), a), torch.zeros(N), g)
        mean = a * a / 4 if v == 0 else a / (2 * v) * math.tanh(a * v / 2)
        assert abs(float(rt.mean()) - mean) < 4 * float(rt.std()) / math.sqrt(N)
        assert abs(float(up.double().mean()) - 1 / (1 + math.exp(-v * a))) < 0.006


def test_rt_below_the_t0_bound_is_refused():
    model = RLDDM()
    data = _sim(model, S=2, per_pair=10, seed=7)
    data.rt[1, 4] = RT_FLOOR / 2
    with pytest.raises(ValueError, match=r"subject 'sim1', trial 4: rt=0.025 s is at or below"):
        fit_ml(model, data, n_starts=1)
