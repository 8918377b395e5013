#!/usr/bin/env python
"""Search controller parameters at paper scale: ZL (Table 3 numbers and the readings) or Q-learning
(its own parameters), scored on trials that end with no collision AND travel.

    python fitting/search.py --kind zl --storage sqlite:///results/search.db --rounds 16
    python fitting/search.py --kind q4 --storage postgresql://tuner@127.0.0.1:5432/zl --rounds 16
    python fitting/search.py --kind zl --storage ... --rounds 0 --export-top 5 \
        --out experiments/params

Each round asks Optuna for --batch sets, runs them with --reps repetitions each (in --seed-blocks
blocks, pruning the sets below the median after each block but the last) in one batched
simulation, and stores the scores. Several workers may run the same command on one storage (give
each its own --seed). --export-top N writes the top N sets as parameter files
(``zltorch.paramfile``: label, arena, every value, the study's size and the command), which
``experiments/avoid.py --zl-params FILE`` and ``experiments/validate.py`` take.
"""

from __future__ import annotations

import shlex
import sys
from dataclasses import dataclass, fields
from pathlib import Path

from zltorch import cli
from zltorch.cli import arg, size


@dataclass
class Args:
    kind: str = arg("zl",
                    "agent searched: zl, zl_raw, q4 or q32", choices=("zl", "zl_raw", "q4", "q32"))
    arena: str = arg("paper", "raycast layout name or JSON path, or grid")
    layouts: str = arg("",
                       "train on several layouts at once: comma-separated names, FAMILY:A-B for "
                       "generated rooms A..B (e.g. paper,random:0-15); the score is the mean over "
                       "them; overrides --arena")
    storage: str = arg("",
                       "Optuna storage URL (sqlite:///F.db, postgresql://user@host/db, "
                       "journal:PATH)")
    study_name: str = arg("", "study name (default: search-<kind>-<arena>)")
    rounds: int = arg(1, "rounds run by this invocation (0: only export)")
    batch: int = arg(64, "parameter sets per round, simulated in one batch")
    reps: int = size("reps", 8, "per set")
    seed_blocks: int = arg(2,
                           "blocks of repetitions; the median pruner acts after each but the last")
    trials: int = size("trials", 150, "§4.3: 150")
    moves: int = size("moves", 400, "§4.3: 400")
    last: int = size("last", 30, "Fig. 10: 30")
    travel_cells: int = size("travel_cells", 10)
    seed: int = size("seed", 0, "the sampler's and the simulations'; give each worker its own")
    export_top: int = arg(0, "write the top N sets as parameter files into --out")
    out: str = arg("", "folder for --export-top (default: results/search-<kind>)")
    threads: int = arg(1, "threads of torch and of the compiled loop's moves (2: both cores "
                       "for one worker)")
    progress: bool = arg(True, "progress bar over rounds (--no-progress: none)")


def _check(args: Args) -> None:
    if not args.storage:
        raise ValueError("--storage is required (e.g. sqlite:///results/search.db)")
    if args.export_top < 0:
        raise ValueError(f"--export-top {args.export_top}: expected >= 0")
    for name in ("rounds",):
        if getattr(args, name) < 0:
            raise ValueError(f"--{name} {getattr(args, name)}: expected >= 0")
    for name in ("batch", "seed_blocks"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} {getattr(args, name)}: expected >= 1")
    cli.check_last(args)
    for path in export_paths(args):          # before the search: no overwrite after hours
        cli.check_file_out(path, PROG, owned=_exported)


PROG = "fitting/search.py"


def export_stem(layouts: str, arena: str) -> str:
    """What the exported files are named after: "general" for a search over layouts, else the
    arena's layout stem ("paper")."""
    return "general" if layouts else Path(arena).stem


def export_paths(args) -> list[Path]:
    """The files --export-top N writes into --out (the top N sets, then the importances)."""
    if not args.export_top:
        return []
    out = Path(args.out or f"results/search-{args.kind}")
    stem = export_stem(args.layouts, args.arena)
    return ([out / f"{args.kind}_tuned_{stem}_{rank}.json"
             for rank in range(1, args.export_top + 1)]
            + [out / f"importance_{args.kind}_{stem}.json"])


def _exported(path: Path) -> bool:
    """An importance file of an earlier export (before they named their command: its study is a
    search study and its evaluator Optuna's)."""
    import json
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return (isinstance(doc, dict) and str(doc.get("study", "")).startswith("search-")
            and str(doc.get("evaluator", "")).startswith("optuna.importance."))


def parse_args(argv=None) -> Args:
    """The checked arguments; creates nothing. Bad input: a message and exit status 2."""
    return cli.parse(Args, argv, __doc__, prog="fitting/search.py", check=_check)


def export_top(study, cfg, n: int, out: Path, command: str) -> list[Path]:
    """The top ``n`` completed sets as labelled parameter files; returns their paths."""
    from optuna.trial import TrialState

    from zltorch import paramfile
    from zltorch.search.study import best_params
    n_complete = len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))
    arena = paramfile.arena_id("paper" if cfg.layouts else cfg.arena)
    paths = []
    for rank, (trial, params) in enumerate(best_params(study, cfg.family, n), start=1):
        label = f"{cfg.kind}_tuned_{export_stem(cfg.layouts, cfg.arena)}_{rank}"
        prov = {"command": command, "study": cfg.name, "trial": trial.number,
                "search_commands": sorted(v for k, v in study.user_attrs.items()
                                          if k.startswith("command:")),
                "tuning_score_travel": trial.value, "tuning_reps": trial.user_attrs.get("reps"),
                "tuning_travel_per_rep": trial.user_attrs.get("travel_per_rep"),
                "tuning_p_no_collision": trial.user_attrs.get("p_no_collision"),
                "tuning_travel_per_layout": trial.user_attrs.get("travel_per_layout"),
                "study_trials": len(study.trials), "study_complete": n_complete,
                "search": cfg.summary(), "note": "tuned set: not the paper's values"}
        paths.append(paramfile.save(out / f"{label}.json", cfg.family, params, label, arena, prov))
    paths.append(write_importance(study,
                                  out / f"importance_{cfg.kind}_"
                                  f"{export_stem(cfg.layouts, cfg.arena)}.json", command))
    return paths


def write_importance(study, path: Path, command: str = "") -> Path:
    """Optuna's PED-ANOVA importances of the searched dimensions (how much each dimension's
    distribution among the top trials differs from all trials; deterministic, no extra package),
    with the study's size; a study too small for them says why."""
    import json

    import optuna
    from optuna.trial import TrialState
    done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    doc = {"study": study.study_name, "complete": len(done),
           "evaluator": "optuna.importance.PedAnovaImportanceEvaluator (defaults)",
           "command": command}
    try:
        imp = optuna.importance.get_param_importances(
            study, evaluator=optuna.importance.PedAnovaImportanceEvaluator())
        doc["importance"] = {k: round(float(v), 4) for k, v in imp.items()}
    except (ValueError, RuntimeError) as e:     # too few trials, or a constant objective
        doc["importance"], doc["note"] = None, f"importances unavailable: {e}"
    path.write_text(json.dumps(doc, indent=1) + "\n")
    return path


def main(argv=None) -> int:
    args = parse_args(argv)
    import optuna
    import torch

    from zltorch.search.study import StorageError, run_search
    torch.set_num_threads(args.threads)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    cfg = make_config(args)               # --seed: the sampler's and every simulation's, there
    command = "python fitting/search.py " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    try:
        study, rounds = run_search(cfg, log=lambda m: print(m, flush=True))
        if args.rounds:      # the shipped parameter files name every command that searched
            record_command(study, command)
        out = Path(args.out or f"results/search-{args.kind}")
        for path in export_paths(args):      # again: nothing foreign arrived meanwhile
            cli.check_file_out(path, PROG, owned=_exported)
        written = export_top(study, cfg, args.export_top, out, command) if args.export_top else []
    except (StorageError, ValueError, OSError) as e:
        return cli.fail("search.py", e)
    except KeyboardInterrupt:
        return cli.interrupted("search.py", "completed sets are kept in the storage, rerun the "
                               "same command to resume")
    print_summary(study, rounds)
    for path in written:
        print(f"wrote {path}")
    return 0


def make_config(args: Args):
    """The study's SearchConfig: every field of it that Args has."""
    from zltorch.search.study import SearchConfig
    return SearchConfig(**{f.name: getattr(args, f.name) for f in fields(SearchConfig)
                           if hasattr(args, f.name)})


def record_command(study, command: str) -> None:
    """The command, under a key of this host and process, in the study's user attributes."""
    import os
    import socket
    study.set_user_attr(f"command:{socket.gethostname()}:{os.getpid()}", command)


def print_summary(study, rounds) -> None:
    from zltorch.search.study import top_trials
    done = sum(r.completed for r in rounds)
    pruned = sum(r.pruned for r in rounds)
    secs = sum(r.seconds for r in rounds)
    print(f"this run: {done} completed, {pruned} pruned in {secs:.0f} s; study: "
          f"{len(study.trials)} trials")
    for t in top_trials(study, 5):
        print(f"  trial {t.number:5d}: travel {t.value:.3f} over {t.user_attrs.get('reps')} reps, "
              f"no collision {t.user_attrs.get('p_no_collision')}, forward "
              f"{t.user_attrs.get('forward_fraction')}")


if __name__ == "__main__":
    sys.exit(main())
