"""K-fold cross-validation by trial blocks and recovery at a fitted group distribution
(zltorch.fit.inference.gng_evaluate; issue 23): the folds partition the trials, elpd_kfold is the
sum of each fold's held-out score, and the recovery draws from the group distribution it is
given."""

import math

import pytest
import torch

from zltorch.fit.data.designs import GngDesign
from zltorch.fit.data.splits import block_folds, split_trials
from zltorch.fit.inference.gng_evaluate import group_recovery, kfold_elpd
from zltorch.fit.inference.ml import fit_ml
from zltorch.fit.models.delta_rule import get_model


def _gng_data(S=4, per_cue=10, seed=0):
    model = get_model("rw")
    g = torch.Generator().manual_seed(seed)
    return model.simulate(model.sample_values(S, g), GngDesign(trials_per_cue=per_cue), g)


def test_the_blocks_hold_every_trial_out_once():
    data = _gng_data()
    pairs = block_folds(data, 5)
    held = torch.stack([test for _, test in pairs]).long().sum(0)
    assert torch.equal(held, data.mask.long())
    for train, test in pairs:
        assert not bool((train & test).any()) and torch.equal(train | test, data.mask)
        assert int(test.sum(1).min()) == 8      # 40 trials in 5 blocks
    # the last block is the last fifth, split_trials' "last" held-out set
    assert torch.equal(pairs[-1][1], split_trials(data, "last", 0.2)[1])
    with pytest.raises(ValueError, match="k >= 2"):
        block_folds(data, 1)


def test_kfold_elpd_is_the_sum_of_the_held_out_blocks():
    data = _gng_data(seed=1)
    model = get_model("rw")
    res = kfold_elpd(model, data, k=4, starts=2, seed=3)
    manual = 0.0
    for train, test in block_folds(data, 4):
        fit = fit_ml(model, data, n_starts=2, seed=3, train_mask=train)
        manual += float(fit.heldout_loglik(data, test).sum())
    assert res["elpd"] == pytest.approx(manual, abs=1e-8)
    assert sum(res["per_fold"]) == pytest.approx(manual, abs=1e-8)
    assert res["n"] == int(data.mask.sum()) and res["se"] > 0
    # held-out trials score worse than the fitted ones on average
    full = fit_ml(model, data, n_starts=2, seed=3)
    assert res["elpd"] < float(full.loglik.sum())
    assert math.isfinite(res["elpd"])


def test_recovery_draws_from_the_group_distribution_it_is_given():
    model = get_model("rw")
    design = GngDesign(trials_per_cue=30)
    mean = torch.tensor([-0.5, 1.0], dtype=torch.float64)
    tight = group_recovery(model, mean, torch.diag(torch.tensor([1e-6, 1e-6])).double(),
                           design, n_sets=12, seed=0, starts=2)
    theta = model.values_to_theta(tight["true"])
    assert torch.allclose(theta, mean.expand(12, 2), atol=1e-2)
    wide = group_recovery(model, mean, torch.diag(torch.tensor([1.0, 1.0])).double(), design,
                          n_sets=30, seed=0, starts=2)
    assert set(wide["r"]) == set(model.names) and wide["n_trials"] == 120
    assert wide["r"]["beta"] > 0.5       # rw's beta is identified at 120 trials


def test_the_hierarchical_model_takes_a_zl_reading_fitting_mu():
    # ZL's threshold mu (and Eq. 5's sigma) share a name with the group-mean site: the
    # per-subject sites are subject_<name>
    pyro = pytest.importorskip("pyro")
    from zltorch.fit.inference.bayes.hierarchical import HierSpec, hierarchical_model
    from zltorch.fit.models.zl.gng_variants import gng_model
    model = gng_model("neuron_w0")
    data = model.simulate(model.sample_values(2, torch.Generator().manual_seed(0)),
                          GngDesign(trials_per_cue=2), torch.Generator().manual_seed(1))
    tr = pyro.poutine.trace(hierarchical_model).get_trace(HierSpec(model, data))
    assert {"mu", "subject_mu", "mu_mu", "subject_w_init", "loglik"} <= set(tr.nodes)


@pytest.mark.slow
def test_svi_loo_scores_every_trial():
    pytest.importorskip("pyro")
    from zltorch.fit.inference.gng_evaluate import svi_loo
    data = _gng_data(S=3, per_cue=8, seed=2)
    res = svi_loo(get_model("rw"), data, steps=300, draws=200, seed=0)
    assert len(res["pointwise"]) == int(data.mask.sum())
    assert math.isfinite(res["elpd_loo"]) and res["elpd_loo"] < 0
    assert res["elpd_loo"] > int(data.mask.sum()) * math.log(0.5) - 20   # not worse than chance
