#!/usr/bin/env python
r"""Regenerate a reference learning curve from zltorch's OWN simulation, with its provenance.

The curves in fitting/references/ are NOT data from Gutnisky & Zanutto (2004): they are what this
project's experiment engine (zltorch.experiment.run_agents, ZL agent) produces at stated parameters
(Table 3 and §4.3 as coded in zltorch.params.ZLParams, unless --set changes some) and seed.  They
exist so that the fitting code has a target whose true parameters are known: fitting one should
find parameters that reproduce it (parameter recovery), and a user can swap in a curve of their own.

    python fitting/make_reference.py                       # the shipped default reference
    python fitting/make_reference.py --reps 50 --trials 150 --moves 400 --out ref.csv  # slow
    python fitting/make_reference.py --set mu=0.5 --set trace_reset=trial --out ref_mu05.csv

The file (format: docs/fitting_data.md) starts with '#' provenance lines; tune.py reads the
'# moves:' and '# arena:' lines to simulate at the reference's own conditions.

Two more modes make the reference of a choice task (tune.py --task bandit|reversal; the success
of a choice is defined in zltorch/fit/data/success.py and docs/fitting_data.md):

    python fitting/make_reference.py --from-choices DATA --out CURVE   # curve of choice data
    python fitting/make_reference.py --task bandit --set lambda_pos=0.005 --set temperature=0.1 \
        --subjects 20 --trials 100 --probs 0.8,0.2                    # the shipped bandit default
    python fitting/make_reference.py --task reversal --reversal-every 50 --set lambda_pos=0.01 \
        --set temperature=0.1                                         # the shipped reversal default

The second SIMULATES a relaxed-ZL population (zltorch.fit.models.zl.likelihood.simulate_zl_bandit,
one compiled call) and writes the curve CURVE.csv, the choices CURVE_choices.txt (hBayesDM format:
subjID, trial, choice (1-based), outcome, and best, the best arm) and the generating parameters
CURVE.json, named in the curve's '# generating:' line (tune.py reports the distance to them).
"""

import json
import platform
import sys
import time
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from zltorch import cli
from zltorch.cli import arg, size
from zltorch.fit.data.success import BEST_ARM_FROM, TASKS
from zltorch.fit.tuning.reference_curves import COMMAND, check_targets, split_set

ROOT = Path(__file__).resolve().parent.parent
PROG = "make_reference.py"


_INT_OPTIONS = ("move_steps", "cs_steps", "response_steps", "us_steps", "explore_noise_step",
                "random_response_trials")


def _parse_set(items):
    """--set of the arena simulation: ints for the timing options, else numbers, else option
    strings (such as trace_reset=trial)."""
    out = {}
    for k, v in split_set(items):
        try:
            out[k] = int(v) if v.lstrip("-").isdigit() and k in _INT_OPTIONS else float(v)
        except ValueError:
            out[k] = v          # an option such as trace_reset=trial
    return out


def default_name(arena: str, reps: int, trials: int, moves: int, seed: int, changes: dict,
                 label: str = "table3") -> str:
    tag = label if not changes else "custom"
    return f"zl_{tag}_{Path(arena).stem}_r{reps}_t{trials}_m{moves}_seed{seed}.csv"


@dataclass
class Args:
    reps: int = size("reps", 20, "= n of the curve")
    trials: int | None = size("trials", None,
                              "default: 40; bandit/reversal: 100",
                              show_default=False)
    moves: int = size("moves", 12, "the paper's 400 is far too slow to fit here")
    arena: str = arg("paper", "raycast layout name/path or 'grid'")
    seed: int = size("seed", 0)
    set: tuple = arg((), "change a ZLParams field from its Table 3 / default value (repeatable)",
                     action="append", metavar="NAME=VALUE")
    zl_params: str | None = arg(None, "arena: start from this ZL parameter file "
                                "(zltorch.paramfile, e.g. experiments/params/"
                                "zl_minimal_paper.json) instead of Table 3; --set changes it "
                                "further", show_default=False, metavar="FILE")
    out: str | None = arg(None, "output CSV (default: fitting/references/<name from the "
                          "settings>.csv); an existing file is replaced only if this script "
                          "wrote it (its '# command:' line)", show_default=False,
                          output="file")
    task: str = arg("arena", "arena: the arena engine (run_agents); bandit or reversal: simulate "
                    "relaxed-ZL subjects on a two-armed task (--set then takes the choice-model "
                    "values, e.g. temperature=0.1, psi=0.9999); gng: ZL on go/no-go (ZL's own "
                    "rule: --set choice_noise=...)", choices=TASKS)
    from_choices: str | None = arg(None, "write the success curve of this choice-data file "
                                   "(docs/fitting_data.md; --task: bandit unless reversal; "
                                   "go/no-go files are detected)",
                                   show_default=False, metavar="DATA", input="text")
    best_arm_from: str = arg("auto", "choice data: the best arm from the file's 'best' column "
                             "(column), the subject's empirical win rates (empirical), or the "
                             "column if there is one (auto)", choices=BEST_ARM_FROM)
    subjects: int = arg(20, "bandit/reversal/gng: simulated subjects = n of the curve")
    probs: str | None = arg(None, "bandit/reversal: reward probability of each arm (default when "
                            "simulating: 0.8,0.2); gng: the probability of the better outcome "
                            "after the correct action (default 0.8); recorded for "
                            "--from-choices", show_default=False)
    reversal_every: int | None = arg(None, "reversal: the arms' probabilities swap every N trials",
                                     show_default=False, metavar="N")


def parse_args(argv=None) -> Args:
    """The checked arguments; creates nothing (:func:`main` checks the --set values' ranges)."""
    return cli.parse(Args, argv, __doc__, prog=COMMAND, check=check)


def check(args: Args) -> None:
    """Sizes >= 1 and --set names the simulation knows: ValueError, one line, otherwise."""
    from zltorch.params import ZLParams
    for name in ("subjects", "reversal_every"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise ValueError(f"--{name.replace('_', '-')} {value}: expected >= 1")
    if args.from_choices is not None:
        return
    own = {"arena": (), "gng": ("choice_noise", "lapse")}.get(args.task, ("temperature", "lapse"))
    known = [*own, *(f.name for f in fields(ZLParams))]
    for name, _ in split_set(args.set):
        if name not in known:
            raise ValueError(f"--set {name}: not a field of the {args.task} simulation; known: "
                             f"{', '.join(known)}")


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.from_choices is not None or args.task != "arena":
        return _choice_reference(args)
    if args.trials is None:
        args.trials = 40
    try:
        start, changes, params, arena, out = _build(args)
    except (ValueError, TypeError) as e:
        return cli.fail(PROG, e)
    rec, wall = _simulate(args, arena, params)
    succ = rec.success.sum(0).numpy().astype(float)
    _write(out, args, succ, _provenance(args, start, changes, params, rec, wall))
    print(f"wrote {out}: {args.trials} trials, n={args.reps}, mean proportion "
          f"{succ.mean() / args.reps:.3f}, {wall:.0f} s")
    return 0


def _build(args: Args):
    """(the --zl-params file or None, the --set changes, the ZLParams, the arena, the output
    file, checked: new or this script's)."""
    from zltorch import paramfile
    from zltorch.arena import make_arena
    from zltorch.params import ZLParams

    changes = _parse_set(args.set)
    start = paramfile.load(args.zl_params, "zl") if args.zl_params else None
    params = (start.params if start else ZLParams()).replace(**changes)
    arena = make_arena(args.arena)
    out = Path(args.out) if args.out else ROOT / "fitting" / "references" / default_name(
        args.arena, args.reps, args.trials, args.moves, args.seed, changes,
        start.label if start else "table3")
    check_targets(out)
    return start, changes, params, arena, out


def _simulate(args: Args, arena, params):
    """(the records of --reps ZL agents x --trials x --moves on the arena, wall seconds)."""
    from zltorch.experiment import run_agents

    t0 = time.perf_counter()
    rec = run_agents("zl", arena, args.reps, args.trials, args.moves, zl_params=params,
                     seed=args.seed, progress=True)
    return rec, time.perf_counter() - t0


def _provenance(args: Args, start, changes: dict, params, rec, wall: float) -> str:
    """The curve's '#' lines: what made it, at which parameters, and its signal."""
    import torch

    import zltorch

    ff = float(rec.forward_fraction.mean())
    cmd = "python fitting/make_reference.py " + " ".join(
        [f"--reps {args.reps}", f"--trials {args.trials}", f"--moves {args.moves}",
         f"--arena {args.arena}", f"--seed {args.seed}"]
        + ([f"--zl-params {args.zl_params}"] if args.zl_params else [])
        + [f"--set {s}" for s in args.set])
    origin = (f"the file {args.zl_params} ({start.label}; its own provenance: "
              f"{json.dumps(start.provenance.get('note', start.provenance.get('command', '')))})"
              if start else "ZLParams() = Table 3 + §4.3 exploration + default readings")
    return "\n".join([
        "source: SIMULATED by zltorch (this project's own experiment engine), NOT data from "
        "Gutnisky & Zanutto (2004)",
        "metric: successes = repetitions whose trial ended with no collision after `moves` moves "
        "(the paper's Fig. 9/10 metric), n = repetitions",
        f"command: {cmd}",
        "engine: zltorch.experiment.run_agents('zl', arena, reps, trials, moves, zl_params, seed)",
        "agent: zl",
        f"arena: {args.arena}",
        f"reps: {args.reps}",
        f"trials: {args.trials}",
        f"moves: {args.moves}",
        f"seed: {args.seed}",
        f"params: {origin}"
        + (f", changed: {json.dumps(changes)}" if changes else
           (", unchanged" if start else " (trace_reset=move), unchanged")),
        f"zl_params: {json.dumps(params.to_dict(), sort_keys=True)}",
        f"mean forward fraction: {ff:.3f}; last-10-trial no-collision proportion: "
        f"{float(rec.success[:, -10:].float().mean()):.3f}",
        f"date: {time.strftime('%Y-%m-%d')}; zltorch {zltorch.__version__}, "
        f"torch {torch.__version__}, python {platform.python_version()}; wall time {wall:.0f} s",
    ])


def _write(out: Path, args: Args, succ, comment: str) -> None:
    """The curve: per trial the successes of the repetitions, n = --reps."""
    from zltorch.fit.data.curves import LearningCurve, save_curve

    T = args.trials
    curve = LearningCurve(trials=np.arange(T), proportion=succ / args.reps, successes=succ,
                          n=np.full(T, args.reps), agent=np.array(["zl"] * T, dtype=object))
    out.parent.mkdir(parents=True, exist_ok=True)
    save_curve(curve, out, comment=comment)


def _choice_reference(args: Args) -> int:
    """A choice task's reference (zltorch.fit.tuning.reference_curves): the curve of a choice
    file (--from-choices), or of simulated relaxed-ZL subjects (--task bandit|reversal|gng)."""
    from zltorch.fit.tuning import reference_curves

    spec = reference_curves.ReferenceSpec(
        task=args.task, references=ROOT / "fitting" / "references", out=args.out,
        from_choices=args.from_choices, best_arm_from=args.best_arm_from, probs=args.probs,
        reversal_every=args.reversal_every, subjects=args.subjects, trials=args.trials,
        seed=args.seed, set=args.set)
    try:
        print(reference_curves.curve_of_choices(spec) if args.from_choices is not None
              else reference_curves.simulated_reference(spec))
    except ValueError as e:
        return cli.fail(PROG, e)
    return 0


if __name__ == "__main__":
    sys.exit(main())
