#!/usr/bin/env python
"""Regenerate a reference learning curve from zltorch's OWN simulation, with its provenance.

The curves in fitting/references/ are NOT data from Gutnisky & Zanutto (2004): they are what this
project's experiment engine (zltorch.experiment.run_agents, ZL agent) produces at stated parameters
(Table 3 and §4.3 as coded in zltorch.params.ZLParams, unless --set changes some) and seed.  They
exist so that the fitting code has a target whose true parameters are known: fitting one should
find parameters that reproduce it (parameter recovery), and a user can swap in a curve of their own.

    python fitting/make_reference.py                       # the shipped default reference
    python fitting/make_reference.py --reps 50 --trials 150 --moves 400 --out my_ref.csv   # paper scale (slow)
    python fitting/make_reference.py --set mu=0.5 --set trace_reset=trial --out ref_mu05.csv

The file (format: docs/fitting_data.md) starts with '#' provenance lines; tune.py reads the
'# moves:' and '# arena:' lines to simulate at the reference's own conditions.
"""

import json
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from zltorch import cli
from zltorch.cli import arg

ROOT = Path(__file__).resolve().parent.parent


def _parse_set(items):
    out = {}
    for it in items:
        if "=" not in it:
            raise ValueError(f"--set {it!r}: expected name=value")
        k, v = it.split("=", 1)
        try:
            out[k] = int(v) if v.lstrip("-").isdigit() and k in ("move_steps", "cs_steps",
                                                                 "response_steps", "us_steps",
                                                                 "explore_noise_step",
                                                                 "random_response_trials") \
                else float(v)
        except ValueError:
            out[k] = v          # an option such as trace_reset=trial
    return out


def default_name(arena: str, reps: int, trials: int, moves: int, seed: int, changes: dict) -> str:
    tag = "table3" if not changes else "custom"
    return f"zl_{tag}_{Path(arena).stem}_r{reps}_t{trials}_m{moves}_seed{seed}.csv"


@dataclass
class Args:
    reps: int = arg(20, "repetitions = n of the curve")
    trials: int = arg(40, "trials")
    moves: int = arg(12, "moves per trial (the paper's 400 is far too slow to fit here)")
    arena: str = arg("paper", "raycast layout name/path or 'grid'")
    seed: int = arg(0, "simulation seed")
    set: tuple = arg((), "change a ZLParams field from its Table 3 / default value (repeatable)",
                     action="append", metavar="NAME=VALUE")
    out: str | None = arg(None, "output CSV (default: fitting/references/<name from the "
                          "settings>.csv)", show_default=False)


def parse_args(argv=None) -> Args:
    """The arguments; creates nothing (:func:`main` checks the --set values)."""
    return cli.parse(Args, argv, __doc__)


def main(argv=None) -> int:
    args = parse_args(argv)

    import torch

    import zltorch
    from zltorch.arena import make_arena
    from zltorch.experiment import run_agents
    from zltorch.fit.curves import LearningCurve, save_curve
    from zltorch.params import ZLParams

    try:
        changes = _parse_set(args.set)
        params = ZLParams().replace(**changes)
        arena = make_arena(args.arena)
    except (ValueError, TypeError) as e:
        print(f"make_reference.py: error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else ROOT / "fitting" / "references" / default_name(
        args.arena, args.reps, args.trials, args.moves, args.seed, changes)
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
         f"--arena {args.arena}", f"--seed {args.seed}"] + [f"--set {s}" for s in args.set])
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
        "params: ZLParams() = Table 3 + §4.3 exploration + default readings"
        + (f", changed: {json.dumps(changes)}" if changes else " (trace_reset=move), unchanged"),
        f"zl_params: {json.dumps(params.to_dict(), sort_keys=True)}",
        f"mean forward fraction: {ff:.3f}; last-10-trial no-collision proportion: "
        f"{float(rec.success[:, -10:].float().mean()):.3f}",
        f"date: {time.strftime('%Y-%m-%d')}; zltorch {zltorch.__version__}, torch {torch.__version__}, "
        f"python {platform.python_version()}; wall time {wall:.0f} s",
    ])
    out.parent.mkdir(parents=True, exist_ok=True)
    save_curve(curve, out, comment=comment)
    print(f"wrote {out}: {T} trials, n={args.reps}, mean proportion {succ.mean() / args.reps:.3f}, "
          f"{wall:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
