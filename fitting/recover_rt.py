#!/usr/bin/env python
"""Recovery with response times on the probabilistic selection task, at a data set's own pair
sequences and trial counts: parameter recovery of the RL-DDMs (rlddm, rlddm2; individual ML and
EM) and model recovery among rlddm, rlddm2 and ddm (confusion by iBIC, summed BIC and
per-subject BIC); docs/fitting_rt.md.

Writes recovery.json into --out (r per parameter, ML and EM, with verdicts; the confusion
matrices) and prints the tables.

Example:
    python fitting/recover_rt.py rlddm_data.csv --out docs/results/pst_rt/recovery
"""

import json
from dataclasses import dataclass
from pathlib import Path

from zltorch import cli
from zltorch.cli import arg, size

PROG = "recover_rt.py"


@dataclass
class Args:
    data: str | None = arg(None, "PST data with response times (its design is replayed); "
                           "required", positional=True, input="text")
    out: str | None = arg(None, "output folder (recovery.json); required", show_default=False,
                          output="folder")
    sets: int | None = arg(None, "parameter sets (default: 2 x the subjects)", show_default=False)
    datasets: int = arg(1, "groups per generating model")
    samples: int = arg(300, "prior samples of the iBIC")
    subjects: int | None = arg(None, "model recovery: groups of the first N subjects' designs "
                               "(default: all)", show_default=False)
    em_iter: int = arg(100, "model recovery: EM iterations")
    parameters: bool = arg(True, "parameter recovery too (--no-parameters: model recovery only)")
    seed: int = size("seed", 0, "the simulations and fits")
    threads: int = arg(1, "torch threads")


def _check(args: Args) -> None:
    if args.data is None or args.out is None:
        raise ValueError("give the data file and --out")
    for name in ("datasets", "samples", "em_iter"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} {getattr(args, name)}: expected >= 1")
    for name in ("sets", "subjects"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            raise ValueError(f"--{name} {getattr(args, name)}: expected >= 1")


def parse_args(argv=None) -> Args:
    """The checked arguments (exit 2 with a one-line message for bad input)."""
    return cli.parse(Args, argv, __doc__, prog=PROG, check=_check)


def main(argv=None) -> int:
    args = parse_args(argv)
    import torch

    from zltorch.fit.data.choices import load_choices
    from zltorch.fit.inference.rt_recovery import rt_recovery

    torch.set_num_threads(args.threads)
    try:
        data = load_choices(args.data)
        if data.task != "pst":
            raise ValueError(f"{args.data}: task {data.task!r}, not the PST")
        if args.subjects is not None and args.subjects > data.n_subjects:
            raise ValueError(f"--subjects {args.subjects}: the data have {data.n_subjects}")
    except ValueError as e:
        return cli.fail(PROG, e)
    try:
        with cli.staged(args.out, PROG, inputs=[args.data]) as tmp:
            res = rt_recovery(data, param_models=("rlddm", "rlddm2") if args.parameters else (),
                              n_sets=args.sets, n_datasets=args.datasets, seed=args.seed,
                              n_samples=args.samples, confusion_subjects=args.subjects,
                              em_max_iter=args.em_iter)
            (Path(tmp) / "recovery.json").write_text(json.dumps(res, indent=1, default=float))
    except KeyboardInterrupt:
        return cli.interrupted(PROG)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
