#!/usr/bin/env python
"""Compare the readings of the ZL network on go/no-go data (issue 23; docs/fitting.md, "ZL on
real go/no-go data"): each named variant of zltorch.fit.models.zl.gng_variants (a reading of
the task, its fitted parameters) and the baselines (gng, rw), fitted and scored as
fitting/fit_choices.py does: the individual fit on all trials (LL, BIC) and on the training trials
(held-out LL of the last --holdout fraction), with --em the empirical-Bayes EM (iBIC, EM held-out
LL); then the per-cue posterior predictive check (P(go) per cue and block of presentations) of the
--ppc models beside the data's.

Outputs in --out (written whole or not at all): readings.csv (one row per model), readings.json
(the rows, the values, the settings, chance), percue.csv and percue.png.

DATA is required: a go/no-go file in hBayesDM's format, e.g. gng_exampleData.txt (hBayesDM's
extdata, GPL-3, not shipped: `pip download --no-deps hbayesdm==1.1.1` and extract
hbayesdm/common/extdata/gng_exampleData.txt).

Examples:
    python fitting/gng_readings.py gng_exampleData.txt --out /tmp/readings
    python fitting/gng_readings.py gng_exampleData.txt --variants bias,relief --em
    python fitting/gng_readings.py gng_exampleData.txt --quick

Exit status 2 with a one-line message on bad input; 130 on Ctrl-C (nothing written).
"""

import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

from zltorch import cli
from zltorch.cli import arg, size

PROG = "gng_readings.py"


@dataclass
class Args:
    data: str | None = arg(None, "go/no-go choice-data file (hBayesDM's gng format); required",
                           positional=True, input="text")
    variants: str = arg("ext,bias,relief,quiet,neuron,cx0,cx1",
                        "comma-separated ZL variants (zltorch.fit.models.zl.gng_variants)")
    baselines: str = arg("gng,rw", "comma-separated baseline models")
    ppc: str | None = arg(None, "models of the per-cue PPC (default: every model fitted)",
                          show_default=False)
    em: bool = arg(False, "also fit every model by empirical-Bayes EM (iBIC, EM held-out LL)")
    out: str = arg("results/gng_readings", "output folder (a new one, or an earlier "
                   "gng_readings.py result, replaced whole)", output="folder")
    starts: int = arg(5, "random starts per subject (2x, as fit_choices.py)")
    iters: int = arg(100, "most Gauss-Newton iterations of the ZL fits")
    em_iters: int = arg(30, "most EM iterations")
    em_samples: int = arg(1000, "prior samples of the iBIC")
    holdout: float = arg(0.2, "fraction of each subject's last trials held out")
    ppc_sims: int = arg(20, "simulations per subject of the per-cue PPC")
    block: int = arg(10, "presentations of a cue per block of the per-cue PPC")
    recover_sets: int = arg(0, "parameter recovery of the first ZL variant (its lapse left out: "
                            "the simulator has none) on the go/no-go design with this many "
                            "simulated subjects (0: none); writes recovery.json")
    seed: int = size("seed", 0, "the starts, the iBIC samples and the simulations")
    quick: bool = arg(False, "smoke run: 2 subjects, 1 start, 3 iterations, 2 simulations")
    threads: int = arg(2, "threads")
    progress: bool = arg(True, "progress bars")


def check(args: Args) -> None:
    if args.data is None:
        raise ValueError("no DATA given: name a go/no-go file, e.g. hBayesDM's "
                         "gng_exampleData.txt")
    if not 0.0 < args.holdout < 1.0:
        raise ValueError(f"--holdout {args.holdout!r}: expected a fraction in (0, 1)")
    for name in ("starts", "ppc_sims", "block", "em_iters"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} {getattr(args, name)!r}: expected >= 1")
    if args.quick:
        args.starts, args.iters, args.ppc_sims = 1, 3, 2
        args.em_iters, args.em_samples = min(args.em_iters, 2), min(args.em_samples, 50)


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


def _models(args):
    from zltorch.fit.models.delta_rule import get_model
    from zltorch.fit.models.zl.gng_variants import gng_variant

    out = {}
    for n in (s.strip() for s in args.variants.split(",") if s.strip()):
        out[f"zl:{n}"] = gng_variant(n).model()
    for n in (s.strip() for s in args.baselines.split(",") if s.strip()):
        out[n] = get_model(n)
    return out


def _run(args: Args) -> int:
    import torch

    from zltorch.fit.data.choices import ChoiceFormatError, load_choices
    from zltorch.fit.data.splits import split_trials
    from zltorch.fit.inference.gng_compare import FitSettings, score_model
    from zltorch.fit.inference.gng_percue import percue_table, write_percue

    torch.set_num_threads(args.threads)
    if not Path(args.data).is_file():
        raise ValueError(f"{args.data}: cannot read file (no such file)")
    try:
        data = load_choices(args.data, task="gng")
    except ChoiceFormatError as e:
        raise ValueError(str(e)) from None
    if args.quick:
        data = data.subset([0, 1])
    models = _models(args)
    ppc_names = list(models) if args.ppc is None else [s.strip() for s in args.ppc.split(",")]
    for n in ppc_names:
        if n not in models:
            raise ValueError(f"--ppc: {n!r} is not among the fitted models ({', '.join(models)})")
    train, test = split_trials(data, "last", args.holdout)
    fs = FitSettings(starts=args.starts, iters=args.iters, seed=args.seed, em=args.em,
                     em_iters=args.em_iters, em_samples=args.em_samples, progress=args.progress)
    print(f"{args.data}: {data.n_subjects} subjects, {int(data.n_trials.sum())} trials; "
          f"models {', '.join(models)}", flush=True)
    with cli.staged(args.out, PROG, inputs=[args.data]) as tmp:
        scores = {}
        for name, model in models.items():
            scores[name] = score_model(name, model, data, train, test, fs)
            r = scores[name].row()
            print(f"  {name:<18} k={r['k']} LL {r['loglik']:.1f} BIC {r['bic']:.1f} held-out "
                  f"{r['heldout_loglik']:.1f}"
                  + (f" iBIC {r['ibic']:.1f} EM held-out {r['em_heldout_loglik']:.1f}"
                     if args.em else "") + f" ({r['seconds']:.0f} s)", flush=True)
        values = {n: (s.em_values if args.em else s.values) for n, s in scores.items()}
        rows = percue_table({n: models[n] for n in ppc_names}, values, data,
                            n_sims=args.ppc_sims, block=args.block, seed=args.seed + 7)
        write_percue(rows, tmp, title=f"P(go) per cue: data and models at their "
                     f"{'EM (MAP)' if args.em else 'ML'} values, {args.ppc_sims} simulations "
                     f"per subject (band: 95% of simulated groups)")
        _write(tmp, args, data, test, scores, models)
        if args.recover_sets:
            _recover(tmp, args, data, models)
    print(f"wrote {args.out}/: readings.csv, readings.json, percue.csv, percue.png"
          + (", recovery.json" if args.recover_sets else ""))
    return 0


def _recover(tmp, args, data, models):
    """Parameter recovery (zltorch.fit.inference.recovery) of the first ZL variant, no lapse, on a
    go/no-go design as long as the data's."""
    from zltorch.fit.data.designs import GngDesign
    from zltorch.fit.inference.ppc import simulable
    from zltorch.fit.inference.recovery import format_recovery, parameter_recovery
    from zltorch.fit.models.zl.model import ZLModel

    name = next(n for n, m in models.items() if isinstance(m, ZLModel))
    model = simulable(models[name])
    design = GngDesign(trials_per_cue=int(data.n_trials.max()) // 4)
    rec = parameter_recovery(model, design, n_sets=args.recover_sets, seed=args.seed,
                             n_starts=args.starts, em=False)
    print(f"parameter recovery of {name} (no lapse), {args.recover_sets} sets, "
          f"{design.n_trials} trials:\n{format_recovery(rec)}")
    out = {"model": name, "params": list(model.names), "n_sets": rec["n_sets"],
           "n_trials": rec["n_trials"], "r_ml": rec["r_ml"], "verdict_ml": rec["verdict_ml"],
           "seconds": rec["seconds"],
           "true": {n: v.tolist() for n, v in rec["true"].items()},
           "ml": {n: v.tolist() for n, v in rec["ml"].items()}}
    with open(tmp / "recovery.json", "w") as f:
        json.dump(out, f, indent=2)


def _write(tmp, args, data, test, scores, models):
    import csv

    rows = [s.row() for s in scores.values()]
    with open(tmp / "readings.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    n_all, n_held = int(data.n_trials.sum()), int(test.sum())
    summary = {"data": str(args.data), "subjects": list(data.subjects), "rows": rows,
               "params": {n: list(models[n].names) for n in models},
               "values": {n: {p: v.tolist() for p, v in s.values.items()}
                          for n, s in scores.items()},
               "em_values": {n: {p: v.tolist() for p, v in s.em_values.items()}
                             for n, s in scores.items() if s.em_values is not None},
               "chance": {"loglik": n_all * math.log(0.5), "heldout_loglik": n_held *
                          math.log(0.5)},
               "settings": {k: getattr(args, k) for k in Args.__dataclass_fields__}}
    with open(tmp / "readings.json", "w") as f:
        json.dump(summary, f, indent=2)


if __name__ == "__main__":
    sys.exit(main())
