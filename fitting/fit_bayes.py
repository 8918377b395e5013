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
covariate (NUTS and SVI; the group EM regresses its prior mean on them too). Prints each failed
diagnostic as a warning line and the verdict. The run is
zltorch.fit.inference.bayes.workflow.run_bayes, which fit_choices.py --method nuts|svi runs too.
"""

from __future__ import annotations

import sys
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
    from zltorch.fit.models.zl.model import model_list

    model_list(a.models)                    # ValueError naming a bad or repeated name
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
    import torch

    from zltorch.fit.inference.bayes.workflow import BayesRun, run_bayes

    torch.set_num_threads(1)
    try:
        run_bayes(args.data, BayesRun.from_args(args), args.out, PROG)
    except ValueError as e:
        return cli.fail(PROG, e)
    except KeyboardInterrupt:
        return cli.interrupted(PROG, f"nothing written to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
