#!/usr/bin/env python
"""Compare the readings of the ZL network on go/no-go data (issue 23; docs/fitting.md, "ZL on
real go/no-go data"): each named variant of zltorch.fit.models.zl.gng_variants (a reading of
the task, its fitted parameters) and the baselines (gng, rw), fitted and scored as
fitting/fit_choices.py does: the individual fit on all trials (LL, BIC) and on the training trials
(held-out LL of the last --holdout fraction), with --em the empirical-Bayes EM (iBIC, EM held-out
LL); exact K-fold cross-validation by --folds blocks of trials (elpd_kfold and its se;
zltorch.fit.inference.gng_evaluate); with --loo, PSIS-LOO of a hierarchical SVI fit (elpd_loo,
p_loo, Pareto k); with --em and --recover-sets, parameter recovery of every
model at its EM group distribution on the go/no-go design at the data's trial count (r per
parameter); then the per-cue posterior predictive check (P(go) per cue and block of
presentations) of the --ppc models beside the data's.

Outputs in --out (written whole or not at all): readings.csv (one row per model: k, LL, BIC,
held-out LL, iBIC, EM held-out LL, elpd_kfold, its se, elpd_loo, its se, the trials of
Pareto k > 0.7, r_<parameter> of the recovery),
readings.md (the same as a Markdown table), readings.json (the rows, the values, the K-fold's
per-fold and per-subject elpd, the settings, chance), recovery.json (generating and recovered
values per model), percue.csv and percue.png.

DATA is required: a go/no-go file in hBayesDM's format, e.g. gng_exampleData.txt (hBayesDM's
extdata, GPL-3, not shipped: `pip download --no-deps hbayesdm==1.1.1` and extract
hbayesdm/common/extdata/gng_exampleData.txt).

Examples:
    python fitting/gng_readings.py gng_exampleData.txt --out /tmp/readings
    python fitting/gng_readings.py gng_exampleData.txt --em --recover-sets 40   # every reading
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
    variants: str = arg("all", "comma-separated ZL variants (zltorch.fit.models.zl."
                        "gng_variants), or all")
    baselines: str = arg("gng,rw", "comma-separated baseline models")
    ppc_from: str | None = arg(None, "no fitting: the per-cue PPC of the --ppc models at the "
                               "values of earlier runs' readings.json (comma-separated files; "
                               "EM values where they have them)", show_default=False)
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
    folds: int = arg(5, "blocks of trials of the K-fold cross-validation (0: none)")
    loo: str = arg("", "comma-separated models also scored by PSIS-LOO of a hierarchical SVI fit "
                   "(the bayes extra; zltorch.fit.inference.gng_evaluate.svi_loo), or all",
                   show_default=False)
    loo_steps: int = arg(2000, "SVI steps of --loo")
    recover_sets: int = arg(0, "parameter recovery of every model at its EM group distribution "
                            "(needs --em) on the go/no-go design with this many simulated "
                            "subjects (0: none)")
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
    if args.folds == 1 or args.folds < 0:
        raise ValueError(f"--folds {args.folds!r}: expected 0 (none) or >= 2")
    if args.recover_sets < 0 or (args.recover_sets and not args.em):
        raise ValueError(f"--recover-sets {args.recover_sets!r}: expected >= 0, and --em (the "
                         f"recovery draws from the EM's group distribution)")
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
    from zltorch.fit.models.zl.gng_variants import GNG_VARIANTS, gng_variant

    out = {}
    names = list(GNG_VARIANTS) if args.variants.strip() == "all" else args.variants.split(",")
    for n in (s.strip() for s in names if s.strip()):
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
    if args.ppc_from:
        return _ppc_only(args, data, models)
    ppc_names = list(models) if args.ppc is None else [s.strip() for s in args.ppc.split(",")]
    for n in ppc_names:
        if n not in models:
            raise ValueError(f"--ppc: {n!r} is not among the fitted models ({', '.join(models)})")
    loo = set(models) if args.loo.strip() == "all" else {
        n.strip() for n in args.loo.split(",") if n.strip()}
    for n in loo - set(models):
        raise ValueError(f"--loo: {n!r} is not among the fitted models ({', '.join(models)})")
    train, test = split_trials(data, "last", args.holdout)
    fs = FitSettings(starts=args.starts, iters=args.iters, seed=args.seed, em=args.em,
                     em_iters=args.em_iters, em_samples=args.em_samples, progress=args.progress)
    print(f"{args.data}: {data.n_subjects} subjects, {int(data.n_trials.sum())} trials; "
          f"models {', '.join(models)}", flush=True)
    with cli.staged(args.out, PROG, inputs=[args.data]) as tmp:
        scores, extra = {}, {}
        for name, model in models.items():
            scores[name] = score_model(name, model, data, train, test, fs)
            extra[name] = _evaluate(args, data, model, scores[name], loo=name in loo)
            r = {**scores[name].row(), **extra[name]["row"]}
            print(f"  {name:<18} k={r['k']} LL {r['loglik']:.1f} BIC {r['bic']:.1f} held-out "
                  f"{r['heldout_loglik']:.1f}"
                  + (f" iBIC {r['ibic']:.1f} EM held-out {r['em_heldout_loglik']:.1f}"
                     if args.em else "")
                  + (f" elpd_kfold {r['elpd_kfold']:.1f} (se {r['elpd_kfold_se']:.1f})"
                     if args.folds else "")
                  + "".join(f" r[{p}] {v:.2f}" for p, v in extra[name]["r"].items())
                  + f" ({r['seconds'] + extra[name]['seconds']:.0f} s)", flush=True)
        values = {n: (s.em_values if args.em else s.values) for n, s in scores.items()}
        rows = percue_table({n: models[n] for n in ppc_names}, values, data,
                            n_sims=args.ppc_sims, block=args.block, seed=args.seed + 7)
        write_percue(rows, tmp, title=f"P(go) per cue: data and models at their "
                     f"{'EM (MAP)' if args.em else 'ML'} values, {args.ppc_sims} simulations "
                     f"per subject (band: 95% of simulated groups)")
        table = _write(tmp, args, data, test, scores, models, extra)
    print(table)
    print(f"wrote {args.out}/: readings.csv, readings.md, readings.json, percue.csv, percue.png"
          + (", recovery.json" if args.recover_sets else ""))
    return 0


def _ppc_only(args, data, models) -> int:
    """--ppc-from: percue.csv / percue.png of the --ppc models at an earlier run's values."""
    from zltorch.fit.inference.gng_percue import percue_table, write_percue

    files = [f.strip() for f in args.ppc_from.split(",") if f.strip()]
    values, em_names = {}, set()
    for path in files:
        try:
            saved = json.loads(Path(path).read_text())
            values.update({**saved["values"], **saved.get("em_values", {})})
            em_names |= set(saved.get("em_values", {}))
        except (OSError, ValueError, KeyError) as e:
            raise ValueError(f"--ppc-from {path}: not a readings.json of this script ({e})"
                             ) from None
        if saved.get("subjects") != list(data.subjects):
            raise ValueError(f"--ppc-from {path}: its subjects are not those of {args.data} "
                             f"(--quick as in the earlier run?)")
    names = [s.strip() for s in (args.ppc or ",".join(values)).split(",") if s.strip()]
    for n in names:
        if n not in values or n not in models:
            raise ValueError(f"--ppc: {n!r} is not in {args.ppc_from} and the --variants / "
                             f"--baselines ({', '.join(values)})")
    kind = "EM (MAP)" if all(n in em_names for n in names) else "fitted"
    with cli.staged(args.out, PROG, inputs=[args.data, *files]) as tmp:
        rows = percue_table({n: models[n] for n in names}, values, data, n_sims=args.ppc_sims,
                            block=args.block, seed=args.seed + 7)
        write_percue(rows, tmp, title=f"P(go) per cue: data and models at their {kind} values "
                     f"({args.ppc_from}), {args.ppc_sims} simulations per subject (band: 95% "
                     f"of simulated groups)")
    print(f"wrote {args.out}/: percue.csv, percue.png ({', '.join(names)})")
    return 0


def _evaluate(args, data, model, score, loo: bool) -> dict:
    """The K-fold cross-validation, the PSIS-LOO (``loo``) and the recovery of one model
    (gng_evaluate): {"row" (the columns of readings.csv), "r" {name: r}, "kfold", "loo",
    "recovery", "seconds"}."""
    import time

    from zltorch.fit.data.designs import GngDesign
    from zltorch.fit.inference.gng_evaluate import group_recovery, kfold_elpd

    t0, out = time.time(), {"row": {}, "r": {}, "kfold": None, "recovery": None, "loo": None}
    if args.folds:
        kf = kfold_elpd(model, data, args.folds, starts=2 * args.starts, iters=args.iters,
                        seed=args.seed, progress=args.progress)
        out["kfold"] = kf
        out["row"].update(elpd_kfold=kf["elpd"], elpd_kfold_se=kf["se"])
    if loo:
        from zltorch.fit.inference.gng_evaluate import svi_loo

        lo = svi_loo(model, data, steps=args.loo_steps, seed=args.seed, progress=args.progress)
        out["loo"] = lo
        k = lo["pareto_k"]
        out["row"].update(elpd_loo=lo["elpd_loo"], elpd_loo_se=lo["se"],
                          loo_k_above_07=k["bad (0.7<k<=1)"] + k["very bad (k>1)"])
    if args.recover_sets:
        design = GngDesign(trials_per_cue=int(data.n_trials.max()) // 4)
        rec = group_recovery(model, score.em_mean, score.em_cov, design, args.recover_sets,
                             seed=args.seed + 11, starts=args.starts)
        out["recovery"], out["r"] = rec, rec["r"]
        out["row"].update({f"r_{n}": v for n, v in rec["r"].items()})
    out["seconds"] = time.time() - t0
    return out


_COLUMNS = (("model", "model"), ("k", "k"), ("loglik", "LL"), ("bic", "BIC"),
            ("heldout_loglik", "held-out LL"), ("ibic", "iBIC"),
            ("em_heldout_loglik", "EM held-out LL"), ("elpd_kfold", "elpd (K-fold)"),
            ("elpd_kfold_se", "se"), ("elpd_loo", "elpd (PSIS-LOO, SVI)"), ("elpd_loo_se", "se"),
            ("loo_k_above_07", "k > 0.7"))


def _markdown(rows: list) -> str:
    """The readings' table in Markdown: the scores, then r of the recovery per parameter."""
    def cell(v):
        if v is None or v == "":
            return ""
        return f"{v:.1f}" if isinstance(v, float) else str(v)

    head = [h for _, h in _COLUMNS] + ["recovery r"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        rec = ", ".join(f"{k[2:]} {v:.2f}" for k, v in r.items() if k.startswith("r_"))
        lines.append("| " + " | ".join(cell(r.get(c)) for c, _ in _COLUMNS) + f" | {rec} |")
    return "\n".join(lines)


def _write(tmp, args, data, test, scores, models, extra) -> str:
    import csv

    rows = [{**s.row(), **extra[n]["row"]} for n, s in scores.items()]
    fields = list(dict.fromkeys(k for r in rows for k in r))
    with open(tmp / "readings.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, restval="")
        w.writeheader()
        w.writerows(rows)
    table = _markdown(rows)
    (tmp / "readings.md").write_text(table + "\n")
    n_all, n_held = int(data.n_trials.sum()), int(test.sum())
    summary = {"data": str(args.data), "subjects": list(data.subjects), "rows": rows,
               "params": {n: list(models[n].names) for n in models},
               "values": {n: {p: v.tolist() for p, v in s.values.items()}
                          for n, s in scores.items()},
               "em_values": {n: {p: v.tolist() for p, v in s.em_values.items()}
                             for n, s in scores.items() if s.em_values is not None},
               "kfold": {n: {"k": e["kfold"]["k"], "elpd": e["kfold"]["elpd"],
                             "se": e["kfold"]["se"], "per_fold": e["kfold"]["per_fold"],
                             "per_subject": e["kfold"]["per_subject"].tolist()}
                         for n, e in extra.items() if e["kfold"] is not None},
               "loo": {n: {k: v for k, v in e["loo"].items() if k != "pointwise"}
                       for n, e in extra.items() if e["loo"] is not None},
               "chance": {"loglik": n_all * math.log(0.5), "heldout_loglik": n_held *
                          math.log(0.5)},
               "settings": {k: getattr(args, k) for k in Args.__dataclass_fields__}}
    with open(tmp / "readings.json", "w") as f:
        json.dump(summary, f, indent=2)
    if args.recover_sets:
        rec = {n: {"params": list(models[n].names), "n_sets": e["recovery"]["n_sets"],
                   "n_trials": e["recovery"]["n_trials"], "r": e["recovery"]["r"],
                   "verdict": e["recovery"]["verdict"], "seconds": e["recovery"]["seconds"],
                   "group_mean_theta": scores[n].em_mean.tolist(),
                   "group_cov_theta": scores[n].em_cov.tolist(),
                   "true": {p: v.tolist() for p, v in e["recovery"]["true"].items()},
                   "fitted": {p: v.tolist() for p, v in e["recovery"]["fitted"].items()}}
               for n, e in extra.items()}
        with open(tmp / "recovery.json", "w") as f:
            json.dump(rec, f, indent=2)
    return table


if __name__ == "__main__":
    sys.exit(main())
