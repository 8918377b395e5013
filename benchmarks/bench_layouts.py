#!/usr/bin/env python
"""Speed of a search round over many layouts (issue 22, item 2): 64 ZL parameter sets x 16
layouts x 4 repetitions x 150 trials x 400 moves in ONE batch (``MultiRaycastArena``; target
<= 90 s on two cores), on --threads threads (the compiled loop's moves,
zltorch/kernels/zl_loop_par.h), beside references in the same run:

* the same round on ONE thread (the serial loop; --ref-trials trials, so its agent-move rate
  is the comparison): the ratio is what the threads give;
* with --single, the same agents all in ``paper`` (a plain ``RaycastArena``): what several
  layouts cost.

    python benchmarks/bench_layouts.py                        # the paper-scale round (~1.5 min)
    python benchmarks/bench_layouts.py --trials 30            # shorter, extrapolated to 150
    python benchmarks/bench_layouts.py --ref-trials 0         # no one-thread reference

The layouts are the training rooms of docs/results.md ("The search over layouts"):
``paper,sparse:0-4,dense:0-4,corridors:0-4``. Sets are drawn from ``ZL_SPACE`` as in
bench_loop.py (seed --seed). Wall-clock and process CPU time (all threads). Prints; writes
nothing. On a machine shared with other work, the wall time measures the share it got: the CPU
time and the agent-move rates say what the code costs.
"""

from __future__ import annotations

import random
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_loop import sample  # noqa: E402

from zltorch import cli, kernels  # noqa: E402
from zltorch.arena import RaycastArena  # noqa: E402
from zltorch.cli import arg, size  # noqa: E402
from zltorch.search.evaluate import ZL_SPACE, Candidate, evaluate, params_from_values  # noqa: E402,E501
from zltorch.search.layouts import TrainingRooms  # noqa: E402


@dataclass
class Args:
    sets: int = arg(64, "parameter sets")
    reps: int = size("reps", 4, "per set and layout")
    layouts: str = arg("paper,sparse:0-4,dense:0-4,corridors:0-4", "training layouts")
    trials: int = size("trials", 150, "150: paper scale")
    moves: int = size("moves", 400)
    seed: int = size("seed", 0, "the sets and the simulation")
    threads: int = arg(2, "threads of the round (the loop's and torch's)")
    ref_trials: int = arg(30, "trials of the one-thread reference round (0: none)")
    single: bool = arg(False, "also the same agents in paper alone")


def run(cands, reps, arena, a: Args, threads: int, trials: int) -> dict:
    """One round on ``threads`` threads: wall and CPU seconds, loop moves, agent-moves."""
    old = kernels.set_kernel_options(threads=threads)
    torch.set_num_threads(threads)
    try:
        t0, c0 = time.perf_counter(), time.process_time()
        rec, _, n_loop, _, _ = evaluate(cands, reps, trials, a.moves, arena, seed=a.seed)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    finally:
        kernels.set_kernel_options(threads=old["threads"])
    am = sum(int(r.moves.sum()) for r in rec.values())
    return {"wall": wall, "cpu": cpu, "loop": n_loop, "am": am, "rate": am / wall,
            "cpu_rate": am / cpu, "rec": rec}


def parse_args(argv=None) -> Args:
    """The checked arguments (exit 2 with a one-line message for bad input)."""
    return cli.parse(Args, argv, __doc__, prog="benchmarks/bench_layouts.py")


def main(argv=None) -> None:
    a = parse_args(argv)
    rng = random.Random(a.seed)
    cands = [Candidate(f"c{i}", "zl", params_from_values("zl", sample(ZL_SPACE, rng)))
             for i in range(a.sets)]
    t0 = time.perf_counter()
    rooms = TrainingRooms(a.layouts)
    arena = rooms.arena(a.reps)
    build = time.perf_counter() - t0
    L = rooms.n
    print(f"{a.sets} sets x {L} layouts x {a.reps} reps = {a.sets * L * a.reps} agents, "
          f"{a.trials} trials x {a.moves} moves; layouts built in {build:.1f} s "
          f"(arena backend {arena.backend})")
    scale = 150 / a.trials
    r = run(cands, L * a.reps, arena, a, a.threads, a.trials)
    note = (f" (x{scale:g} -> {r['wall'] * scale:.0f} s at 150 trials, extrapolated)"
            if scale != 1 else "")
    print(f"multi-layout round, {a.threads} thread(s): {r['wall']:.1f} s wall{note}, "
          f"{r['cpu']:.1f} s CPU, {r['loop']} loop moves, {r['am']} agent-moves, "
          f"{r['rate']:.3g} agent-moves/s; target <= 90 s at 150 trials")
    if a.ref_trials > 0:
        ref = run(cands, L * a.reps, arena, a, 1, a.ref_trials)
        if a.ref_trials == a.trials:      # the same round: the threads change no number
            same = all(torch.equal(r["rec"][n].moves, ref["rec"][n].moves) for n in r["rec"])
            print(f"records of the {a.threads}-thread and one-thread rounds equal: {same}")
        print(f"one-thread reference ({a.ref_trials} trials): {ref['wall']:.1f} s wall, "
              f"{ref['cpu']:.1f} s CPU, {ref['rate']:.3g} agent-moves/s; agent-move rate "
              f"{a.threads} threads / one thread = {r['rate'] / ref['rate']:.2f} "
              f"(CPU per agent-move: {ref['cpu_rate'] / r['cpu_rate']:.2f}x the one thread's)")
    if a.single:
        s1 = run(cands, L * a.reps, RaycastArena(), a, a.threads, a.trials)
        print(f"same agents, paper only: {s1['wall']:.1f} s, {s1['loop']} loop moves, "
              f"{s1['rate']:.3g} agent-moves/s; agent-move rate multi / single = "
              f"{r['rate'] / s1['rate']:.2f}")


if __name__ == "__main__":
    main()
