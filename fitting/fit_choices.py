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

import csv
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

from zltorch import cli
from zltorch.cli import arg

REPO = Path(__file__).resolve().parents[1]
PROG = "fit_choices.py"
ZL_MODELS = ("zl", "zl_softmax")
DEFAULT_MODELS = {"bandit": "zl,zl_softmax,rw,rw2", "reversal": "zl,zl_softmax,rw,rw2",
                  "gng": "zl,rw,gng",
                  # the PST with response times (issue 21; fitting/fit_rt.py compares them)
                  "pst": "rlddm,rlddm2,ddm,rw"}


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
    seed: int = arg(0, "seed of the random starts, the iBIC samples and the simulations")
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
        return _run(args)
    except BadInput as e:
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
    from zltorch.fit.models.zl.model import ALL_MODELS, ZLModel

    explicit = args.models is not None
    spec = args.models if explicit else DEFAULT_MODELS[data.task]
    names = [s.strip() for s in spec.split(",") if s.strip()]
    if not names:
        raise BadInput(f"--models {spec!r}: no model named; known: {', '.join(ALL_MODELS)}")
    for n in names:
        if n not in ALL_MODELS:
            raise BadInput(f"--models: unknown model {n!r}; known: {', '.join(ALL_MODELS)}")
    if len(set(names)) != len(names):
        raise BadInput(f"--models {spec!r}: a model is named twice")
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
# Fitting
# ------------------------------------------------------------------------------------------------
def _fit_individual(name, model, data, train, test, args):
    """{loglik, aic, bic, heldout, values, se (or None), seconds, at_bound} per subject."""
    import torch

    from zltorch.fit.inference.ml import fit_ml
    from zltorch.fit.inference.zl_fit import fit_zl

    t0 = time.time()
    if name in ZL_MODELS:
        starts = 2 * args.starts if args.optimizer == "newton" else args.starts
        full, tr = fit_zl(data, [data.mask, train], names=model.names, n_starts=starts,
                          iters=args.iters, lr=args.lr, seed=args.seed, base=model.base,
                          mapping=model.mapping,
                          choice_rule=model.rule, progress=args.progress,
                          optimizer=args.optimizer)
        held = tr.heldout_loglik(test)
        res = dict(loglik=full.loglik, aic=full.aic, bic=full.bic, heldout=held,
                   values=full.values, se=None, at_bound=full.at_bound, flags=[],
                   theta=model.values_to_theta(full.values), heldout_lp=tr.trial_logp,
                   heldout_bound=tr.bound)
    else:
        full = fit_ml(model, data, n_starts=2 * args.starts, seed=args.seed)
        tr = fit_ml(model, data, n_starts=2 * args.starts, seed=args.seed, train_mask=train)
        held = tr.heldout_loglik(data, test)
        with torch.no_grad():
            lp = model.trial_logp(tr.values, data)
        res = dict(loglik=full.loglik, aic=full.aic, bic=full.bic, heldout=held,
                   values=full.values, se=full.se, at_bound=full.at_bound.any(dim=1),
                   flags=full.flags, theta=full.theta, heldout_lp=lp, heldout_bound=tr.at_bound)
    res["seconds"] = time.time() - t0
    res = {k: (v.detach() if isinstance(v, torch.Tensor) else v) for k, v in res.items()}
    return res


def _fit_group(name, model, data, train, test, ind, args):
    """The EM fit on all trials (iBIC, MAP, SE) and on the training trials (held-out LL)."""
    import torch

    from zltorch.fit.inference.em import fit_em

    t0 = time.time()
    kw = dict(cov=args.cov, seed=args.seed, max_iter=args.em_iters, n_samples=args.em_samples,
              progress=args.progress)
    if name in ZL_MODELS:   # start from the individual fit (no second ML fit of the network)
        kw["ml"] = SimpleNamespace(theta=ind["theta"].clamp(-10, 10), flags=[])
    em = fit_em(model, data, n_starts=2 * args.starts, **kw)
    kw.pop("ml", None)
    if name in ZL_MODELS:
        kw["ml"] = SimpleNamespace(theta=em.theta, flags=[])
    em_tr = fit_em(model, data, n_starts=2 * args.starts, train_mask=train, **kw)
    with torch.no_grad():   # the model itself (EMResult.heldout_loglik knows rw/rw2/gng only)
        lp = model.trial_logp(em_tr.values, data)
    held = (lp * test.to(lp.dtype)).sum(dim=1)
    return dict(em=em, heldout=held.detach(), heldout_lp=lp.detach(),
                seconds=time.time() - t0)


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
    from zltorch.fit.inference.ml import format_hessian_flags
    from zltorch.fit.inference.ppc import posterior_predictive

    torch.set_num_threads(args.threads)
    data = _load(args)
    models = _models(args, data)
    design = _design(data, args)
    S = data.n_subjects
    given = ("--n-responses" if args.n_responses is not None
             else "seen in the data; --n-responses N makes a code outside 1..N an error")
    print(f"{args.data}: task {data.task}, {S} subjects, {int(data.n_trials.sum())} trials, "
          f"{data.n_responses} responses ({given}), {data.n_cues} cue(s); models "
          f"{', '.join(models)}")
    train, test = split_trials(data, "last", args.holdout)
    try:   # the folder is made now, so an unwritable --out is an error before the fits
        stage = cli.staged(args.out, PROG, inputs=[args.data])
    except cli.OutputRefused as e:
        raise BadInput(str(e)) from None
    except OSError as e:
        raise BadInput(f"cannot create --out {args.out}: {e.strerror or e}") from None
    t_start = time.time()
    with stage as tmp:
        ind, grp = {}, {}
        for name, model in models.items():
            print(f"fitting {name} (k={model.k}: {', '.join(model.names)}) ...", flush=True)
            ind[name] = _fit_individual(name, model, data, train, test, args)
            _warn(f"{name} (individual fit)", format_hessian_flags(ind[name]["flags"]))
            if args.hierarchical:
                grp[name] = _fit_group(name, model, data, train, test, ind[name], args)
                em = grp[name]["em"]
                print(f"  EM: {em.summary()}")
                _warn(f"{name} (EM MAP)", format_hessian_flags(em.flags))
            _heldout_caveats(name, model, data, test, ind[name], grp.get(name))
        values = {n: (grp[n]["em"].values if args.hierarchical else ind[n]["values"])
                  for n in models}
        ppc, data_curves = posterior_predictive(models, values, data, design,
                                                n_sims=args.ppc_sims, window=args.ppc_window,
                                                seed=args.seed + 7, progress=args.progress)
        summary = _write(tmp, args, data, test, models, ind, grp, ppc, data_curves,
                         time.time() - t_start)
    _print_table(summary, models, args)
    out = Path(args.out)
    print(f"wrote {out}/: fit_choices.csv, models.csv, fit_choices.json, comparison.png, "
          f"ppc.png, ppc.csv ({summary['settings']['seconds_total']:.1f} s)")
    return 0


def _warn(what, lines):
    """A non-positive-definite Hessian is a warning (one line per subject), not an error."""
    for line in lines.splitlines():
        print(f"warning: {what}: {line}", flush=True)


def _heldout_caveats(name, model, data, test, ind, grp):
    """The held-out caveats of one model (zltorch.fit.inference.caveats), printed as warnings and
    kept in ``ind`` / ``grp`` for the files: training fits at a bound, subjects whose held-out
    LL one trial decides."""
    from zltorch.fit.inference.caveats import bound_names, subject_caveats

    ind["heldout_bound_names"] = bound_names(ind["heldout_bound"], model.names)
    for subject, names in zip(data.subjects, ind["heldout_bound_names"]):
        if names:
            print(f"warning: {name} (held-out): subject {subject!r}: the training fit has "
                  f"{names} at a bound of its range", flush=True)
    for fit, what in ((ind, "held-out"), (grp, "EM held-out")):
        if fit is None:
            continue
        fit["caveats"] = subject_caveats(fit["heldout_lp"], test, data.mask, data.subjects,
                                         data.n_responses)
        for c in fit["caveats"]:
            if c.dominated:
                print(f"warning: {c.message(f'{name} ({what})')}", flush=True)


def _caveat_columns(prefix, caveat):
    """The CSV columns of one subject's held-out caveat (zltorch.fit.inference.caveats)."""
    return {f"{prefix}_worst_trial": caveat.trial, f"{prefix}_worst_logp": caveat.logp,
            f"{prefix}_worst_share": caveat.share, f"{prefix}_dominated": caveat.dominated}


def _verdict_warnings(names, ind, grp, data, test, hierarchical):
    """{criterion: warning} where a verdict may mislead: one held-out trial decides it, or a
    group fit has fewer subjects than a model's parameters + 1."""
    from zltorch.fit.inference.caveats import decisive_trial, too_few_subjects

    out = {}
    pairs = [("heldout_loglik", ind)] + ([("em_heldout_loglik", grp)] if hierarchical else [])
    for key, fits in pairs:
        d = decisive_trial({n: fits[n]["heldout_lp"] for n in names}, test, data.mask,
                           data.subjects)
        if d is not None:
            out[key] = d.message("held-out LL")
    few = too_few_subjects(data.n_subjects, {n: len(ind[n]["values"]) for n in names})
    if hierarchical and few is not None:
        out["ibic"] = few
    return out


def _write(tmp, args, data, test, models, ind, grp, ppc, data_curves, seconds):
    import torch

    S = data.n_subjects
    rows = []
    for name, model in models.items():
        r_ind = ind[name]
        for s in range(S):
            r = {"subject": data.subjects[s], "model": name, "n_trials": int(data.n_trials[s]),
                 "n_heldout": int(test[s].sum()), "loglik": float(r_ind["loglik"][s]),
                 "aic": float(r_ind["aic"][s]), "bic": float(r_ind["bic"][s]),
                 "heldout_loglik": float(r_ind["heldout"][s]),
                 "at_bound": bool(r_ind["at_bound"][s]),
                 "heldout_at_bound": bool(r_ind["heldout_bound_names"][s]),
                 "heldout_bound_params": r_ind["heldout_bound_names"][s],
                 **_caveat_columns("heldout", r_ind["caveats"][s])}
            for p in model.names:
                r[p] = float(r_ind["values"][p][s])
                r[f"{p}_se"] = float(r_ind["se"][p][s]) if r_ind["se"] is not None else math.nan
            if args.hierarchical:
                em = grp[name]["em"]
                r["em_loglik"] = float(em.loglik[s])
                r["em_log_evidence"] = float(em.log_evidence[s])
                r["em_heldout_loglik"] = float(grp[name]["heldout"][s])
                r.update(_caveat_columns("em_heldout", grp[name]["caveats"][s]))
                for p in model.names:
                    r[f"em_{p}"] = float(em.values[p][s])
                    r[f"em_{p}_se"] = float(em.se[p][s])
            rows.append(r)
    fields = []
    for r in rows:
        fields += [k for k in r if k not in fields]
    with open(tmp / "fit_choices.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, restval="")
        w.writeheader()
        w.writerows(rows)

    # best model per subject by BIC
    names = list(models)
    bic = torch.stack([ind[n]["bic"].to(torch.float64) for n in names])   # (M, S)
    best = bic.argmin(0)
    n_trials = int(data.n_trials.sum())
    n_held = int(test.sum())
    summary = {"data": str(args.data), "task": data.task, "responses": data.n_responses,
               "cues": data.n_cues, "subjects": S, "subject_ids": list(data.subjects),
               "trials": n_trials, "heldout_trials": n_held}
    model_rows = []
    for i, name in enumerate(names):
        r_ind = ind[name]
        entry = {"k": models[name].k, "params": list(models[name].names),
                 "loglik": float(r_ind["loglik"].sum()), "aic": float(r_ind["aic"].sum()),
                 "bic": float(r_ind["bic"].sum()), "heldout_loglik": float(r_ind["heldout"].sum()),
                 "seconds": r_ind["seconds"],
                 "subjects_at_bound": int(r_ind["at_bound"].sum()),
                 "heldout_subjects_at_bound": [sub for sub, b in zip(
                     data.subjects, r_ind["heldout_bound_names"]) if b],
                 "heldout_dominated": [c.to_dict() for c in r_ind["caveats"] if c.dominated],
                 "hessian_flags": [f.message() for f in r_ind["flags"]],
                 "n_subjects_best_bic": int((best == i).sum())}
        if args.hierarchical:
            em = grp[name]["em"]
            entry["ibic"] = em.ibic
            entry["em"] = {
                "ibic": em.ibic, "ibic_laplace": em.ibic_laplace, "k_group": em.k_group,
                "cov_type": em.cov_type, "mean_theta": em.mean.tolist(),
                "cov_theta": em.cov.tolist(),
                "group_values": {p: float(v) for p, v in em.group_values.items()},
                "loglik": float(em.loglik.sum()), "log_evidence": float(em.log_evidence.sum()),
                "heldout_loglik": float(grp[name]["heldout"].sum()),
                "heldout_dominated": [c.to_dict() for c in grp[name]["caveats"] if c.dominated],
                "n_iter": em.n_iter, "converged": em.converged, "stopped": em.stopped,
                "history": em.history,
                "seconds": grp[name]["seconds"],
                "hessian_flags": [f.message() for f in em.flags]}
        summary[name] = entry
        model_rows.append({"model": name, **{k: entry[k] for k in (
            "k", "loglik", "aic", "bic", "heldout_loglik", "seconds")},
            "ibic": entry.get("ibic", math.nan),
            "em_heldout_loglik": (entry["em"]["heldout_loglik"] if args.hierarchical
                                  else math.nan),
            "n_subjects_best_bic": entry["n_subjects_best_bic"]})
    with open(tmp / "models.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(model_rows[0]))
        w.writeheader()
        w.writerows(model_rows)
    summary["models"] = names
    summary["chance"] = {"loglik": n_trials * math.log(1.0 / data.n_responses),
                         "heldout_loglik": n_held * math.log(1.0 / data.n_responses)}
    summary["verdict"] = _verdict(summary, names, args.hierarchical)
    summary["verdict"]["warnings"] = _verdict_warnings(names, ind, grp, data, test,
                                                       args.hierarchical)
    summary["settings"] = {
        "models": names, "hierarchical": args.hierarchical, "starts": args.starts,
        "optimizer": args.optimizer, "iters": args.iters, "lr": args.lr, "seed": args.seed,
        "holdout_last_fraction": args.holdout, "outcome_us": args.outcome_us,
        "cov": args.cov, "em_samples": args.em_samples, "em_iters": args.em_iters,
        "ppc_sims": args.ppc_sims, "ppc_window": args.ppc_window,
        "ppc_values": "EM MAP" if args.hierarchical else "individual ML",
        "design": repr(_design_for_json(data, args)), "threads": args.threads,
        "quick": args.quick, "seconds_total": seconds,
        "zl_relaxation": "Relaxation(omega_temperature=0.05, mean_field_pick=True)"}
    with open(tmp / "fit_choices.json", "w") as f:
        json.dump(summary, f, indent=2)

    with open(tmp / "ppc.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["model", "curve", "trial", "value", "lo", "hi"])
        for label, c in data_curves.items():
            for t, v in enumerate(c.tolist()):
                w.writerow(["data", label, t + 1, v, "", ""])
        for name, res in ppc.items():
            for label, (m, lo, hi) in res.items():
                for t in range(m.numel()):
                    w.writerow([name, label, t + 1, float(m[t]), float(lo[t]), float(hi[t])])
    _plot_comparison(summary, names, ind, data, tmp / "comparison.png", args.hierarchical)
    _plot_ppc(ppc, data_curves, names, summary, tmp / "ppc.png")
    return summary


def _design_for_json(data, args):
    return _design(data, args)


def _verdict(summary, names, hierarchical):
    bic = min(names, key=lambda n: summary[n]["bic"])
    held = max(names, key=lambda n: summary[n]["heldout_loglik"])
    v = {"bic": bic, "heldout_loglik": held}
    if hierarchical:
        v["ibic"] = min(names, key=lambda n: summary[n]["ibic"])
        v["em_heldout_loglik"] = max(names, key=lambda n: summary[n]["em"]["heldout_loglik"])
    return v


def _print_table(summary, models, args):
    print(f"\n{'model':<11} {'k':>2} {'LL':>9} {'AIC':>9} {'BIC':>9} {'held-out LL':>11} "
          f"{'iBIC':>9} {'EM held-out':>11} {'best BIC':>8} {'s':>6}")
    for n in models:
        e = summary[n]
        ibic = f"{e['ibic']:9.1f}" if "ibic" in e else f"{'-':>9}"
        em_held = f"{e['em']['heldout_loglik']:11.1f}" if "em" in e else f"{'-':>11}"
        secs = e["seconds"] + (e["em"]["seconds"] if "em" in e else 0.0)
        print(f"{n:<11} {e['k']:>2} {e['loglik']:9.1f} {e['aic']:9.1f} {e['bic']:9.1f} "
              f"{e['heldout_loglik']:11.1f} {ibic} {em_held} {e['n_subjects_best_bic']:>5}/"
              f"{summary['subjects']:<2} {secs:6.1f}")
    c = summary["chance"]
    print(f"{'chance':<11} {0:>2} {c['loglik']:9.1f} {'':>9} {'':>9} {c['heldout_loglik']:11.1f}")
    v = summary["verdict"]
    warn = {k: f" (warning: {w})" for k, w in v["warnings"].items()}
    line = (f"verdict: BIC prefers {v['bic']}; held-out LL prefers {v['heldout_loglik']}"
            f"{warn.get('heldout_loglik', '')}")
    if "ibic" in v:
        line += (f"; iBIC prefers {v['ibic']}{warn.get('ibic', '')}; held-out LL of the EM (MAP) "
                 f"fits prefers {v['em_heldout_loglik']}{warn.get('em_heldout_loglik', '')}")
    print(line + ".")


def _plot_comparison(summary, names, ind, data, path, hierarchical):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    x = np.arange(len(names))
    bic = [summary[n]["bic"] for n in names]
    axes[0].bar(x - 0.2 if hierarchical else x, bic, 0.4 if hierarchical else 0.6, label="BIC")
    if hierarchical:
        axes[0].bar(x + 0.2, [summary[n]["ibic"] for n in names], 0.4, label="iBIC")
        axes[0].legend(fontsize=8)
    lo = min(bic + ([summary[n]["ibic"] for n in names] if hierarchical else []))
    hi = max(bic + ([summary[n]["ibic"] for n in names] if hierarchical else []))
    axes[0].set_ylim(lo - 0.1 * (hi - lo + 1), hi + 0.1 * (hi - lo + 1))
    axes[0].set_xticks(x, names)
    axes[0].set_ylabel("total (lower is better)")
    axes[0].set_title("BIC" + (" and iBIC" if hierarchical else ""))
    chance = summary["chance"]["heldout_loglik"]
    held = [summary[n]["heldout_loglik"] - chance for n in names]
    if hierarchical:
        axes[1].bar(x - 0.2, held, 0.4, color="tab:green", label="individual ML fit")
        axes[1].bar(x + 0.2, [summary[n]["em"]["heldout_loglik"] - chance for n in names], 0.4,
                    color="tab:olive", label="EM (MAP) fit")
        axes[1].legend(fontsize=8)
    else:
        axes[1].bar(x, held, 0.6, color="tab:green")
    axes[1].axhline(0, color="k", lw=0.8)
    axes[1].set_xticks(x, names)
    axes[1].set_ylabel("held-out LL - chance (higher is better)")
    axes[1].set_title(f"held-out LL above chance ({summary['heldout_trials']} trials, "
                      f"chance {chance:.1f})")
    ref = "rw" if "rw" in names else names[0]
    S = data.n_subjects
    xs = np.arange(S)
    others = [n for n in names if n != ref]
    w = 0.8 / max(1, len(others))
    for j, n in enumerate(others):
        d = (ind[n]["bic"] - ind[ref]["bic"]).numpy()
        axes[2].bar(xs - 0.4 + w * (j + 0.5), d, w, label=n)
    axes[2].axhline(0, color="k", lw=0.8)
    axes[2].set_xticks(xs, data.subjects, rotation=90, fontsize=7)
    axes[2].set_ylabel(f"BIC(model) - BIC({ref})  (< 0 favours the model)")
    axes[2].set_title(f"per-subject BIC difference to {ref}")
    if others:
        axes[2].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_ppc(ppc, data_curves, names, summary, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.8), squeeze=False,
                             sharey=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, name in zip(axes[0], names):
        for j, (label, dc) in enumerate(data_curves.items()):
            col = colors[j % len(colors)]
            m, lo, hi = (c.numpy() for c in ppc[name][label])
            t = np.arange(1, m.size + 1)
            ax.fill_between(t, lo, hi, color=col, alpha=0.2, lw=0)
            ax.plot(t, m, color=col, lw=1.5, label=f"sim {label}")
            ax.plot(np.arange(1, dc.numel() + 1), dc.numpy(), color=col, lw=1.0, ls="--",
                    marker=".", ms=2, label=f"data {label}")
        ax.set_title(f"{name} (BIC {summary[name]['bic']:.0f})")
        ax.set_xlabel("trial" if summary["task"] != "gng" else "presentation of the cue")
        ax.set_ylim(0, 1)
    axes[0][0].set_ylabel("proportion (moving average)")
    axes[0][0].legend(fontsize=6, loc="lower right")
    fig.suptitle(f"posterior predictive check: {summary['settings']['ppc_values']} values, "
                 f"{summary['settings']['ppc_sims']} simulations per subject (band: 95% of "
                 f"simulated groups)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
