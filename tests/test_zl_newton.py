"""fit_zl(optimizer="newton"): the Gauss-Newton (BHHH) fit on the kernel's per-trial scores.

The f, g, H it steps on are checked against autograd through the torch reference path (f and g
exactly, H as the outer product of autograd's per-trial gradients), and the fit against Adam on
simulated data: at least as good a log-likelihood from the same starts, with a fraction of the
passes."""

import pytest
import torch

from zltorch.fit.inference.zl_fit import fit_zl
from zltorch.fit.models.zl.likelihood import (
    DEFAULT_RELAX,
    FITTING_BASE,
    TaskMapping,
    simulate_zl_bandit,
    theta_to_values,
    zl_params_from_values,
    zl_trial_logprobs,
)
from zltorch.fit.models.zl.scores import score_fgh
from zltorch.fit.models.zl.spec import ZLChoiceSpec
from zltorch.kernels.fit import fit_available

pytestmark = pytest.mark.skipif(not fit_available(), reason="the compiled kernel is not available")


def _sim(S=4, T=60, seed=3, rule="softmax"):
    g = torch.Generator().manual_seed(seed)
    vals = {"lambda_pos": torch.full((S,), 0.2, dtype=torch.float64),
            "lambda_neg": torch.full((S,), 0.5, dtype=torch.float64),
            "psi": torch.full((S,), 0.995, dtype=torch.float64)}
    vals["temperature" if rule == "softmax" else "choice_noise"] = torch.full(
        (S,), 0.05 if rule == "softmax" else 0.5, dtype=torch.float64)
    return simulate_zl_bandit(vals, n_trials=T, generator=g, choice_rule=rule)


@pytest.mark.parametrize("rule", ["softmax", "zl"])
def test_score_fgh_is_the_gradient_and_the_bhhh_matrix(rule):
    data = _sim(T=16, rule=rule)      # T backward passes of the reference: kept short
    own = "temperature" if rule == "softmax" else "choice_noise"
    names = ("lambda_pos", "lambda_neg", "psi", own)
    S, T = data.responses.shape
    agents = torch.arange(S)
    mask = data.mask.clone()
    mask[:, T // 2:] = False        # a training mask: the state runs on, the terms stop
    theta = torch.randn(S, len(names), generator=torch.Generator().manual_seed(1),
                        dtype=torch.float64)
    spec = ZLChoiceSpec(names, FITTING_BASE, TaskMapping(), DEFAULT_RELAX, rule)
    fgh = score_fgh(data, spec, agents, mask.to(torch.float64))
    rows = torch.tensor([2, 0, 3])
    f, g, H = fgh(theta[rows], rows)

    th = theta.clone().requires_grad_(True)
    params, rp, lapse = zl_params_from_values(theta_to_values(th, names), FITTING_BASE, rule)
    backend = "torch" if rule == "softmax" else "fused"   # the ZL rule's reference: its tests
    lp = zl_trial_logprobs(params, rp, data, lapse=lapse, relax=DEFAULT_RELAX, backend=backend,
                           choice_rule=rule) * mask
    per_trial = torch.stack([torch.autograd.grad(lp[:, t].sum(), th, retain_graph=True)[0]
                             for t in range(T)], dim=1)          # (S, T, k)
    torch.testing.assert_close(f, -lp.sum(1)[rows].detach(), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(g, -per_trial.sum(1)[rows], rtol=1e-8, atol=1e-10)
    bhhh = torch.einsum("stk,stl->skl", per_trial, per_trial)[rows]
    torch.testing.assert_close(H, bhhh, rtol=1e-8, atol=1e-10)


def test_newton_fits_as_well_as_adam_in_fewer_passes():
    """The likelihood is multimodal (the decision step and the clips make it piecewise smooth):
    from one start, Newton and Adam often end in different optima. What fit_choices relies on:
    Newton with twice the starts (2 x 3 starts x <= 60 passes) reaches at least the total
    log-likelihood of Adam's 3 starts x 151 passes."""
    data = _sim(S=6, T=120, seed=5)
    adam = fit_zl(data, n_starts=3, iters=150, seed=2, optimizer="adam")[0]
    newton = fit_zl(data, n_starts=6, iters=60, seed=2, optimizer="newton")[0]
    assert newton.n_iter <= 60
    assert float(newton.loglik.sum()) >= float(adam.loglik.sum()), (newton.loglik, adam.loglik)
    # the per-trial terms cover every trial (held-out scores) and sums to the fitted loglik
    torch.testing.assert_close(newton.trial_logprobs(data).sum(1), newton.loglik)


def test_newton_is_reproducible_and_scores_held_out_trials():
    data = _sim(S=3, T=80, seed=7)
    train = data.mask.clone()
    train[:, 60:] = False
    a_full, a_tr = fit_zl(data, [data.mask, train], n_starts=2, iters=20, seed=4,
                          optimizer="newton")
    b_full, _ = fit_zl(data, [data.mask, train], n_starts=2, iters=20, seed=4,
                       optimizer="newton")
    for n in a_full.values:
        assert torch.equal(a_full.values[n], b_full.values[n])
    held = a_tr.heldout_loglik(data, data.mask & ~train)
    assert (held < 0).all()
    torch.testing.assert_close(a_tr.trial_logprobs(data)[:, :60].sum(1), a_tr.loglik)


def test_newton_needs_the_kernel():
    data = _sim(S=2, T=10)
    with pytest.raises(ValueError, match="optimizer='newton' needs the compiled kernel"):
        fit_zl(data, n_starts=1, iters=2, optimizer="newton", backend="torch")
    with pytest.raises(ValueError, match="optimizer='sgd'"):
        fit_zl(data, n_starts=1, iters=2, optimizer="sgd")


def test_zl_model_fits_by_bhhh_and_its_em_laplace_step_is_defined():
    """ZLModel's grad_fn gives fit_ml the kernel's gradient and -BHHH as the Hessian, so the MAP
    Hessian of the group EM (BHHH + the prior's precision) is positive definite on the
    piecewise-smooth likelihood, where central differences of the gradient were not (14 of 20
    subjects of the bandit data)."""
    from zltorch.fit.inference.em import fit_em
    from zltorch.fit.inference.ml import autograd_grad_fn
    from zltorch.fit.models.zl.model import ZLModel

    model = ZLModel("softmax")
    data = _sim(S=5, T=60, seed=11)
    agents = torch.arange(5)
    gf = ZLModel.grad_fn_factory(model, data, agents)
    theta = torch.randn(5, model.k, generator=torch.Generator().manual_seed(2),
                        dtype=torch.float64)
    ll, g, H = gf.hessian(theta)
    ll_ref, g_ref = autograd_grad_fn(model, data, agents)(theta)
    torch.testing.assert_close(ll, ll_ref, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(g, g_ref, rtol=1e-8, atol=1e-10)
    assert (torch.linalg.eigvalsh(-H) >= -1e-9).all()          # -BHHH: negative semi-definite
    em = fit_em(model, data, n_starts=2, max_iter=6, n_samples=0)
    assert em.flags == []                                        # every MAP Hessian is PD
    assert em.n_iter >= 3
    # why it stopped, one of fit_em's three reasons, and "converged" exactly when it converged
    assert em.stopped.startswith(("converged", "not converged in 6 iterations",
                                  "stopped: the Laplace evidence fell"))
    assert (em.stopped == "converged") == em.converged
