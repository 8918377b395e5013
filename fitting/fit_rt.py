#!/usr/bin/env python
"""Fit choice-and-response-time models to probabilistic selection task data and compare them.

DATA: a PST file with response times (HDDM's rlddm_data.csv format, hBayesDM's pstRT, or our
columns with `rt`; docs/fitting_data.md). Models (--models; default for the PST with RTs:
zl_rt, rlddm, rlddm2, ddm, rw): each fitted by ML (all subjects x starts in one batch), by
empirical-Bayes EM (iBIC) and by ML on the first four fifths of each subject's trials, scored on
the last fifth. zl_rt is ZL's first passage in seconds (docs/model.md, an extension of the
paper), with --zl-starts starts on a grid of clocks (t0 x step duration). rw is the softmax on
choices only: its RT and joint columns are empty.

Outputs in --out: table.csv and table.json (per model: choice, RT and joint log-likelihood,
summed BIC, iBIC, held-out choice and joint log-likelihood, group values), values.csv (each
subject's ML values), ppc.json (accuracy and RT quantiles 0.1/0.3/0.5/0.7/0.9 by pair and
trial bin, data and each model's simulations at its fitted values), accuracy.png and qp.png
(the quantile-probability plot per pair and trial bin).

Example:
    python fitting/fit_rt.py rlddm_data.csv --out docs/results/pst_rt
"""

from dataclasses import dataclass
from pathlib import Path

from zltorch import cli
from zltorch.cli import arg, size

REPO = Path(__file__).resolve().parents[1]
PROG = "fit_rt.py"
#: The default models by task.
DEFAULT_MODELS = {"pst": "zl_rt,rlddm,rlddm2,ddm,rw"}


@dataclass
class Args:
    data: str | None = arg(None, "PST data file with response times (docs/fitting_data.md); "
                           "required", positional=True, input="text")
    models: str | None = arg(None, "comma-separated models (default: zl_rt,rlddm,rlddm2,ddm,rw "
                             "for the PST)", show_default=False)
    out: str = arg(str(REPO / "results" / "fit_rt"), "output directory (default: results/fit_rt "
                   "in the repository)", show_default=False, output="folder")
    starts: int = arg(3, "ML starts per subject")
    zl_starts: int = arg(9, "ML starts per subject of zl_rt (a 3 x 3 grid of t0 and step "
                         "duration at 9; its likelihood is multimodal in them)")
    pool: int = arg(8, "ML: every subject restarted from the best fits of this many subjects "
                    "(those best per trial), after the random starts")
    samples: int = arg(500, "prior samples of the iBIC")
    ppc_reps: int = arg(20, "simulations per subject for the posterior predictive checks")
    seed: int = size("seed", 0, "starts, iBIC samples, simulations")
    threads: int = arg(1, "torch threads")


def _check(args: Args) -> None:
    if args.data is None:
        raise ValueError("give the data file")
    for name in ("starts", "zl_starts", "pool", "ppc_reps"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} {getattr(args, name)}: expected >= 1")
    if args.samples < 10:
        raise ValueError(f"--samples {args.samples}: expected >= 10")


def parse_args(argv=None) -> Args:
    """The checked arguments (exit 2 with a one-line message for bad input)."""
    return cli.parse(Args, argv, __doc__, prog=PROG, check=_check)


def main(argv=None) -> int:
    args = parse_args(argv)
    import torch

    from zltorch.fit.data.choices import load_choices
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
    from zltorch.fit.inference.rt_report import RTRun, rt_command

    run = RTRun(starts=args.starts, zl_starts=args.zl_starts, pool=args.pool,
                samples=args.samples, ppc_reps=args.ppc_reps, seed=args.seed)
    try:
        return rt_command(PROG, args.data, data, models, run, args.out)
    except KeyboardInterrupt:
        return cli.interrupted(PROG)


if __name__ == "__main__":
    raise SystemExit(main())
