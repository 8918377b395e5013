"""The Rescorla-Wagner model ``rw`` of the registry (zltorch.fit.models.delta_rule.RW) and the
train / test split (zltorch.fit.data.splits): a golden value, gradients, parameter recovery by
the generic ML fit, held-out scores, real bandit data.  (The tests of the 0.1 ``zltorch.fit.rw``
API, ported: rw_loglik is ``get_model("rw").loglik``, fit_rw is ``fit_ml`` of that model.)"""

import math

import pytest
import torch

from example_data import BANDIT, needs_bandit
from zltorch.fit.data import ReversalDesign, split_trials
from zltorch.fit.data.choices import choice_data_from_tensors, load_choices
from zltorch.fit.inference import fit_ml
from zltorch.fit.models import get_any_model

RW = get_any_model("rw")


def _values(alpha, beta):
    return {"alpha": torch.as_tensor(alpha, dtype=torch.float64),
            "beta": torch.as_tensor(beta, dtype=torch.float64)}


def _simulate(alpha, beta, design, seed):
    return RW.simulate(_values(alpha, beta), design, torch.Generator().manual_seed(seed))


def test_loglik_two_trials_by_hand():
    # Trial 1: Q = (0, 0) -> P(0) = 1/2; outcome +1 -> Q0 = 0 + 0.5 * (1 - 0) = 0.5.
    # Trial 2: P(1) = 1 / (1 + e^{beta * 0.5}) with beta = 2 -> 1 / (1 + e).
    d = choice_data_from_tensors(torch.tensor([[0, 1]]), torch.tensor([[1.0, -1.0]]), 2)
    ll = RW.loglik(_values([0.5], [2.0]), d)
    assert ll.shape == (1,)
    assert ll.item() == pytest.approx(math.log(0.5) - math.log(1 + math.e), abs=1e-12)
    # Padding (mask False) contributes nothing and does not update Q.
    d2 = choice_data_from_tensors(
        torch.tensor([[0, 1, 1], [0, 0, 0]]), torch.tensor([[1.0, -1.0, 0.0], [1.0, 1.0, 1.0]]), 2,
        mask=torch.tensor([[True, True, False], [True, True, True]]),
    )
    ll2 = RW.loglik(_values([0.5, 0.5], [2.0, 2.0]), d2)
    assert ll2[0].item() == pytest.approx(ll.item(), abs=1e-12)


def test_gradient_matches_finite_differences():
    d = _simulate([0.3, 0.6, 0.1], [1.0, 3.0, 2.0], ReversalDesign(n_trials=25), seed=1)
    alpha = torch.tensor([0.35, 0.55, 0.2], dtype=torch.float64, requires_grad=True)
    beta = torch.tensor([1.2, 2.5, 1.7], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: RW.loglik({"alpha": a, "beta": b}, d),
                                    (alpha, beta), eps=1e-6, atol=1e-6)


def test_parameter_recovery():
    g = torch.Generator().manual_seed(42)
    S, T = 30, 200
    alpha = 0.1 + 0.7 * torch.rand(S, generator=g, dtype=torch.float64)
    beta = 0.5 + 4.5 * torch.rand(S, generator=g, dtype=torch.float64)
    # 0.8 / 0.2 with a reversal every 50 trials, so learning keeps showing in the choices
    d = _simulate(alpha, beta, ReversalDesign(n_trials=T, every=50), seed=43)
    fit = fit_ml(RW, d, n_starts=4, seed=1, max_iter=25)
    r_alpha = torch.corrcoef(torch.stack([alpha, fit.values["alpha"]]))[0, 1].item()
    r_beta = torch.corrcoef(torch.stack([beta, fit.values["beta"]]))[0, 1].item()
    assert r_alpha > 0.7, r_alpha
    assert r_beta > 0.7, r_beta
    # the ML fit is at least as good as the true parameters on every subject
    assert (fit.loglik >= RW.loglik(_values(alpha, beta), d) - 1e-6).all()
    assert torch.allclose(fit.aic, 4 - 2 * fit.loglik)
    assert torch.allclose(fit.bic, 2 * math.log(T) - 2 * fit.loglik)


def test_fit_is_seeded():
    d = _simulate([0.4] * 5, [2.0] * 5, ReversalDesign(n_trials=60), seed=3)
    f1 = fit_ml(RW, d, n_starts=3, seed=7, max_iter=15)
    f2 = fit_ml(RW, d, n_starts=3, seed=7, max_iter=15)
    assert all(torch.equal(f1.values[k], f2.values[k]) for k in ("alpha", "beta"))


def test_split_and_heldout():
    d = _simulate([0.4] * 6, [2.0] * 6, ReversalDesign(n_trials=50), seed=4)
    train, test = split_trials(d, "last", 0.2)
    assert (train.sum(1) == 40).all() and (test.sum(1) == 10).all() and not (train & test).any()
    assert test[:, -10:].all()
    tr_odd, te_odd = split_trials(d, "odd")
    assert te_odd[:, 1::2].all() and not te_odd[:, ::2].any()
    fit = fit_ml(RW, d, n_starts=3, seed=0, train_mask=train, max_iter=20)
    assert (fit.n_trials == 40).all()
    held = fit.heldout_loglik(d, test)
    # train and test likelihoods of the same parameters add up to the full likelihood
    full = RW.loglik(fit.values, d)
    assert torch.allclose(fit.loglik + held, full)
    with pytest.raises(ValueError, match="holdout"):
        split_trials(d, "random")


@needs_bandit
def test_real_bandit_fit_beats_chance():
    d = load_choices(BANDIT)
    fit = fit_ml(RW, d, n_starts=5, seed=0, max_iter=30)
    total = fit.loglik.sum().item()
    chance = 20 * 100 * math.log(0.5)
    assert total > chance, (total, chance)
    alpha, beta = fit.values["alpha"], fit.values["beta"]
    assert ((alpha > 0) & (alpha < 1)).all() and (beta > 0).all()
