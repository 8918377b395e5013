"""ZL's own choice rule (zltorch/fit/models/zl/rule.py; kernel rule 1 in zl_fit_body.h): the
bivariate normal orthant against SciPy, the kernel against the torch reference (log-probabilities
and gradients, mu and the noise sd included), the simulator against the likelihood's probabilities,
and the rule's bad input."""

import math
import warnings

import pytest
import torch

from zltorch.fit.data.choices import choice_data_from_tensors
from zltorch.fit.inference.zl_fit import fit_zl
from zltorch.fit.inference.zl_recovery import sample_true_values
from zltorch.fit.models.zl.fused import fused_trial_logprobs
from zltorch.fit.models.zl.likelihood import (
    DEFAULT_RELAX,
    TaskMapping,
    simulate_zl_bandit,
    zl_params_from_values,
    zl_trial_logprobs,
)
from zltorch.fit.models.zl.rule import bvn_upper
from zltorch.kernels.fit import fit_available

needs_kernel = pytest.mark.skipif(not fit_available(),
                                  reason="the compiled kernel is not available")
NAMES = ("lambda_pos", "lambda_neg", "psi", "mu", "omega", "eta_i", "choice_noise", "lapse")


def test_bivariate_orthant_matches_scipy():
    stats = pytest.importorskip("scipy.stats")
    rho = 1 / math.sqrt(2)
    mvn = stats.multivariate_normal(mean=[0, 0], cov=[[1, rho], [rho, 1]])
    for h in (-3.0, -1.0, 0.0, 0.4, 2.5):
        for k in (-2.0, -0.3, 0.0, 1.0, 3.0):
            # P(X1 > h, X2 > k) = P(-X1 < -h, -X2 < -k)
            want = mvn.cdf([-h, -k])
            got = float(bvn_upper(torch.tensor(h, dtype=torch.float64),
                                  torch.tensor(k, dtype=torch.float64)))
            assert got == pytest.approx(want, abs=1e-7), (h, k)


def _task(S, T, seed, n_cues=1):
    g = torch.Generator().manual_seed(seed)
    resp = torch.randint(0, 2, (S, T), generator=g)
    outc = torch.where(torch.rand(S, T, generator=g) < 0.5, 1.0, -1.0).to(torch.float64)
    cues = torch.randint(0, n_cues, (S, T), generator=g) if n_cues > 1 else None
    mask = torch.ones(S, T, dtype=torch.bool)
    mask[-1, T - 5:] = False
    return choice_data_from_tensors(resp, outc, 2, cues=cues, mask=mask)


def _grads(values, data, mapping, backend, steps=None):
    leaves = {n: v.clone().requires_grad_(True) for n, v in values.items()}
    params, s, lapse = zl_params_from_values(leaves, rule="zl")
    lp = zl_trial_logprobs(params, s, data, lapse=lapse, mapping=mapping, backend=backend,
                           choice_rule="zl", firing_steps=steps)
    gs = torch.autograd.grad(lp.sum(), [leaves[n] for n in values])
    return lp.detach(), dict(zip(values, gs))


@needs_kernel
@pytest.mark.parametrize("outcome_us,n_cues,rts", [("win_appetitive", 1, False),
                                                  ("loss_aversive", 3, True)])
def test_kernel_matches_the_torch_reference(outcome_us, n_cues, rts):
    S, T = 5, 100
    data = _task(S, T, seed=21 + n_cues, n_cues=n_cues)
    values = {n: v.double() for n, v in
              sample_true_values(S, NAMES, torch.Generator().manual_seed(3 + n_cues)).items()}
    mapping = TaskMapping(outcome_us=outcome_us)
    steps = None
    if rts:   # response times known on about half the trials (firing steps), unknown elsewhere
        g = torch.Generator().manual_seed(9)
        steps = torch.randint(0, 25, (S, T), generator=g)
        steps[torch.rand(S, T, generator=g) < 0.5] = -1
    lp_f, g_f = _grads(values, data, mapping, "fused", steps)
    lp_t, g_t = _grads(values, data, mapping, "torch", steps)
    params, s, lapse = zl_params_from_values(values, rule="zl")
    _, res = fused_trial_logprobs(params, s, data, torch.arange(S), lapse=lapse, mapping=mapping,
                                  relax=DEFAULT_RELAX, dtype=torch.float64, rule="zl",
                                  firing_steps=steps, return_pass=True)
    # the firing step is the argmax of the per-step terms: a near tie may differ by rounding
    near = res.margin.amin(dim=1) < 1e-9
    if bool(near.any()):
        warnings.warn(f"subjects {near.nonzero().flatten().tolist()}: a firing step within "
                      f"rounding of a tie; not compared")
    ok = ~near
    assert torch.allclose(lp_f[ok], lp_t[ok], rtol=1e-12, atol=1e-12)
    for n in NAMES:
        a, b = g_f[n][ok], g_t[n][ok]
        # relative 1e-8, with an absolute floor at the rounding of sums of terms of size max|b|
        tol = 1e-8 * b.abs() + 1e-12 * (float(b.abs().max()) + 1.0)
        assert bool(((a - b).abs() <= tol).all()), (n, float((a - b).abs().max()))
    # mu is a continuous parameter under this rule (not only a threshold test)
    assert float(g_f["mu"].abs().max()) > 0
    # the firing steps vary over the window
    assert res.response_step[data.mask].unique().numel() >= 3


@needs_kernel
def test_simulated_choices_follow_the_likelihood():
    # B agents with the same parameters: those that chose, earned and fired alike on trial 1
    # share a state, so the frequency of each choice on trial 2 is the likelihood's P given the
    # observed firing step (the response time); and P(choice, step) on trial 1 is the frequency
    # of that event.
    B = 30000
    vals = {"lambda_pos": 0.3, "lambda_neg": 0.6, "psi": 0.999, "choice_noise": 0.15, "mu": 0.3}
    vals = {k: torch.full((B,), v, dtype=torch.float64) for k, v in vals.items()}
    sim, steps = simulate_zl_bandit(vals, (0.8, 0.2), 2, generator=torch.Generator().manual_seed(5),
                                    choice_rule="zl", return_steps=True)
    one = {k: v[:1] for k, v in vals.items()}
    params, s, _ = zl_params_from_values(one, rule="zl")
    key = sim.responses[:, 0] * 1000 + (sim.outcomes[:, 0] > 0) * 100 + steps[:, 0]
    values, counts = key.unique(return_counts=True)
    checked = 0
    for v in values[counts.argsort(descending=True)[:6]]:
        grp = key == v
        c1, o1, t1 = int(v) // 1000, 1.0 if (int(v) // 100) % 10 else -1.0, int(v) % 100
        probe = choice_data_from_tensors(torch.tensor([[c1, 0]]), torch.tensor([[o1, 1.0]]), 2)
        lp = zl_trial_logprobs(params, s, probe, choice_rule="zl",
                               firing_steps=torch.tensor([[t1, -1]]))
        n = int(grp.sum())
        p0 = math.exp(float(lp[0, 1]))
        freq = float((sim.responses[grp, 1] == 0).double().mean())
        assert abs(freq - p0) < 4 * math.sqrt(p0 * (1 - p0) / n) + 1e-3, (c1, o1, t1, freq, p0)
        # trial 1: P(c1 fired at t1) is the event's frequency (among those with that outcome)
        p_event = math.exp(float(lp[0, 0]))
        f_event = float(((sim.responses[:, 0] == c1) & (steps[:, 0] == t1)).double().mean())
        assert abs(f_event - p_event) < 4 * math.sqrt(p_event / B) + 1e-4, (c1, t1)
        checked += 1
    assert checked == 6


@needs_kernel
def test_fit_with_the_zl_rule_runs_and_improves():
    data = _task(4, 30, seed=2)
    fit, = fit_zl(data, choice_rule="zl", n_starts=2, iters=5, seed=0)
    assert "choice_noise" in fit.names and "temperature" not in fit.names
    assert fit.history[-1] >= fit.history[0]


def test_bad_input_of_the_rule():
    three = choice_data_from_tensors(torch.tensor([[2, 0]]), torch.tensor([[1.0, 1.0]]), 3)
    params, s, _ = zl_params_from_values({"choice_noise": torch.tensor([0.1])}, rule="zl")
    # three responses: the torch reference, with one warning (the kernel computes two)
    with pytest.warns(RuntimeWarning, match="3 responses"):
        lp = zl_trial_logprobs(params, s, three, choice_rule="zl")
    assert bool(torch.isfinite(lp).all()) and bool((lp < 0).all())
    with pytest.raises(ValueError, match="two"):
        zl_trial_logprobs(params, s, three, choice_rule="zl", backend="fused")
    with pytest.raises(ValueError, match="choice rule"):
        zl_trial_logprobs(params, s, three, choice_rule="argmax")
    with pytest.raises(ValueError, match="choice_noise"):
        fit_zl(three, names=("lambda_pos", "temperature"), choice_rule="zl")


@needs_kernel
def test_the_group_fit_takes_the_kernel_only_where_it_runs():
    # ZLModel's BHHH grad_fn (fit_ml, fit_em) comes from the kernel's scores; ZL's own rule on
    # three responses is torch-only, so fit_ml must get None (autograd), not a kernel error
    from zltorch.fit.models.zl.model import ZLModel

    three = choice_data_from_tensors(torch.tensor([[2, 0, 1]]), torch.tensor([[1.0, -1.0, 1.0]]),
                                     3)
    agents = torch.arange(1)
    assert ZLModel.grad_fn_factory(ZLModel("zl"), three, agents) is None
    assert ZLModel.grad_fn_factory(ZLModel("softmax"), three, agents) is not None
    assert ZLModel.grad_fn_factory(ZLModel("zl"), _task(1, 3, seed=1), agents) is not None


def test_the_k_response_integral_is_the_orthant_for_two_and_sums_to_one():
    """q_c for any number of responses (zl_rule_terms_k, one Gauss-Legendre integral) against
    the bivariate orthant for two, and P(each response) + P(none) = 1 for three and five."""
    from zltorch.fit.models.zl.rule import zl_rule_terms_k
    g = torch.Generator().manual_seed(0)
    B = 300
    mu = torch.full((B,), 0.35, dtype=torch.float64)
    s = torch.rand(B, generator=g, dtype=torch.float64) * 0.6 + 0.01
    y = torch.randn(B, 2, generator=g, dtype=torch.float64) * 0.3
    c = torch.randint(0, 2, (B,), generator=g)
    yc, yo = y.gather(1, c[:, None])[:, 0], y.gather(1, (1 - c)[:, None])[:, 0]
    want = bvn_upper((mu - yc) / s, (yo - yc) / (s * math.sqrt(2)))
    torch.testing.assert_close(zl_rule_terms_k(y, mu, s, c), want, rtol=0, atol=1e-13)
    for k in (3, 5):
        yk = torch.randn(B, k, generator=g, dtype=torch.float64) * 0.3
        none = torch.special.log_ndtr((mu[:, None] - yk) / s[:, None]).sum(1).exp()
        total = none + sum(zl_rule_terms_k(yk, mu, s, torch.full((B,), j)) for j in range(k))
        # 1e-10 at worst: at s = 0.01 the factors Φ(z + d) are steep steps inside the interval
        torch.testing.assert_close(total, torch.ones_like(total), rtol=0, atol=1e-9)


@pytest.mark.parametrize("arms", [(0.8, 0.5, 0.2), (0.7, 0.3)])
def test_torch_draw_follows_the_likelihood_for_any_number_of_arms(arms):
    """The torch simulator of ZL's rule (zl_rule_draw; the only one for more than two arms):
    on trial 1 every agent is in the same state, so each (response, step) event's frequency is
    its probability under the likelihood (firing steps given as response times)."""
    B = 20000
    vals = {"lambda_pos": 0.3, "lambda_neg": 0.6, "psi": 0.999, "choice_noise": 0.25}
    vals = {k: torch.full((B,), v, dtype=torch.float64) for k, v in vals.items()}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # the torch path's one warning
        sim, steps = simulate_zl_bandit(vals, arms, 1, generator=torch.Generator().manual_seed(3),
                                        choice_rule="zl", return_steps=True, backend="torch")
    one = {k: v[:1] for k, v in vals.items()}
    params, s, _ = zl_params_from_values(one, rule="zl")
    key = sim.responses[:, 0] * 100 + steps[:, 0]
    values, counts = key.unique(return_counts=True)
    n_arms = len(arms)
    for v in values[counts.argsort(descending=True)[:5]]:
        c, t = int(v) // 100, int(v) % 100
        probe = choice_data_from_tensors(torch.tensor([[c]]), torch.tensor([[1.0]]), n_arms)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            lp = zl_trial_logprobs(params, s, probe, choice_rule="zl",
                                   firing_steps=torch.tensor([[t]]))
        p = math.exp(float(lp[0, 0]))
        f = float((key == v).double().mean())
        assert abs(f - p) < 4 * math.sqrt(p / B) + 1e-4, (c, t, f, p)


def test_simulating_the_rule_with_a_lapse_is_refused():
    vals = {"choice_noise": torch.full((2,), 0.2, dtype=torch.float64),
            "lapse": torch.full((2,), 0.05, dtype=torch.float64)}
    with pytest.raises(ValueError, match="with a lapse is not implemented"):
        simulate_zl_bandit(vals, (0.7, 0.3), 3, choice_rule="zl")
