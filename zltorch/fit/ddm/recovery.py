"""Recovery with response times on the PST at a data set's trial counts (docs/fitting_rt.md):
parameter recovery of the RL-DDMs and model recovery among rlddm, rlddm2 and ddm (confusion by
iBIC, summed BIC and per-subject BIC), by the generic drivers of zltorch.fit.model_recovery on
``PSTDesign.from_data(data)`` (each simulated subject replays a real subject's pair sequence and
trial count).

    python -m zltorch.fit.ddm.recovery rlddm_data.csv --out docs/results/pst_rt/recovery

writes recovery.json (r per parameter, ML and EM, with verdicts; the confusion matrices) and
prints the tables.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from ... import cli
from ..choices import load_choices
from ..model_recovery import format_confusion, format_recovery, model_recovery, parameter_recovery
from .models import RT_MODELS
from .pst import PSTDesign

__all__ = ["rt_recovery", "main"]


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
        rec = parameter_recovery(RT_MODELS[name], design, n_sets=n_sets, seed=seed)
        rec["n_trials"] = f"{int(data.n_trials.min())}-{int(data.n_trials.max())}"
        print(format_recovery(rec))
        out["parameter"][name] = {k: rec[k] for k in ("r_ml", "r_em", "verdict_ml",
                                                     "verdict_em", "seconds")}
    if confusion:
        n = data.n_subjects if confusion_subjects is None else confusion_subjects
        rec = model_recovery([RT_MODELS[m] for m in confusion],
                             PSTDesign.from_data(data.subset(list(range(n)))), n_subjects=n,
                             n_datasets=n_datasets, seed=seed, n_samples=n_samples,
                             em_kwargs={"max_iter": em_max_iter})
        for key in ("by_ibic", "by_bic", "by_subject_bic"):
            print(format_confusion(rec, key))
        out["model"] = {k: (v.tolist() if torch.is_tensor(v) else v) for k, v in rec.items()}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m zltorch.fit.ddm.recovery",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("data", help="PST data with response times (its design is replayed)")
    p.add_argument("--out", required=True, help="output directory (recovery.json)")
    p.add_argument("--sets", type=int, default=None, help="parameter sets (default 2 x S)")
    p.add_argument("--datasets", type=int, default=1, help="groups per generating model")
    p.add_argument("--samples", type=int, default=300, help="prior samples of the iBIC")
    p.add_argument("--subjects", type=int, default=None,
                   help="model recovery: groups of the first N subjects' designs (default all)")
    p.add_argument("--em-iter", type=int, default=100, help="model recovery: EM iterations")
    p.add_argument("--no-parameters", action="store_true", help="model recovery only")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    try:
        data = load_choices(args.data)
        if data.task != "pst":
            raise ValueError(f"{args.data}: task {data.task!r}, not the PST")
    except ValueError as e:
        return cli.fail(p.prog, e)
    try:
        res = rt_recovery(data, param_models=() if args.no_parameters else ("rlddm", "rlddm2"),
                          n_sets=args.sets, n_datasets=args.datasets, seed=args.seed,
                          n_samples=args.samples, confusion_subjects=args.subjects,
                          em_max_iter=args.em_iter)
    except KeyboardInterrupt:
        return cli.interrupted(p.prog)
    with cli.staged(args.out) as tmp:
        (Path(tmp) / "recovery.json").write_text(json.dumps(res, indent=1, default=float))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
