#!/usr/bin/env python
"""Parameter and model recovery for every choice model: simulate, fit, correlate.

--model zl_softmax (default) or zl (ZL with its own choice rule): the ZL network, as below.
--model rw, rw2 or gng: the baselines (zltorch.fit.inference.recovery): --sets simulated subjects
on --task, fitted individually (ML) and, with --group, by empirical-Bayes EM; r per parameter.
--model zl --task gng (ZL on go/no-go, the extension of docs/model.md), and --model zl|zl_softmax
with --group, take the same path: the Newton fits on the kernel's scores (ZLModel) and the EM.
--model-recovery M1,M2,...: simulate groups from each model and fit every one; the confusion
matrices by integrated BIC and by summed BIC (model_confusion.json).

For ZL:

Draws --sets parameter sets from the declared space (zltorch/fit/models/zl/likelihood.py, FIT_SPACE;
the sample boxes), simulates each on a two-armed bandit (reward probabilities --probs, 100 trials,
outcome +1 / -1), fits each by Adam through the relaxed network (all sets in one batch) and by a
small Optuna TPE study per set (asked and told in lockstep, one batched evaluation per round), and
reports per-parameter Pearson r (on the fitting scale: log, log(1 - psi), linear).

Outputs in --out: recovery.csv (true and fitted values per set), recovery.json (r per parameter
and method, identification verdicts, timing), recovery.png (true vs fitted scatter with the
identity line, one panel per parameter and method).

Examples:
    python fitting/recover.py                      # 50 sets, default settings
    python fitting/recover.py --sets 8 --quick     # smoke run
    python fitting/recover.py --model zl --task reversal --trials 320 --no-optuna
    python fitting/recover.py --model rw2 --task reversal --group
    python fitting/recover.py --model-recovery rw,rw2,zl_softmax --task reversal
"""

import csv
import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

from zltorch import cli
from zltorch.cli import arg, size

REPO = Path(__file__).resolve().parents[1]


def _fail(msg: str) -> None:
    print(f"recover.py: error: {msg}", file=sys.stderr)
    sys.exit(2)


@dataclass
class Args:
    out: str = arg(str(REPO / "results" / "recovery"),
                   "output directory (default: results/recovery in the repository)",
                   show_default=False, output="folder")
    sets: int = arg(50, "number of simulated parameter sets")
    trials: int = arg(100, "bandit trials per set")
    probs: str = arg("0.7,0.3", "reward probability of each arm")
    params: str | None = arg(None, "comma-separated fitted parameters (default DEFAULT_FIT)",
                             show_default=False)
    starts: int = arg(3, "gradient random starts per set")
    iters: int = arg(40, "iterations of the gradient fit (Adam: exactly; Newton: at most)")
    lr: float = arg(0.1, "Adam learning rate")
    optimizer: str = arg("adam", "the ZL gradient fit: Adam, or damped Gauss-Newton on the "
                         "kernel's per-trial scores (fit_zl)", choices=("adam", "newton"))
    optuna_rounds: int = arg(15, "lockstep rounds of the TPE studies")
    optuna_per_round: int = arg(4, "trials asked per study per round")
    optuna: bool = arg(True, "the Optuna fits beside the gradient fits (--no-optuna: gradient "
                       "fits only)")
    seed: int = size("seed", 0, "true values, simulation, starts, TPE")
    model: str = arg("zl_softmax", "the model recovered (zl, zl_softmax, zl_rt, rw, rw2, gng)")
    task: str = arg("bandit", "task design simulated", choices=("bandit", "reversal", "gng"))
    reversal_every: int = arg(40, "reversal task: the arms swap every this many trials")
    group: bool = arg(False, "the group-level EM fit beside the individual one (ZL models: "
                      "then fitted as ChoiceModels, Newton on the kernel's scores)")
    response_times: bool = arg(False, "--model zl: the fit sees the simulated firing steps "
                               "(data with response times: the exact likelihood)")
    model_recovery: str | None = arg(None, "comma-separated models: model recovery instead "
                                     "(confusion by iBIC and BIC)", show_default=False)
    subjects: int = arg(30, "model recovery: subjects per simulated group")
    datasets: int = arg(2, "model recovery: groups per generating model")
    quick: bool = arg(False, "smoke run: 30 trials, 2 starts, 3 iterations, 2x2 TPE (sizes "
                      "given explicitly win)")
    threads: int = arg(1, "torch threads")
    progress: bool = arg(True, "progress bars")


def parse_args(argv=None) -> Args:
    """The arguments; creates nothing (:func:`main` checks them)."""
    return cli.parse(Args, argv, __doc__, prog="recover.py", check=check)


def check(args: Args) -> None:
    """--quick's sizes (an explicit size wins), then every size >= 1: ValueError otherwise."""
    if args.quick:
        cli.quick_sizes(args, {"trials": 30, "starts": 2, "iters": 3, "optuna_rounds": 2,
                               "optuna_per_round": 2})
    for name in ("sets", "trials", "starts", "optuna_rounds", "optuna_per_round", "subjects",
                 "datasets", "reversal_every", "threads"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} {getattr(args, name)!r}: expected >= 1")
    if args.iters < 0:
        raise ValueError(f"--iters {args.iters!r}: expected >= 0")


def settings(args: Args) -> dict:
    """The arguments as recovery.json records them (the option names of the command line:
    ``no_optuna`` and ``no_progress``), without ``out``."""
    d = {}
    for k, v in asdict(args).items():
        if k in ("optuna", "progress"):
            d[f"no_{k}"] = not v
        elif k != "out":
            d[k] = v
    return d


def main(argv=None) -> int:
    args = parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    design = _design(args)
    out = Path(args.out)
    if args.model_recovery is not None:
        return _model_recovery(args, design, out)
    model = _model(args, design)
    if model.name not in ("zl", "zl_softmax") or design.task == "gng" or args.group:
        # ZL on go/no-go, or with the group fit: the ChoiceModel path (ZLModel.simulate, Newton
        # on the kernel's scores with the BHHH Hessian, and the EM)
        return _baseline_recovery(args, model, design, out)
    names, res = _zl_recovery(args, model, design)
    rows, summary = _zl_tables(args, model, names, res)
    with _stage(out) as tmp:
        _write_csv(tmp / "recovery.csv", rows)
        _write_json(tmp / "recovery.json", summary)
        _plot(res, names, tmp / "recovery.png", skip_optuna=not args.optuna)
    _print_zl(args, names, res, summary)
    print(f"wrote {out / 'recovery.csv'}, {out / 'recovery.json'}, {out / 'recovery.png'}")
    return 0


def _probs(args: Args) -> list[float]:
    try:
        probs = [float(x) for x in args.probs.split(",")]
    except ValueError:
        _fail(f"--probs {args.probs!r}: expected comma-separated probabilities, e.g. 0.7,0.3")
    if len(probs) < 2 or not all(0.0 <= p <= 1.0 for p in probs):
        _fail(f"--probs {args.probs!r}: expected at least two probabilities in [0, 1]")
    return probs


def _design(args: Args):
    """--task's design: the bandit of --probs, the reversal every --reversal-every, go/no-go."""
    from zltorch.fit.data.designs import BanditDesign, ReversalDesign, default_design

    if args.sets < 3:
        _fail(f"--sets {args.sets}: a correlation needs at least 3 sets")
    probs = _probs(args)
    if args.task == "bandit":
        return BanditDesign(reward_probs=tuple(probs), n_trials=args.trials)
    if args.task == "reversal":
        return ReversalDesign(n_trials=args.trials, every=args.reversal_every)
    return default_design("gng", args.trials)


def _model(args: Args, design):
    from zltorch.fit.models.zl.model import get_any_model

    try:
        model = get_any_model(args.model)
    except ValueError as e:
        _fail(f"--model: {e}")
    if design.task not in model.tasks:
        _fail(f"--model {model.name} applies to the tasks {model.tasks}, not --task {args.task}")
    return model


def _zl_recovery(args: Args, model, design):
    """(fitted names, RecoveryResult) of the ZL network's own recovery (gradient and Optuna)."""
    from zltorch.fit.inference.zl_recovery import run_recovery
    from zltorch.fit.models.zl.likelihood import parse_fit_names
    from zltorch.fit.models.zl.model import reward_table

    rule = "zl" if model.name == "zl" else "softmax"
    if args.response_times and rule != "zl":
        _fail("--response-times: only --model zl has a likelihood of the firing step")
    if rule == "zl" and args.optuna:
        _fail("--model zl: the Optuna fits use the softmax rule; add --no-optuna")
    try:
        names = parse_fit_names(args.params, rule)
    except ValueError as e:
        _fail(f"--params: {e}")
    reward = _probs(args) if args.task == "bandit" else reward_table(design, args.sets)
    return names, run_recovery(
        n_sets=args.sets, names=names, n_trials=args.trials, reward_probs=reward,
        seed=args.seed, starts=args.starts, iters=args.iters, lr=args.lr,
        optuna_rounds=args.optuna_rounds, optuna_per_round=args.optuna_per_round,
        progress=args.progress, skip_optuna=not args.optuna, choice_rule=rule,
        response_times=args.response_times, optimizer=args.optimizer)


def _zl_tables(args: Args, model, names, res) -> tuple[list, dict]:
    """(recovery.csv's rows, recovery.json) of the ZL recovery."""
    from zltorch.fit.inference.zl_recovery import identification
    from zltorch.fit.models.zl.likelihood import FIT_SPACE

    rows = []
    for i in range(args.sets):
        r = {"set": i, "ll_true": float(res.loglik_true[i]),
             "ll_gradient": float(res.loglik_gradient[i]),
             "ll_optuna": float(res.loglik_optuna[i]),
             "p_best_arm": float((res.data.responses[i] == 0).double().mean())}
        for n in names:
            r[f"true_{n}"] = float(res.true[n][i])
            r[f"gradient_{n}"] = float(res.gradient[n][i])
            r[f"optuna_{n}"] = float(res.optuna[n][i])
        rows.append(r)
    summary = {
        "settings": settings(args) | {"params": list(names)},
        "model": model.name, "task": args.task,
        "r_gradient": res.r_gradient, "r_optuna": res.r_optuna,
        "identified_gradient": {n: identification(res.r_gradient[n]) for n in names},
        "identified_optuna": {n: identification(res.r_optuna[n]) for n in names},
        "scale": {n: FIT_SPACE[n].scale for n in names},
        "sample_box": {n: [FIT_SPACE[n].sample_low, FIT_SPACE[n].sample_high] for n in names},
        "loglik_total": {"true": float(res.loglik_true.sum()),
                         "gradient": float(res.loglik_gradient.sum()),
                         "optuna": float(res.loglik_optuna.sum())},
        "sets_gradient_below_true": int((res.loglik_gradient < res.loglik_true - 1e-6).sum()),
        "seconds": res.seconds,
        "mean_p_best_arm": float((res.data.responses == 0).double().mean()),
    }
    return rows, summary


def _print_zl(args: Args, names, res, summary: dict) -> None:
    from zltorch.fit.inference.zl_recovery import identification
    from zltorch.fit.models.zl.likelihood import FIT_SPACE

    print(f"\n{'parameter':>12} {'scale':>6} {'r gradient':>11} {'r optuna':>9}  "
          f"verdict (gradient)")
    for n in names:
        print(f"{n:>12} {FIT_SPACE[n].scale:>6} {res.r_gradient[n]:11.3f} {res.r_optuna[n]:9.3f}  "
              f"{identification(res.r_gradient[n])}")
    lt = summary["loglik_total"]
    print(f"summed LL: at true {lt['true']:.1f}, gradient fit {lt['gradient']:.1f}, "
          f"Optuna fit {lt['optuna']:.1f}; "
          f"{summary['sets_gradient_below_true']}/{args.sets} gradient fits below the true LL")
    s = res.seconds
    print(f"seconds: simulate {s['simulate']:.0f}, gradient {s['gradient']:.0f}, "
          f"Optuna {s['optuna']:.0f}")


def _stage(out: Path):
    """cli.staged(out): the files appear in --out whole, or not at all (Ctrl-C, an error)."""
    try:
        return cli.staged(out, "recover.py")
    except cli.OutputRefused as e:
        _fail(str(e))
    except OSError as e:
        _fail(f"cannot create --out {out}: {e.strerror or e}")


def _write_csv(path: Path, rows: list) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _write_json(path: Path, obj) -> None:
    with open(path, "w") as f:
        json.dump(obj, f, indent=2,
                  default=lambda x: x.tolist() if hasattr(x, "tolist") else str(x))


def _baseline_recovery(args, model, design, out: Path) -> int:
    """rw, rw2, gng (and ZL on go/no-go): zltorch.fit.inference.recovery.parameter_recovery,
    written and printed."""
    from zltorch.fit.inference.recovery import format_recovery, parameter_recovery

    rec = parameter_recovery(model, design, n_sets=args.sets, seed=args.seed,
                             n_starts=args.starts, em=args.group)
    rows = []
    for i in range(args.sets):
        r = {"set": i}
        for n in model.names:
            r[f"true_{n}"] = float(rec["true"][n][i])
            r[f"ml_{n}"] = float(rec["ml"][n][i])
            if "em" in rec:
                r[f"em_{n}"] = float(rec["em"][n][i])
        rows.append(r)
    keep = ("model", "task", "n_sets", "n_trials", "r_ml", "verdict_ml", "r_em", "verdict_em",
            "seconds")
    summary = {k: rec[k] for k in keep if k in rec} | {"settings": settings(args)}
    with _stage(out) as tmp:
        _write_csv(tmp / "recovery.csv", rows)
        _write_json(tmp / "recovery.json", summary)
    print(format_recovery(rec))
    print(f"seconds {rec['seconds']:.1f}; wrote {out / 'recovery.csv'}, {out / 'recovery.json'}")
    return 0


def _model_recovery(args, design, out: Path) -> int:
    """--model-recovery: confusion matrices by iBIC and by summed BIC."""
    from zltorch.fit.inference.recovery import format_confusion, model_recovery
    from zltorch.fit.models.zl.model import get_any_model

    try:
        models = [get_any_model(m.strip()) for m in args.model_recovery.split(",") if m.strip()]
    except ValueError as e:
        _fail(f"--model-recovery: {e}")
    if len(models) < 2:
        _fail("--model-recovery: name at least two models")
    for m in models:
        if design.task not in m.tasks:
            _fail(f"--model-recovery: {m.name} does not apply to --task {args.task}")
    rec = model_recovery(models, design, n_subjects=args.subjects, n_datasets=args.datasets,
                         seed=args.seed, n_starts=args.starts)
    keep = ("models", "by_ibic", "by_bic", "by_subject_bic", "seconds")
    with _stage(out) as tmp:
        _write_json(tmp / "model_confusion.json",
                    {k: rec[k] for k in keep if k in rec} | {"settings": settings(args)})
    print("by iBIC (rows: generating model, columns: winner)")
    print(format_confusion(rec, "by_ibic"))
    print("by summed BIC")
    print(format_confusion(rec, "by_bic"))
    print(f"wrote {out / 'model_confusion.json'}")
    return 0


def _plot(res, names, path, skip_optuna=False):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from zltorch.fit.models.zl.likelihood import FIT_SPACE

    methods = [("gradient", res.gradient, res.r_gradient)]
    if not skip_optuna:
        methods.append(("Optuna TPE", res.optuna, res.r_optuna))
    k = len(names)
    fig, axes = plt.subplots(len(methods), k, figsize=(3.2 * k, 3.2 * len(methods)), squeeze=False)
    for row, (label, fitted, rs) in enumerate(methods):
        for col, n in enumerate(names):
            p = FIT_SPACE[n]
            ax = axes[row][col]
            x = p.fitting_scale(res.true[n]).numpy()
            y = p.fitting_scale(fitted[n]).numpy()
            ax.scatter(x, y, s=12, alpha=0.7)
            lo = min(x.min(), y.min())
            hi = max(x.max(), y.max())
            ax.plot([lo, hi], [lo, hi], "k--", lw=0.8)
            scale = {"log": f"log {n}", "log1m": f"log(1 - {n})", "linear": n}[p.scale]
            ax.set_xlabel(f"true {scale}")
            ax.set_ylabel(f"fitted {scale}")
            ax.set_title(f"{label}: {n}, r = {rs[n]:.2f}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:                 # the staged folder is removed: nothing written
        sys.exit(cli.interrupted("recover.py"))
