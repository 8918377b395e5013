"""Arena speed (Gutnisky & Zanutto 2004, §4.2 arena): moves per second, and the ratio of the batched
raycast to the plain-loop reference raycast of tests/test_arena.py in the same run.

A "move" is what the experiment does per agent and move: ``outcomes`` (the US before the move),
then ``step`` (which senses at the new pose). Run: ``python benchmarks/bench_arena.py [--threads 1]``.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import time
from pathlib import Path

import torch

from zltorch.arena import GridArena, RaycastArena


def load_reference():
    path = Path(__file__).resolve().parents[1] / "tests" / "test_arena.py"
    spec = importlib.util.spec_from_file_location("test_arena_reference", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def moves_per_second(arena, n_agents: int, seconds: float = 1.0) -> float:
    g = torch.Generator().manual_seed(0)
    s = arena.reset(n_agents)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds or n < 3:
        out = arena.outcomes(s)
        a = torch.randint(0, 3, (n_agents,), generator=g)
        a = torch.where(out.gather(1, a[:, None])[:, 0], (a + 1) % 3, a)  # avoid some collisions
        _, col, s = arena.step(s, a)
        s = arena.reset(n_agents, state=s, where=col)
        n += 1
    return n * n_agents / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    ap.add_argument("--seconds", type=float, default=1.0, help="time per measurement")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    ref = load_reference()
    for name, arena in (("RaycastArena('paper')", RaycastArena()), ("GridArena('paper')", GridArena())):
        for b in (1, 50, 1024):
            print(f"{name:22s} B={b:5d}: {moves_per_second(arena, b, args.seconds):12,.0f} agent-moves/s")
    arena = RaycastArena()
    poses = ref.random_clear_poses(RaycastArena(dtype=torch.float64), 200, seed=0)
    state = arena.make_state(*zip(*poses))
    t0 = time.perf_counter()
    ref.reference_energy(arena, poses)
    t_ref = (time.perf_counter() - t0) / len(poses)
    for b in (1, 50, 1024):
        st = arena.make_state(*(torch.tensor(v).repeat(math.ceil(b / len(poses)))[:b] for v in zip(*poses)))
        arena.energy(st)
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < args.seconds / 2 or n < 3:
            arena.energy(st)
            n += 1
        t_fast = (time.perf_counter() - t0) / (n * b)
        print(f"raycast (sense) B={b:5d}: {1 / t_fast:12,.0f} poses/s, plain-loop reference {1 / t_ref:8,.0f} poses/s, ratio {t_ref / t_fast:8.1f}x")
    del state


if __name__ == "__main__":
    main()
