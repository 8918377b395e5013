"""One Bayesian analysis of a choice file, start to end: what ``fitting/fit_bayes.py`` and
``fitting/fit_choices.py --method nuts|svi`` run (docs/bayes.md).

Per model: the hierarchical fit (NUTS or SVI), its files (zltorch.fit.inference.bayes.report),
the group EM for the Laplace evidence and the MAP latents; then the comparison of the models
(LOO, az.compare, groupBMC) and summary.json, all written into ``out`` whole or not at all
(:func:`zltorch.outputs.staged`). Bad input (an unknown model, a bad covariate file) is a
ValueError naming it.
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Optional

import torch

from ....outputs import staged
from ...data.choices import ChoiceData, load_choices
from ...data.covariates import load_covariates
from ...data.designs import BanditDesign, GngDesign, ReversalDesign
from ...models.zl.model import get_any_model
from ..em import fit_em
from .engines import NutsSpec, SviSpec, run_nuts, run_svi
from .hierarchical import HierSpec
from .latents import latents, posterior_mean_latents
from .report import write_comparison, write_model

__all__ = ["BayesRun", "run_bayes", "default_design"]


@dataclass(frozen=True)
class BayesRun:
    """The settings of one analysis (the options of fit_bayes.py, docs/bayes.md)."""

    models: tuple = ("rw", "rw2")
    method: str = "nuts"                # "nuts" or "svi"
    prior: str = "zltorch"
    chains: int = 4
    draws: int = 1000
    warmup: int = 1000
    stack: bool = True
    target_accept: float = 0.8
    max_tree_depth: int = 10
    guide: str = "lowrank"
    steps: int = 2000
    covariates: Optional[str] = None    # a covariate file (zltorch.fit.data.covariates)
    latents: bool = False
    em: bool = True
    ppc_sims: int = 20
    seed: int = 0

    @classmethod
    def from_args(cls, args, models=None) -> "BayesRun":
        """The settings from a script's arguments: every field the arguments have (``models``
        or args.models, comma-separated), the defaults for the others."""
        names = [f for f in cls.__dataclass_fields__ if f != "models" and hasattr(args, f)]
        spec = models if models is not None else getattr(args, "models", None)
        kw = {f: getattr(args, f) for f in names}
        if spec:
            kw["models"] = tuple(m.strip() for m in spec.split(",") if m.strip())
        return cls(**kw)


def default_design(data: ChoiceData):
    """The task design the posterior predictive curves are simulated on."""
    T = int(data.n_trials.max())
    if data.task == "gng":
        return GngDesign(trials_per_cue=max(1, -(-T // 4)))
    if data.task == "reversal":
        return ReversalDesign(n_trials=T)
    A = data.n_responses
    probs = (0.7, 0.3) if A == 2 else tuple(0.8 - 0.6 * j / (A - 1) for j in range(A))
    return BanditDesign(reward_probs=probs, n_trials=T)


def write_latents(path: Path, model, data: ChoiceData, map_values: dict, draws: dict) -> None:
    """<model>_latents.csv: per subject and trial each latent at the MAP and its posterior mean
    (empty where a latent exists at the MAP only: ZL's weights)."""
    at_map = latents(model, {n: v.to(torch.float64)[None] for n, v in map_values.items()}, data)
    post = posterior_mean_latents(model, draws, data)
    names = list(at_map)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["subject", "trial", "cue", "response", "outcome"]
                   + [f"{n}_{kind}" for n in names for kind in ("map", "posterior_mean")])
        for s, t in torch.nonzero(data.mask).tolist():
            w.writerow([data.subjects[s], t, int(data.cues[s, t]), int(data.responses[s, t]),
                        f"{float(data.outcomes[s, t]):g}"]
                       + [f"{float(x):.6g}" if x is not None else ""
                          for n in names
                          for x in (at_map[n][0, s, t], post[n][s, t] if n in post else None)])


def _fit_one(run: BayesRun, spec: HierSpec, seed: int):
    if run.method == "nuts":
        return run_nuts(spec, NutsSpec(run.chains, run.draws, run.warmup, seed,
                                       run.target_accept, run.max_tree_depth, run.stack,
                                       progress=True))
    return run_svi(spec, SviSpec(run.guide, run.steps, draws=run.draws, seed=seed,
                                 progress=True))


def run_bayes(data_path: str, run: BayesRun, out: str, prog: str,
              data: Optional[ChoiceData] = None) -> dict:
    """The analysis (module docstring) of ``data_path`` (or the ``data`` already read from it)
    into ``out`` by the script ``prog``; prints a line per model, its warnings and the verdict;
    returns the summary."""
    t0 = time.time()
    if data is None:
        data = load_choices(data_path, dtype=torch.float64)
    data = replace(data, outcomes=data.outcomes.to(torch.float64))
    design = default_design(data)
    cov = None if run.covariates is None else load_covariates(run.covariates, data.subjects)
    fits, laplace = {}, {}
    with staged(out, prog, inputs=[data_path, run.covariates]) as tmp:
        for i, name in enumerate(run.models):
            model = get_any_model(name)
            spec = HierSpec(model, data, prior=run.prior,
                            covariates=None if cov is None else cov.X,
                            covariate_names=() if cov is None else cov.names)
            post = _fit_one(run, spec, run.seed + 100 * i)
            fits[name] = write_model(tmp, name, spec, post, design,
                                     max_tree_depth=(run.max_tree_depth
                                                     if run.method == "nuts" else None),
                                     n_sims=run.ppc_sims, seed=run.seed)
            if run.em or run.latents:
                em = fit_em(model, data, seed=run.seed, n_samples=0, covariates=cov)
                laplace[name] = em.log_evidence
            if run.latents:
                write_latents(tmp / f"{name}_latents.csv", model, data, em.values,
                              fits[name]["der"]["values"])
            s = fits[name]["summary"]
            loo = s["loo"]["trial"]
            print(f"{name}: {post.method} {s['seconds']:.1f} s; elpd_loo {loo['elpd_loo']:.1f} "
                  f"(se {loo['se']:.1f}); Pareto k {loo['pareto_k']}", flush=True)
            for w in s["diagnostics"]["warnings"]:
                print(f"  warning: {name}: {w}", flush=True)
        comparison = write_comparison(tmp, fits, {n: v.tolist() for n, v in laplace.items()}
                                      if run.em else None)
        summary = {"data": data_path, "settings": asdict(run), "seconds": time.time() - t0,
                   "models": {n: f["summary"] for n, f in fits.items()},
                   "comparison": comparison}
        (tmp / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    if "verdict" in comparison:
        print(f"verdict: {comparison['verdict']}")
    print(f"wrote {out} ({time.time() - t0:.1f} s)")
    return summary
