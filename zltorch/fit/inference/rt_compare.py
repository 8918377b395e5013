"""The comparison of choice-and-RT models on PST data (docs/fitting_rt.md): per model the
choice, RT and joint log-likelihoods, BIC, iBIC, the held-out log-likelihood of the last fifth
of each subject's trials, and posterior predictive checks of accuracy and RT quantiles by trial
bin and pair (the quantile-probability plot); used by fitting/fit_rt.py.

Models without RTs (rw, the softmax on choices) get the choice columns only: their joint
log-likelihood is not defined, and their held-out choice log-likelihood is the column that
compares them with the RT models.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import torch

from ..data.choices import ChoiceData
from ..data.pst import PSTDesign
from .em import fit_em
from .ml import fit_ml

__all__ = ["QUANTILES", "BIN_EDGES", "last_fraction", "ModelReport", "fit_ml_pooled", "fit_model",
           "ppc_summary", "data_summary"]

#: The RT quantiles of the quantile-probability plot.
QUANTILES = (0.1, 0.3, 0.5, 0.7, 0.9)
#: Trial bins (0-based positions in a subject's trials): the PST's training blocks of 60.
BIN_EDGES = (0, 60, 120, 180, 10 ** 9)


def last_fraction(data: ChoiceData, frac: float = 0.2) -> tuple[torch.Tensor, torch.Tensor]:
    """(train, test) (S, T) bool: the test set is the last ``frac`` of each subject's trials."""
    n = data.n_trials
    first_test = n - torch.clamp((n.double() * frac).round().long(), min=1)
    pos = torch.arange(data.mask.shape[1])[None, :]
    test = data.mask & (pos >= first_test[:, None])
    return data.mask & ~test, test


@dataclass
class ModelReport:
    """One model's numbers on one data set (module docstring); ``*_ll`` summed over subjects."""

    model: str
    k: int
    choice_ll: float
    rt_ll: float | None
    joint_ll: float | None
    bic: float
    ibic: float
    heldout_choice_ll: float
    heldout_joint_ll: float | None
    group_values: dict
    values: dict
    n_flags: int
    seconds: float
    extra: dict = field(default_factory=dict)

    def row(self) -> dict:
        fmt = lambda x: None if x is None else round(float(x), 2)  # noqa: E731
        return {"model": self.model, "k": self.k, "choice_ll": fmt(self.choice_ll),
                "rt_ll": fmt(self.rt_ll), "joint_ll": fmt(self.joint_ll), "bic": fmt(self.bic),
                "ibic": fmt(self.ibic), "heldout_choice_ll": fmt(self.heldout_choice_ll),
                "heldout_joint_ll": fmt(self.heldout_joint_ll), "seconds": round(self.seconds, 1)}


def _parts(model, values, data, mask):
    """(choice, rt) log-likelihoods summed over the ``mask`` trials, at ``values`` per subject;
    rt None for a model on choices only (one without ``trial_parts``: rw)."""
    with torch.no_grad():
        if hasattr(model, "trial_parts"):      # the diffusion models and zl_rt
            c, r = model.trial_parts(values, data)
            return float((c * mask).sum()), float((r * mask).sum())
        return float((model.trial_logp(values, data) * mask).sum()), None


def fit_ml_pooled(model, data: ChoiceData, n_starts: int = 3, seed: int = 0,
                  train_mask: torch.Tensor | None = None, pool: int = 8):
    """ML in two rounds: ``n_starts`` starts per subject (random, or the model's
    ``place_starts``), then every subject restarted from the best θ of each of the ``pool``
    subjects whose first-round fit has the highest log-likelihood per fitted trial (the pooled
    starts) and from its own; the best per subject over both rounds. zl_rt's likelihood is so
    rugged that its random starts stop far below a fit that other subjects' optima reach
    (docs/fitting_rt.md); the pool uses no trial outside ``train_mask``."""
    first = fit_ml(model, data, n_starts=n_starts, seed=seed, train_mask=train_mask)
    S, k = first.theta.shape
    per_trial = first.loglik / first.n_trials.to(first.loglik.dtype).clamp(min=1)
    donors = torch.argsort(per_trial, descending=True)[:min(pool, S)]
    starts = torch.cat([first.theta[None], first.theta[donors][:, None, :].expand(-1, S, k)])
    second = fit_ml(model, data, starts=starts.contiguous(), train_mask=train_mask)
    second.extra["first_round_loglik"] = float(first.loglik.sum())
    return second


def fit_model(model, data: ChoiceData, n_starts: int = 3, seed: int = 0,
              n_samples: int = 500, pool: int = 8) -> ModelReport:
    """ML on all trials (choice / RT / joint LL, per-subject BIC summed), EM (iBIC with
    ``n_samples`` prior samples) and ML on the first four fifths scored on the last fifth. The
    ML fits are :func:`fit_ml_pooled`'s (``pool`` donors); the one on all trials also restarts
    from the EM's MAP
    (a start that sees the same trials)."""
    t0 = time.time()
    first = fit_ml_pooled(model, data, n_starts=n_starts, seed=seed, pool=pool)
    em = fit_em(model, data, ml=first, n_samples=n_samples, seed=seed)
    ml = fit_ml(model, data, starts=torch.stack([first.theta, em.theta]))
    train, test = last_fraction(data)
    held = fit_ml_pooled(model, data, n_starts=n_starts, seed=seed, train_mask=train, pool=pool)
    choice, rt = _parts(model, ml.values, data, data.mask)
    h_choice, h_rt = _parts(model, held.values, data, test)
    return ModelReport(
        model=model.name, k=model.k, choice_ll=choice, rt_ll=rt,
        joint_ll=None if rt is None else choice + rt, bic=float(ml.bic.sum()), ibic=em.ibic,
        heldout_choice_ll=h_choice, heldout_joint_ll=None if h_rt is None else h_choice + h_rt,
        group_values={n: float(v) for n, v in em.group_values.items()},
        values={n: v for n, v in ml.values.items()}, n_flags=len(ml.flags),
        seconds=time.time() - t0,
        extra={"em_stopped": em.stopped, "ibic_laplace": em.ibic_laplace,
               "ml_loglik": float(ml.loglik.sum()),
               "ml_loglik_random_starts": first.extra["first_round_loglik"],
               "ml_loglik_pooled_starts": float(first.loglik.sum()),
               "em_map_loglik": float(em.loglik.sum()),
               "heldout_train_loglik_random_starts": held.extra["first_round_loglik"],
               "heldout_train_loglik": float(held.loglik.sum()),
               "flags": [f.message() for f in ml.flags]})


def _bins(data: ChoiceData) -> torch.Tensor:
    pos = torch.arange(data.mask.shape[1])[None, :].expand_as(data.mask)
    return torch.bucketize(pos.contiguous(), torch.tensor(BIN_EDGES[1:-1]), right=True)


def data_summary(data: ChoiceData) -> dict:
    """Accuracy and RT quantiles (of the responses 1 and 0) per pair and trial bin, pooled over
    subjects: {"accuracy": [pair][bin], "n": [pair][bin], "q_correct": [pair][bin][5],
    "q_error": [pair][bin][5]} (NaN where a cell has fewer than 5 RTs)."""
    bins = _bins(data)
    nb = len(BIN_EDGES) - 1
    q = torch.tensor(QUANTILES, dtype=torch.float64)
    out = {"accuracy": [], "n": [], "q_correct": [], "q_error": []}
    for c in range(3):
        rows = {k: [] for k in out}
        for b in range(nb):
            cell = data.mask & (data.cues == c) & (bins == b)
            n = int(cell.sum())
            rows["n"].append(n)
            rows["accuracy"].append(float(data.responses[cell].double().mean()) if n else math.nan)
            for key, resp in (("q_correct", 1), ("q_error", 0)):
                sel = cell & data.has_rt & (data.responses == resp)
                rts = data.rt[sel]
                rows[key].append(torch.quantile(rts, q).tolist() if rts.numel() >= 5
                                 else [math.nan] * len(QUANTILES))
        for k in out:
            out[k].append(rows[k])
    return out


def ppc_summary(model, values: dict, data: ChoiceData, n_reps: int = 20,
                seed: int = 0) -> dict:
    """:func:`data_summary` of ``n_reps`` simulations of every subject at its fitted values on
    its own pair sequence and trial count (PSTDesign.from_data), pooled."""
    S = data.n_subjects
    design = PSTDesign.from_data(data)
    reps = {n: v.repeat(n_reps) for n, v in values.items()}   # agent r * S + s plays subject s
    sim = model.simulate(reps, design, torch.Generator().manual_seed(seed))
    sim.mask = sim.mask & design.mask(n_reps * S)   # the generic simulator runs every trial
    if sim.rt is None:   # a choice-only model: accuracy alone
        sim.rt = torch.full(sim.mask.shape, math.nan, dtype=torch.float64)
    return data_summary(sim)
