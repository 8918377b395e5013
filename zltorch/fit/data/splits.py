"""Train / test splits of choice data: which trials of each subject are fitted and which are held
out to score the fit on (fitting/fit_choices.py --holdout; every fit's ``heldout_loglik``)."""

from __future__ import annotations

import torch

from .choices import ChoiceData

__all__ = ["HOLDOUTS", "split_trials", "block_folds"]

#: The ways of holding trials out (``split_trials``' ``holdout``).
HOLDOUTS = ("last", "odd")


def split_trials(data: ChoiceData, holdout: str = "last",
                 frac: float = 0.2) -> tuple[torch.Tensor, torch.Tensor]:
    """Split each subject's real trials into (train_mask, test_mask), both (S, T) bool.

    holdout="last": the last round(frac * n_s) trials of each subject (at least 1, at most n_s - 1)
    are held out, the usual predictive test. holdout="odd": trials 1, 3, 5, ... (in each subject's
    order) are held out; ``frac`` is ignored.
    """
    valid = data.mask
    rank = torch.cumsum(valid.long(), dim=1) - 1  # (S, T) index among the subject's real trials
    n = valid.sum(dim=1, keepdim=True)  # (S, 1)
    if holdout == "last":
        if not 0.0 < frac < 1.0:
            raise ValueError(f"frac={frac!r} must lie in (0, 1)")
        n_test = torch.clamp(torch.round(frac * n.to(torch.float64)).long(), min=1)
        n_test = torch.minimum(n_test, (n - 1).clamp(min=0))
        test = valid & (rank >= n - n_test)
    elif holdout == "odd":
        test = valid & (rank % 2 == 1)
    else:
        raise ValueError(f"holdout={holdout!r} is unknown; expected 'last' or 'odd'")
    return valid & ~test, test


def block_folds(data: ChoiceData, k: int) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """K-fold cross-validation by blocks of trials: each subject's n_s real trials cut into ``k``
    consecutive blocks (block f: ranks floor(f n_s / k) .. floor((f + 1) n_s / k) - 1), and for
    each block the (train_mask, test_mask) pair that holds it out, both (S, T) bool. The last
    block is the last fifth for k = 5 (split_trials' "last" up to rounding). A learning model
    still runs through the held-out trials (its state is teacher-forced); only their terms are
    left out of the fit."""
    if k < 2:
        raise ValueError(f"k={k!r}: a K-fold split needs k >= 2")
    valid = data.mask
    rank = torch.cumsum(valid.long(), dim=1) - 1
    n = valid.sum(dim=1, keepdim=True)
    if int(n.min()) < k:
        raise ValueError(f"k={k}: a subject has only {int(n.min())} trials (one per block at "
                         f"least)")
    out = []
    for f in range(k):
        test = valid & (rank >= (f * n) // k) & (rank < ((f + 1) * n) // k)
        out.append((valid & ~test, test))
    return out
