#!/usr/bin/env python
"""Speed of a search round over many layouts (issue 22, item 2): 64 ZL parameter sets x 16
layouts x 4 repetitions x 150 trials x 400 moves in ONE batch (``MultiRaycastArena``; target
<= 90 s), beside the same 4,096 agents all in ``paper`` (a plain ``RaycastArena``) in the same
run: the ratio is what several layouts cost.

    python benchmarks/bench_layouts.py                        # the paper-scale round (~2-4 min)
    python benchmarks/bench_layouts.py --trials 30            # shorter, extrapolated to 150
    python benchmarks/bench_layouts.py --no-single            # the multi-layout round only

The layouts are the training rooms of docs/results.md ("The search over layouts"):
``paper,sparse:0-4,dense:0-4,corridors:0-4``. Sets are drawn from ``ZL_SPACE`` as in
bench_loop.py (seed --seed). Wall-clock, torch on --threads threads. Prints; writes nothing.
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

from zltorch import cli  # noqa: E402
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
    threads: int = arg(1, "torch threads")
    single: bool = arg(True, "also the same agents in paper alone (--no-single: skip)")


def run(cands, reps, arena, a: Args) -> tuple[float, int, int]:
    t0 = time.perf_counter()
    rec, _, n_loop, _, _ = evaluate(cands, reps, a.trials, a.moves, arena, seed=a.seed)
    return time.perf_counter() - t0, n_loop, sum(int(r.moves.sum()) for r in rec.values())


def parse_args(argv=None) -> Args:
    """The checked arguments (exit 2 with a one-line message for bad input)."""
    return cli.parse(Args, argv, __doc__, prog="benchmarks/bench_layouts.py")


def main(argv=None) -> None:
    a = parse_args(argv)
    torch.set_num_threads(a.threads)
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
    wall, n_loop, am = run(cands, L * a.reps, arena, a)
    note = (f" (x{scale:g} -> {wall * scale:.0f} s at 150 trials, extrapolated)"
            if scale != 1 else "")
    print(f"multi-layout round: {wall:.1f} s{note}, {n_loop} loop moves, "
          f"{am / wall:.3g} agent-moves/s; target <= 90 s at 150 trials")
    if a.single:
        w1, n1, am1 = run(cands, L * a.reps, RaycastArena(), a)
        print(f"same agents, paper only: {w1:.1f} s, {n1} loop moves, {am1 / w1:.3g} "
              f"agent-moves/s; agent-move rate multi / single = {(am / wall) / (am1 / w1):.2f}")


if __name__ == "__main__":
    main()
