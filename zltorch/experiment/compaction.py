"""Batch compaction: agents that have done all their trials leave the batch.

The move loop drops them (every per-agent tensor indexed down, order kept) once the active ones
are at most a fraction of the batch, so the long tail of a run costs only what the agents still
running need. Each controller gives the controller and state of a subset of its agents
(:meth:`Controller.select`); a group left with no agent is dropped.
"""

from __future__ import annotations

import dataclasses

import torch


def _slice_state(state, sl):
    """A dataclass state (arena or controller) with every field indexed by ``sl``."""
    return type(state)(**{f.name: getattr(state, f.name)[sl] for f in dataclasses.fields(state)})


def compact_groups(keep: torch.Tensor, ctrls: list, cstates: list, sizes: list[int]):
    """The groups' controllers, states and sizes restricted to the batch rows ``keep`` (sorted
    (b,) long; the groups hold consecutive rows in order)."""
    lo = 0
    new_ctrls, new_states, new_sizes = [], [], []
    for c, cs, n in zip(ctrls, cstates, sizes):
        local = keep[(keep >= lo) & (keep < lo + n)] - lo
        lo += n
        if local.numel():
            c2, cs2 = c.select(local, cs)
            new_ctrls.append(c2)
            new_states.append(cs2)
            new_sizes.append(local.numel())
    return new_ctrls, new_states, new_sizes


def group_slices(sizes: list[int]) -> list:
    """Each group's rows of the batch: a slice, or None for a single group (never sliced)."""
    slices, lo = [], 0
    for n in sizes:
        slices.append(slice(lo, lo + n) if len(sizes) > 1 else None)
        lo += n
    return slices
