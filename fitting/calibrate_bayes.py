#!/usr/bin/env python
"""Simulation-based calibration (Talts et al. 2018) of the hierarchical Bayesian models and the
coverage of their 90 % intervals (zltorch.fit.inference.bayes.calibration; docs/bayes.md,
"Calibration").

    python fitting/calibrate_bayes.py --models rw,zl --out docs/results/bayes_sbc

For each model: R replications of a group drawn from the prior (Eqs. H1-H4), its choices
simulated on a two-armed bandit, fitted by NUTS; the rank of every true value among the
posterior draws. Writes into --out (whole or not at all): sbc_ranks.csv (model, quantity,
replication, rank, n_draws), sbc_ranks.png (rank histograms, one row per model, with the
expected count and its 99 % band), sbc.json (the uniformity p of each quantity, the 90 %
coverage, divergences, seconds, settings); prints one line per model.
"""

import csv
import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from zltorch import cli  # noqa: E402
from zltorch.cli import arg, size  # noqa: E402

PROG = "calibrate_bayes.py"


@dataclass
class Args:
    models: str = arg("rw,zl", "comma-separated models")
    prior: str = arg("zltorch", "group prior of rw / rw2 / gng (zl: zltorch always)",
                     choices=("zltorch", "hbayesdm"))
    replications: int = arg(40, "replications of each model")
    subjects: int = arg(5, "subjects of each simulated group")
    trials: int = size("trials", 60, "here: of each simulated subject")
    warmup: int = arg(200, "NUTS warm-up iterations")
    draws: int = arg(200, "NUTS draws before thinning")
    thin: int = arg(2, "keep every n-th draw")
    bins: int = arg(5, "bins of the uniformity test")
    seed: int = size("seed", 0)
    out: str = arg("results/calibrate_bayes", "output folder (a new one, or an earlier "
                   "calibrate_bayes.py result, replaced whole)", output="folder")


def check(a: Args) -> None:
    from zltorch.fit.models.zl.model import model_list

    model_list(a.models)                    # ValueError naming a bad or repeated name
    for name in ("replications", "subjects", "trials", "draws", "thin"):
        if getattr(a, name) < 1:
            raise ValueError(f"--{name} must be >= 1")
    if a.warmup < 0 or a.bins < 2:
        raise ValueError("--warmup must be >= 0 and --bins >= 2")


def parse_args(argv=None) -> Args:
    """The checked arguments (exit 2 with a one-line message for bad input)."""
    return cli.parse(Args, argv, __doc__, prog=PROG, check=check)


def _figure(path, results, bins):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from scipy.stats import binom

    rows = len(results)
    cols = max(len(r.ranks) for r in results.values())
    fig, axes = plt.subplots(rows, cols, figsize=(2.4 * cols, 2.2 * rows), squeeze=False)
    for i, (name, res) in enumerate(results.items()):
        for j, (q, ranks) in enumerate(res.ranks.items()):
            ax = axes[i, j]
            edges = np.linspace(0, res.n_draws + 1, bins + 1)
            ax.hist(ranks, bins=edges, color="tab:blue", alpha=0.7)
            n = len(ranks)
            lo, hi = binom.ppf([0.005, 0.995], n, 1 / bins)
            ax.axhspan(lo, hi, color="0.85", zorder=0)
            ax.axhline(n / bins, color="k", lw=0.8)
            ax.set_title(f"{name}: {q}\np = {res.p[q]:.2f}", fontsize=8)
            ax.tick_params(labelsize=7)
        for j in range(len(res.ranks), cols):
            axes[i, j].axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    args = parse_args(argv)
    import torch

    from zltorch.fit.inference.bayes.calibration import SbcSpec, run_sbc
    from zltorch.fit.models.zl.model import get_any_model, model_list

    torch.set_num_threads(1)
    t0 = time.time()
    names = model_list(args.models)          # checked by parse_args
    results, summary = {}, {"settings": asdict(args), "models": {}}
    try:
        with cli.staged(args.out, PROG) as tmp:
            for name in names:
                model = get_any_model(name)
                prior = args.prior if name in ("rw", "rw2", "gng") else "zltorch"
                spec = SbcSpec(args.replications, args.subjects, args.trials, prior,
                               args.warmup, args.draws, args.thin, args.bins, args.seed)
                res = run_sbc(model, spec, progress=True)
                results[name] = res
                summary["models"][name] = {
                    "p": res.p, "coverage90": res.coverage90, "n_draws": res.n_draws,
                    "divergences": res.divergences, "rejected": res.rejected,
                    "seconds": res.seconds, "prior": prior}
                worst = min(res.p, key=res.p.get)
                print(f"{name}: {args.replications} replications, {res.seconds:.0f} s; "
                      f"smallest uniformity p {res.p[worst]:.3f} ({worst}); 90 % coverage "
                      f"{res.coverage90:.3f}; divergences {sum(res.divergences)}", flush=True)
            with open(tmp / "sbc_ranks.csv", "w", newline="") as f:
                w = csv.writer(f)
                w.writerow(["model", "quantity", "index", "rank", "n_draws"])
                for name, res in results.items():
                    for q, ranks in res.ranks.items():
                        w.writerows([name, q, i, int(r), res.n_draws] for i, r in enumerate(ranks))
            _figure(tmp / "sbc_ranks.png", results, args.bins)
            summary["seconds"] = time.time() - t0
            (tmp / "sbc.json").write_text(json.dumps(summary, indent=1))
    except KeyboardInterrupt:
        return cli.interrupted(PROG, f"nothing written to {args.out}")
    print(f"wrote {args.out} ({time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
