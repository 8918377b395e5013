#!/usr/bin/env python
"""Speed of the experiment loop (issue 9 item 7): the whole move against the fused ZL kernel
alone, a paper-scale search round, and the default ``experiments/avoid.py``, in one run.

    python benchmarks/bench_loop.py                       # everything (~1-2 min on an idle core)
    python benchmarks/bench_loop.py --round-trials 30     # a shorter round, extrapolated
    python benchmarks/bench_loop.py --torch-loop          # also the torch loop (compiled=False)

Sections:

1. agent-moves/s (x 60 for agent-steps/s) of the fused ZL kernel alone at B agents (random
   numbers drawn beforehand, as in bench_kernel.py), and of the whole experiment loop
   (``simulate``: draws, CS coding, us_if, move, arena, counters, trial ends) for B paper ZL
   agents x --trials x 400 moves on the paper's arena: "batched" without compaction (B agents in
   every loop move, the issue's "ms per batched move of 200 agents"; the ratio to the kernel is
   the issue's target, >= 0.5), and "as run" with the default compaction, counting only the
   moves the agents make.  With --torch-loop, the same with ``compiled=False`` (the torch
   reference) beside it.
2. one paper-scale search round: ``controller_search.evaluate`` of 64 ZL parameter sets drawn
   from ``ZL_SPACE`` (uniform / log-uniform numbers, uniform readings; grouped by reading options
   as the search does) x 8 repetitions x 150 trials x 400 moves (target <= 60 s); with
   --round-trials < 150 the time is also extrapolated to 150 trials (stated as such).
3. the wall time of ``python experiments/avoid.py --no-progress`` (default run; target <= 10 s),
   with the loop's own wall time from its summary.json, and the share of the wall time spent
   outside the simulation (start-up, statistics, figures; target <= 25 %, issue 18 item 6).

Timings are wall-clock with torch and the kernel on --threads threads (default 1); the kernel
rate is the best of --repeat runs.  Other load changes absolute times: compare the ratios
measured in the same run.  Prints its report; writes no file (section 3's avoid.py run writes
into a temporary folder, removed at the end).
"""

from __future__ import annotations

import json
import math
import os
import random
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from zltorch import (  # noqa: E402
    ZLParams,
    cli,
    draw_move_random,
    initial_state,
    loop,  # noqa: E402
)
from zltorch.agents.controllers import make_controller  # noqa: E402
from zltorch.arena.raycast import RaycastArena  # noqa: E402
from zltorch.cli import arg, size  # noqa: E402
from zltorch.experiment import simulate  # noqa: E402
from zltorch.kernels import set_kernel_options  # noqa: E402
from zltorch.move import _fused_move as run_move_fused  # noqa: E402
from zltorch.search.evaluate import ZL_SPACE, Candidate, evaluate, params_from_values  # noqa: E402


def kernel_rate(B: int, repeat: int) -> float:
    """Agent-moves/s of run_move_fused alone (pre-drawn random numbers, CS on, no US)."""
    p = ZLParams()
    g = torch.Generator().manual_seed(0)
    st = initial_state(B, 4, 3, p)
    cs = torch.zeros(B, 4)
    cs[:, 3] = p.cx_intensity
    cs[:, 0] = p.cs_intensity
    us_if = torch.zeros(B, 3)
    rand = draw_move_random(p, B, 3, 0.4, g)
    best = math.inf
    for _ in range(repeat):
        n, t0 = 0, time.perf_counter()
        while True:
            st = run_move_fused(p, st, cs, us_if, rand).state
            n += 1
            el = time.perf_counter() - t0
            if el > 0.3:
                break
        best = min(best, el / n)
    return B / best


def loop_rate(B: int, trials: int, moves: int, compiled, compact: float = 0.75
              ) -> tuple[float, float, int]:
    """(agent-moves/s, wall s, loop moves) of the experiment loop for B paper ZL agents.

    compact = 0: the batch is never compacted, every loop move is a batched move of B agents,
    and the rate counts B per loop move (the issue's "ms per batched move of 200 agents");
    else the rate counts the moves the agents make (rec.moves summed: finished agents waiting
    for the compaction cost time and count nothing)."""
    arena = RaycastArena()
    ctrl = make_controller(["zl"] * B, ZLParams())
    g = torch.Generator().manual_seed(0)
    t0 = time.perf_counter()
    rec, _, n_loop = simulate(arena, [(ctrl, B)], trials, moves, g, compiled=compiled,
                              compact=compact)
    wall = time.perf_counter() - t0
    done = B * n_loop if compact == 0 else float(rec.moves.sum())
    return done / wall, wall, n_loop


def sample(space, rng: random.Random) -> dict:
    v = {}
    for d in space:
        if d.choices:
            v[d.field] = rng.choice(d.choices)
        else:
            x = (math.exp(rng.uniform(math.log(d.low), math.log(d.high))) if d.log
                 else rng.uniform(d.low, d.high))
            v[d.field] = d.to_value(x)
    return v


def search_round(n_sets: int, reps: int, trials: int, moves: int, seed: int) -> dict:
    rng = random.Random(seed)
    cands = [Candidate(f"c{i}", "zl", params_from_values("zl", sample(ZL_SPACE, rng)))
             for i in range(n_sets)]
    from zltorch.search.evaluate import option_key, run_options
    n_groups = len({option_key(run_options(c.params)) for c in cands})
    t0 = time.perf_counter()
    rec, _, n_loop, _, _ = evaluate(cands, reps, trials, moves, RaycastArena(), seed=seed)
    wall = time.perf_counter() - t0
    agent_moves = sum(int(r.moves.sum()) for r in rec.values())
    return {"wall_s": wall, "loop_moves": n_loop, "zl_controllers": n_groups,
            "agent_moves": agent_moves}


def avoid_wall() -> tuple[float, float]:
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        t0 = time.perf_counter()
        subprocess.run([sys.executable, str(ROOT / "experiments" / "avoid.py"), "--out", tmp,
                        "--no-progress"], check=True, env=env, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        loop_wall = json.loads((Path(tmp) / "summary.json").read_text())["wall_time_s"]
    return wall, loop_wall


@dataclass
class Args:
    agents: int = arg(200, "B of section 1")
    trials: int = size("trials", 150, "of the section-1 loop")
    moves: int = size("moves", 400)
    round_trials: int = arg(150, "trials of the search round")
    repeat: int = arg(5, "best of REPEAT kernel timings")
    threads: int = arg(1, "torch and kernel threads")
    torch_loop: bool = arg(False, "also time the torch loop (compiled=False) in sections 1 and 2")
    skip_round: bool = arg(False, "skip section 2 (the search round)")
    skip_avoid: bool = arg(False, "skip section 3 (the avoid.py run)")


def parse_args(argv=None) -> Args:
    """The arguments; creates nothing."""
    return cli.parse(Args, argv, __doc__, prog="benchmarks/bench_loop.py")


def main(argv=None) -> None:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    set_kernel_options(threads=args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s); compiled loop "
          f"available: {loop.loop_available()}")
    section_loop(args)
    if not args.skip_round:
        section_round(args)
    if not args.skip_avoid:
        section_avoid()


def section_loop(args: Args) -> None:
    """1. The whole move (the loop) against the fused kernel alone, batched and as run."""
    B = args.agents
    print(f"\n== 1. whole move vs fused kernel, B = {B} paper ZL agents, {args.trials} trials x "
          f"{args.moves} moves, paper arena ==")
    k = kernel_rate(B, args.repeat)
    print(f"fused kernel alone         {k:12.4g} agent-moves/s  ({k * 60:.4g} agent-steps/s, "
          f"{B / k * 1e3:.3f} ms per move of {B})")
    rows = [("compiled", None)] + ([("torch", False)] if args.torch_loop else [])
    for name, compiled in rows:
        rb, wb, nb = loop_rate(B, args.trials, args.moves, compiled, compact=0.0)
        print(f"{name} loop, batched     {rb:12.4g} agent-moves/s  ({B / rb * 1e3:.3f} ms per "
              f"batched move of {B}; {wb:.2f} s, {nb} loop moves, no compaction)")
        print(f"  ratio loop / kernel      {rb / k:12.3f}   (target >= 0.5)")
        r, wall, n_loop = loop_rate(B, args.trials, args.moves, compiled)
        print(f"{name} loop, as run      {r:12.4g} agent-moves/s made by the agents  "
              f"({wall:.2f} s, {n_loop} loop moves, compaction at 75%); ratio {r / k:.3f}")


def section_round(args: Args) -> None:
    """2. One round of the controller search (64 sets x 8 reps), compiled (and torch) loop."""
    T = args.round_trials
    print(f"\n== 2. search round: 64 ZL sets from ZL_SPACE x 8 reps x {T} trials x "
          f"{args.moves} moves ==")
    res = search_round(64, 8, T, args.moves, seed=0)
    print(f"evaluate: {res['wall_s']:.1f} s ({res['zl_controllers']} ZL controllers, "
          f"{res['loop_moves']} loop moves, {res['agent_moves']} agent-moves)")
    if T < 150:
        print(f"extrapolated to 150 trials (x {150 / T:.2f}, linear in trials): "
              f"{res['wall_s'] * 150 / T:.0f} s  (target <= 60 s)")
    else:
        print("target <= 60 s: " + ("MET" if res["wall_s"] <= 60 else "not met"))
    if args.torch_loop:
        import zltorch.search.evaluate as cs_mod
        orig = cs_mod.simulate
        cs_mod.simulate = lambda *a, **kw: orig(*a, compiled=False, **kw)
        try:
            old = search_round(64, 8, T, args.moves, seed=0)
        finally:
            cs_mod.simulate = orig
        print(f"torch loop: {old['wall_s']:.1f} s; compiled / torch "
              f"{old['wall_s'] / res['wall_s']:.2f}x")


def section_avoid() -> None:
    """3. The default avoid.py run, end to end."""
    print("\n== 3. python experiments/avoid.py --no-progress (default run) ==")
    wall, loop_wall = avoid_wall()
    rest = (wall - loop_wall) / wall
    print(f"wall {wall:.1f} s (the loop: {loop_wall:.1f} s; the rest: statistics, figures, "
          f"start-up); target <= 10 s: {'MET' if wall <= 10 else 'not met'}")
    print(f"everything but the simulation: {wall - loop_wall:.1f} s = {rest:.0%} of the wall "
          f"time; target <= 25 %: {'MET' if rest <= 0.25 else 'not met'}")


if __name__ == "__main__":
    main()
