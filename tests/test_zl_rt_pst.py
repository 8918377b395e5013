"""ZL with response times on the PST (zltorch.fit.models.zl.rt_simulate, ZLTimeModel.trial_parts):
the simulator against the likelihood (the first trial's choice-and-RT histogram against the
density, later trials' choice frequencies against the likelihood's choice probabilities on the
simulated histories), the choice / RT split, and the contaminants on the DDMs' range."""

import math

import torch

from zltorch.fit.data.choices import choice_data_from_tensors
from zltorch.fit.data.pst import PSTDesign
from zltorch.fit.models.ddm.models import RT_FLOOR
from zltorch.fit.models.zl.rt_model import ZLTimeModel
from zltorch.fit.models.zl.timing import TimeSpec


def _values(S, **over):
    v = {"lambda_pos": 0.3, "lambda_neg": 0.2, "psi": 0.98, "choice_noise": 0.25, "t0": 0.3,
         "rt_step": 0.08, **over}
    return {k: torch.full((S,), float(x), dtype=torch.float64) for k, x in v.items()}


def _one_trial(c, r, cue=0):
    """ChoiceData of len(r) subjects with one trial each: response c, RT r, pair ``cue``."""
    n = r.shape[0]
    d = choice_data_from_tensors(torch.full((n, 1), c, dtype=torch.long), torch.zeros(n, 1), 2,
                                 cues=torch.full((n, 1), cue, dtype=torch.long), task="pst",
                                 n_cues=3)
    d.rt = r[:, None].to(torch.float64)
    return d


def test_the_first_trial_matches_the_density():
    """20,000 simulated first trials (every agent starts in the same state): their choice x RT
    histogram against the density integrated over each bin, contaminants (ε = 0.2) included."""
    R = 3.0
    model = ZLTimeModel(names=("lambda_pos", "choice_noise", "t0", "rt_step", "lapse"),
                        spec=TimeSpec(rt_max=R))
    S = 20000
    v = _values(S, lapse=0.2)
    v = {k: v[k] for k in model.names}
    design = PSTDesign(pairs=torch.zeros(1, 1, dtype=torch.long))
    sim = model.simulate(v, design, torch.Generator().manual_seed(5))
    edges = torch.linspace(RT_FLOOR, R, 31, dtype=torch.float64)
    fine = 200                                     # midpoints per bin
    one = {k: x[:1] for k, x in v.items()}
    for c in (0, 1):
        rts = sim.rt[:, 0][sim.responses[:, 0] == c]
        counts = torch.histc(rts, bins=30, min=RT_FLOOR, max=R)
        w = (edges[1:] - edges[:-1])[:, None] / fine
        mids = edges[:-1, None] + (torch.arange(fine, dtype=torch.float64)[None] + 0.5) * w
        grid = _one_trial(c, mids.reshape(-1))
        dens = model.trial_logp({k: x.expand(grid.n_subjects) for k, x in one.items()},
                                grid).exp().reshape(30, fine)
        expected = S * (dens * w).sum(dim=1)
        z = (counts - expected) / expected.clamp(min=1).sqrt()
        assert float(z.abs().max()) < 4.5, (c, counts, expected)
        assert abs(float(((counts - expected) ** 2 / expected.clamp(min=1)).sum()) - 30) < 30


def test_later_choices_match_the_likelihood_on_the_simulated_histories():
    """E[1{c_t = 1} | group] = E[P(c_t = 1 | history) | group]: the frequencies of the better
    option on trials 2-8, and on trial 2 within each (choice, outcome) of trial 1, against the
    mean choice probability the likelihood gives each simulated history; so the simulator's
    state after a trial is the likelihood's teacher-forced one."""
    model = ZLTimeModel(spec=TimeSpec(rt_max=4.0))
    S = 3000
    pairs = torch.tensor([[0, 0, 1, 0, 0, 1, 0, 0]])
    v = _values(S, lambda_pos=2.0, lambda_neg=1.0)
    sim = model.simulate(v, PSTDesign(pairs=pairs), torch.Generator().manual_seed(2))
    choice, _ = model.trial_parts(v, sim)
    p_obs = choice.exp()
    p_better = torch.where(sim.responses == 1, p_obs, 1 - p_obs)
    assert float(p_better[:, 1].std()) > 0.3          # the history moves the choice a lot
    groups = [torch.ones(S, dtype=torch.bool)] + [
        (sim.responses[:, 0] == c) & (sim.outcomes[:, 0] == o) for c in (0, 1) for o in (0, 1)]
    for t in range(1, 8):
        for g in (groups if t == 1 else groups[:1]):
            freq = sim.responses[g, t].double().mean()
            pred = p_better[g, t].mean()
            se = (pred * (1 - pred) / int(g.sum())).sqrt()
            assert abs(float((freq - pred) / se)) < 4.5, (t, freq, pred, int(g.sum()))


def test_the_choice_and_rt_parts_sum_to_the_joint_and_marginalise():
    model = ZLTimeModel(spec=TimeSpec(rt_max=4.0))
    S = 6
    sim = model.simulate(_values(S), PSTDesign(trials_per_pair=4), torch.Generator().manual_seed(1))
    sim.rt[0, 3] = math.nan                        # a trial without an RT: choice part only
    choice, rt = model.trial_parts(_values(S), sim)
    joint = model.trial_logp(_values(S), sim)
    assert torch.allclose(choice + rt, joint, atol=1e-10)
    assert float(rt[0, 3]) == 0.0
    # the choice part of the first trial is the density's integral over the RT range (c = 1)
    one = {k: x[:1].expand(4000) for k, x in _values(S).items()}
    r = RT_FLOOR + (torch.arange(4000, dtype=torch.float64) + 0.5) * (4.0 - RT_FLOOR) / 4000
    d = _one_trial(1, r, cue=int(sim.cues[0, 0]))
    mass = float(model.trial_logp(one, d).exp().mean()) * (4.0 - RT_FLOOR)
    c1, _ = model.trial_parts({k: x[:1] for k, x in one.items()}, _one_trial(1, r[:1],
                                                                          int(sim.cues[0, 0])))
    assert abs(mass - math.exp(float(c1[0, 0]))) < 2e-3


def test_simulated_pst_data_is_reproducible_and_masked():
    model = ZLTimeModel()
    design = PSTDesign(pairs=torch.tensor([[0, 1, 2, 0], [2, 1, 0, 0]]),
                       lengths=torch.tensor([4, 2]))
    a = model.simulate(_values(2), design, torch.Generator().manual_seed(9))
    b = model.simulate(_values(2), design, torch.Generator().manual_seed(9))
    assert torch.equal(a.responses, b.responses) and torch.allclose(a.rt, b.rt, equal_nan=True)
    assert a.task == "pst" and a.mask.tolist() == [[True] * 4, [True, True, False, False]]
    assert bool(torch.isnan(a.rt[1, 2:]).all()) and bool((a.rt[a.mask] > RT_FLOOR).all())
