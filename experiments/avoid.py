"""Obstacle avoidance: the experiment of Gutnisky & Zanutto (2004), §4.3-4.4, Figures 6-10.

The defaults are the paper's experiment: the raycast arena, 50 repetitions x 150 trials x 400 moves
of four agents (ZL on free-path CSs, 4-state and 32-state Q-learning, ZL on raw sensors), every
repetition from a naive agent, all in one batch. Writes into ``--out``:

  per_trial.csv        per agent and trial: proportion of repetitions with no collision (95 % CI),
                       proportion collision-free *and travelling*, mean moves, forward-move
                       fraction, distance, coverage cells
  fig9_proportion.png  Fig. 9: proportion vs trial (5-trial bins), with forward fraction and
                       coverage
  fig10_last30.png     Fig. 10: last 30 trials, 95 % intervals
  fig6/7/8_route_*.png Figs. 6-8: one collision-free route per agent (q32, q4, zl;
                       route_*.png others)
  summary.json         config, wall time, per-agent summaries, the §4.4 chi-square between every
                       pair of agents beside a per-repetition test (Mann-Whitney, permutation)

    python experiments/avoid.py                       # the paper's experiment
    python experiments/avoid.py --quick --out /tmp/q  # a small run that writes every file
    python experiments/avoid.py --arena grid --agents zl,q4 --reps 20
    python experiments/avoid.py --agents zl,zl_tuned,q4,q32 \
        --zl-params experiments/params/zl_tuned_paper_1.json

A tuned parameter set (a file of ``zltorch.paramfile``, e.g. written by ``fitting/search.py
--export-top``) runs under its own agent names beside the paper's agents: --zl-params FILE gives
``zl_tuned`` and ``zl_raw_tuned``, --q-params FILE gives ``q4_tuned`` and ``q32_tuned``. They are
labelled with the file's label, and summary.json records the file, its values and its provenance.
A file tuned in another arena is refused unless --allow-other-arena (a deliberate transfer test).

The files are written into a temporary folder beside ``--out`` (inside it, if it exists already)
and moved into ``--out`` only when the run has finished: a run that was interrupted (Ctrl-C: exit
status 130) or failed leaves no file behind that could be taken for a finished run's.
"""

from __future__ import annotations

import json
import math
import os
import sys
import threading
from dataclasses import dataclass, fields
from datetime import datetime
from pathlib import Path

import torch

from zltorch import cli, paramfile, stats
from zltorch.cli import arg, size
from zltorch.experiment import (
    PAPER_AGENTS,
    PRESETS,
    AgentSpec,
    ExperimentConfig,
    figures,
    per_trial_rows,
    run_experiment,
    spin_check,
    travelled,
    write_rows_csv,
)
from zltorch.params import ZLParams

LABELS = {"zl": "ZL (free-path CSs)", "zl_raw": "ZL (raw sensors)", "q4": "Q-learning, 4 states",
          "q32": "Q-learning, 32 states", "zl_never": "ZL, traces never reset",
          "zl_trial": "ZL, traces reset per trial", "zl_raw_never": "ZL raw, traces never reset",
          "zl_wmax3": "ZL, |W| <= 3 (reading R11 variant)",
          "zl_wfree": "ZL, W unbounded (reading R11 variant)"}
#: Agents that run a parameter file: name -> (kind, family, the Args field naming the file, label).
TUNED = {"zl_tuned": ("zl", "zl", "zl_params", "ZL tuned"),
         "zl_raw_tuned": ("zl_raw", "zl", "zl_params", "ZL raw tuned"),
         "q4_tuned": ("q4", "q", "q_params", "Q-learning, 4 states, tuned"),
         "q32_tuned": ("q32", "q", "q_params", "Q-learning, 32 states, tuned")}


@dataclass
class Args:
    arena: str = arg("raycast",
                     "arena: raycast (continuous, §4.2) or grid", choices=("raycast", "grid"))
    layout: str = arg("", "layout name or file (\"\" = the arena's default)")
    agents: str = arg(",".join(PAPER_AGENTS),
                      "comma-separated agents (zl, zl_raw, q4, q32, zl_never, zl_trial, "
                      "zl_raw_never, zl_wmax3, zl_wfree; zl_tuned, zl_raw_tuned with --zl-params;"
                      " q4_tuned, q32_tuned with --q-params)")
    zl_params: str = arg("",
                         "ZL parameter file (JSON/TOML, zltorch.paramfile) run as zl_tuned / "
                         "zl_raw_tuned", input="text")
    q_params: str = arg("", "Q-learning parameter file (JSON/TOML) run as q4_tuned / q32_tuned",
                        input="text")
    allow_other_arena: bool = arg(False,
                                  "accept a parameter file tuned in another arena (a transfer "
                                  "test)")
    reps: int = size("reps", 50, "§4.3: 50")
    trials: int = size("trials", 150, "§4.3: 150")
    moves: int = size("moves", 400, "§4.3: 400")
    seed: int = size("seed", 0)
    out: str = arg("", "output folder (\"\" = a new folder under results/)", output="folder")
    quick: bool = arg(False, "a small run (3 reps x 12 trials x 40 moves) that writes every file; "
                      "sizes given explicitly win")
    trace_reset: str = arg("move",
                           "ZL reading of the trace reset for"
                           " zl/zl_raw: move, trial or never", choices=("move", "trial", "never"))
    step_length: float = arg(0.0,
                             "raycast arena: forward step in cm (not in the paper; 0 = the "
                             "arena's default)")
    last: int = size("last", 30, "compared in Fig. 10 and the tests; §4.4: 30")
    bin: int = arg(5, "trials per mark in Fig. 9 (§4.4: 5)")
    travel_cells: int = size("travel_cells", 10)
    route_reps: int = arg(10, "repetitions per agent whose routes are recorded for Figs. 6-8")
    backend: str = arg("auto",
                       "ZL move backend: auto, torch or fused", choices=("auto", "torch", "fused"))
    threads: int = arg(1, "torch CPU threads")
    n_perm: int = arg(10000, "permutations of the per-repetition test")
    progress: bool = arg(True, "show a progress bar (--no-progress to hide it)")


def _check(args: Args) -> None:
    """Bad input: ValueError with a one-line message (exit status 2, argparse's convention).
    Then --quick's sizes, the agents' list without blanks and the default --out folder's name."""
    for name in ("bin", "route_reps", "threads", "n_perm"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be a positive integer, "
                             f"got {getattr(args, name)}")
    if not (math.isfinite(args.step_length) and args.step_length >= 0):
        raise ValueError(f"--step-length must be a positive number (or 0 for the arena's "
                         f"default), got {args.step_length}")
    if args.arena == "grid" and args.step_length > 0:
        raise ValueError("--step-length applies to the raycast arena only (a grid move is one "
                         "cell)")
    names = [a.strip() for a in args.agents.split(",") if a.strip()]
    bad = [a for a in names if a not in PRESETS and a not in TUNED]
    if not names or bad:
        raise ValueError(f"unknown agent(s) {bad or [args.agents]}; choose from "
                         f"{', '.join(sorted(PRESETS))}, {', '.join(TUNED)}")
    if len(set(names)) != len(names):
        raise ValueError(f"--agents lists an agent twice: {args.agents}")
    for n in names:
        if n in TUNED and not getattr(args, TUNED[n][2]):
            raise ValueError(f"agent {n!r} runs a tuned parameter set: give its file with "
                             f"--{TUNED[n][2].replace('_', '-')} FILE")
    for opt, agents in (("zl_params", "zl_tuned, zl_raw_tuned"),
                        ("q_params", "q4_tuned, q32_tuned")):
        if getattr(args, opt) and not any(TUNED[n][2] == opt for n in names if n in TUNED):
            raise ValueError(f"--{opt.replace('_', '-')} {getattr(args, opt)} is given but "
                             f"--agents names none of its agents ({agents})")
    if args.quick:
        cli.quick_sizes(args, {"reps": 3, "trials": 12, "moves": 40})
    cli.check_last(args)
    args.agents = ",".join(names)
    if not args.out:
        stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
        args.out = str(Path("results") / f"avoid-{args.arena}-{stamp}")


def _parser():
    return cli.parser(Args, __doc__, prog="avoid.py")


def parse_args(argv=None) -> Args:
    """The checked arguments; creates nothing (no folder, no arena: :func:`main` does that).
    Bad input: a message and exit status 2 (argparse's convention)."""
    return cli.parse(Args, argv, __doc__, prog="avoid.py", check=_check)


def prepare(args: Args) -> tuple:
    """What the run needs besides its arguments: (arena, parameter files, staging folder).
    Raises ValueError with the one-line message of a bad input."""
    try:
        arena = make_arena(args)
    except (ValueError, ImportError) as err:
        raise ValueError(f"cannot build the {args.arena} arena: {err}") from None
    try:
        args._paramfiles = load_paramfiles(args, args.agents.split(","))
    except paramfile.ParamFileError as err:
        raise ValueError(str(err)) from None
    try:                              # cli.staged: a folder of an earlier avoid.py run is
        staging = cli.staged(args.out, "avoid.py",    # replaced whole, anything else refused
                             inputs=[args.zl_params, args.q_params])
    except OSError as err:
        raise ValueError(f"cannot write to --out {args.out!r}: {err.strerror or err}") from None
    return arena, args._paramfiles, staging


def arena_id(args: Args) -> str:
    """The run's arena as parameter files name it: "raycast:<layout>" or "grid:<layout>" (the
    layout's file stem; "paper" by default), as ``fitting/search.py`` writes it."""
    return paramfile.arena_id(args.arena, args.layout)


def load_paramfiles(args: Args, names: list[str]) -> dict:
    """The parameter files of the tuned agents named in ``names``: {"zl_params": ParamFile, ...};
    raises ParamFileError (naming the file and the field) for a file that cannot be used here."""
    out = {}
    for opt, family in (("zl_params", "zl"), ("q_params", "q")):
        path = getattr(args, opt)
        if path and any(n in TUNED and TUNED[n][2] == opt for n in names):
            pf = paramfile.load(path, family)
            paramfile.check_arena(pf, arena_id(args), args.allow_other_arena)
            out[opt] = pf
    return out


def agent_specs(args: Args) -> tuple:
    """--agents as run_experiment takes them: preset names, and AgentSpecs for the tuned agents
    (every field of the file's set, so that --trace-reset does not change a tuned set)."""
    specs = []
    for n in args.agents.split(","):
        if n not in TUNED:
            specs.append(n)
            continue
        kind, family, opt, _ = TUNED[n]
        values = paramfile.params_dict(args._paramfiles[opt].params)
        specs.append(AgentSpec(n, kind, **{f"{family}_changes": values}))
    return tuple(specs)


def agent_labels(args: Args) -> dict:
    """LABELS, with each tuned agent labelled by its file's label, e.g. "ZL tuned
    (zl_tuned_paper_1)"."""
    labels = dict(LABELS)
    pfs = getattr(args, "_paramfiles", {})
    for n, (_, _, opt, text) in TUNED.items():
        if opt in pfs:
            labels[n] = f"{text} ({pfs[opt].label})"
    return labels


def _label(args: Args, name: str) -> str:
    return agent_labels(args).get(name, name)


def make_arena(args: Args):
    from zltorch.arena import make_arena as build
    kw = {"step_length": args.step_length} if args.step_length > 0 else {}
    return build(args.arena, args.layout, **kw)


def summarise(result, args: Args) -> dict:
    last = min(args.last, args.trials)
    seed = result.config.seed             # the permutation tests draw from the run's seed
    succ = {n: result.records[n].success.numpy() for n in result.names}
    trav = {n: travelled(result.records[n], args.travel_cells).numpy() for n in result.names}
    agents = {}
    for n in result.names:
        r = result.records[n]
        w = slice(args.trials - last, args.trials)
        agents[n] = {
            "label": _label(args, n),
            "last_p_no_collision": float(r.success[:, w].double().mean()),
            "last_p_travel_no_collision": float(trav[n][:, w].mean()),
            "last_mean_moves": float(r.moves[:, w].double().mean()),
            "last_forward_fraction": float(r.forward_fraction[:, w].mean()),
            "last_mean_distance": float(r.distance[:, w].mean()),
            "last_mean_cells": float(r.cells[:, w].double().mean()),
            "first30_p_no_collision": float(r.success[:, :min(30, args.trials)].double().mean()),
            "all_p_no_collision": float(r.success.double().mean()),
            "route": None if result.routes.get(n) is None else {
                "repetition": result.routes[n].repetition, "trial": result.routes[n].trial,
                "collided": result.routes[n].collided, "moves": result.routes[n].moves},
        }
        if n in TUNED:
            pf = args._paramfiles[TUNED[n][2]]
            agents[n]["paramfile"] = pf.describe()
            agents[n]["tuned_in"] = pf.arena
            agents[n]["run_arena"] = arena_id(args)
    return {
        "config": {k: getattr(args, k) for k in (f.name for f in fields(Args))},
        "arena": repr(result.config.arena),
        "arena_id": arena_id(args),
        "zl_params": result.config.zl_params.to_dict(),
        "q_params": {f.name: getattr(result.config.q_params, f.name)
                     for f in fields(result.config.q_params)},
        "wall_time_s": result.wall_time,
        "loop_moves": result.loop_moves,
        "torch_threads": torch.get_num_threads(),
        "last": last,
        "agents": agents,
        "tests": stats.pairwise_tests(succ, last=last, seed=seed, n_perm=args.n_perm),
        "tests_travel": stats.pairwise_tests(trav, last=last, seed=seed, n_perm=args.n_perm),
        "spin": spin_check(result.config.arena),
    }


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        arena, _, staging = prepare(args)
    except ValueError as err:
        _parser().error(str(err))
    out = Path(args.out)
    try:                                  # an unfinished run removes its staging folder
        with staging as tmp:
            torch.set_num_threads(args.threads)
            config = make_config(args, arena)  # --seed: every random number of the run
            print_header(args, arena, out)
            report_imports = import_report_modules()
            result = run_experiment(config, progress=args.progress)
            report_imports.join()
            summary = write_outputs(result, args, tmp)
    except KeyboardInterrupt:
        if args.progress:
            print(file=sys.stderr)        # end the progress bar's line first
        return cli.interrupted("avoid.py", f"nothing written to {out}")
    except cli.OutputRefused as err:
        return cli.fail("avoid.py", err)
    figures.print_table(summary, result.names)
    print(f"\nwrote {', '.join(summary['files'])} to {out}")
    return 0


def import_report_modules() -> threading.Thread:
    """Import what the statistics and the figures need (scipy.stats, matplotlib on Agg) in a
    thread that runs while the simulation does: the simulation spends its time in the compiled
    loop, which releases the GIL, so on a second core these imports (a third of the
    non-simulation time) cost no wall time. Join it before the report."""
    def work():
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.patches  # noqa: F401
        import matplotlib.pyplot  # noqa: F401
        import scipy.stats  # noqa: F401

    thread = threading.Thread(target=work, name="avoid-report-imports", daemon=True)
    thread.start()
    return thread


def make_config(args: Args, arena) -> ExperimentConfig:
    """The experiment: --agents on ``arena``, R x T x M, ZL with --trace-reset, seeded by --seed."""
    zl = ZLParams(trace_reset=args.trace_reset)
    return ExperimentConfig(agents=agent_specs(args), reps=args.reps,
                            trials=args.trials, moves=args.moves, seed=args.seed, arena=arena,
                            zl_params=zl, backend=args.backend, route_reps=args.route_reps,
                            route_last=min(args.last, args.trials))


def print_header(args: Args, arena, out: Path) -> None:
    print(f"{arena!r}\n{args.reps} reps x {args.trials} trials x {args.moves} moves of "
          f"{args.agents}; ZL trace reset {args.trace_reset!r}; out {out}")
    for opt, pf in args._paramfiles.items():
        print(f"--{opt.replace('_', '-')} {pf.path}: {pf.label}, tuned in "
              f"{pf.arena or 'no stated arena'}")


def write_outputs(result, args: Args, staging: Path) -> dict:
    """Every file into ``staging`` (summary.json last); returns the summary, whose "files" names
    them."""
    spec = figures.FigureSpec(agent_labels(args), args.bin, args.travel_cells, args.arena)
    # The route figures (Figs. 6-8) and Fig. 9 need only the result: each in a child of its
    # own, beside the statistics and Fig. 10 here (together about half of the report's time).
    children = [figures.start_in_child(figures.plot_routes, result, spec, staging),
                figures.start_in_child(figures.plot_fig9, result, spec,
                                       staging / "fig9_proportion.png")]
    write_rows_csv(staging / "per_trial.csv", per_trial_rows(result, args.travel_cells))
    summary = summarise(result, args)
    summary["files"] = ["per_trial.csv", "fig9_proportion.png", "fig10_last30.png",
                        *(figures.route_file(n) for n in result.names), "summary.json"]
    figures.plot_fig10(result, summary, spec, staging / "fig10_last30.png")
    figures.finish_children(children)
    with open(staging / "summary.json", "w") as fh:
        json.dump(summary, fh, indent=1, default=float)
    return summary


def exit_now(status: int) -> None:
    """End the process with ``status`` without the interpreter's teardown of torch, scipy and
    matplotlib (0.8-1.1 s of the default run's wall time, after the last file is written):
    every file of the run is closed by then (staged, moved into --out), so only the standard
    streams are left to flush."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)


if __name__ == "__main__":
    try:
        status = main()
    except KeyboardInterrupt:                 # before main's own handler (e.g. while importing)
        print("avoid.py: interrupted", file=sys.stderr)
        status = 130
    exit_now(status)
