#!/usr/bin/env python
"""Hierarchical Bayesian fits of choice models: Pyro NUTS or SVI on the project's likelihoods,
ArviZ output, diagnostics, PSIS-LOO and random-effects model selection (docs/bayes.md).

    python fitting/fit_bayes.py DATA --models rw,rw2 --method nuts --chains 4 --draws 1000
    python fitting/fit_bayes.py DATA --models rw,rw2,zl_softmax,zl --method svi --guide lowrank
    python fitting/fit_bayes.py DATA --prior hbayesdm --models rw      # hBayesDM's priors

DATA: a choice file (the formats of fitting/fit_choices.py). Writes into --out (whole or not at
all): per model <model>_posterior.nc (arviz InferenceData: posterior on the natural scale,
per-trial log_likelihood, posterior_predictive, observed_data, sample_stats),
<model>_summary.csv (az.summary), <model>_diagnostics.json (R-hat, bulk/tail ESS, divergences,
E-BFMI, tree depth, LOO and WAIC by trial and by subject, Pareto-k counts, posterior means),
<model>_loo_pointwise.csv, <model>_trace.png, <model>_rank.png (several chains),
<model>_ppc.png / .csv (posterior predictive learning curves), with --latents
<model>_latents.csv (docs/bayes.md); with several models
compare.csv (az.compare) and model_selection.json (groupBMC: frequencies, XP, PXP, BOR from the
per-subject elpd and from the group EM's Laplace evidence); summary.json. With --covariates the
posterior has beta_<parameter> (covariate): the shift of the group mean of x per sd of the
covariate (NUTS and SVI; the EM does not take covariates yet). Prints each failed
diagnostic as a warning line and the verdict.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from zltorch import cli  # noqa: E402
from zltorch.cli import arg, size  # noqa: E402

PROG = "fit_bayes.py"


@dataclass
class Args:
    data: str = arg(None, "choice file", positional=True, input="text")
    models: str = arg("rw,rw2", "comma-separated models (rw, rw2, gng, zl, zl_softmax)")
    method: str = arg("nuts", "engine", choices=("nuts", "svi"))
    prior: str = arg("zltorch", "group prior (docs/bayes.md)", choices=("zltorch", "hbayesdm"))
    chains: int = arg(4, "NUTS chains")
    draws: int = arg(1000, "draws per chain (SVI: draws of the fitted guide)")
    warmup: int = arg(1000, "NUTS warm-up iterations per chain")
    stack: bool = arg(True, "NUTS: every chain in one batched potential")
    target_accept: float = arg(0.8, "NUTS target acceptance probability")
    max_tree_depth: int = arg(10, "NUTS maximum tree depth")
    guide: str = arg("lowrank", "SVI guide", choices=("normal", "lowrank", "mvn"))
    steps: int = arg(2000, "SVI steps")
    covariates: str | None = arg(None, "covariate file (subject, name, value): group means "
                                 "regressed on them (docs/bayes.md)", input="text")
    latents: bool = arg(False, "write <model>_latents.csv: values, prediction errors (ZL: Y at "
                             "the firing step) per trial at the EM MAP and the posterior mean")
    em: bool = arg(True, "also fit the group EM for its Laplace evidence (model selection)")
    ppc_sims: int = arg(20, "posterior draws simulated for the predictive learning curves")
    seed: int = size("seed", 0)
    out: str = arg("results/fit_bayes", "output folder (a new one, or an earlier fit_bayes.py "
                   "result, replaced whole)", output="folder")


def check(a: Args) -> None:
    from zltorch.fit.models.zl.model import model_names

    names = [m.strip() for m in a.models.split(",") if m.strip()]
    unknown = [m for m in names if m not in model_names()]
    if not names or unknown:
        raise ValueError(f"--models {a.models!r}: unknown {unknown}; known: "
                         f"{', '.join(model_names())}")
    for name in ("chains", "draws", "steps", "ppc_sims", "max_tree_depth"):
        if getattr(a, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1")
    if a.warmup < 0 or not 0 < a.target_accept < 1:
        raise ValueError("--warmup must be >= 0 and --target-accept in (0, 1)")


def parse_args(argv=None) -> Args:
    """The checked arguments (exit 2 with a one-line message for bad input)."""
    return cli.parse(Args, argv, __doc__, prog=PROG, check=check)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        return _run(args)
    except ValueError as e:
        return cli.fail(PROG, e)
    except KeyboardInterrupt:
        return cli.interrupted(PROG, f"nothing written to {args.out}")


def _design(data):
    from zltorch.fit.data.designs import BanditDesign, GngDesign, ReversalDesign

    T = int(data.n_trials.max())
    if data.task == "gng":
        return GngDesign(trials_per_cue=max(1, -(-T // 4)))
    if data.task == "reversal":
        return ReversalDesign(n_trials=T)
    A = data.n_responses
    probs = (0.7, 0.3) if A == 2 else tuple(0.8 - 0.6 * j / (A - 1) for j in range(A))
    return BanditDesign(reward_probs=probs, n_trials=T)


def _write_latents(path, model, data, map_values, draws) -> None:
    """<model>_latents.csv: per subject and trial each latent at the MAP and its posterior mean."""
    import csv

    import torch

    from zltorch.fit.inference.bayes.latents import latents, posterior_mean_latents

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
                       + [f"{float(x):.6g}" for n in names
                          for x in (at_map[n][0, s, t], post[n][s, t])])


def _run(args: Args) -> int:
    import torch

    from zltorch.fit.data.choices import load_choices
    from zltorch.fit.inference.bayes.engines import NutsSpec, SviSpec, run_nuts, run_svi
    from zltorch.fit.inference.bayes.hierarchical import HierSpec
    from zltorch.fit.inference.bayes.report import write_comparison, write_model
    from zltorch.fit.inference.em import fit_em
    from zltorch.fit.models.zl.model import get_any_model

    t0 = time.time()
    torch.set_num_threads(1)
    data = load_choices(args.data, dtype=torch.float64)
    design = _design(data)
    names = [m.strip() for m in args.models.split(",") if m.strip()]
    cov = None
    if args.covariates:
        from zltorch.fit.inference.bayes.covariates import load_covariates
        cov = load_covariates(args.covariates, data.subjects)
    fits, laplace = {}, {}
    with cli.staged(args.out, PROG, inputs=[args.data, args.covariates]) as tmp:
        for i, name in enumerate(names):
            model = get_any_model(name)
            spec = HierSpec(model, data, prior=args.prior,
                            covariates=None if cov is None else cov.X,
                            covariate_names=() if cov is None else cov.names)
            if args.method == "nuts":
                post = run_nuts(spec, NutsSpec(args.chains, args.draws, args.warmup,
                                               args.seed + 100 * i, args.target_accept,
                                               args.max_tree_depth, args.stack, progress=True))
            else:
                post = run_svi(spec, SviSpec(args.guide, args.steps, draws=args.draws,
                                             seed=args.seed + 100 * i, progress=True))
            fits[name] = write_model(tmp, name, spec, post, design,
                                     max_tree_depth=(args.max_tree_depth
                                                     if args.method == "nuts" else None),
                                     n_sims=args.ppc_sims, seed=args.seed)
            if args.em or args.latents:
                em = fit_em(model, data, seed=args.seed, n_samples=0)
                laplace[name] = em.log_evidence
            if args.latents:
                _write_latents(tmp / f"{name}_latents.csv", model, data, em.values,
                               fits[name]["der"]["values"])
            s = fits[name]["summary"]
            loo = s["loo"]["trial"]
            print(f"{name}: {post.method} {s['seconds']:.1f} s; elpd_loo {loo['elpd_loo']:.1f} "
                  f"(se {loo['se']:.1f}); Pareto k {loo['pareto_k']}")
            for w in s["diagnostics"]["warnings"]:
                print(f"  warning: {name}: {w}")
        comparison = write_comparison(tmp, fits, {n: v.tolist() for n, v in laplace.items()}
                                      if args.em else None)
        summary = {"data": args.data, "settings": vars(args), "seconds": time.time() - t0,
                   "models": {n: f["summary"] for n, f in fits.items()},
                   "comparison": comparison}
        (tmp / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    if "verdict" in comparison:
        print(f"verdict: {comparison['verdict']}")
    print(f"wrote {args.out} ({time.time() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
