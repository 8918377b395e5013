"""Choice models: trial_logp against slow scalar transcriptions, closed-form derivatives against
autograd, simulate -> fit recovers the parameters."""

import math

import pytest
import torch

from zltorch.fit.data.choices import choice_data_from_tensors
from zltorch.fit.data.designs import GngDesign, ReversalDesign
from zltorch.fit.inference.ml import autograd_grad_fn, fit_ml, hessian_from_grad
from zltorch.fit.models import GNG, MODELS, RW, get_model
from zltorch.fit.models.closed_form import fast_grad_factory, gng_grad_factory


# ------------------------------------------------------------------ scalar transcriptions
def slow_rw(alpha_win, alpha_loss, beta, resp, cues, outc, n_resp, n_cues):
    Q = [[0.0] * n_resp for _ in range(n_cues)]
    out = []
    for a, c, o in zip(resp, cues, outc):
        z = [beta * q for q in Q[c]]
        lse = math.log(sum(math.exp(v) for v in z))
        out.append(z[a] - lse)
        rate = alpha_win if o > 0 else alpha_loss
        Q[c][a] += rate * (o - Q[c][a])
    return out


def slow_gng(xi, ep, b, pi, rho_rew, rho_pun, resp, cues, outc):
    """hBayesDM gng_m4.stan, line by line."""
    qg, qng, sv = [0.0] * 4, [0.0] * 4, [0.0] * 4
    out = []
    for y, c, o in zip(resp, cues, outc):
        wg = qg[c] + b + pi * sv[c]
        wng = qng[c]
        p = 1 / (1 + math.exp(-(wg - wng)))
        p = p * (1 - xi) + xi / 2
        out.append(math.log(p) if y == 1 else math.log(1 - p))
        rho = rho_rew if o >= 0 else rho_pun
        sv[c] += ep * (rho * o - sv[c])
        if y == 1:
            qg[c] += ep * (rho * o - qg[c])
        else:
            qng[c] += ep * (rho * o - qng[c])
    return out


def _data(task, S=3, T=25, n_resp=2, n_cues=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    resp = torch.randint(0, n_resp, (S, T), generator=g)
    cues = torch.randint(0, n_cues, (S, T), generator=g)
    outc = torch.randint(-1, 2, (S, T), generator=g).double()
    mask = torch.ones(S, T, dtype=torch.bool)
    mask[1, T - 5:] = False  # a shorter subject
    return choice_data_from_tensors(resp, outc, n_resp, cues=cues, mask=mask, task=task,
                                    n_cues=n_cues)


@pytest.mark.parametrize("name", ["rw", "rw2"])
def test_rw_family_trial_logp_matches_scalar_loop(name):
    d = _data("bandit", n_resp=3, n_cues=2)
    m = get_model(name)
    vals = {"alpha": torch.tensor([0.2, 0.5, 0.9]), "alpha_win": torch.tensor([0.2, 0.5, 0.9]),
            "alpha_loss": torch.tensor([0.6, 0.1, 0.3]), "beta": torch.tensor([0.5, 2.0, 7.0])}
    vals = {k: v.double() for k, v in vals.items() if k in m.names}
    lp = m.trial_logp(vals, d)
    for s in range(3):
        n = int(d.n_trials[s])
        aw = float(vals.get("alpha", vals.get("alpha_win"))[s])
        al = float(vals.get("alpha", vals.get("alpha_loss"))[s])
        ref = slow_rw(aw, al, float(vals["beta"][s]), d.responses[s, :n].tolist(),
                      d.cues[s, :n].tolist(), d.outcomes[s, :n].tolist(), 3, 2)
        assert lp[s, :n].tolist() == pytest.approx(ref, abs=1e-12)
        assert (lp[s, n:] == 0).all()


def test_gng_trial_logp_matches_scalar_loop():
    d = _data("gng", S=3, T=40, n_resp=2, n_cues=4, seed=1)
    m = GNG()
    vals = {"xi": [0.05, 0.2, 0.01], "ep": [0.1, 0.4, 0.8], "b": [0.5, -1.0, 2.0],
            "pi": [0.3, 1.2, -0.4], "rhoRew": [3.0, 8.0, 1.0], "rhoPun": [5.0, 2.0, 12.0]}
    vals = {k: torch.tensor(v, dtype=torch.float64) for k, v in vals.items()}
    lp = m.trial_logp(vals, d)
    for s in range(3):
        n = int(d.n_trials[s])
        ref = slow_gng(*(float(vals[k][s]) for k in m.names), d.responses[s, :n].tolist(),
                       d.cues[s, :n].tolist(), d.outcomes[s, :n].tolist())
        assert lp[s, :n].tolist() == pytest.approx(ref, abs=1e-12)


def test_rw_applies_to_gng_and_gng_only_to_gng():
    d = _data("gng", n_cues=4)
    assert RW().loglik({"alpha": 0.3, "beta": 2.0}, d).shape == (3,)
    with pytest.raises(ValueError, match="applies to tasks"):
        GNG().loglik(GNG().defaults(), _data("bandit"))


@pytest.mark.parametrize("name, factory", [("rw", fast_grad_factory), ("rw2", fast_grad_factory),
                                           ("gng", gng_grad_factory)])
def test_closed_form_derivatives_match_autograd(name, factory):
    m = MODELS[name]
    d = _data("gng" if name == "gng" else "bandit", S=5, T=30, n_cues=4 if name == "gng" else 2)
    g = torch.Generator().manual_seed(5)
    th = torch.randn(5, m.k, generator=g, dtype=torch.float64)
    mask = torch.rand(5, 30, generator=g) < 0.7  # a train mask: some trials only update
    ll_a, g_a, H_a = hessian_from_grad(autograd_grad_fn(m, d, torch.arange(5), mask), th, h=1e-5)
    ll_c, g_c, H_c = factory(m, d, torch.arange(5), mask).hessian(th)
    assert torch.allclose(ll_a, ll_c, atol=1e-10) and torch.allclose(g_a, g_c, atol=1e-9)
    assert torch.allclose(H_a, H_c, atol=1e-4 * (1 + float(H_a.abs().max())))


def test_hessian_from_grad_unbatched_is_the_same():
    m = RW()
    d = _data("bandit")
    th = torch.randn(3, 2, dtype=torch.float64)
    gf = autograd_grad_fn(m, d, torch.arange(3))
    a = hessian_from_grad(gf, th)
    b = hessian_from_grad(gf, th, batched=False)
    assert all(torch.allclose(x, y) for x, y in zip(a, b))


# ------------------------------------------------------------------ recovery
def _r(x, y):
    return float(torch.corrcoef(torch.stack([x.double(), y.double()]))[0, 1])


@pytest.mark.parametrize("name, design, n, r_min", [
    ("rw", ReversalDesign(n_trials=200), 60, {"alpha": 0.8, "beta": 0.8}),
    ("rw2", ReversalDesign(n_trials=300), 60, {"alpha_win": 0.6, "alpha_loss": 0.6, "beta": 0.6}),
    # gng_m4 at 400 trials: ep, rho and xi trade off (measured r 0.4-0.75, docs/group_fitting.md)
    ("gng", GngDesign(trials_per_cue=100), 40, {"xi": 0.45, "ep": 0.5, "b": 0.4, "pi": 0.4,
                                                "rhoRew": 0.25, "rhoPun": 0.4}),
])
def test_simulate_then_fit_recovers_parameters(name, design, n, r_min):
    m = MODELS[name]
    g = torch.Generator().manual_seed(11)
    true = m.sample_values(n, g)
    d = m.simulate(true, design, g)
    fit = fit_ml(m, d, n_starts=2, seed=0)
    ts, fs = m.fitting_scale(true), m.fitting_scale(fit.values)
    rs = {k: _r(ts[k], fs[k]) for k in m.names}
    for k, lo in r_min.items():
        assert rs[k] >= lo, (k, rs)
    # the fit is at least as good as the truth on (almost) every subject
    ll_true = m.loglik(true, d)
    assert float((fit.loglik >= ll_true - 1e-6).double().mean()) >= 0.95
