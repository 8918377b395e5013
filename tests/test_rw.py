"""Rescorla-Wagner softmax baseline: golden value, gradients, parameter recovery, real bandit
data."""

import math

import pytest
import torch

from example_data import BANDIT, needs_bandit
from zltorch.fit.data.choices import choice_data_from_tensors, load_choices
from zltorch.fit.inference.rw import fit_rw, heldout_loglik, rw_loglik, simulate_rw, split_trials


def test_loglik_two_trials_by_hand():
    # Trial 1: Q = (0, 0) -> P(0) = 1/2; outcome +1 -> Q0 = 0 + 0.5 * (1 - 0) = 0.5.
    # Trial 2: P(1) = 1 / (1 + e^{beta * 0.5}) with beta = 2 -> 1 / (1 + e).
    d = choice_data_from_tensors(torch.tensor([[0, 1]]), torch.tensor([[1.0, -1.0]]), 2)
    ll = rw_loglik(torch.tensor([0.5], dtype=torch.float64),
                   torch.tensor([2.0], dtype=torch.float64), d)
    assert ll.shape == (1,)
    assert ll.item() == pytest.approx(math.log(0.5) - math.log(1 + math.e), abs=1e-12)
    # Padding (mask False) contributes nothing and does not update Q.
    d2 = choice_data_from_tensors(
        torch.tensor([[0, 1, 1], [0, 0, 0]]), torch.tensor([[1.0, -1.0, 0.0], [1.0, 1.0, 1.0]]), 2,
        mask=torch.tensor([[True, True, False], [True, True, True]]),
    )
    ll2 = rw_loglik(torch.tensor([0.5, 0.5], dtype=torch.float64),
                    torch.tensor([2.0, 2.0], dtype=torch.float64), d2)
    assert ll2[0].item() == pytest.approx(ll.item(), abs=1e-12)


def test_loglik_broadcasts_over_starts():
    g = torch.Generator().manual_seed(0)
    d = simulate_rw(torch.full((4,), 0.3), torch.full((4,), 2.0), [0.7, 0.3], 30, g)
    a = torch.tensor([[0.2], [0.5]], dtype=torch.float64).expand(2, 4)
    b = torch.full((2, 4), 1.5, dtype=torch.float64)
    ll = rw_loglik(a, b, d)
    assert ll.shape == (2, 4)
    assert torch.allclose(ll[1], rw_loglik(a[1], b[1], d))


def test_gradient_matches_finite_differences():
    g = torch.Generator().manual_seed(1)
    d = simulate_rw(torch.tensor([0.3, 0.6, 0.1]), torch.tensor([1.0, 3.0, 2.0]), [0.8, 0.2], 25, g)
    alpha = torch.tensor([0.35, 0.55, 0.2], dtype=torch.float64, requires_grad=True)
    beta = torch.tensor([1.2, 2.5, 1.7], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: rw_loglik(a, b, d), (alpha, beta),
                                    eps=1e-6, atol=1e-6)


def test_parameter_recovery():
    g = torch.Generator().manual_seed(42)
    S, T = 30, 200
    alpha = 0.1 + 0.7 * torch.rand(S, generator=g, dtype=torch.float64)
    beta = 0.5 + 4.5 * torch.rand(S, generator=g, dtype=torch.float64)
    # 0.8 / 0.2 bandit with a reversal every 50 trials, so learning keeps showing in the choices.
    p = torch.tensor([0.8, 0.2], dtype=torch.float64)
    sched = torch.stack([p if (t // 50) % 2 == 0 else p.flip(0)
                         for t in range(T)])[:, None, :].expand(T, S, 2)
    d = simulate_rw(alpha, beta, sched, T, g)
    fit = fit_rw(d, n_starts=4, seed=1, max_iter=25)
    r_alpha = torch.corrcoef(torch.stack([alpha, fit["alpha"]]))[0, 1].item()
    r_beta = torch.corrcoef(torch.stack([beta, fit["beta"]]))[0, 1].item()
    assert r_alpha > 0.7, r_alpha
    assert r_beta > 0.7, r_beta
    # The ML fit is at least as good as the true parameters on every subject.
    assert (fit["loglik"] >= rw_loglik(alpha, beta, d) - 1e-6).all()
    assert torch.allclose(fit["aic"], 4 - 2 * fit["loglik"])
    assert torch.allclose(fit["bic"], 2 * math.log(T) - 2 * fit["loglik"])


def test_fit_is_seeded():
    g = torch.Generator().manual_seed(3)
    d = simulate_rw(torch.full((5,), 0.4), torch.full((5,), 2.0), [0.7, 0.3], 60, g)
    f1 = fit_rw(d, n_starts=3, seed=7, max_iter=15)
    f2 = fit_rw(d, n_starts=3, seed=7, max_iter=15)
    assert torch.equal(f1["alpha"], f2["alpha"]) and torch.equal(f1["beta"], f2["beta"])


def test_split_and_heldout():
    g = torch.Generator().manual_seed(4)
    d = simulate_rw(torch.full((6,), 0.4), torch.full((6,), 2.0), [0.75, 0.25], 50, g)
    train, test = split_trials(d, "last", 0.2)
    assert (train.sum(1) == 40).all() and (test.sum(1) == 10).all() and not (train & test).any()
    assert test[:, -10:].all()
    tr_odd, te_odd = split_trials(d, "odd")
    assert te_odd[:, 1::2].all() and not te_odd[:, ::2].any()
    fit = fit_rw(d, n_starts=3, seed=0, train_mask=train, max_iter=20)
    assert (fit["n_trials"] == 40).all()
    held = heldout_loglik(fit, d, test)
    # Train and test likelihoods of the same parameters add up to the full likelihood.
    full = rw_loglik(fit["alpha"], fit["beta"], d)
    assert torch.allclose(fit["loglik"] + held, full)
    with pytest.raises(ValueError, match="holdout"):
        split_trials(d, "random")


@needs_bandit
def test_real_bandit_fit_beats_chance():
    d = load_choices(BANDIT)
    fit = fit_rw(d, n_starts=5, seed=0, max_iter=30)
    total = fit["loglik"].sum().item()
    chance = 20 * 100 * math.log(0.5)
    assert total > chance, (total, chance)
    assert ((fit["alpha"] > 0) & (fit["alpha"] < 1)).all() and (fit["beta"] > 0).all()
