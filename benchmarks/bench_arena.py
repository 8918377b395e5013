"""Arena speed (Gutnisky & Zanutto 2004, §4.2 arena): moves per second of both RaycastArena backends
(the C fast path, zltorch/kernels/arena.c, and the torch reference path) and of GridArena, the
ratio C / torch, and the ratio of each raycast (sense) to the plain-loop reference raycast of
zltorch/reference.py in the same run.

A "move" is what the experiment does per agent and move: ``outcomes`` (the US before the move),
then ``step`` (which senses at the new pose); "agent-moves/s" also includes drawing the actions and
the per-agent reset, "arena only" is ``outcomes`` + ``step(outcomes=...)`` per batched move.
Prints a table; writes no file. Run: ``python benchmarks/bench_arena.py [--threads 1]
[--seconds 1]``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import torch

from zltorch import cli, reference
from zltorch.arena import GridArena, RaycastArena
from zltorch.cli import arg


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


def arena_move_seconds(arena, n_agents: int, seconds: float = 1.0) -> float:
    """Seconds per batched move of ``outcomes`` + ``step(outcomes=...)`` alone, from poses reached
    by a short random walk (best of a few repeats)."""
    g = torch.Generator().manual_seed(1)
    s = arena.reset(n_agents)
    for _ in range(20):
        out = arena.outcomes(s)
        a = torch.randint(0, 3, (n_agents,), generator=g)
        a = torch.where(out.gather(1, a[:, None])[:, 0], (a + 1) % 3, a)
        _, col, s = arena.step(s, a, outcomes=out)
        s = arena.reset(n_agents, state=s, where=col)
    a = torch.randint(0, 3, (n_agents,), generator=g)
    best = math.inf
    for _ in range(3):
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds / 3 or n < 3:
            out = arena.outcomes(s)
            arena.step(s, a, outcomes=out)
            n += 1
        best = min(best, (time.perf_counter() - t0) / n)
    return best


def sense_seconds_per_pose(arena, poses, b: int, seconds: float) -> float:
    st = arena.make_state(*(torch.tensor(v).repeat(math.ceil(b / len(poses)))[:b]
                            for v in zip(*poses)))
    arena.sense(st)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds / 2 or n < 3:
        arena.sense(st)
        n += 1
    return (time.perf_counter() - t0) / (n * b)


@dataclass
class Args:
    threads: int = arg(1, "torch intra-op threads")
    seconds: float = arg(1.0, "time per measurement")


def parse_args(argv=None) -> Args:
    """The arguments; creates nothing."""
    return cli.parse(Args, argv, __doc__, prog="benchmarks/bench_arena.py")


def main(argv=None) -> None:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    sizes = (1, 50, 200, 1024)
    fast, slow, grid = RaycastArena(backend="auto"), RaycastArena(backend="torch"), GridArena()
    print(f"RaycastArena('paper') backend={fast.backend!r} (auto), torch threads={args.threads}")
    bench_moves(fast, slow, grid, sizes, args.seconds)
    bench_sense(fast, slow, sizes, args.seconds)


def bench_moves(fast, slow, grid, sizes, seconds: float) -> None:
    """Agent-moves per second, C vs torch vs the grid, and the arena's own share of a move."""
    print(f"{'':6s} {'agent-moves/s: C':>17s} {'torch':>10s} {'C/torch':>8s} {'GridArena':>11s}"
          f" | {'arena only, us/move: C':>23s} {'torch':>9s} {'C/torch':>8s}")
    for b in sizes:
        m_c, m_t = moves_per_second(fast, b, seconds), moves_per_second(slow, b, seconds)
        m_g = moves_per_second(grid, b, seconds)
        a_c = arena_move_seconds(fast, b, seconds)
        a_t = arena_move_seconds(slow, b, seconds)
        print(f"B={b:<4d} {m_c:17,.0f} {m_t:10,.0f} {m_c / m_t:7.1f}x {m_g:11,.0f}"
              f" | {a_c * 1e6:23,.1f} {a_t * 1e6:9,.1f} {a_t / a_c:7.1f}x")


def bench_sense(fast, slow, sizes, seconds: float) -> None:
    """Poses sensed per second, C and torch, against the plain-loop reference raycaster."""
    ref = reference
    poses = ref.random_clear_poses(RaycastArena(dtype=torch.float64, backend="torch"), 200, seed=0)
    t0 = time.perf_counter()
    ref.reference_energy(slow, poses)
    t_ref = (time.perf_counter() - t0) / len(poses)
    print(f"raycast (sense) poses/s; plain-loop reference {1 / t_ref:,.0f} poses/s")
    for b in sizes:
        t_c = sense_seconds_per_pose(fast, poses, b, seconds)
        t_t = sense_seconds_per_pose(slow, poses, b, seconds)
        print(f"raycast (sense) B={b:5d}: C {1 / t_c:12,.0f} ({t_ref / t_c:8.1f}x plain loop), "
              f"torch {1 / t_t:10,.0f} ({t_ref / t_t:7.1f}x plain loop), C/torch {t_t / t_c:6.1f}x")


if __name__ == "__main__":
    main()
