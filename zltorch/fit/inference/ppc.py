"""Posterior predictive checks: learning curves of choice data and of models simulated at fitted
values on the same task design (issue 12, item 6; used by fitting/fit_choices.py).

* :func:`learning_curves`: P(better arm) per trial for the bandit and reversal tasks (P(arm 1)
  where no arm is better), P(go) per presentation of each cue for go/no-go, smoothed by a moving
  average;
* :func:`posterior_predictive`: every subject's fitted values simulated ``n_sims`` times on the
  design; the mean curve and the 2.5-97.5 % band over the simulated groups (one group = every
  subject once), per model.
"""

from __future__ import annotations

from typing import Mapping

import torch

from ..data.choices import GNG_CUES, ChoiceData
from ..data.designs import BanditDesign

__all__ = ["better_arm", "learning_curves", "smooth", "posterior_predictive", "simulable"]


def better_arm(design, T: int):
    """(T,) the better arm of each trial, or None (no arm is better)."""
    if design.task == "pst":   # response 1 is the better option of every pair
        return torch.ones(T, dtype=torch.long)
    if isinstance(design, BanditDesign):
        p = torch.as_tensor(design.reward_probs)
        if (p == p.max()).sum() > 1:
            return None
        return torch.full((T,), int(p.argmax()), dtype=torch.long)
    good, out, rev = 0, torch.empty(T, dtype=torch.long), set(design.schedule())
    for t in range(T):
        if t in rev:
            good = 1 - good
        out[t] = good
    return out


def learning_curves(d: ChoiceData, design, window: int) -> dict:
    """{label: (T',) curve} of ChoiceData ``d``: P(better arm) (or P(arm 1)) per trial for the
    bandit / reversal, P(go) per presentation of each cue for go/no-go; moving average."""
    resp, mask = d.responses, d.mask
    out = {}
    if d.task == "gng":
        for c, label in enumerate(GNG_CUES):
            on = mask & (d.cues == c)
            n = int(on.sum(dim=1).max()) if bool(on.any()) else 0
            num, den = torch.zeros(n), torch.zeros(n)
            for s in range(resp.shape[0]):
                r = resp[s][on[s]].float()
                num[: r.numel()] += r
                den[: r.numel()] += 1
            out[f"P(go) {label}"] = smooth(num / den.clamp(min=1), window)
        return out
    T = resp.shape[1]
    better = better_arm(design, T)
    target = better if better is not None else torch.zeros(T, dtype=torch.long)
    hit = (resp == target[None, :T]).float() * mask
    label = "P(better arm)" if better is not None else "P(arm 1)"
    out[label] = smooth(hit.sum(0) / mask.sum(0).clamp(min=1), window)
    return out


def simulable(model):
    """``model``, or for a ZL model with a lapse its copy without one: the bandit's simulator of
    ZL's rule has no lapse (models.zl.simulate.simulate_zl_bandit), so ZL is simulated there with
    the lapse set to 0, which makes its curves slightly more extreme than its likelihood's. (The
    go/no-go simulator has it, models.zl.model.simulate_zl_gng; gng_percue passes the model
    whole.)"""
    from ..models.zl.model import ZLModel

    if not isinstance(model, ZLModel) or "lapse" not in model.names:
        return model
    return ZLModel(model.rule, names=tuple(n for n in model.names if n != "lapse"),
                   mapping=model.mapping, base=model.base)


def smooth(x: torch.Tensor, window: int) -> torch.Tensor:
    """Moving average of ``window`` trials (the ends replicated)."""
    if window <= 1 or x.numel() == 0:
        return x
    k = torch.ones(1, 1, window, dtype=x.dtype) / window
    pad = torch.nn.functional.pad(x[None, None], (window // 2, (window - 1) // 2), mode="replicate")
    return torch.nn.functional.conv1d(pad, k)[0, 0]


def posterior_predictive(models: Mapping, values: Mapping, data: ChoiceData, design, *,
                         n_sims: int = 20, window: int = 9, seed: int = 0,
                         progress: bool = False) -> tuple[dict, dict]:
    """({model: {label: (sim_mean, sim_lo, sim_hi)}}, {label: data curve}): every subject's
    ``values[model]`` simulated ``n_sims`` times on ``design`` (one generator seeded ``seed``);
    the band is the 2.5-97.5 % range over the simulated groups (one group = every subject
    once)."""
    from tqdm import tqdm

    S, R = data.n_subjects, n_sims
    g = torch.Generator().manual_seed(seed)
    data_curves = learning_curves(data, design, window)
    out = {}
    for name in tqdm(list(models), desc="PPC", disable=not progress):
        model = simulable(models[name])
        v = {n: torch.as_tensor(values[name][n], dtype=torch.float64).repeat(R)
             for n in model.names}
        sim = model.simulate(v, design, generator=g)
        per = []
        for r in range(R):
            part = sim.subset(list(range(r * S, (r + 1) * S)))
            per.append(learning_curves(part, design, window))
        res = {}
        for label in data_curves:
            c = torch.stack([p[label] for p in per])   # (R, T)
            lo, hi = torch.quantile(c, torch.tensor([0.025, 0.975], dtype=c.dtype), dim=0)
            res[label] = (c.mean(0), lo, hi)
        out[name] = res
    return out, data_curves
