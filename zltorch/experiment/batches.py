"""Many controllers in one batch: the one copy of the slicing that run_experiment and the
controller search (zltorch.search.evaluate) share.

A *group* is one controller playing one or more *members* (an agent name, or a candidate
parameter set), each member ``reps`` consecutive agents of the controller, the groups one after
another in the batch.  :func:`run_groups` runs them all in one :func:`~.moves.simulate` call and
cuts the records back into one :class:`~.records.Records` (reps, trials) per member.  How the
members are grouped is the caller's: run_experiment gives every agent preset with its parameter
changes its own controller; the search stacks the candidates that share their reading options
into one controller with per-agent parameter tensors.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import torch

from .move_loop import simulate
from .records import Records

__all__ = ["BatchSpec", "GroupedRun", "run_groups"]


@dataclass(frozen=True)
class BatchSpec:
    """The size of one batched run: ``reps`` agents per member, ``trials`` x ``moves`` each; the
    ``seed`` of its one random stream; routes recorded for the first ``route_reps`` repetitions
    of each member, over the last ``route_last`` trials."""

    reps: int
    trials: int
    moves: int
    seed: int = 0
    route_reps: int = 0
    route_last: int = 30
    progress: bool = False


@dataclass
class GroupedRun:
    """records {member: Records (reps, trials)}; batch: the Records of every agent, in batch
    order; route: the route buffers and start state; loop_moves: moves run by the compiled
    loop; names_of, rep_of: each agent's member and repetition, in batch order."""

    records: dict[str, Records]
    batch: Records
    route: tuple
    loop_moves: int
    names_of: list[str]
    rep_of: list[int]


def run_groups(arena, groups: Sequence[tuple], spec: BatchSpec,
               route_members: Optional[Sequence[str]] = None) -> GroupedRun:
    """``groups``: (controller, member names) pairs, the controller's batch holding ``spec.reps``
    agents per member in that order. ``route_members``: the order in which the members' route
    agents are listed (default: batch order)."""
    reps = spec.reps
    start, first, names_of, rep_of, sims = 0, {}, [], [], []
    for ctrl, members in groups:
        for m in members:
            if m in first:
                raise ValueError(f"run_groups: member {m!r} is in two groups")
            first[m] = start
            start += reps
            names_of += [m] * reps
            rep_of += list(range(reps))
        sims.append((ctrl, len(members) * reps))
    order = list(first) if route_members is None else list(route_members)
    route_agents = [first[m] + r for m in order for r in range(min(spec.route_reps, reps))]
    g = torch.Generator().manual_seed(int(spec.seed))
    rec, route, n_loop = simulate(arena, sims, spec.trials, spec.moves, g, route_agents,
                                  min(spec.route_last, spec.trials), spec.progress)
    records = {m: rec.select(slice(s, s + reps)) for m, s in first.items()}
    return GroupedRun(records, rec, route, n_loop, names_of, rep_of)
