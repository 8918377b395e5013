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
from zltorch.cli import arg
from zltorch.fit.data.success import BEST_ARM_FROM, TASKS

ROOT = Path(__file__).resolve().parent.parent


def _split_set(items) -> list[tuple[str, str]]:
    """--set NAME=VALUE items as (name, text) pairs; ValueError for an item without '='."""
    pairs = []
    for it in items:
        if "=" not in it:
            raise ValueError(f"--set {it!r}: expected name=value")
        k, v = it.split("=", 1)
        pairs.append((k.strip(), v))
    return pairs


_INT_OPTIONS = ("move_steps", "cs_steps", "response_steps", "us_steps", "explore_noise_step",
                "random_response_trials")


def _parse_set(items):
    """--set of the arena simulation: ints for the timing options, else numbers, else option
    strings (such as trace_reset=trial)."""
    out = {}
    for k, v in _split_set(items):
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
    reps: int = arg(20, "repetitions = n of the curve")
    trials: int | None = arg(None, "trials (default: 40; bandit/reversal: 100)",
                             show_default=False)
    moves: int = arg(12, "moves per trial (the paper's 400 is far too slow to fit here)")
    arena: str = arg("paper", "raycast layout name/path or 'grid'")
    seed: int = arg(0, "simulation seed")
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


COMMAND = "fitting/make_reference.py"     # the '# command:' line of every file it writes


def check(args: Args) -> None:
    """Sizes >= 1 and --set names the simulation knows: ValueError, one line, otherwise."""
    from zltorch.params import ZLParams
    for name in ("reps", "trials", "moves", "subjects", "reversal_every"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise ValueError(f"--{name.replace('_', '-')} {value}: expected >= 1")
    if args.from_choices is not None:
        return
    own = {"arena": (), "gng": ("choice_noise", "lapse")}.get(args.task, ("temperature", "lapse"))
    known = [*own, *(f.name for f in fields(ZLParams))]
    for name, _ in _split_set(args.set):
        if name not in known:
            raise ValueError(f"--set {name}: not a field of the {args.task} simulation; known: "
                             f"{', '.join(known)}")


def check_targets(*paths: Path) -> None:
    """Each file this run will write: new, or one this script wrote (its '# command:' line or
    JSON "command"); OutputRefused (a ValueError) otherwise, before the simulation."""
    for path in paths:
        cli.check_file_out(path, COMMAND)


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.from_choices is not None:
        return from_choices(args)
    if args.task != "arena":
        return simulate_choices(args)
    if args.trials is None:
        args.trials = 40

    import torch

    import zltorch
    from zltorch import paramfile
    from zltorch.arena import make_arena
    from zltorch.experiment import run_agents
    from zltorch.fit.data.curves import LearningCurve, save_curve
    from zltorch.params import ZLParams

    try:
        changes = _parse_set(args.set)
        start = paramfile.load(args.zl_params, "zl") if args.zl_params else None
        params = (start.params if start else ZLParams()).replace(**changes)
        arena = make_arena(args.arena)
        out = Path(args.out) if args.out else ROOT / "fitting" / "references" / default_name(
            args.arena, args.reps, args.trials, args.moves, args.seed, changes,
            start.label if start else "table3")
        check_targets(out)
    except (ValueError, TypeError) as e:
        print(f"make_reference.py: error: {e}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    rec = run_agents("zl", arena, args.reps, args.trials, args.moves, zl_params=params,
                     seed=args.seed, progress=True)
    wall = time.perf_counter() - t0
    succ = rec.success.sum(0).numpy().astype(float)
    T = args.trials
    curve = LearningCurve(trials=np.arange(T), proportion=succ / args.reps, successes=succ,
                          n=np.full(T, args.reps), agent=np.array(["zl"] * T, dtype=object))
    ff = float(rec.forward_fraction.mean())
    cmd = "python fitting/make_reference.py " + " ".join(
        [f"--reps {args.reps}", f"--trials {args.trials}", f"--moves {args.moves}",
         f"--arena {args.arena}", f"--seed {args.seed}"]
        + ([f"--zl-params {args.zl_params}"] if args.zl_params else [])
        + [f"--set {s}" for s in args.set])
    origin = (f"the file {args.zl_params} ({start.label}; its own provenance: "
              f"{json.dumps(start.provenance.get('note', start.provenance.get('command', '')))})"
              if start else "ZLParams() = Table 3 + §4.3 exploration + default readings")
    comment = "\n".join([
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
    out.parent.mkdir(parents=True, exist_ok=True)
    save_curve(curve, out, comment=comment)
    print(f"wrote {out}: {T} trials, n={args.reps}, mean proportion {succ.mean() / args.reps:.3f}, "
          f"{wall:.0f} s")
    return 0


PROG = "make_reference.py"


def _stamp() -> str:
    import torch

    import zltorch
    return (f"date: {time.strftime('%Y-%m-%d')}; zltorch {zltorch.__version__}, "
            f"torch {torch.__version__}, python {platform.python_version()}")


def _summary(curve) -> str:
    """First-10 and last-10 trial proportions of a curve (its signal)."""
    k, n = curve.successes, curve.n
    return (f"first-10-trial proportion {k[:10].sum() / n[:10].sum():.3f}, last-10-trial "
            f"proportion {k[-10:].sum() / n[-10:].sum():.3f}")


def from_choices(args: Args) -> int:
    """--from-choices DATA: the success curve of a choice-data file."""
    from zltorch.fit.data.choices import load_choices
    from zltorch.fit.data.curves import save_curve
    from zltorch.fit.data.success import (
        empirical_best_arm,
        parse_probs,
        read_best_column,
        success_curve,
    )

    task = "bandit" if args.task == "arena" else args.task
    data_path = Path(args.from_choices)
    try:
        data = load_choices(data_path)
        if data.task == "pst":
            return _from_pst_choices(data, data_path, args.out)
        if data.task == "gng" or task == "gng":
            _check_design_given(args, data_path, "gng")
            return _from_gng_choices(args, data, data_path, parse_probs(args.probs, n_min=1))
        best = None if args.best_arm_from == "empirical" else read_best_column(data_path, data)
        if best is None and args.best_arm_from == "column":
            raise ValueError(f"{data_path}: no column 'best' (--best-arm-from column)")
        how = "the file's 'best' column (the arm of highest reward probability)"
        if best is None:
            if task == "reversal":
                raise ValueError(f"{data_path}: reversal data need a column 'best' (the best arm "
                                 f"of each trial): empirical win rates over a subject's data "
                                 f"mean nothing across a reversal")
            best = empirical_best_arm(data)
            how = ("each subject's arm of highest empirical win rate (wins + 1) / (chosen + 2) "
                   "over all its trials (the file has no 'best' column)")
        _check_design_given(args, data_path, task)
        probs = parse_probs(args.probs, n_min=2)
    except ValueError as e:
        return cli.fail(PROG, e)
    curve = success_curve(data, best)
    out = Path(args.out) if args.out else ROOT / "fitting" / "references" / (
        f"choices_{data_path.stem}.csv")
    cmd = f"python fitting/make_reference.py --from-choices {data_path}" + (
        f" --task {task}" if task != "bandit" else "") + (
        f" --probs {args.probs}" if args.probs else "") + (
        f" --reversal-every {args.reversal_every}" if args.reversal_every else "") + (
        f" --best-arm-from {args.best_arm_from}" if args.best_arm_from != "auto" else "")
    lines = [f"source: choice data {data_path.name} ({data.n_subjects} subjects, up to "
             f"{data.responses.shape[1]} trials, {data.n_responses} arms, {data.n_cues} cue(s))",
             f"metric: successes = subjects whose t-th trial (0-based position) chose the best "
             f"arm, n = subjects with a t-th trial"
             f"{'; one curve per cue (agent cue<k>)' if data.n_cues > 1 else ''}",
             f"best arm: {how}",
             f"command: {cmd}",
             f"task: {task}"]
    if probs:
        lines.append(f"probs: {','.join(f'{p:g}' for p in probs)}")
    if args.reversal_every:
        lines.append(f"reversal every: {args.reversal_every}")
    lines.append(_stamp())
    try:
        check_targets(out)
    except ValueError as e:
        return cli.fail(PROG, e)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_curve(curve, out, comment="\n".join(lines))
    print(f"wrote {out}: {len(curve)} rows, {data.n_subjects} subjects, {_summary(curve)}")
    return 0


def _from_pst_choices(data, data_path: Path, out) -> int:
    """--from-choices on PST data: each pair's accuracy curve (OUT) and its RT quantile curves
    (OUT's stem + _rt.csv), zltorch.fit.data.pst_curves."""
    from zltorch.fit.data.pst_curves import write_pst_references

    out = Path(out) if out else ROOT / "fitting" / "references" / f"choices_{data_path.stem}.csv"
    rt_out = out.with_name(out.stem + "_rt.csv")
    check_targets(out, rt_out)              # a ValueError: from_choices's exit status 2
    out.parent.mkdir(parents=True, exist_ok=True)
    print(write_pst_references(data, out, rt_out, [
        f"command: python fitting/make_reference.py --from-choices {data_path}", _stamp()]))
    return 0


def _check_design_given(args: Args, data_path: Path, task: str) -> None:
    """ValueError unless the options that tune.py needs to simulate the curve's task are given:
    it reads them back from the curve's '# probs:' (and '# reversal every:') lines."""
    what = ("--probs P, the probability of the better outcome after the cue's correct action "
            "(e.g. 0.8)" if task == "gng" else
            "--probs P1,P2, the reward probability of each arm (e.g. 0.7,0.3)")
    if args.probs is None:
        raise ValueError(f"{data_path}: give {what}: tune.py simulates the task from the curve's "
                         f"'# probs:' line, and a choice file does not record it")
    if task == "reversal" and args.reversal_every is None:
        raise ValueError(f"{data_path}: reversal data need --reversal-every N (the arms swap "
                         f"every N trials): tune.py simulates the schedule from it")


def _from_gng_choices(args: Args, data, data_path: Path, probs) -> int:
    """--from-choices on go/no-go data: the cue-major success curve (zltorch.fit.data.success)."""
    from zltorch.fit.data.curves import save_curve
    from zltorch.fit.data.success import gng_success_curve

    if data.task != "gng":
        raise ValueError(f"{data_path}: --task gng, but the file is {data.task} data (no "
                         f"'keyPressed' column)")
    curve = gng_success_curve(data)
    N = (int(curve.trials.max()) + 1) // 4
    out = Path(args.out) if args.out else ROOT / "fitting" / "references" / (
        f"choices_{data_path.stem}.csv")
    lines = [f"source: go/no-go choice data {data_path.name} ({data.n_subjects} subjects, up to "
             f"{N} presentations per cue)",
             "metric: successes = subjects whose k-th presentation of cue c got the cue's correct "
             "action (go to win / go to avoid: go; the no-go cues: no-go), n = subjects with that "
             f"presentation; row c * {N} + k (cue-major, hBayesDM's cue order)",
             f"command: python fitting/make_reference.py --from-choices {data_path}"
             + (f" --probs {args.probs}" if args.probs else ""),
             "task: gng", f"trials per cue: {N}"]
    if probs:
        lines.append(f"probs: {probs[0]:g}")
    lines.append(_stamp())
    check_targets(out)                      # a ValueError: from_choices's exit status 2
    out.parent.mkdir(parents=True, exist_ok=True)
    save_curve(curve, out, comment="\n".join(lines))
    print(f"wrote {out}: {len(curve)} rows (4 cues x {N}), {data.n_subjects} subjects, "
          f"{_gng_summary(curve, N)}")
    return 0


def _gng_summary(curve, N: int) -> str:
    """First-10 and last-10 presentation proportions, over the four cues."""
    k, n, t = curve.successes, curve.n, curve.trials % N
    first, last = t < min(10, N), t >= max(N - 10, 0)
    return (f"first-10-presentation proportion {k[first].sum() / n[first].sum():.3f}, "
            f"last-10 {k[last].sum() / n[last].sum():.3f}")


def _choice_set(items) -> dict:
    """--set NAME=VALUE of the choice model: the temperature, lapse or a ZLParams field."""
    out = {}
    for k, v in _split_set(items):
        try:
            out[k] = float(v)
        except ValueError:
            raise ValueError(f"--set {k}={v}: the value must be a number") from None
    return out


def simulate_choices(args: Args) -> int:
    """--task bandit|reversal: simulate relaxed-ZL subjects, write choices, curve and JSON."""
    import torch

    from zltorch.fit.data.curves import save_curve
    from zltorch.fit.data.success import ChoiceDesign, gng_success_curve, parse_probs, success_curve
    from zltorch.fit.models.zl.spec import (
        CHOICE_TASK_SPACE,
        FIT_SPACE,
        FITTING_BASE,
        GNG_TASK_SPACE,
    )
    from zltorch.fit.tuning.choice_scoring import simulate_successes

    gng = args.task == "gng"
    space = GNG_TASK_SPACE if gng else CHOICE_TASK_SPACE
    trials = args.trials or (240 if gng else 100)
    default_probs = "0.8" if gng else "0.8,0.2"
    try:
        probs = parse_probs(args.probs or default_probs, n_min=1 if gng else 2)
        design = ChoiceDesign(args.task, probs, trials, args.reversal_every)
        changes = _choice_set(args.set)
        own = space.extra                          # the choice rule's parameters
        if gng and "temperature" in changes:
            raise ValueError("--set temperature: go/no-go uses ZL's own rule (choice_noise)")
        net = {k: v for k, v in changes.items() if k not in own}
        base = FITTING_BASE.replace(**net)          # checks the names and ranges
        for k in own:
            if k in changes:
                lo, hi = FIT_SPACE[k].bounds
                if not lo <= changes[k] <= hi:
                    raise ValueError(f"--set {k}={changes[k]:g} is outside {lo:g}..{hi:g}")
        check_targets(*_simulated_paths(_simulated_curve(args, design, changes)))
    except (ValueError, TypeError) as e:
        return cli.fail(PROG, e)
    gen = {d.field: (changes.get(d.field, d.default) if d.field in space.extra
                     else float(getattr(base, d.field))) for d in space}
    gen.update(changes)
    S = args.subjects
    values = {k: torch.full((S,), float(v), dtype=torch.float64) for k, v in gen.items()}
    t0 = time.perf_counter()
    data, _ = simulate_successes(values, design, args.seed)
    wall = time.perf_counter() - t0
    if gng:
        curve = gng_success_curve(data)
        return _write_gng_simulated(args, data, curve, design, gen, changes, wall)
    best = design.best_arm()[None, :].expand(S, trials)
    curve = success_curve(data, best)
    out, choices_path, json_path = _simulated_paths(_simulated_curve(args, design, changes))
    cmd = " ".join([f"python fitting/make_reference.py --task {args.task}",
                    f"--probs {args.probs or '0.8,0.2'}"]
                   + ([f"--reversal-every {args.reversal_every}"] if args.reversal_every else [])
                   + [f"--subjects {S}", f"--trials {trials}", f"--seed {args.seed}"]
                   + [f"--set {x}" for x in args.set])
    lines = [
        "source: SIMULATED by zltorch (relaxed-ZL subjects, zltorch.fit.models.zl.likelihood."
        "simulate_zl_bandit), not anyone's data",
        "metric: successes = subjects that chose the best arm (highest reward probability) on "
        "the trial, n = subjects",
        f"command: {cmd}",
        *design.meta_lines(),
        f"subjects: {S}",
        f"seed: {args.seed}",
        "base: zltorch.fit.models.zl.FITTING_BASE (Table 3, no exploration noise), relaxation "
        "DEFAULT_RELAX",
        f"generating values: {json.dumps(gen, sort_keys=True)}",
        f"generating: {json_path.name}",
        f"choices: {choices_path.name}",
        f"{_summary(curve)}",
        f"{_stamp()}; wall time {wall:.1f} s",
    ]
    out.parent.mkdir(parents=True, exist_ok=True)
    save_curve(curve, out, comment="\n".join(lines))
    rows = ["# " + ln for ln in lines[:3]] + ["subjID\ttrial\tchoice\toutcome\tbest"]
    for s in range(S):
        for t in range(trials):
            o = float(data.outcomes[s, t])
            rows.append(f"{s + 1}\t{t + 1}\t{int(data.responses[s, t]) + 1}\t"
                        f"{int(o) if o == int(o) else o}\t{int(best[s, t]) + 1}")
    choices_path.write_text("\n".join(rows) + "\n")
    _write_generating(json_path, args, {"probs": list(probs), "trials": trials,
                                        "reversal_every": args.reversal_every},
                      cmd, gen, changes, out, choices_path)
    print(f"wrote {out}, {choices_path.name}, {json_path.name}: {trials} trials, n={S}, "
          f"{_summary(curve)}, {wall:.1f} s")
    return 0


def _simulated_curve(args: Args, design, changes: dict) -> Path:
    """The curve file of a simulated choice task: --out, or its name from the settings."""
    if args.out:
        return Path(args.out)
    tag = "".join(f"_{k}{v:g}" for k, v in changes.items())
    S, T = args.subjects, design.trials
    if args.task == "gng":
        name = f"zl_gng_p{design.probs[0]:g}{tag}_s{S}_t{T}_seed{args.seed}.csv"
    else:
        p_tag = "-".join(f"{p:g}" for p in design.probs)
        rev = f"_rev{args.reversal_every}" if args.reversal_every else ""
        name = f"zl_{args.task}_p{p_tag}{rev}{tag}_s{S}_t{T}_seed{args.seed}.csv"
    return ROOT / "fitting" / "references" / name


def _simulated_paths(curve: Path) -> tuple[Path, Path, Path]:
    """(curve CSV, choices TXT, generating JSON) of a simulated choice task."""
    return curve, curve.with_name(curve.stem + "_choices.txt"), curve.with_suffix(".json")


def _write_generating(path: Path, args: Args, design: dict, cmd: str, gen: dict, changes: dict,
                      curve: Path, choices: Path) -> None:
    """The JSON of a simulated reference's generating parameters (tune.py reads its values)."""
    path.write_text(json.dumps({
        "format": "zltorch-generating/1", "task": args.task, "design": design,
        "subjects": args.subjects, "seed": args.seed, "command": cmd, "base": "FITTING_BASE",
        "values": gen, "changed": changes, "curve": curve.name, "choices": choices.name},
        indent=2) + "\n")


def _write_gng_simulated(args: Args, data, curve, design, gen: dict, changes: dict,
                         wall: float) -> int:
    """--task gng: the curve, the choices in hBayesDM's gng format, the generating JSON."""
    from zltorch.fit.data.curves import save_curve
    from zltorch.fit.data.designs import GngDesign, write_choices

    S, T, N = data.n_subjects, design.trials, design.trials // 4
    out, choices_path, json_path = _simulated_paths(_simulated_curve(args, design, changes))
    cmd = " ".join([f"python fitting/make_reference.py --task gng --probs {design.probs[0]:g}",
                    f"--subjects {S}", f"--trials {T}", f"--seed {args.seed}"]
                   + [f"--set {x}" for x in args.set])
    lines = [
        "source: SIMULATED by zltorch (ZL on go/no-go, the extension of docs/model.md; "
        "zltorch.fit.models.zl.model.simulate_zl_gng), not anyone's data",
        "metric: successes = subjects whose k-th presentation of cue c got the cue's correct "
        f"action, n = subjects; row c * {N} + k (cue-major, hBayesDM's cue order "
        + ", ".join(f"{c}: {'go' if GngDesign.CORRECT[c] else 'no-go'}" for c in range(4)) + ")",
        f"command: {cmd}",
        *design.meta_lines(),
        f"trials per cue: {N}",
        f"subjects: {S}",
        f"seed: {args.seed}",
        "base: zltorch.fit.models.zl.FITTING_BASE (Table 3, no exploration noise), relaxation "
        "DEFAULT_RELAX, ZL's own choice rule",
        f"generating values: {json.dumps(gen, sort_keys=True)}",
        f"generating: {json_path.name}",
        f"choices: {choices_path.name}",
        _gng_summary(curve, N),
        f"{_stamp()}; wall time {wall:.1f} s",
    ]
    out.parent.mkdir(parents=True, exist_ok=True)
    save_curve(curve, out, comment="\n".join(lines))
    write_choices(data, choices_path)
    choices_path.write_text("".join("# " + ln + "\n" for ln in lines[:3])
                            + choices_path.read_text())
    _write_generating(json_path, args, {"probs": list(design.probs), "trials": T,
                                        "trials_per_cue": N},
                      cmd, gen, changes, out, choices_path)
    print(f"wrote {out}, {choices_path.name}, {json_path.name}: 4 cues x {N} presentations, "
          f"n={S}, {_gng_summary(curve, N)}, {wall:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
