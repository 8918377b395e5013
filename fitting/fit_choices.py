#!/usr/bin/env python
"""Fit choice models (the ZL network with its own rule and with a softmax, RW, RW2, go/no-go) to
choice data, per subject and optionally at the group level, compare them, and check them by
posterior predictive simulation.

Models (zltorch.fit.models.zl.model.ALL_MODELS; --models, comma-separated):

* ``zl``: the ZL network with its own choice rule (Eq. 8's threshold crossing with Gaussian noise
  of sd ``choice_noise``; on go/no-go data the reading DEFAULT_GNG_VARIANT of
  zltorch.fit.models.zl.gng_variants: a no-go neuron and a go neuron, no context CS, μ and a
  lapse fitted);
* ``zl_softmax``: the ZL network with the softmax stand-in on Y at the decision step
  (``temperature``);
* ``rw``: Rescorla-Wagner + softmax; ``rw2``: RW with a learning rate for wins and one for losses;
* ``gng``: Guitart-Masip et al. 2012 (hBayesDM gng_m4), go/no-go data only.

Default: zl,zl_softmax,rw,rw2 for bandit / reversal data (zl left out with more than two arms:
its likelihood then runs on the slow torch path; ``--models zl --optimizer adam`` asks for it),
zl,rw,gng for go/no-go data. The ZL models are fitted by damped Gauss-Newton on the compiled
kernel's per-trial scores (fit_zl optimizer="newton", both trial masks in one batch; --optimizer
adam for Adam); rw, rw2, gng by batched damped Newton (fit_ml). Every model is fitted
on all trials (log-likelihood, AIC, BIC) and on the training trials (the last --holdout fraction
of each subject's trials held out; the state still runs through them), whose fit scores the
held-out trials. --hierarchical adds the empirical-Bayes EM fit (fit_em: group mean and
covariance, per-subject MAP values and Laplace SEs, iBIC) of every model, also on both masks.

Held-out caveats (docs/fitting.md): a subject whose TRAINING fit has a parameter at a bound, or
whose held-out LL one trial decides (p < 1e-6, or most of a below-chance score), is a warning
line and a flag in the files; the verdict line says when one held-out trial decides a verdict,
or when --hierarchical has fewer subjects than a model's parameters + 1.

Outputs in --out (written whole or not at all): fit_choices.csv (one row per subject x model),
models.csv (one row per model), fit_choices.json (totals per model, settings, chance),
comparison.png (total BIC / held-out LL per model, per-subject BIC difference to rw), ppc.png and
ppc.csv (posterior predictive check: every subject's fitted values, ZL's without its lapse,
simulated --ppc-sims times on the task's design; learning curves of the data and of the
simulations, one panel per model).

DATA is required: a choice-data file (docs/fitting_data.md). hBayesDM's example files (e.g.
bandit2arm_exampleData.txt, in hBayesDM's inst/extdata, GPL-3) are not shipped; see the README.

Examples:
    python fitting/fit_choices.py bandit2arm_exampleData.txt --hierarchical --out results/fc
    python fitting/fit_choices.py data.txt --models rw,rw2 --holdout 0.25
    python fitting/fit_choices.py gng_exampleData.txt              # rw and gng
    python fitting/fit_choices.py data.txt --task reversal --reversal-every 40
    python fitting/fit_choices.py data.txt --quick                 # 3 subjects, a few iterations

Exit status 2 with a one-line message on bad input (missing or malformed file, unknown model, a
model not for the task, bad option); 130 on Ctrl-C (nothing written).
"""

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from zltorch import cli
from zltorch.cli import arg, size

REPO = Path(__file__).resolve().parents[1]
PROG = "fit_choices.py"
ZL_MODELS = ("zl", "zl_softmax")
DEFAULT_MODELS = {"bandit": "zl,zl_softmax,rw,rw2", "reversal": "zl,zl_softmax,rw,rw2",
                  "gng": "zl,rw,gng",
                  # the PST with response times (issue 21): fit_rt.py's comparison (rt_report)
                  "pst": "zl_rt,rlddm,rlddm2,ddm,rw"}


class BadInput(Exception):
    """An input found bad once the run has started: exit status 2 with its one-line message."""


@dataclass
class Args:
    data: str | None = arg(None, "choice-data file (docs/fitting_data.md); required",
                           positional=True, input="text")
    models: str | None = arg(None, "comma-separated models (zl, zl_softmax, rw, rw2, gng; "
                             "default: zl,zl_softmax,rw,rw2 for bandit / reversal data, rw,gng "
                             "for go/no-go)", show_default=False)
    task: str | None = arg(None, "the task of the data (default: detected from the header: gng "
                           "if it has keyPressed, else bandit)", show_default=False,
                           choices=("bandit", "reversal", "gng"))
    hierarchical: bool = arg(False, "also fit every model by empirical-Bayes EM (group prior; "
                             "MAP values, Laplace SEs, iBIC)")
    n_responses: int | None = arg(None, "number of response codes (arms); a code outside 1..N "
                                  "('choice') or 0..N-1 ('response') is an error naming file and "
                                  "line (default: the number seen in the data, stated in the "
                                  "printed header)", show_default=False)
    out: str = arg(str(REPO / "results" / "fit_choices"),
                   "output directory (default: results/fit_choices in the repository)",
                   show_default=False, output="folder")
    starts: int = arg(5, "random starts per subject (Newton fits, i.e. rw/rw2/gng and ZL with "
                      "--optimizer newton, use 2x)")
    optimizer: str = arg("newton", "optimizer of the ZL fits: damped Gauss-Newton on the "
                         "kernel's per-trial scores, or Adam", choices=("newton", "adam"))
    iters: int = arg(100, "iterations of the ZL fits (Adam: exactly; Newton: at most)")
    lr: float = arg(0.1, "Adam learning rate of the ZL fits (on the unconstrained scale)")
    seed: int = size("seed", 0, "the random starts, the iBIC samples and the simulations")
    holdout: float = arg(0.2, "fraction of each subject's last trials held out (0 < f < 1)")
    params: str | None = arg(None, "comma-separated ZL network parameters fitted besides the "
                             "choice rule's own (temperature / choice_noise; default: "
                             "lambda_pos,lambda_neg,psi); see FIT_SPACE", show_default=False)
    outcome_us: str = arg("win_appetitive", "ZL outcome -> US mapping (docs/fitting.md)",
                          choices=("win_appetitive", "loss_aversive"))
    cov: str = arg("diag", "covariance of the group prior (--hierarchical)",
                   choices=("diag", "full"))
    em_samples: int = arg(1000, "prior samples of the iBIC (--hierarchical)")
    em_iters: int = arg(30, "most EM iterations (--hierarchical)")
    ppc_sims: int = arg(20, "simulations per subject of the posterior predictive check")
    ppc_window: int = arg(9, "moving-average window (trials) of the PPC learning curves")
    design_probs: str | None = arg(None, "bandit: reward probability of each arm in the PPC "
                                   "design (default: 0.7,0.3, hBayesDM bandit2arm's, for two "
                                   "arms; else evenly spaced from 0.8 down to 0.2)",
                                   show_default=False)
    reversal_every: int = arg(40, "reversal task: the PPC design reverses every N trials (the "
                              "data's curve is scored against the same schedule)")
    subjects: int | None = arg(None, "fit only the first N subjects", show_default=False)
    quick: bool = arg(False, "smoke run: 3 subjects, 2 starts, 3 iterations, 2 simulations; "
                      "writes every file")
    threads: int = arg(2, "threads (torch, and the compiled kernel from 16 agents on)")
    progress: bool = arg(True, "progress bars")
    # issue 20: the Bayesian run (zltorch.fit.inference.bayes.workflow, docs/bayes.md)
    method: str = arg("em", "em: the fits above; nuts / svi: the hierarchical Bayesian fit "
                      "(fit_bayes.py's files in --out)", choices=("em", "nuts", "svi"))
    chains: int = arg(4, "NUTS chains (--method nuts)")
    draws: int = arg(1000, "NUTS draws per chain, or SVI draws of the guide")
    warmup: int = arg(1000, "NUTS warm-up iterations per chain")
    prior: str = arg("zltorch", "group prior of --method nuts|svi (docs/bayes.md)",
                     choices=("zltorch", "hbayesdm"))
    covariates: str | None = arg(None, "covariate file (subject, name, value): the group means "
                                 "regressed on them (implies --hierarchical with --method em)",
                                 input="text")
    latents: bool = arg(False, "--method nuts|svi: write <model>_latents.csv (docs/bayes.md)")


def check(args: Args) -> None:
    if args.data is None:
        raise ValueError("no DATA given: name a choice-data file (docs/fitting_data.md), e.g. "
                         "hBayesDM's bandit2arm_exampleData.txt (where to get it: README, "
                         "'Fitting choice data')")
    if args.n_responses is not None and args.n_responses < 2:
        raise ValueError(f"--n-responses {args.n_responses!r}: expected >= 2")
    if not 0.0 < args.holdout < 1.0:
        raise ValueError(f"--holdout {args.holdout!r}: expected a fraction in (0, 1)")
    for name in ("starts", "ppc_sims", "ppc_window", "em_iters", "reversal_every", "threads"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} {getattr(args, name)!r}: expected >= 1")
    if args.iters < 0 or args.em_samples < 0:
        raise ValueError("--iters and --em-samples: expected >= 0")
    if args.subjects is not None and args.subjects < 1:
        raise ValueError(f"--subjects {args.subjects!r}: expected >= 1")
    if args.design_probs is not None:
        try:
            probs = tuple(float(p) for p in args.design_probs.split(","))
        except ValueError:
            raise ValueError(f"--design-probs {args.design_probs!r}: expected comma-separated "
                             f"probabilities") from None
        if len(probs) < 2 or not all(0.0 <= p <= 1.0 for p in probs):
            raise ValueError(f"--design-probs {args.design_probs!r}: expected >= 2 "
                             f"probabilities in [0, 1]")
    if args.quick:                     # an explicit size wins over --quick's
        cli.quick_sizes(args, {"subjects": 3, "starts": 2, "iters": 3, "ppc_sims": 2,
                               "em_samples": min(args.em_samples, 50),
                               "em_iters": min(args.em_iters, 3)})


def parse_args(argv=None) -> Args:
    """The arguments; creates nothing (:func:`main` checks them against the data)."""
    return cli.parse(Args, argv, __doc__, prog=PROG, check=check)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        if args.method != "em":
            from zltorch.fit.inference.bayes.workflow import BayesRun, run_bayes
            run_bayes(args.data, BayesRun.from_args(args, args.models or "rw,rw2"), args.out,
                      PROG, _load(args))
            return 0
        return _run(args)
    except (BadInput, ValueError) as e:     # ValueError: the Bayesian run's (a covariate file)
        return cli.fail(PROG, e)
    except KeyboardInterrupt:
        return cli.interrupted(PROG, f"nothing written to {args.out}")


# ------------------------------------------------------------------------------------------------
# Set-up: data, models, masks
# ------------------------------------------------------------------------------------------------
def _load(args: Args):
    from zltorch.fit.data.choices import ChoiceFormatError, load_choices

    if not Path(args.data).is_file():
        raise BadInput(f"{args.data}: cannot read file (no such file; DATA is a choice-data "
                       f"file, docs/fitting_data.md)")
    try:
        data = load_choices(args.data, n_responses=args.n_responses, task=args.task)
    except ChoiceFormatError as e:
        raise BadInput(str(e)) from None
    if args.subjects is not None:
        data = data.subset(list(range(min(args.subjects, data.n_subjects))))
    if int(data.n_trials.min()) < 2:
        s = int(data.n_trials.argmin())
        raise BadInput(f"{args.data}: every subject needs at least 2 trials to hold some out "
                       f"(subject {data.subjects[s]!r} has {int(data.n_trials[s])})")
    return data


def _models(args: Args, data):
    """{name: ChoiceModel} in the order given; BadInput for an unknown model or one not for
    the data."""
    from zltorch.fit.models.zl.gng_variants import gng_model
    from zltorch.fit.models.zl.likelihood import TaskMapping
    from zltorch.fit.models.zl.model import ALL_MODELS, ZLModel, model_list

    explicit = args.models is not None
    spec = args.models if explicit else DEFAULT_MODELS[data.task]
    try:
        names = model_list(spec)
    except ValueError as err:
        raise BadInput(err) from None
    zl_torch_only = data.task != "gng" and data.n_responses > 2   # ZL's own rule: torch path
    if not explicit and zl_torch_only and "zl" in names:
        names.remove("zl")   # too slow here
    if "zl" in names and zl_torch_only and args.optimizer != "adam":
        raise BadInput(f"--models zl on {data.n_responses} arms: ZL's own rule runs on the torch "
                       f"path for more than two responses, where Gauss-Newton (the kernel's "
                       f"per-trial scores) is not available; add --optimizer adam (slow)")
    mapping = TaskMapping(outcome_us=args.outcome_us)
    out = {}
    for n in names:
        if n in ZL_MODELS:
            rule = "zl" if n == "zl" else "softmax"
            try:
                m = ZLModel(rule, names=_zl_names(args.params, rule), mapping=mapping)
                if n == "zl" and data.task == "gng":   # ZL's default reading of go/no-go
                    m = gng_model(names=None if args.params is None else m.names)
            except ValueError as e:
                raise BadInput(f"--params: {e}") from None
        else:
            m = ALL_MODELS[n]
        try:
            m.check_data(data)
        except ValueError as e:
            raise BadInput(f"--models: {e} ({args.data})") from None
        out[n] = m
    return out


def _zl_names(spec, rule):
    from zltorch.fit.models.zl.likelihood import FIT_SPACE, default_fit, rule_param_name

    own = rule_param_name(rule)
    if spec is None:
        return default_fit(rule)
    names = [s.strip() for s in spec.split(",") if s.strip()]
    for n in names:
        if n not in FIT_SPACE:
            raise ValueError(f"unknown parameter {n!r}; known: {', '.join(sorted(FIT_SPACE))}")
    names = [n for n in names if n not in ("temperature", "choice_noise")]
    return tuple(names) + (own,)


# ------------------------------------------------------------------------------------------------
# Posterior predictive check
# ------------------------------------------------------------------------------------------------
def _design(data, args):
    from zltorch.fit.data.designs import BanditDesign, GngDesign, ReversalDesign

    T = int(data.n_trials.max())
    if data.task == "pst":   # the subjects' own pair sequences and trial counts
        from zltorch.fit.data.pst import PSTDesign
        return PSTDesign.from_data(data)
    if data.task == "gng":
        return GngDesign(trials_per_cue=max(1, math.ceil(T / 4)))
    if data.task == "reversal":
        return ReversalDesign(n_trials=T, every=args.reversal_every)
    A = data.n_responses
    if args.design_probs is None:
        probs = (0.7, 0.3) if A == 2 else tuple(0.8 - 0.6 * j / (A - 1) for j in range(A))
        return BanditDesign(reward_probs=probs, n_trials=T)
    probs = tuple(float(p) for p in args.design_probs.split(","))
    if len(probs) != A:
        raise BadInput(f"--design-probs {args.design_probs!r}: {len(probs)} arms, the data have "
                       f"{data.n_responses} responses")
    return BanditDesign(reward_probs=probs, n_trials=T)


# ------------------------------------------------------------------------------------------------
# The run
# ------------------------------------------------------------------------------------------------
def _run(args: Args) -> int:
    import torch

    from zltorch.fit.data.splits import split_trials
    from zltorch.fit.inference import comparison_report as report
    from zltorch.fit.inference.comparison import fit_and_score
    from zltorch.fit.inference.ppc import posterior_predictive

    torch.set_num_threads(args.threads)
    data = _load(args)
    models = _models(args, data)
    if data.task == "pst" and data.rt is not None:   # separate choice / RT / joint LL columns
        from zltorch.fit.inference.rt_report import RTRun, rt_command
        return rt_command(PROG, args.data, data, list(models.values()), RTRun(
            starts=args.starts, samples=args.em_samples, ppc_reps=args.ppc_sims, seed=args.seed),
            args.out)
    design = _design(data, args)
    given = ("--n-responses" if args.n_responses is not None
             else "seen in the data; --n-responses N makes a code outside 1..N an error")
    print(f"{args.data}: task {data.task}, {data.n_subjects} subjects, "
          f"{int(data.n_trials.sum())} trials, {data.n_responses} responses ({given}), "
          f"{data.n_cues} cue(s); models {', '.join(models)}")
    train, test = split_trials(data, "last", args.holdout)
    try:   # the folder is made now, so an unwritable --out is an error before the fits
        stage = cli.staged(args.out, PROG, inputs=[args.data])
    except cli.OutputRefused as e:
        raise BadInput(str(e)) from None
    except OSError as e:
        raise BadInput(f"cannot create --out {args.out}: {e.strerror or e}") from None
    t_start = time.time()
    fs = _fit_settings(args, _covariates(args, data))
    with stage as tmp:
        scored = {}
        for name, model in models.items():
            print(f"fitting {name} (k={model.k}: {', '.join(model.names)}) ...", flush=True)
            scored[name] = fit_and_score(model, data, train, test, fs)
            report.print_warnings(name, model, data, scored[name])
        values = {n: (s.group or s.individual).full.values for n, s in scored.items()}
        ppc, data_curves = posterior_predictive(models, values, data, design,
                                                n_sims=args.ppc_sims, window=args.ppc_window,
                                                seed=args.seed + 7, progress=args.progress)
        comparison = report.Comparison(args.data, data, test, models, scored,
                                       _settings(args, list(models), design))
        comparison.settings["seconds_total"] = time.time() - t_start
        summary = report.write_report(tmp, comparison, ppc, data_curves)
    report.print_table(summary)
    print(f"wrote {Path(args.out)}/: fit_choices.csv, models.csv, fit_choices.json, "
          f"comparison.png, ppc.png, ppc.csv ({summary['settings']['seconds_total']:.1f} s)")
    return 0


def _covariates(args: Args, data):
    """The covariates of the group EM's mean (Eq. E1 of zltorch.fit.inference.em), or None."""
    if args.covariates is None:
        return None
    from zltorch.fit.data.covariates import load_covariates
    try:
        return load_covariates(args.covariates, data.subjects)
    except ValueError as e:
        raise BadInput(str(e)) from None


def _fit_settings(args: Args, covariates=None):
    from zltorch.fit.inference.comparison import FitSettings

    return FitSettings(starts=args.starts, optimizer=args.optimizer, iters=args.iters,
                       lr=args.lr, seed=args.seed,
                       em=args.hierarchical or covariates is not None, cov=args.cov,
                       em_samples=args.em_samples, em_iters=args.em_iters,
                       progress=args.progress, covariates=covariates)


def _settings(args: Args, names, design) -> dict:
    """The settings recorded in fit_choices.json."""
    return {
        "models": names, "hierarchical": args.hierarchical, "starts": args.starts,
        "optimizer": args.optimizer, "iters": args.iters, "lr": args.lr, "seed": args.seed,
        "holdout_last_fraction": args.holdout, "outcome_us": args.outcome_us,
        "cov": args.cov, "em_samples": args.em_samples, "em_iters": args.em_iters,
        "ppc_sims": args.ppc_sims, "ppc_window": args.ppc_window,
        "ppc_values": "EM MAP" if args.hierarchical else "individual ML",
        "design": repr(design), "threads": args.threads,
        "quick": args.quick, "seconds_total": None,
        "zl_relaxation": "Relaxation(omega_temperature=0.05, mean_field_pick=True)"}


if __name__ == "__main__":
    sys.exit(main())
