#!/usr/bin/env python
"""Fit choice-and-response-time models to probabilistic selection task data and compare them.

DATA: a PST file with response times (HDDM's rlddm_data.csv format, hBayesDM's pstRT, or our
columns with `rt`; docs/fitting_data.md). Models (--models; default for the PST with RTs:
rlddm, rlddm2, ddm, rw): each fitted by ML (all subjects x starts in one batch), by
empirical-Bayes EM (iBIC) and by ML on the first four fifths of each subject's trials, scored on
the last fifth. rw is the softmax on choices only: its RT and joint columns are empty.

Outputs in --out: table.csv and table.json (per model: choice, RT and joint log-likelihood,
summed BIC, iBIC, held-out choice and joint log-likelihood, group values), values.csv (each
subject's ML values), ppc.json (accuracy and RT quantiles 0.1/0.3/0.5/0.7/0.9 by pair and
trial bin, data and each model's simulations at its fitted values), accuracy.png and qp.png
(the quantile-probability plot per pair and trial bin).

Example:
    python fitting/fit_rt.py rlddm_data.csv --out docs/results/pst_rt
"""

import csv
import json
from dataclasses import dataclass
from pathlib import Path

from zltorch import cli
from zltorch.cli import arg, size

REPO = Path(__file__).resolve().parents[1]
PROG = "fit_rt.py"
#: The default models by task (the ZL model with time joins when its likelihood lands).
DEFAULT_MODELS = {"pst": "rlddm,rlddm2,ddm,rw"}


@dataclass
class Args:
    data: str | None = arg(None, "PST data file with response times (docs/fitting_data.md); "
                           "required", positional=True, input="text")
    models: str | None = arg(None, "comma-separated models (default: rlddm,rlddm2,ddm,rw for "
                             "the PST)", show_default=False)
    out: str = arg(str(REPO / "results" / "fit_rt"), "output directory (default: results/fit_rt "
                   "in the repository)", show_default=False, output="folder")
    starts: int = arg(3, "ML starts per subject")
    samples: int = arg(500, "prior samples of the iBIC")
    ppc_reps: int = arg(20, "simulations per subject for the posterior predictive checks")
    seed: int = size("seed", 0, "starts, iBIC samples, simulations")
    threads: int = arg(1, "torch threads")


def _check(args: Args) -> None:
    if args.data is None:
        raise ValueError("give the data file")
    for name in ("starts", "ppc_reps"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} {getattr(args, name)}: expected >= 1")
    if args.samples < 10:
        raise ValueError(f"--samples {args.samples}: expected >= 10")


def _plots(out: Path, data_sum: dict, ppc: dict) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from zltorch.fit.data.pst import PST_PAIRS
    from zltorch.fit.inference.rt_compare import BIN_EDGES

    nb = len(BIN_EDGES) - 1
    labels = [f"{BIN_EDGES[b] + 1}-{BIN_EDGES[b + 1] if b < nb - 1 else 'end'}"
              for b in range(nb)]
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), sharey=True)
    for c, ax in enumerate(axes):
        ax.plot(range(nb), data_sum["accuracy"][c], "ko-", label="data", lw=2)
        for name, summ in ppc.items():
            ax.plot(range(nb), summ["accuracy"][c], "--", marker=".", label=name)
        ax.set_title(f"pair {PST_PAIRS[c]}")
        ax.set_xticks(range(nb), labels)
        ax.set_xlabel("trials")
    axes[0].set_ylabel("P(better option)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "accuracy.png", dpi=110)
    plt.close(fig)
    fig, axes = plt.subplots(nb, 3, figsize=(12, 3 * nb), sharex=True, sharey=True)
    for b in range(nb):
        for c in range(3):
            ax = axes[b, c]
            for summ, style, name in [(data_sum, "ko", "data")] + [
                    (s, "x", n) for n, s in ppc.items() if n != "rw"]:
                acc = summ["accuracy"][c][b]
                xs = [acc] * 5 + [1 - acc] * 5
                ys = summ["q_correct"][c][b] + summ["q_error"][c][b]
                ax.plot(xs, ys, style, ms=4, label=name)
            ax.set_title(f"{PST_PAIRS[c]}, trials {labels[b]}", fontsize=9)
            if c == 0:
                ax.set_ylabel("RT quantile (s)")
            if b == nb - 1:
                ax.set_xlabel("response proportion (right: better option)")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "qp.png", dpi=100)
    plt.close(fig)


def parse_args(argv=None) -> Args:
    """The checked arguments (exit 2 with a one-line message for bad input)."""
    return cli.parse(Args, argv, __doc__, prog=PROG, check=_check)


def main(argv=None) -> int:
    args = parse_args(argv)
    import torch

    from zltorch.fit.data.choices import load_choices
    from zltorch.fit.inference.rt_compare import data_summary, fit_model, ppc_summary
    from zltorch.fit.models.zl.model import get_any_model

    torch.set_num_threads(args.threads)
    try:
        data = load_choices(args.data)
    except ValueError as e:
        return cli.fail(PROG, e)
    names = args.models or DEFAULT_MODELS.get(data.task)
    if names is None:
        return cli.fail(PROG, f"{args.data}: task {data.task!r} has no default RT models; "
                              f"give --models")
    try:
        models = [get_any_model(n) for n in names.split(",")]
        for m in models:
            m.check_data(data)
    except ValueError as e:
        return cli.fail(PROG, f"--models: {e}")
    no_rt = [s for s, n in zip(data.subjects, data.has_rt.sum(1).tolist()) if n == 0]
    print(f"{args.data}: task {data.task}, {data.n_subjects} subjects, "
          f"{int(data.n_trials.sum())} trials ({int(data.has_rt.sum())} with an RT)"
          + (f"; no RT at all for {no_rt}: their choices only" if no_rt else ""))
    from tqdm import tqdm

    reports, ppc = [], {}
    try:
        for m in tqdm(models, desc="models", unit="model"):
            rep = fit_model(m, data, n_starts=args.starts, seed=args.seed,
                            n_samples=args.samples)
            reports.append(rep)
            ppc[m.name] = ppc_summary(m, rep.values, data, args.ppc_reps, args.seed)
        data_sum = data_summary(data)
        with cli.staged(args.out, PROG, inputs=[args.data]) as tmp:
            rows = [r.row() for r in reports]
            with open(tmp / "table.csv", "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=list(rows[0]))
                w.writeheader()
                w.writerows(rows)
            (tmp / "table.json").write_text(json.dumps(
                {"data": str(args.data), "seed": args.seed, "starts": args.starts,
                 "ibic_samples": args.samples,
                 "models": [dict(r.row(), group_values=r.group_values, n_flags=r.n_flags,
                                 **r.extra) for r in reports]}, indent=1))
            with open(tmp / "values.csv", "w", newline="") as f:
                w = csv.writer(f)
                w.writerow(["model", "subject", "parameter", "value"])
                for r in reports:
                    for n, v in r.values.items():
                        w.writerows([r.model, s, n, f"{float(x):.6g}"]
                                    for s, x in zip(data.subjects, v))
            (tmp / "ppc.json").write_text(json.dumps({"data": data_sum, "models": ppc}))
            _plots(tmp, data_sum, ppc)
    except KeyboardInterrupt:
        return cli.interrupted(PROG)
    print(f"{'model':8s} {'k':>2s} {'choice LL':>10s} {'RT LL':>9s} {'joint LL':>9s} "
          f"{'BIC':>9s} {'iBIC':>9s} {'held-out choice':>15s} {'held-out joint':>14s}")
    for r in rows:
        cells = [f"{r[c]:>9.1f}" if r[c] is not None else f"{'-':>9s}"
                 for c in ("choice_ll", "rt_ll", "joint_ll", "bic", "ibic")]
        hj = f"{r['heldout_joint_ll']:>14.1f}" if r["heldout_joint_ll"] is not None else \
            f"{'-':>14s}"
        print(f"{r['model']:8s} {r['k']:>2d} {' '.join(cells)} {r['heldout_choice_ll']:>15.1f} "
              f"{hj}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
