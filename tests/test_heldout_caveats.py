"""Held-out caveats (issue 18 item 3): one trial that decides a subject's held-out score or a
model comparison is flagged, and so is a group fit with too few subjects."""

import math

import torch

from zltorch.fit.inference.caveats import (
    MIN_TRIAL_P,
    bound_names,
    decisive_trial,
    subject_caveats,
    too_few_subjects,
)

CHANCE = math.log(0.5)


def _masks(S=2, T=6, n_test=3):
    valid = torch.ones(S, T, dtype=torch.bool)
    valid[S - 1, -1] = False                          # the last subject has one trial less
    rank = torch.cumsum(valid.long(), dim=1)
    n = valid.sum(dim=1, keepdim=True)
    test = valid & (rank > n - n_test)
    return valid, test


def test_a_near_impossible_trial_dominates_its_subject():
    valid, test = _masks()
    lp = torch.full((2, 6), CHANCE, dtype=torch.float64)
    lp[1, 3] = math.log(MIN_TRIAL_P) - 1.0            # subject 1's 4th trial, held out
    lp[1, 5] = 0.0                                    # padding
    c = subject_caveats(lp, test, valid, ["a", "b"], n_responses=2)
    assert [x.subject for x in c] == ["a", "b"]
    assert not c[0].dominated and c[0].logp == CHANCE and c[0].trial == 4
    assert c[1].dominated and c[1].trial == 4 and c[1].logp == lp[1, 3]
    assert abs(c[1].heldout_loglik - (lp[1, 3] + 2 * CHANCE)) < 1e-12
    assert "subject 'b'" in c[1].message("zl (held-out)") and "trial 4" in c[1].message("m")


def test_a_trial_with_most_of_a_below_chance_score_dominates():
    valid, test = _masks(S=1, T=10, n_test=5)
    lp = torch.full((1, 10), -0.1, dtype=torch.float64)
    lp[0, 7] = -4.0                                   # 4 / 4.4 of the held-out LL, p = 0.018
    c = subject_caveats(lp, test, valid, ["s"], n_responses=2)[0]
    assert c.dominated and c.share > 0.9 and c.heldout_loglik < 5 * CHANCE
    lp[0, 7] = -1.0                                   # most of the score, but above chance
    assert not subject_caveats(lp, test, valid, ["s"], n_responses=2)[0].dominated


def test_decisive_trial_names_the_trial_that_flips_the_verdict():
    valid, test = _masks()
    good = torch.full((2, 6), -0.3, dtype=torch.float64)
    flat = torch.full((2, 6), CHANCE, dtype=torch.float64)
    assert decisive_trial({"good": good, "flat": flat}, test, valid, ["a", "b"]) is None
    bad = good.clone()
    bad[0, 4] = -200.0                                # one trial makes "good" lose to "flat"
    d = decisive_trial({"good": bad, "flat": flat}, test, valid, ["a", "b"])
    assert d.preferred == "flat" and d.instead == "good" and d.subject == "a" and d.trial == 5
    assert d.logp == {"good": -200.0, "flat": CHANCE}
    assert "one trial decides it" in d.message("held-out LL")
    # the same trial outside the held-out set changes nothing
    assert decisive_trial({"good": bad, "flat": flat}, test & (torch.arange(6) != 4), valid,
                          ["a", "b"]) is None


def test_bound_names_and_too_few_subjects():
    assert bound_names(torch.tensor([[False, True], [False, False]]), ("a", "b")) == ["b", ""]
    assert too_few_subjects(5, {"rw": 2, "zl": 4}) is None
    msg = too_few_subjects(3, {"rw": 2, "zl": 4, "gng": 6})
    assert "zl (k=4)" in msg and "gng (k=6)" in msg and "rw" not in msg and msg.startswith("3 ")
