#!/usr/bin/env python
"""Tune the ZL network's Table 3 parameters with Optuna, batched: each round asks Optuna for K
parameter sets and scores all of them with one simulation of K x R agents.

    python fitting/tune.py --quick                       # < 1 min, writes every output file
    python fitting/tune.py --objective fit --rounds 6    # fit the shipped reference curve
    python fitting/tune.py --objective performance --trials 60 --moves 20
    python fitting/tune.py --storage postgresql://user:pw@db-host/optuna --study-name s1 \
  # many machines
    python fitting/tune.py --task bandit --reps 20 --rounds 8   # a two-armed bandit reference
    python fitting/tune.py --task reversal --reference CURVE.csv    # a curve of make_reference.py

--task bandit|reversal|gng fits a choice task's success curve (fitting/make_reference.py writes one,
from choice data or simulated): each round's K sets x R simulated subjects are ONE call of the
compiled relaxed-ZL simulator; when the reference was simulated, best_params.json ('generating')
and the printout give the distance of the best set from the generating parameters.

Outputs in --out: best_params.json, fit_vs_reference.png, optuna_history.png,
optuna_importance.png, trials.csv (and study.db, the default storage).  docs/fitting.md,
"Tuning with Optuna", explains the objectives, the search space, storage, resume and pruning.
"""

import sys
import time
from dataclasses import dataclass
from pathlib import Path

from zltorch import cli
from zltorch.cli import arg, size

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_REFERENCE = ROOT / "fitting" / "references" / "zl_minimal_paper_r100_t50_m60_seed0.csv"
#: the default demo (no --reference, --space, --params or --only): the two Hebbian constants of
#: Eq. 9 that make zl_minimal_paper learn, searched on their full range (the generating values,
#: 0.16 and 9.05, lie inside); the set's other fields are held at the reference's own
DEMO_PARAMS = ("lambda_pos=0.001:10:log", "lambda_neg=0.001:10:log")
#: the default reference of each --task (the choice tasks': simulated by make_reference.py)
DEFAULT_REFERENCES = {
    "arena": DEFAULT_REFERENCE,
    "bandit": ROOT / "fitting" / "references"
    / "zl_bandit_p0.8-0.2_lambda_pos0.005_temperature0.1_s20_t100_seed0.csv",
    "reversal": ROOT / "fitting" / "references"
    / "zl_reversal_p0.8-0.2_rev50_lambda_pos0.01_temperature0.1_s20_t100_seed0.csv",
    "gng": ROOT / "fitting" / "references"
    / "zl_gng_p0.9_lambda_pos0.01_lambda_neg1_choice_noise0.3_s20_t240_seed0.csv",
}
TASKS = tuple(DEFAULT_REFERENCES)
#: repetitions of the best arena set's curve simulated again for fit_vs_reference and its R²
RESCORE_REPS = 100

EPILOG = """\
search space (default; override with --space FILE and/or --params):
{space}
  '1-psi' searches 1 - psi on a log scale (Table 3: psi = 0.99977, i.e. 1 - psi = 2.3e-4).
  --params mu=0.2:0.5 lambda_neg=0.5:5:log 1-psi=drop; --only: the --params alone are the space.
  --task bandit|reversal searches CHOICE_TASK_SPACE instead (zltorch/fit/models/zl/spec.py; --task
  gng: GNG_TASK_SPACE, choice_noise in place of temperature):
{choice_space}

objectives:
  fit          minimise -sum_t log Binom(k_t; n_t, p_t) of the reference successes k_t of n_t,
               p_t = (s_t + 1/2)/(R + 1) from the s_t of R simulated repetitions on trial t.
  performance  maximise the proportion of the last --last trials ending with no collision,
               x min(1, forward fraction / --min-forward) (an agent that only turns never collides).

storage: default sqlite:///OUT/study.db; any Optuna URL (sqlite:///f.db,
  postgresql://user:pw@host:5432/db, mysql+pymysql://...) or journal:PATH (Optuna journal file).
  The same --storage and --study-name resume a study; several workers may share it (give each its
  own --seed). A bad URL is an error with exit code 2.
pruning: the R repetitions run as --seed-blocks blocks with different seeds; after each block the
  MedianPruner stops the sets worse than the median of completed trials (--pruner none: off).
"""


def rescore_best(study, cfg, reps: int = RESCORE_REPS):
    """(curve, reps): the best arena set's curve simulated again with ``reps`` repetitions on a
    seed the study did not use (None before a completed trial): what R² judges the fit by."""
    from zltorch.arena import make_arena
    from zltorch.fit.tuning.objectives import rescored_curve
    from zltorch.fit.tuning.study import default_engine
    from zltorch.studies.ask_tell import block_seed

    try:
        best = study.best_trial
    except ValueError:
        return None
    values = cfg.space.values_from_trial_params(best.params)
    curve = rescored_curve(cfg, values, default_engine(), make_arena(cfg.arena), reps,
                           block_seed(cfg.seed, -977, 0))
    return curve, reps


def reference_base(reference: Path, args: "Args"):
    """The fixed part of an arena fit: the reference's generating set (its '# zl_params:' line,
    written by make_reference.py), so that the search varies the space's dimensions of the set
    that made the curve and holds its other fields (options such as w_bound); Table 3 for a
    curve without that line."""
    import json

    from zltorch.fit.tuning.study import load_reference
    from zltorch.params import ZLParams

    line = load_reference(reference, args.reference_agent).meta.get("zl_params")
    if line is None:
        return ZLParams()
    try:
        return ZLParams.from_dict(json.loads(line))
    except (ValueError, TypeError) as e:
        raise ValueError(f"{reference}: '# zl_params:' line: {e}") from None


def _choice_space_table() -> str:
    from zltorch.fit.models.zl.spec import CHOICE_TASK_SPACE
    return "\n".join(f"  {d.name:<11} {d.low:<8g} {d.high:<8g} {'log' if d.log else 'lin'}"
                     for d in CHOICE_TASK_SPACE)


def _space_table() -> str:
    from zltorch.params import ZLParams
    from zltorch.studies.search_space import DEFAULT_SPACE
    rows = []
    for d in DEFAULT_SPACE:
        t3 = getattr(ZLParams(), d.field)
        rows.append(f"  {d.name:<11} {d.low:<8g} {d.high:<8g} {'log' if d.log else 'lin':<4} "
                    f"(Table 3: {d.from_value(t3):.3g})")
    return "\n".join(rows)


#: The default storage's sqlite files, kept in --out between runs (a rerun resumes the study).
STUDY_FILES = ("study.db", "study.db-journal", "study.db-wal", "study.db-shm")

@dataclass
class Args:
    objective: str = arg("fit", "fit a reference curve, or maximise task performance",
                         choices=("fit", "performance"))
    task: str | None = arg(None, "arena (the ZL robot), or a choice task: bandit, reversal "
                           "(two-armed), gng (go/no-go, ZL's own rule) (default: the "
                           "reference's '# task:' line; arena if it has "
                           "none or there is no --reference)", choices=TASKS, show_default=False)
    reference: str | None = arg(None, "reference curve CSV for --objective fit (default: "
                                f"{DEFAULT_REFERENCE.relative_to(ROOT)}; --task "
                                "bandit|reversal|gng: the shipped simulated one)",
                                show_default=False, input="text")
    reference_agent: str | None = arg(None, "curve (agent column) to fit (default: zl, or the "
                                      "only one)", show_default=False)
    rounds: int | None = arg(None, "rounds run by this invocation (default: 4, the default "
                             "demo 6; --quick: 2)",
                             show_default=False)
    batch: int | None = arg(None, "K parameter sets per round (default: 8)", aliases=("-K",),
                            show_default=False)
    reps: int | None = size("reps", None,
                            "R per set; default: 4, the default demo 8; --quick: 2",
                            aliases=("-R",),
                            show_default=False)
    trials: int | None = size("trials", None,
                              "default: fit: the reference's; performance: 60; with fit, fewer "
                              "trials fit the first TRIALS trials of the reference",
                              show_default=False)
    moves: int | None = size("moves", None,
                             "default: fit: the reference's '# moves:' line; performance: 20",
                             show_default=False)
    arena: str | None = arg(None, "raycast layout name or JSON path, or 'grid' (default: the "
                            "reference's '# arena:', or paper)", show_default=False)
    seed: int = size("seed", 0, "the sampler's and the simulations'")
    seed_blocks: int = arg(2, "split the R repetitions into this many seed blocks, pruning "
                           "after each")
    pruner: str = arg("median", "MedianPruner after each seed block, or none",
                      choices=("median", "none"))
    last: int = size("last", 30, "performance: the score's")
    min_forward: float = arg(0.3, "performance: forward-move fraction below which the score is "
                             "scaled down (0: off)")
    storage: str | None = arg(None, "Optuna storage URL (default: sqlite:///OUT/study.db)",
                              show_default=False)
    study_name: str | None = arg(None, "study name (default: zl-fit-<reference stem> or "
                                 "zl-performance-<arena>)", show_default=False)
    space: str | None = arg(None, "search-space JSON/TOML file (see "
                            "zltorch/studies/search_space.py)", show_default=False, input="text")
    params: tuple = arg((), "override/add dimensions (NAME=drop removes one)", nargs="+",
                        metavar="NAME=LOW:HIGH[:log]")
    only: bool = arg(False, "the --params alone make the search space")
    heartbeat: int = arg(20, "seconds between heartbeats of running trials (RDB storages; "
                         "0: off)")
    grace: int | None = arg(None, "a running trial with no heartbeat for GRACE s is failed and "
                            "re-enqueued (default: 4 x heartbeat)", show_default=False)
    enqueue_table3: bool = arg(False, "a new study's first trial is Table 3 itself (how well do "
                               "the paper's values score?)")
    out: str | None = arg(None, "output folder (default: results/tune-<timestamp>; a folder of "
                          "an earlier tune.py run resumes its study.db)", show_default=False,
                          output="folder")
    quick: bool = arg(False, "tiny run (K=8, R=2, 2 rounds; arena: first 6 trials): under a "
                      "minute, every file written")
    progress: bool = arg(True, "progress bar")


def is_demo(args: Args) -> bool:
    """The default demo: an arena fit of the default reference with the default space."""
    return (args.objective == "fit" and args.reference is None and args.task in (None, "arena")
            and args.space is None and not args.params and not args.only)


def _defaults(args: Args) -> None:
    """The defaults that depend on --quick: --rounds, --batch, --reps (and --trials); the
    default demo's (:func:`is_demo`) are 6 rounds x 8 sets x 8 repetitions (about a minute on
    two idle cores)."""
    defaults = {"rounds": 6, "batch": 8, "reps": 8} if is_demo(args) else {
        "rounds": 4, "batch": 8, "reps": 4}
    if args.quick:
        defaults = {"rounds": 2, "batch": 8, "reps": 2}   # and, for the arena, trials 6 (main)
    for name, value in defaults.items():
        if getattr(args, name) is None:
            setattr(args, name, value)
    for name in ("batch", "seed_blocks"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} {getattr(args, name)}: expected >= 1")
    if args.objective == "performance" and args.trials is not None:
        cli.check_last(args)


def parse_args(argv=None) -> Args:
    """The arguments, with --quick's defaults; creates nothing. The search-space table of the
    epilog is read from zltorch.studies.search_space."""
    description, rest = cli.describe(__doc__)
    epilog = EPILOG.format(space=_space_table(), choice_space=_choice_space_table())
    return cli.parse(Args, argv, description, f"{rest}\n\n{epilog}",
                     prog="fitting/tune.py", check=_defaults)


def main(argv=None) -> int:
    args = parse_args(argv)
    # imports after parsing, so that --help is fast
    from zltorch.fit.data.curves import CurveFormatError
    from zltorch.fit.tuning.study import StorageError, run_study, write_outputs

    if is_demo(args):
        args.params, args.only = DEMO_PARAMS, True
        print(f"default demo: fitting lambda_pos and lambda_neg (Eq. 9) to "
              f"{DEFAULT_REFERENCE.name}, a curve of experiments/params/zl_minimal_paper.json; "
              f"its other fields are held at that set's (--params, --space or --reference to "
              f"change)", flush=True)
    import optuna
    optuna.logging.set_verbosity(optuna.logging.WARNING)   # tune.py prints its own summary
    t0 = time.perf_counter()
    try:
        cfg = build_config(args)
        try:   # the study's own sqlite file lives in --out while it runs (resumable)
            stage = cli.staged(cfg.out, "tune.py", inputs=[cfg.reference, args.space],
                               carry=() if args.storage else STUDY_FILES)
        except OSError as e:
            raise ValueError(f"cannot create --out {cfg.out}: {e.strerror or e}") from None
        with stage as tmp:
            study, cfg, ref, st = run_study(cfg, log=lambda m: print(m, flush=True))
            rescored = (rescore_best(study, cfg) if cfg.objective == "fit" and cfg.task == "arena"
                        else None)
            summary = write_outputs(study, cfg, ref, tmp, rescored)
    except (StorageError, CurveFormatError, ValueError) as e:
        print(f"tune.py: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("tune.py: interrupted; completed trials are kept in the storage, rerun the same "
              "command to resume", file=sys.stderr)
        return 130
    print_summary(summary, cfg, st, time.perf_counter() - t0)
    return 0


def build_config(args: Args):
    """The study's TuneConfig from the arguments: the task (from the reference's '# task:' line
    unless --task), the search space, the arena, the base parameters; validated."""
    from zltorch.fit.models.zl.spec import CHOICE_TASK_SPACE, FITTING_BASE, GNG_TASK_SPACE
    from zltorch.fit.tuning.study import TuneConfig, load_reference
    from zltorch.params import ZLParams
    from zltorch.studies.search_space import DEFAULT_SPACE, build_space

    out = (Path(args.out) if args.out
           else ROOT / "results" / f"tune-{time.strftime('%Y%m%d-%H%M%S')}")
    reference = Path(args.reference) if args.reference else None
    if args.objective == "fit" and reference is None:
        reference = DEFAULT_REFERENCES[args.task or "arena"]
    task = args.task
    if task is None:
        task = (load_reference(reference, args.reference_agent).meta.get("task", "arena")
                if reference is not None else "arena")
        if task not in TASKS:
            raise ValueError(f"{reference}: '# task: {task}' is not one of {TASKS}")
    choice_task = task != "arena"
    if args.quick and args.trials is None and not choice_task:
        args.trials = 6
    space = build_space(Path(args.space) if args.space else None, list(args.params),
                        args.only, base=(GNG_TASK_SPACE if task == "gng" else
                                         CHOICE_TASK_SPACE if choice_task else DEFAULT_SPACE))
    arena = args.arena
    if arena is None:
        arena = (load_reference(reference, args.reference_agent).meta.get("arena", "paper")
                 if args.objective == "fit" and not choice_task else "paper")
    cfg = TuneConfig(
        objective=args.objective, task=task, reference=reference,
        base_params=(FITTING_BASE if choice_task else
                     reference_base(reference, args) if args.objective == "fit"
                     else ZLParams()),
        reference_agent=args.reference_agent,
        space=space, arena=arena, trials=args.trials, moves=args.moves, reps=args.reps,
        batch=args.batch, rounds=args.rounds, seed=args.seed, seed_blocks=args.seed_blocks,
        pruner=args.pruner, last=args.last, min_forward=args.min_forward, storage=args.storage,
        study_name=args.study_name, out=Path(out), heartbeat=args.heartbeat, grace=args.grace,
        progress=args.progress, enqueue_base=args.enqueue_table3)
    cfg.validate()
    return cfg


def print_summary(summary: dict, cfg, st, wall: float) -> None:
    """This run's trials, the best value and parameters, their distance to the generating ones
    (a simulated reference) and the files written."""
    print(f"this run: {st.completed} completed, {st.pruned} pruned, {st.failed} failed in "
          f"{st.wall:.1f} s; study: {summary['n_complete']} complete of {summary['n_trials']}")
    if summary.get("best_value") is not None:
        vals = ", ".join(f"{k}={v:.6g}" for k, v in summary["best_values"].items())
        extra = ""
        if summary.get("best_forward_fraction") is not None:
            extra = (f"; last-{min(cfg.last, cfg.trials)} no-collision "
                     f"{summary['best_p_last']:.3f}, forward fraction "
                     f"{summary['best_forward_fraction']:.3f}")
        print(f"best value {summary['best_value']:.5g} (trial {summary['best_trial']}){extra}")
        print(f"best params: {vals}")
        _print_generating(summary.get("generating"))
        if summary.get("r2_best_vs_reference") is not None:
            print(f"R² of the best curve against the reference on its {cfg.trials} trials: "
                  f"{summary['r2_best_vs_reference']:.3f} (fit_vs_reference.csv)")
    fit_csv = " fit_vs_reference.csv," if "r2_best_vs_reference" in summary else ""
    print(f"wrote {cfg.out}/{{best_params.json, fit_vs_reference.png,{fit_csv} "
          f"optuna_history.png, optuna_importance.png, trials.csv}} in {wall:.1f} s")


def _print_generating(gen) -> None:
    """The best values' distance to the generating ones, and both rescored."""
    if not gen:
        return
    print(f"generating parameters ({Path(gen['file']).name}); best - generating on the "
          f"search scale:")
    for name, d in gen["distance"].items():
        print(f"  {name:<11} best {d['best']:<10.4g} generating {d['generating']:<10.4g} "
              f"difference {d['difference']:+.3f} ({d['scale']}; "
              f"{d['fraction_of_range']:+.1%} of the range)")
    if "nll_generating_rescored" in gen:
        print(f"NLL: best in study {gen['nll_best_in_study']:.4g}; rescored on one fresh seed, "
              f"R={gen['rescore_reps']}: best {gen['nll_best_rescored']:.4g}, generating "
              f"{gen['nll_generating_rescored']:.4g}; R={gen['rescore_reps_many']}: best "
              f"{gen['nll_best_rescored_many']:.4g}, generating "
              f"{gen['nll_generating_rescored_many']:.4g}")


if __name__ == "__main__":
    sys.exit(main())
