"""What the move loop of :func:`~.moves.simulate` is handed: one :class:`LoopSpec` (the run: the
arena, the sizes, the random stream, the records' recorders) and one :class:`LoopState` (the
per-agent tensors and groups the loop carries, compacts and updates), instead of their two dozen
parts one by one.  The torch loop (:func:`.move_loop._loop_moves`) and the compiled loop
(:func:`.compiled_loop._loop_moves_compiled`) take the same two objects."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

import torch

from .records import Records
from .routes import RouteRecorder

__all__ = ["LoopSpec", "LoopState"]


@dataclass(frozen=True)
class LoopSpec:
    """One run of the loop: the arena, T trials and M moves per agent, the compaction threshold
    (finished agents leave once the active ones are at most ``compact`` of the batch), the
    generator, the route recorder, the progress bar (or None), the side of a coverage cell and
    the compiled ZL groups' C stream (or None)."""

    arena: Any
    T: int
    M: int
    compact: float
    generator: torch.Generator
    routes: RouteRecorder
    bar: Any
    cell: float
    stream: Any = None


@dataclass
class LoopState:
    """The batch at the start of the loop, each tensor with one row per agent: the groups
    (``ctrls``, ``sizes``, their states ``cstates``), each row's global id, trial and moves in the
    trial, the arena state and its sensors (now and at the start pose), the coverage cells visited
    (now and at a trial start), the start cell, and which agents are still running; ``rec``, the
    records of the whole batch, and ``ended`` / ``ended_cells``, the torch loop's ended trials,
    are filled in place."""

    ctrls: list
    sizes: list[int]
    cstates: list
    gid: torch.Tensor
    trial: torch.Tensor
    k: torch.Tensor
    rec: Records
    astate: Any
    sensors: torch.Tensor
    start_sensors: torch.Tensor
    visited: torch.Tensor
    start_visited: torch.Tensor
    active: torch.Tensor
    start_cell: Optional[torch.Tensor] = None
    ended: list = field(default_factory=list)
    ended_cells: list = field(default_factory=list)
