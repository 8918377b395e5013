"""ZL on go/no-go (zltorch/fit/models/zl/gng.py; the extension of docs/model.md): one response
neuron, not firing is the no-go, Eq. 9's US mode per cue. The kernel (rule 1 with go_nogo) against
the torch reference (log-probabilities and gradients), the simulator against the likelihood, the
reading's consequences, and the fit reaching the likelihood of the true values."""

import math

import pytest
import torch

from zltorch.fit.data.choices import choice_data_from_tensors
from zltorch.fit.data.designs import GngDesign
from zltorch.fit.models.zl.gng import AVERSIVE_CUES, network_choices, trial_aversive
from zltorch.fit.models.zl.likelihood import FITTING_BASE, zl_params_from_values, zl_trial_logprobs
from zltorch.fit.models.zl.model import ZLModel
from zltorch.kernels.fit import fit_available

pytestmark = pytest.mark.skipif(not fit_available(), reason="the compiled kernel is not available")

NAMES = ("lambda_pos", "lambda_neg", "psi", "mu", "omega", "choice_noise", "lapse")


def _gng(S=5, per_cue=12, seed=0):
    model = ZLModel("zl")
    g = torch.Generator().manual_seed(seed)
    vals = model.sample_values(S, g)
    return model.simulate(vals, GngDesign(trials_per_cue=per_cue), generator=g), vals


def _grads(values, data, backend):
    leaves = {n: v.clone().requires_grad_(True) for n, v in values.items()}
    params, s, lapse = zl_params_from_values(leaves, FITTING_BASE, "zl")
    lp = zl_trial_logprobs(params, s, data, lapse=lapse, backend=backend, choice_rule="zl")
    gs = torch.autograd.grad(lp.sum(), list(leaves.values()))
    return lp.detach(), dict(zip(leaves, gs))


def test_the_reading_declared_once():
    # the avoid cues of hBayesDM's order are aversive; a go is the network firing
    assert AVERSIVE_CUES == (2, 3)
    assert trial_aversive(torch.tensor([0, 1, 2, 3])).tolist() == [False, False, True, True]
    assert network_choices(torch.tensor([1, 0])).tolist() == [0, -1]


def test_kernel_matches_the_torch_reference():
    data, _ = _gng(S=4, per_cue=10, seed=3)
    g = torch.Generator().manual_seed(4)
    from zltorch.fit.inference.zl_recovery import sample_true_values
    values = {n: v.double() for n, v in sample_true_values(4, NAMES, g).items()}
    lp_f, g_f = _grads(values, data, "fused")
    lp_t, g_t = _grads(values, data, "torch")
    assert torch.allclose(lp_f, lp_t, rtol=1e-12, atol=1e-12)
    for n in NAMES:
        a, b = g_f[n], g_t[n]
        tol = 1e-8 * b.abs() + 1e-12 * (float(b.abs().max()) + 1.0)
        assert bool(((a - b).abs() <= tol).all()), (n, float((a - b).abs().max()))
    # every go and every no-go has a probability; P(go) + P(no-go) = 1 on each trial
    assert bool((lp_f[data.mask] <= 1e-12).all())
    flipped = choice_data_from_tensors(1 - data.responses, data.outcomes, 2, cues=data.cues,
                                       task="gng", n_cues=4)
    params, s, lapse = zl_params_from_values(values, FITTING_BASE, "zl")
    # the first trial's state does not depend on the choice: its two probabilities sum to 1
    lp_other = zl_trial_logprobs(params, s, flipped, lapse=lapse, choice_rule="zl")
    total = lp_f[:, 0].exp() + lp_other[:, 0].exp()
    torch.testing.assert_close(total, torch.ones_like(total), rtol=0, atol=1e-12)


def test_simulated_go_rates_follow_the_likelihood():
    # B agents with the same parameters on one trial: the go frequency is P(go)
    B = 20000
    vals = {"lambda_pos": 0.3, "lambda_neg": 0.6, "psi": 0.999, "choice_noise": 0.3}
    vals = {k: torch.full((B,), v, dtype=torch.float64) for k, v in vals.items()}
    model = ZLModel("zl")
    sim = model.simulate(vals, GngDesign(trials_per_cue=1),
                         generator=torch.Generator().manual_seed(1))
    one = {k: v[:1] for k, v in vals.items()}
    params, s, _ = zl_params_from_values(one, FITTING_BASE, "zl")
    first = sim.cues[:, 0]
    for cue in range(4):
        grp = first == cue
        probe = choice_data_from_tensors(torch.tensor([[1]]), torch.tensor([[0.0]]), 2,
                                         cues=torch.tensor([[cue]]), task="gng", n_cues=4)
        p_go = math.exp(float(zl_trial_logprobs(params, s, probe, choice_rule="zl")[0, 0]))
        n = int(grp.sum())
        freq = float(sim.responses[grp, 0].double().mean())
        assert abs(freq - p_go) < 4 * math.sqrt(p_go * (1 - p_go) / n) + 1e-3, (cue, freq, p_go)


def _late_go_rates(lam_pos, lam_neg, noise):
    B = 400
    vals = {"lambda_pos": lam_pos, "lambda_neg": lam_neg, "psi": 0.999, "choice_noise": noise}
    vals = {k: torch.full((B,), v, dtype=torch.float64) for k, v in vals.items()}
    sim = ZLModel("zl").simulate(vals, GngDesign(trials_per_cue=60, p_correct=0.9),
                                 generator=torch.Generator().manual_seed(2))
    late = torch.zeros_like(sim.mask)
    late[:, 160:] = True
    return [float(sim.responses[(sim.cues == c) & late].double().mean()) for c in range(4)]


def test_learning_follows_the_cues_valence():
    """With lambda_pos much below lambda_neg (0.01, 1.0; noise 0.3) the network learns the task:
    it goes more for the go cues than for the no-go cues of the same valence, and more for win
    than for avoid cues (measured: 0.99, 0.44, 0.79, 0.32 over the last 80 trials)."""
    rate = _late_go_rates(0.01, 1.0, 0.3)
    assert rate[0] > rate[1] + 0.3, rate        # go-to-win above no-go-to-win
    assert rate[2] > rate[3] + 0.3, rate        # go-to-avoid above no-go-to-avoid


def test_with_comparable_lambdas_every_response_to_an_avoid_cue_is_reinforced():
    """The reading's consequence (docs/model.md): in the aversive mode every step after a
    response with P below Omega strengthens it (+lambda_pos T_R) and only the US steps weaken it
    (-lambda_neg), so with lambda_pos = 0.5, lambda_neg = 1 the network goes on every avoid-cue
    trial, the no-go one included; in the appetitive mode the same imbalance extinguishes going
    even where it is rewarded."""
    rate = _late_go_rates(0.5, 1.0, 0.15)
    assert rate[2] > 0.95 and rate[3] > 0.95, rate
    assert rate[0] < 0.2 and rate[1] < 0.2, rate


def test_softmax_rule_refuses_go_no_go():
    data, _ = _gng(S=2, per_cue=3)
    with pytest.raises(ValueError, match="does not apply to go/no-go"):
        ZLModel("softmax").check_data(data)
    params, s, _ = zl_params_from_values({"temperature": torch.full((2,), 0.3)}, FITTING_BASE)
    with pytest.raises(ValueError, match="go/no-go data need choice_rule='zl'"):
        zl_trial_logprobs(params, s, data)


def test_zl_fit_reaches_the_true_values_likelihood_on_go_no_go():
    from zltorch.fit.inference.ml import fit_ml
    model = ZLModel("zl")
    data, true = _gng(S=8, per_cue=30, seed=5)
    fit = fit_ml(model, data, n_starts=4, seed=0)
    ll_true = model.loglik(true, data)
    assert float(fit.loglik.sum()) >= float(ll_true.sum()) - 1e-6
