"""The reference curves of the choice tasks, with their provenance lines (fitting/make_reference.py
--from-choices and --task bandit|reversal|gng; the arena's own curves are the script's).

* :func:`curve_of_choices`: the success curve of a choice-data file (zltorch.fit.data.success:
  the best arm from the file's 'best' column or the subject's empirical win rates; go/no-go: the
  cue's correct action);
* :func:`simulated_reference`: a population of relaxed-ZL subjects simulated on the task
  (zltorch.fit.tuning.choice_scoring.simulate_successes), written as the curve, the choices
  (hBayesDM's format) and the generating values (JSON; tune.py reports the distance to them).

Every file names the command that made it in its '# command:' line; a file is replaced only if
that line names this command (zltorch.outputs.check_file_out)."""

from __future__ import annotations

import json
import platform
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from zltorch.outputs import check_file_out

__all__ = ["COMMAND", "ReferenceSpec", "split_set", "check_targets", "curve_of_choices",
           "simulated_reference"]

COMMAND = "fitting/make_reference.py"     # the '# command:' line of every file it writes


@dataclass(frozen=True)
class ReferenceSpec:
    """make_reference.py's settings of a choice-task reference (its options of the same names);
    ``references``: the folder of a curve whose --out is not given."""

    task: str
    references: Path
    out: Optional[str] = None
    from_choices: Optional[str] = None
    best_arm_from: str = "auto"
    probs: Optional[str] = None
    reversal_every: Optional[int] = None
    subjects: int = 20
    trials: Optional[int] = None
    seed: int = 0
    set: tuple = ()


def split_set(items) -> list[tuple[str, str]]:
    """--set NAME=VALUE items as (name, text) pairs; ValueError for an item without '='."""
    pairs = []
    for it in items:
        if "=" not in it:
            raise ValueError(f"--set {it!r}: expected name=value")
        k, v = it.split("=", 1)
        pairs.append((k.strip(), v))
    return pairs


def check_targets(*paths: Path) -> None:
    """Each file this run will write: new, or one this command wrote (its '# command:' line or
    JSON "command"); OutputRefused (a ValueError) otherwise, before the simulation."""
    for path in paths:
        check_file_out(path, COMMAND)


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


def curve_of_choices(spec: ReferenceSpec) -> str:
    """--from-choices DATA: the success curve of a choice-data file; returns the line to print
    (ValueError, one line, for bad input)."""
    from zltorch.fit.data.choices import load_choices
    from zltorch.fit.data.curves import save_curve
    from zltorch.fit.data.success import (
        empirical_best_arm,
        parse_probs,
        read_best_column,
        success_curve,
    )

    task = "bandit" if spec.task == "arena" else spec.task
    data_path = Path(spec.from_choices)
    data = load_choices(data_path)
    if data.task == "gng" or task == "gng":
        _check_design_given(spec, data_path, "gng")
        return _from_gng_choices(spec, data, data_path, parse_probs(spec.probs, n_min=1))
    best = None if spec.best_arm_from == "empirical" else read_best_column(data_path, data)
    if best is None and spec.best_arm_from == "column":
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
    _check_design_given(spec, data_path, task)
    probs = parse_probs(spec.probs, n_min=2)
    curve = success_curve(data, best)
    out = Path(spec.out) if spec.out else spec.references / (
        f"choices_{data_path.stem}.csv")
    cmd = f"python fitting/make_reference.py --from-choices {data_path}" + (
        f" --task {task}" if task != "bandit" else "") + (
        f" --probs {spec.probs}" if spec.probs else "") + (
        f" --reversal-every {spec.reversal_every}" if spec.reversal_every else "") + (
        f" --best-arm-from {spec.best_arm_from}" if spec.best_arm_from != "auto" else "")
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
    if spec.reversal_every:
        lines.append(f"reversal every: {spec.reversal_every}")
    lines.append(_stamp())
    check_targets(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_curve(curve, out, comment="\n".join(lines))
    return f"wrote {out}: {len(curve)} rows, {data.n_subjects} subjects, {_summary(curve)}"


def _check_design_given(spec: ReferenceSpec, data_path: Path, task: str) -> None:
    """ValueError unless the options that tune.py needs to simulate the curve's task are given:
    it reads them back from the curve's '# probs:' (and '# reversal every:') lines."""
    what = ("--probs P, the probability of the better outcome after the cue's correct action "
            "(e.g. 0.8)" if task == "gng" else
            "--probs P1,P2, the reward probability of each arm (e.g. 0.7,0.3)")
    if spec.probs is None:
        raise ValueError(f"{data_path}: give {what}: tune.py simulates the task from the curve's "
                         f"'# probs:' line, and a choice file does not record it")
    if task == "reversal" and spec.reversal_every is None:
        raise ValueError(f"{data_path}: reversal data need --reversal-every N (the arms swap "
                         f"every N trials): tune.py simulates the schedule from it")


def _from_gng_choices(spec: ReferenceSpec, data, data_path: Path, probs) -> str:
    """--from-choices on go/no-go data: the cue-major success curve (zltorch.fit.data.success)."""
    from zltorch.fit.data.curves import save_curve
    from zltorch.fit.data.success import gng_success_curve

    if data.task != "gng":
        raise ValueError(f"{data_path}: --task gng, but the file is {data.task} data (no "
                         f"'keyPressed' column)")
    curve = gng_success_curve(data)
    N = (int(curve.trials.max()) + 1) // 4
    out = Path(spec.out) if spec.out else spec.references / (
        f"choices_{data_path.stem}.csv")
    lines = [f"source: go/no-go choice data {data_path.name} ({data.n_subjects} subjects, up to "
             f"{N} presentations per cue)",
             "metric: successes = subjects whose k-th presentation of cue c got the cue's correct "
             "action (go to win / go to avoid: go; the no-go cues: no-go), n = subjects with that "
             f"presentation; row c * {N} + k (cue-major, hBayesDM's cue order)",
             f"command: python fitting/make_reference.py --from-choices {data_path}"
             + (f" --probs {spec.probs}" if spec.probs else ""),
             "task: gng", f"trials per cue: {N}"]
    if probs:
        lines.append(f"probs: {probs[0]:g}")
    lines.append(_stamp())
    check_targets(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_curve(curve, out, comment="\n".join(lines))
    return (f"wrote {out}: {len(curve)} rows (4 cues x {N}), {data.n_subjects} subjects, "
            f"{_gng_summary(curve, N)}")


def _gng_summary(curve, N: int) -> str:
    """First-10 and last-10 presentation proportions, over the four cues."""
    k, n, t = curve.successes, curve.n, curve.trials % N
    first, last = t < min(10, N), t >= max(N - 10, 0)
    return (f"first-10-presentation proportion {k[first].sum() / n[first].sum():.3f}, "
            f"last-10 {k[last].sum() / n[last].sum():.3f}")


def _choice_set(items) -> dict:
    """--set NAME=VALUE of the choice model: the temperature, lapse or a ZLParams field."""
    out = {}
    for k, v in split_set(items):
        try:
            out[k] = float(v)
        except ValueError:
            raise ValueError(f"--set {k}={v}: the value must be a number") from None
    return out


def simulated_reference(spec: ReferenceSpec) -> str:
    """--task bandit|reversal|gng: simulate relaxed-ZL subjects, write the curve, the choices and
    the generating values; returns the line to print (ValueError, one line, for bad input)."""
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

    gng = spec.task == "gng"
    space = GNG_TASK_SPACE if gng else CHOICE_TASK_SPACE
    trials = spec.trials or (240 if gng else 100)
    default_probs = "0.8" if gng else "0.8,0.2"
    try:
        probs = parse_probs(spec.probs or default_probs, n_min=1 if gng else 2)
        design = ChoiceDesign(spec.task, probs, trials, spec.reversal_every)
        changes = _choice_set(spec.set)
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
        check_targets(*_simulated_paths(_simulated_curve(spec, design, changes)))
    except TypeError as e:
        raise ValueError(str(e)) from None
    gen = {d.field: (changes.get(d.field, d.default) if d.field in space.extra
                     else float(getattr(base, d.field))) for d in space}
    gen.update(changes)
    S = spec.subjects
    values = {k: torch.full((S,), float(v), dtype=torch.float64) for k, v in gen.items()}
    t0 = time.perf_counter()
    data, _ = simulate_successes(values, design, spec.seed)
    wall = time.perf_counter() - t0
    if gng:
        curve = gng_success_curve(data)
        return _write_gng_simulated(spec, data, curve, design, gen, changes, wall)
    best = design.best_arm()[None, :].expand(S, trials)
    curve = success_curve(data, best)
    out, choices_path, json_path = _simulated_paths(_simulated_curve(spec, design, changes))
    cmd = " ".join([f"python fitting/make_reference.py --task {spec.task}",
                    f"--probs {spec.probs or '0.8,0.2'}"]
                   + ([f"--reversal-every {spec.reversal_every}"] if spec.reversal_every else [])
                   + [f"--subjects {S}", f"--trials {trials}", f"--seed {spec.seed}"]
                   + [f"--set {x}" for x in spec.set])
    lines = [
        "source: SIMULATED by zltorch (relaxed-ZL subjects, zltorch.fit.models.zl.likelihood."
        "simulate_zl_bandit), not anyone's data",
        "metric: successes = subjects that chose the best arm (highest reward probability) on "
        "the trial, n = subjects",
        f"command: {cmd}",
        *design.meta_lines(),
        f"subjects: {S}",
        f"seed: {spec.seed}",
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
    _write_generating(json_path, spec, {"probs": list(probs), "trials": trials,
                                        "reversal_every": spec.reversal_every},
                      cmd, gen, changes, out, choices_path)
    return (f"wrote {out}, {choices_path.name}, {json_path.name}: {trials} trials, n={S}, "
            f"{_summary(curve)}, {wall:.1f} s")


def _simulated_curve(spec: ReferenceSpec, design, changes: dict) -> Path:
    """The curve file of a simulated choice task: --out, or its name from the settings."""
    if spec.out:
        return Path(spec.out)
    tag = "".join(f"_{k}{v:g}" for k, v in changes.items())
    S, T = spec.subjects, design.trials
    if spec.task == "gng":
        name = f"zl_gng_p{design.probs[0]:g}{tag}_s{S}_t{T}_seed{spec.seed}.csv"
    else:
        p_tag = "-".join(f"{p:g}" for p in design.probs)
        rev = f"_rev{spec.reversal_every}" if spec.reversal_every else ""
        name = f"zl_{spec.task}_p{p_tag}{rev}{tag}_s{S}_t{T}_seed{spec.seed}.csv"
    return spec.references / name


def _simulated_paths(curve: Path) -> tuple[Path, Path, Path]:
    """(curve CSV, choices TXT, generating JSON) of a simulated choice task."""
    return curve, curve.with_name(curve.stem + "_choices.txt"), curve.with_suffix(".json")


def _write_generating(path: Path, spec: ReferenceSpec, design: dict, cmd: str, gen: dict,
                      changes: dict, curve: Path, choices: Path) -> None:
    """The JSON of a simulated reference's generating parameters (tune.py reads its values)."""
    path.write_text(json.dumps({
        "format": "zltorch-generating/1", "task": spec.task, "design": design,
        "subjects": spec.subjects, "seed": spec.seed, "command": cmd, "base": "FITTING_BASE",
        "values": gen, "changed": changes, "curve": curve.name, "choices": choices.name},
        indent=2) + "\n")


def _write_gng_simulated(spec: ReferenceSpec, data, curve, design, gen: dict, changes: dict,
                         wall: float) -> str:
    """--task gng: the curve, the choices in hBayesDM's gng format, the generating JSON."""
    from zltorch.fit.data.curves import save_curve
    from zltorch.fit.data.designs import GngDesign, write_choices

    S, T, N = data.n_subjects, design.trials, design.trials // 4
    out, choices_path, json_path = _simulated_paths(_simulated_curve(spec, design, changes))
    cmd = " ".join([f"python fitting/make_reference.py --task gng --probs {design.probs[0]:g}",
                    f"--subjects {S}", f"--trials {T}", f"--seed {spec.seed}"]
                   + [f"--set {x}" for x in spec.set])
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
        f"seed: {spec.seed}",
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
    _write_generating(json_path, spec, {"probs": list(design.probs), "trials": T,
                                        "trials_per_cue": N},
                      cmd, gen, changes, out, choices_path)
    return (f"wrote {out}, {choices_path.name}, {json_path.name}: 4 cues x {N} presentations, "
            f"n={S}, {_gng_summary(curve, N)}, {wall:.1f} s")
