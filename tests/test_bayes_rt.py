"""The RL-DDMs' batched likelihood of the Bayesian fits without a trial loop
(zltorch.fit.inference.bayes.rt_loglik, Eq. B2) against the models' own trial loop: values and
gradients, every chain x subject in one call; and its refusal of data it does not cover."""

import pytest
import torch

from zltorch.fit.data.pst import PSTDesign
from zltorch.fit.inference.bayes.loglik import batched_trial_logp
from zltorch.fit.inference.bayes.rt_loglik import loop_free_rt, rl_values, rt_trial_logp
from zltorch.fit.models.ddm.models import RT_MODELS


def _data(S=3, seed=0):
    truth = {"a": torch.full((S,), 1.6), "t0": torch.full((S,), 0.3),
             "v": torch.full((S,), 4.0), "alpha": torch.full((S,), 0.3)}
    return RT_MODELS["rlddm"].simulate(truth, PSTDesign(trials_per_pair=12),
                                       torch.Generator().manual_seed(seed))


def _values(model, C, S, seed):
    g = torch.Generator().manual_seed(seed)
    theta = torch.randn(C * S, model.k, generator=g, dtype=torch.float64) * 0.7
    vals = model.theta_to_values(theta)
    return {n: v.reshape(C, S).detach() for n, v in vals.items()}


@pytest.mark.parametrize("name", ["rlddm", "rlddm2", "ddm"])
def test_the_loop_free_likelihood_is_the_trial_loop(name):
    model, data = RT_MODELS[name], _data()
    data.rt[0, 5] = float("nan")                   # a trial without an RT: its choice only
    C, S = 2, data.n_subjects
    values = {n: v.requires_grad_(True) for n, v in _values(model, C, S, 4).items()}
    assert loop_free_rt(model, data)
    fast = rt_trial_logp(model, values, data)
    flat = {n: v.reshape(C * S) for n, v in values.items()}
    slow = model.trial_logp(flat, data, torch.arange(S).repeat(C)).reshape(C, S, -1)
    assert torch.allclose(fast, slow, rtol=1e-12, atol=1e-12)
    w = torch.randn(fast.shape, generator=torch.Generator().manual_seed(1), dtype=fast.dtype)
    g_fast = torch.autograd.grad((fast * w).sum(), list(values.values()))
    g_slow = torch.autograd.grad((slow * w).sum(), list(values.values()))
    for a, b in zip(g_fast, g_slow):
        assert torch.allclose(a, b, rtol=1e-9, atol=1e-10)
    assert torch.allclose(batched_trial_logp(model, values, data), fast)


def test_rlddm_values_start_at_q_init_and_follow_the_delta_rule():
    model, data = RT_MODELS["rlddm"], _data(S=1)
    data.q_init = 0.3
    v = {"v": torch.ones(1, 1), "alpha": torch.full((1, 1), 0.25)}
    q = rl_values(model, v, data)[0, 0]                                 # (T, A)
    Q = torch.full((3, 2), 0.3, dtype=torch.float64)
    for t in range(data.responses.shape[1]):
        c, a = int(data.cues[0, t]), int(data.responses[0, t])
        assert torch.allclose(q[t], Q[c], atol=1e-12)
        Q[c, a] += 0.25 * (float(data.outcomes[0, t]) - Q[c, a])


def test_data_outside_its_reach_take_the_loop():
    model, data = RT_MODELS["rlddm2"], _data(S=1)
    data.outcomes[0, 2] = 0.5                      # feedback not in {0, 1}: the rate's sign
    assert not loop_free_rt(model, data)
    with pytest.raises(ValueError, match="feedback in"):
        rl_values(model, _values(model, 1, 1, 0), data)
