"""Parameter and model recovery for any :class:`~zltorch.fit.models.ChoiceModel` on a task
design of :mod:`zltorch.fit.data.designs` (docs/group_fitting.md, "Recovery").

* :func:`parameter_recovery`: ``n_sets`` true parameter sets drawn from the model's sampling box
  (uniform on each parameter's fitting scale in [sample_low, sample_high]), one simulated
  subject each, fitted individually (ML, :func:`~zltorch.fit.inference.ml.fit_ml`) and by EM
  (:func:`~zltorch.fit.inference.em.fit_em`, the simulated subjects as one group); per parameter the
  Pearson r between true and fitted values on the fitting scale (log for log-scaled parameters)
  and a verdict: "identified" (r >= 0.7), "weakly identified" (0.4 <= r < 0.7) or
  "not identified" (r < 0.4).
* :func:`model_recovery`: for each generating model, ``n_datasets`` groups of ``n_subjects``
  simulated subjects (true values from its box), each fitted by every candidate model; the
  confusion matrices count which model wins each data set by iBIC (EM) and by summed BIC (ML),
  and which wins each subject by its own BIC.

A new model (the ZL network) plugs in by being a ChoiceModel (``dims`` with sampling boxes,
``trial_logp``, ``simulate``).
"""

from __future__ import annotations

import time
from typing import Optional, Sequence

import torch

from ..data.designs import default_design
from ..models.zl.model import get_any_model as get_model
from .em import fit_em
from .ml import fit_ml

__all__ = ["pearson", "verdict", "parameter_recovery", "model_recovery", "format_recovery",
           "format_confusion", "IDENTIFIED", "WEAK"]

#: The verdict thresholds on Pearson r (the same for every model, zltorch.fit.inference.zl_recovery
#: too).
IDENTIFIED = 0.7
WEAK = 0.4


def pearson(x: torch.Tensor, y: torch.Tensor) -> float:
    x, y = x.double() - x.double().mean(), y.double() - y.double().mean()
    den = float((x.square().sum() * y.square().sum()).sqrt())
    return float((x * y).sum()) / den if den > 0 else float("nan")


def verdict(r: float) -> str:
    """"identified" (r >= IDENTIFIED), "weakly identified" (>= WEAK) or "not identified" (below,
    or r undefined)."""
    if not r == r:
        return "not identified"
    if r >= IDENTIFIED:
        return "identified"
    if r >= WEAK:
        return "weakly identified"
    return "not identified"


def parameter_recovery(model, design=None, n_sets: int = 50, seed: int = 0, n_starts: int = 3,
                       em: bool = True, em_kwargs: Optional[dict] = None) -> dict:
    """Simulate ``n_sets`` subjects from ``model``'s sampling box on ``design`` (default: the
    default design of the model's first task), fit them by ML (and EM), correlate (module
    docstring). Returns {"model", "task", "n_sets", "n_trials", "true", "ml", "em" (values),
    "r_ml", "r_em", "verdict_ml", "verdict_em" ({name: ...}), "ml_flags", "seconds"}."""
    t0 = time.time()
    model = get_model(model)
    design = design if design is not None else default_design(model.tasks[0])
    g = torch.Generator().manual_seed(seed)
    true = model.sample_values(n_sets, g)
    data = model.simulate(true, design, g)
    ml = fit_ml(model, data, n_starts=n_starts, seed=seed + 1)
    out = {"model": model.name, "task": design.task, "n_sets": n_sets,
           "n_trials": int(design.n_trials), "true": true, "ml": ml.values,
           "ml_flags": ml.flags}
    ts, fs = model.fitting_scale(true), model.fitting_scale(ml.values)
    out["r_ml"] = {n: pearson(ts[n], fs[n]) for n in model.names}
    out["verdict_ml"] = {n: verdict(r) for n, r in out["r_ml"].items()}
    if em:
        res = fit_em(model, data, ml=ml, **(em_kwargs or {"n_samples": 0}))
        es = model.fitting_scale(res.values)
        out["em"] = res.values
        out["em_result"] = res
        out["r_em"] = {n: pearson(ts[n], es[n]) for n in model.names}
        out["verdict_em"] = {n: verdict(r) for n, r in out["r_em"].items()}
    out["seconds"] = time.time() - t0
    return out


def format_recovery(rec: dict) -> str:
    """A table: parameter, r (ML), verdict, r (EM), verdict."""
    lines = [f"{rec['model']} on {rec['task']} ({rec['n_sets']} sets x {rec['n_trials']} trials)",
             f"{'parameter':>12} {'r ML':>7} {'verdict (ML)':>18} {'r EM':>7} {'verdict (EM)':>18}"]
    for n, r in rec["r_ml"].items():
        re_ = rec.get("r_em", {}).get(n, float("nan"))
        ve = rec.get("verdict_em", {}).get(n, "")
        lines.append(f"{n:>12} {r:7.3f} {rec['verdict_ml'][n]:>18} {re_:7.3f} {ve:>18}")
    return "\n".join(lines)


def model_recovery(models: Sequence, design=None, n_subjects: int = 30, n_datasets: int = 2,
                   seed: int = 0, n_starts: int = 3, n_samples: int = 1000,
                   em_kwargs: Optional[dict] = None) -> dict:
    """Confusion matrices of model recovery (module docstring). models: names or ChoiceModels
    (all must apply to the design's task). Returns {"models": names, "by_ibic", "by_bic",
    "by_subject_bic" (counts, rows = generating model, columns = winning model), "ibic",
    "bic" (G x D x M totals), "seconds"}."""
    t0 = time.time()
    for name, value in (("n_subjects", n_subjects), ("n_datasets", n_datasets),
                        ("n_starts", n_starts)):
        if not isinstance(value, int) or value < 1:    # 0 would give an all-zero confusion
            raise ValueError(f"{name}={value!r}: expected an int >= 1")
    models = [get_model(m) for m in models]
    names = [m.name for m in models]
    design = design if design is not None else default_design(models[0].tasks[0])
    for m in models:
        if design.task not in m.tasks:
            raise ValueError(f"model {m.name!r} does not apply to task {design.task!r}")
    M = len(models)
    by_ibic = torch.zeros(M, M, dtype=torch.long)
    by_bic = torch.zeros(M, M, dtype=torch.long)
    by_subject = torch.zeros(M, M, dtype=torch.long)
    ibic = torch.zeros(M, n_datasets, M, dtype=torch.float64)
    bic = torch.zeros(M, n_datasets, M, dtype=torch.float64)
    g = torch.Generator().manual_seed(seed)
    for i, gen in enumerate(models):
        for dset in range(n_datasets):
            true = gen.sample_values(n_subjects, g)
            data = gen.simulate(true, design, g)
            subj_bic = []
            for j, fitm in enumerate(models):
                ml = fit_ml(fitm, data, n_starts=n_starts, seed=seed + 7 * dset + j)
                res = fit_em(fitm, data, ml=ml, n_samples=n_samples, seed=seed + dset,
                             **(em_kwargs or {}))
                ibic[i, dset, j] = res.ibic
                bic[i, dset, j] = float(ml.bic.sum())
                subj_bic.append(ml.bic)
            by_ibic[i, int(ibic[i, dset].argmin())] += 1
            by_bic[i, int(bic[i, dset].argmin())] += 1
            win = torch.stack(subj_bic).argmin(0)
            by_subject[i] += torch.bincount(win, minlength=M)
    return {"models": names, "task": design.task, "n_subjects": n_subjects,
            "n_datasets": n_datasets, "by_ibic": by_ibic, "by_bic": by_bic,
            "by_subject_bic": by_subject, "ibic": ibic, "bic": bic,
            "seconds": time.time() - t0}


def format_confusion(rec: dict, key: str = "by_ibic") -> str:
    names = rec["models"]
    w = max(8, max(len(n) for n in names) + 1)
    lines = [f"{key}: rows = generating model, columns = winning model",
             " " * w + "".join(f"{n:>{w}}" for n in names)]
    for i, n in enumerate(names):
        lines.append(f"{n:>{w}}" + "".join(f"{int(c):>{w}}" for c in rec[key][i]))
    return "\n".join(lines)
