#!/usr/bin/env python
"""Fit the ZL network and a Rescorla-Wagner softmax model to choice data, per subject.

ZL is fitted by maximum likelihood with autograd (Adam) through the relaxed network
(zltorch/fit/likelihood.py; docs/fitting.md, "Fitting choice data by gradient"); RW by the batched
damped Newton of zltorch/fit/rw.py. Each model is fitted twice, in one batch: on every trial (for
log-likelihood, AIC, BIC) and on the training trials only (the last --holdout fraction of each
subject's trials held out; the state / Q values still run through them), whose fit scores the
held-out trials.

Outputs in --out: fit_choices.csv (one row per subject), fit_choices.json (totals, settings,
timing), fit_choices.png (per-subject BIC difference and held-out log-likelihood).

DATA is required: a choice-data file (docs/fitting_data.md). hBayesDM's example files (e.g.
bandit2arm_exampleData.txt, in hBayesDM's inst/extdata, GPL-3) are not shipped; see the README.

Examples:
    python fitting/fit_choices.py bandit2arm_exampleData.txt   # hBayesDM's 2-armed bandit data
    python fitting/fit_choices.py data.txt --starts 5 --iters 40 --out results/fit
    python fitting/fit_choices.py data.txt --n-responses 2     # a code outside 1..2 is an error
    python fitting/fit_choices.py data.txt --quick             # 3 subjects, a few iterations

Exit status 2 with a one-line message on bad input (missing or malformed file, bad option).
"""

import csv
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from zltorch import cli
from zltorch.cli import arg

REPO = Path(__file__).resolve().parents[1]


def _fail(msg: str) -> None:
    print(f"fit_choices.py: error: {msg}", file=sys.stderr)
    sys.exit(2)


@dataclass
class Args:
    data: str | None = arg(None, "choice-data file (docs/fitting_data.md); required",
                           positional=True)
    n_responses: int | None = arg(None, "number of response codes (arms); a code outside 1..N "
                                  "('choice') or 0..N-1 ('response') is an error naming file and "
                                  "line (default: the number seen in the data, stated in the "
                                  "printed header)", show_default=False)
    out: str = arg(str(REPO / "results" / "fit_choices"),
                   "output directory (default: results/fit_choices in the repository)",
                   show_default=False)
    starts: int = arg(5, "random starts per subject (ZL; RW uses 2x)")
    iters: int = arg(40, "Adam iterations for ZL")
    lr: float = arg(0.1, "Adam learning rate (on the unconstrained scale)")
    seed: int = arg(0, "seed of the random starts")
    holdout: float = arg(0.2, "fraction of each subject's last trials held out (0 < f < 1)")
    params: str | None = arg(None, "comma-separated fitted ZL parameters (default: "
                             "lambda_pos,lambda_neg,psi,temperature); see FIT_SPACE",
                             show_default=False)
    outcome_us: str = arg("win_appetitive", "outcome -> US mapping (docs/fitting.md)",
                          choices=("win_appetitive", "loss_aversive"))
    subjects: int | None = arg(None, "fit only the first N subjects", show_default=False)
    quick: bool = arg(False, "smoke run: 3 subjects, 2 starts, 3 iterations")
    threads: int = arg(1, "torch threads")
    progress: bool = arg(True, "progress bars")


def parse_args(argv=None) -> Args:
    """The arguments; creates nothing (:func:`main` checks them against the data)."""
    return cli.parse(Args, argv, __doc__, prog="fit_choices.py")


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.quick:
        args.subjects = args.subjects or 3
        args.starts, args.iters = 2, 3
    if args.data is None:
        _fail("no DATA given: name a choice-data file (docs/fitting_data.md), e.g. hBayesDM's "
              "bandit2arm_exampleData.txt (where to get it: README, 'Fitting choice data')")
    if not Path(args.data).is_file():
        _fail(f"{args.data}: cannot read file (no such file; DATA is a choice-data file, "
              f"docs/fitting_data.md)")
    if args.n_responses is not None and args.n_responses < 2:
        _fail(f"--n-responses {args.n_responses!r}: expected >= 2")
    if not 0.0 < args.holdout < 1.0:
        _fail(f"--holdout {args.holdout!r}: expected a fraction in (0, 1)")
    if args.starts < 1:
        _fail(f"--starts {args.starts!r}: expected >= 1")
    if args.iters < 0:
        _fail(f"--iters {args.iters!r}: expected >= 0")
    if args.subjects is not None and args.subjects < 1:
        _fail(f"--subjects {args.subjects!r}: expected >= 1")

    import torch

    from zltorch.fit.choices import ChoiceFormatError, load_choices
    from zltorch.fit.likelihood import TaskMapping, fit_zl, parse_fit_names
    from zltorch.fit.rw import fit_rw, heldout_loglik, split_trials

    torch.set_num_threads(args.threads)
    try:
        names = parse_fit_names(args.params)
    except ValueError as e:
        _fail(f"--params: {e}")
    try:
        data = load_choices(args.data, n_responses=args.n_responses)
    except ChoiceFormatError as e:
        _fail(str(e))
    if args.subjects is not None:
        data = data.subset(list(range(min(args.subjects, data.n_subjects))))
    if int(data.n_trials.min()) < 2:
        _fail(f"{args.data}: every subject needs at least 2 trials to hold some out "
              f"(subject {data.subjects[int(data.n_trials.argmin())]!r} has {int(data.n_trials.min())})")
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        _fail(f"cannot create --out {out}: {e.strerror or e}")
    S = data.n_subjects
    given = ("--n-responses" if args.n_responses is not None
             else "seen in the data; --n-responses N makes a code outside 1..N an error")
    print(f"{args.data}: {S} subjects, {int(data.n_trials.sum())} trials, {data.n_responses} responses "
          f"({given}), {data.n_cues} cue(s)")
    train, test = split_trials(data, "last", args.holdout)

    t0 = time.time()
    rw_full = fit_rw(data, n_starts=2 * args.starts, seed=args.seed)
    rw_train = fit_rw(data, n_starts=2 * args.starts, seed=args.seed, train_mask=train)
    rw_held = heldout_loglik(rw_train, data, test)
    t_rw = time.time() - t0

    mapping = TaskMapping(outcome_us=args.outcome_us)
    zl_full, zl_train = fit_zl(data, [data.mask, train], names=names, n_starts=args.starts,
                               iters=args.iters, lr=args.lr, seed=args.seed, mapping=mapping,
                               progress=args.progress)
    zl_held = zl_train.heldout_loglik(test)
    t_zl = zl_full.seconds

    rows = []
    for s in range(S):
        r = {"subject": data.subjects[s], "n_trials": int(data.n_trials[s]), "n_heldout": int(test[s].sum()),
             "zl_loglik": float(zl_full.loglik[s]), "zl_aic": float(zl_full.aic[s]), "zl_bic": float(zl_full.bic[s]),
             "zl_heldout_loglik": float(zl_held[s]),
             "rw_loglik": float(rw_full["loglik"][s]), "rw_aic": float(rw_full["aic"][s]),
             "rw_bic": float(rw_full["bic"][s]), "rw_heldout_loglik": float(rw_held[s]),
             "bic_zl_minus_rw": float(zl_full.bic[s] - rw_full["bic"][s]),
             "heldout_zl_minus_rw": float(zl_held[s] - rw_held[s]),
             "zl_at_bound": bool(zl_full.at_bound[s])}
        for n in names:
            r[f"zl_{n}"] = float(zl_full.values[n][s])
        r["rw_alpha"], r["rw_beta"] = float(rw_full["alpha"][s]), float(rw_full["beta"][s])
        rows.append(r)
    with open(out / "fit_choices.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)

    def tot(key):
        return sum(r[key] for r in rows)

    n_total = int(data.n_trials.sum())
    chance = n_total * math.log(1.0 / data.n_responses)
    summary = {
        "data": str(args.data), "responses": data.n_responses, "subjects": S, "trials": n_total,
        "heldout_trials": int(test.sum()),
        "settings": {"zl_params": list(names), "starts": args.starts, "iters": args.iters, "lr": args.lr,
                     "seed": args.seed, "holdout_last_fraction": args.holdout, "outcome_us": args.outcome_us,
                     "relaxation": "softmax(Y(t*)/temperature); "
                                   "Relaxation(omega_temperature=0.05, mean_field_pick=True)"},
        "zl": {"k": zl_full.k, "loglik": tot("zl_loglik"), "aic": tot("zl_aic"), "bic": tot("zl_bic"),
               "heldout_loglik": tot("zl_heldout_loglik"), "seconds": t_zl,
               "subjects_at_bound": int(zl_full.at_bound.sum())},
        "rw": {"k": 2, "loglik": tot("rw_loglik"), "aic": tot("rw_aic"), "bic": tot("rw_bic"),
               "heldout_loglik": tot("rw_heldout_loglik"), "seconds": t_rw},
        "chance": {"loglik": chance, "heldout_loglik": int(test.sum()) * math.log(1.0 / data.n_responses)},
        "subjects_bic_favour_zl": sum(r["bic_zl_minus_rw"] < 0 for r in rows),
        "subjects_heldout_favour_zl": sum(r["heldout_zl_minus_rw"] > 0 for r in rows),
    }
    with open(out / "fit_choices.json", "w") as f:
        json.dump(summary, f, indent=2)
    _plot(rows, summary, out / "fit_choices.png")

    print(f"\n{'subject':>8} {'ZL LL':>8} {'ZL BIC':>8} {'ZL held':>8} | {'RW LL':>8} {'RW BIC':>8} "
          f"{'RW held':>8} | {'dBIC':>7}")
    for r in rows:
        print(f"{r['subject']:>8} {r['zl_loglik']:8.2f} {r['zl_bic']:8.2f} {r['zl_heldout_loglik']:8.2f} | "
              f"{r['rw_loglik']:8.2f} {r['rw_bic']:8.2f} {r['rw_heldout_loglik']:8.2f} | "
              f"{r['bic_zl_minus_rw']:7.2f}")
    z, q = summary["zl"], summary["rw"]
    print(f"{'total':>8} {z['loglik']:8.1f} {z['bic']:8.1f} {z['heldout_loglik']:8.1f} | "
          f"{q['loglik']:8.1f} {q['bic']:8.1f} {q['heldout_loglik']:8.1f} | {z['bic'] - q['bic']:7.1f}")
    print(f"chance: LL {chance:.1f}, held-out LL {summary['chance']['heldout_loglik']:.1f}")
    print(f"BIC favours ZL for {summary['subjects_bic_favour_zl']}/{S} subjects; held-out LL for "
          f"{summary['subjects_heldout_favour_zl']}/{S}. ZL fit {t_zl:.0f} s, RW {t_rw:.1f} s.")
    print(f"wrote {out / 'fit_choices.csv'}, {out / 'fit_choices.json'}, {out / 'fit_choices.png'}")
    return 0


def _plot(rows, summary, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    S = len(rows)
    x = np.arange(S)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    d = np.array([r["bic_zl_minus_rw"] for r in rows])
    axes[0].bar(x, d, color=np.where(d < 0, "tab:blue", "tab:red"))
    axes[0].axhline(0, color="k", lw=0.8)
    axes[0].set_xticks(x, [r["subject"] for r in rows], rotation=90, fontsize=7)
    axes[0].set_ylabel("BIC(ZL) - BIC(RW)   (< 0 favours ZL)")
    axes[0].set_title(f"BIC difference per subject (total {summary['zl']['bic'] - summary['rw']['bic']:+.1f})")
    w = 0.4
    axes[1].bar(x - w / 2, [r["zl_heldout_loglik"] for r in rows], w, label="ZL")
    axes[1].bar(x + w / 2, [r["rw_heldout_loglik"] for r in rows], w, label="RW")
    chance = summary["chance"]["heldout_loglik"] / S
    axes[1].axhline(chance, color="k", ls="--", lw=0.8, label="chance")
    axes[1].set_xticks(x, [r["subject"] for r in rows], rotation=90, fontsize=7)
    axes[1].set_ylabel("held-out log-likelihood")
    axes[1].set_title(f"held-out LL (total ZL {summary['zl']['heldout_loglik']:.1f}, "
                      f"RW {summary['rw']['heldout_loglik']:.1f})")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
