"""What can make a held-out comparison mislead, found from the per-trial log-probabilities.

A held-out log-likelihood is a sum over trials, so one trial the fit called near-impossible can
outweigh every other trial of every subject: a training fit that drives a ZL model's
``choice_noise`` to its bound makes the network's choice deterministic, and the first held-out
trial it gets wrong scores log p = -237,000 or so (chance on 8 trials: -5.5). Three checks, each
one line of text and a JSON record, so that no such result passes unseen:

* :func:`subject_caveats`: per subject, the worst held-out trial (its log p and its share of the
  subject's held-out LL); the subject is flagged as *dominated* when that trial has
  p < ``MIN_TRIAL_P`` (1e-6: a loss of 13.8 nats, more than 19 two-armed trials at chance), or
  when it carries more than ``MAX_TRIAL_SHARE`` of a held-out LL that is below chance;
* training fits at a bound are the caller's (the fitter's own ``at_bound``, on the TRAINING fit,
  which is the one that scores the held-out trials); :func:`bound_names` names them;
* :func:`decisive_trial`: the one trial whose removal changes which model the held-out LL
  prefers (None if no single trial does).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch

#: a held-out trial the training fit gave less than this probability dominates the subject
MIN_TRIAL_P = 1e-6
#: ... as does one carrying more than this share of a below-chance held-out LL
MAX_TRIAL_SHARE = 0.5


@dataclass(frozen=True)
class SubjectCaveat:
    """One subject's held-out trials under one fit. ``trial`` is 1-based, in the subject's own
    order of real trials; ``share``: worst trial's log p / the subject's held-out LL."""

    subject: str
    trial: int
    logp: float
    share: float
    heldout_loglik: float
    dominated: bool

    def message(self, what: str) -> str:
        return (f"{what}: subject {self.subject!r}: held-out trial {self.trial} has log p = "
                f"{self.logp:,.1f} ({self.share:.0%} of the subject's held-out LL "
                f"{self.heldout_loglik:,.1f}); one trial decides this subject's score")

    def to_dict(self) -> dict:
        return asdict(self)


def subject_caveats(trial_logp: torch.Tensor, test: torch.Tensor, valid: torch.Tensor,
                    subjects, n_responses: int) -> list[SubjectCaveat]:
    """Per subject, the worst held-out trial of ``trial_logp`` (S, T) on ``test`` (S, T) bool;
    ``valid`` (S, T): the real trials (numbering them)."""
    test = test.bool()
    zero = torch.zeros((), dtype=torch.float64)
    lp = torch.where(test, trial_logp.detach().to(torch.float64), zero)
    held = lp.sum(dim=1)
    worst = torch.where(test, lp, torch.full_like(lp, math.inf)).argmin(dim=1)
    number = torch.cumsum(valid.long(), dim=1)          # 1-based trial number of each column
    chance = test.sum(dim=1).to(torch.float64) * math.log(1.0 / n_responses)
    out = []
    for s, name in enumerate(subjects):
        if not bool(test[s].any()):
            continue
        w = int(worst[s])
        logp, total = float(lp[s, w]), float(held[s])
        share = logp / total if total < 0 else 0.0
        dominated = (logp < math.log(MIN_TRIAL_P)
                     or (share > MAX_TRIAL_SHARE and total < float(chance[s])))
        out.append(SubjectCaveat(str(name), int(number[s, w]), logp, share, total, dominated))
    return out


def bound_names(at_bound: torch.Tensor, names) -> list[str]:
    """'; '-joined parameter names per subject from a (S, k) bool of a fit's bounds."""
    return ["; ".join(n for n, b in zip(names, row) if b) for row in at_bound.tolist()]


@dataclass(frozen=True)
class DecisiveTrial:
    """Removing ``subject``'s held-out ``trial`` makes the held-out LL prefer ``instead`` over
    ``preferred``; ``logp``: the trial's log p under each model."""

    preferred: str
    instead: str
    subject: str
    trial: int
    logp: dict

    def message(self, what: str) -> str:
        lps = ", ".join(f"{m} {v:,.1f}" for m, v in self.logp.items())
        return (f"{what}: one trial decides it: without subject {self.subject!r}'s held-out "
                f"trial {self.trial} (log p: {lps}) it prefers {self.instead}, not "
                f"{self.preferred}")

    def to_dict(self) -> dict:
        return asdict(self)


def decisive_trial(trial_logp: dict, test: torch.Tensor, valid: torch.Tensor,
                   subjects) -> DecisiveTrial | None:
    """The held-out trial whose removal changes the model of highest summed held-out LL; of
    several, the one that moves the totals most. ``trial_logp``: {model: (S, T)}."""
    names = list(trial_logp)
    if len(names) < 2:
        return None
    test = test.bool()
    lp = torch.stack([torch.where(test, trial_logp[n].detach().to(torch.float64),
                                  torch.zeros((), dtype=torch.float64)) for n in names])
    totals = lp.sum(dim=(1, 2))                          # (M,)
    best = int(totals.argmax())
    without = totals[:, None, None] - lp                 # (M, S, T): totals without trial (s, t)
    changed = (without.argmax(dim=0) != best) & test
    if not bool(changed.any()):
        return None
    effect = torch.where(changed, (lp - lp[best]).abs().max(dim=0).values, -1.0)
    s, t = divmod(int(effect.argmax()), lp.shape[2])
    instead = names[int(without[:, s, t].argmax())]
    number = int(torch.cumsum(valid.long(), dim=1)[s, t])
    return DecisiveTrial(names[best], instead, str(subjects[s]), number,
                         {n: float(lp[i, s, t]) for i, n in enumerate(names)})


def too_few_subjects(n_subjects: int, ks: dict) -> str | None:
    """The warning of a group fit with fewer subjects than a model's parameters + 1, else None.
    ``ks``: {model: k}. With S <= k subjects the S MAP points span at most S - 1 of the k
    dimensions, so the data do not identify the group covariance (and with it the prior, the MAP
    values and the iBIC)."""
    few = {m: k for m, k in ks.items() if n_subjects < k + 1}
    if not few:
        return None
    models = ", ".join(f"{m} (k={k})" for m, k in few.items())
    return (f"{n_subjects} subject(s), fewer than parameters + 1 for {models}: the group prior is "
            f"not identified, do not trust their iBIC or EM fits")
