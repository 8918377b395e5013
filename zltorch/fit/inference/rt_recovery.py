"""Recovery with response times on the PST at a data set's trial counts (docs/fitting_rt.md):
parameter recovery of any RT model (zl_rt, rlddm, rlddm2, ddm) and model recovery among them
(confusion by iBIC, summed BIC and per-subject BIC), by the generic drivers of
zltorch.fit.inference.recovery on ``PSTDesign.from_data(data)`` (each simulated subject replays
a real subject's pair sequence and trial count).

    python fitting/recover.py --task pst --response-times --data rlddm_data.csv --out DIR
    python fitting/recover_rt.py rlddm_data.csv --out DIR      (the same driver)

writes recovery.json (r per parameter, ML and EM, with verdicts; the confusion matrices) and
prints the tables.
"""

from __future__ import annotations

import torch

from ..data.pst import PSTDesign
from ..models.zl.model import get_any_model
from .recovery import format_confusion, format_recovery, model_recovery, parameter_recovery

__all__ = ["rt_recovery"]


def rt_recovery(data, param_models=("rlddm", "rlddm2"), confusion=("rlddm", "rlddm2", "ddm"),
                n_sets: int | None = None, n_datasets: int = 1, seed: int = 0,
                n_samples: int = 300, confusion_subjects: int | None = None,
                em_max_iter: int = 100) -> dict:
    """Parameter recovery of ``param_models`` (``n_sets`` subjects, default 2 x the data's) and
    model recovery among ``confusion`` (``n_datasets`` groups per generating model, each of the
    first ``confusion_subjects`` subjects' designs (default all); EM of at most ``em_max_iter``
    iterations, iBIC on ``n_samples`` prior samples) on the data's design."""
    design = PSTDesign.from_data(data)
    n_sets = 2 * data.n_subjects if n_sets is None else n_sets
    out = {"design": f"PSTDesign.from_data: {data.n_subjects} subjects, "
                     f"{int(data.n_trials.min())}-{int(data.n_trials.max())} trials",
           "parameter": {}, "model": None}
    for name in param_models:
        rec = parameter_recovery(get_any_model(name), design, n_sets=n_sets, seed=seed)
        rec["n_trials"] = f"{int(data.n_trials.min())}-{int(data.n_trials.max())}"
        print(format_recovery(rec))
        out["parameter"][name] = {k: rec[k] for k in ("r_ml", "r_em", "verdict_ml",
                                                     "verdict_em", "seconds")}
    if confusion:
        n = data.n_subjects if confusion_subjects is None else confusion_subjects
        rec = model_recovery([get_any_model(m) for m in confusion],
                             PSTDesign.from_data(data.subset(list(range(n)))), n_subjects=n,
                             n_datasets=n_datasets, seed=seed, n_samples=n_samples,
                             em_kwargs={"max_iter": em_max_iter})
        for key in ("by_ibic", "by_bic", "by_subject_bic"):
            print(format_confusion(rec, key))
        out["model"] = {k: (v.tolist() if torch.is_tensor(v) else v) for k, v in rec.items()}
    return out
