"""The batched move loop: :func:`simulate`, and its torch loop_kernel.

Every agent of every group is one row of one batch; the loop runs over moves and everything per
agent is a tensor op:

* each agent has its own trial counter: a trial ends at a collision or after ``moves`` moves, the
  agent then restarts at the start pose (``arena.reset(..., where=ended)``) and keeps what it
  learned (Q table, ZL weights VX and W); the others carry on;
* an agent that has done all its trials is frozen: it neither learns nor counts, and leaves the
  batch at the next compaction (:mod:`.compaction`);
* the run ends when every agent has done ``trials`` trials.

The controllers and the arena are called only through :mod:`.protocols`. The compiled loop is in
:mod:`.compiled_loop`, the records in :mod:`.records`, the route poses in :mod:`.routes`.
"""

from __future__ import annotations

from typing import Optional, Sequence

import torch

from .compaction import _slice_state, compact_groups, group_slices
from .compiled_loop import (
    _compiled_stream,
    _loop_compiled_arena,
    _loop_moves_compiled,
    _reset_traces_,
    zl_plan,
)
from .loop_state import LoopSpec, LoopState
from .protocols import Arena, Controller, check_collaborators
from .records import COVER_SIDE, Records, cover_cell, cover_index
from .routes import RouteRecorder


def simulate(arena: Arena, groups: list[tuple[Controller, int]], trials: int, moves: int,
             generator: torch.Generator, route_agents: Sequence[int] = (), route_last: int = 30,
             progress: bool = False, desc: str = "trials", compact: float = 0.75,
             compiled: Optional[bool] = None):
    """The batched move loop shared by :func:`run_agents` and :func:`run_experiment`.

    groups: (controller, number of agents) pairs; the batch is their agents in order; the arena
    and the controllers are used only through :mod:`.protocols` (an undeclared member is a
    TypeError naming it). Agents that have done all their trials are dropped from the batch
    (every tensor indexed down) once the active ones are at most ``compact`` of it, so the long
    tail of the run costs only what the agents still running need. Returns (Records of the whole
    batch, (route buffers, the start state), loop moves).

    ``compiled`` (None: where available) runs the loop compiled (:mod:`zltorch.loop_kernel`,
    docs/performance.md, "The compiled experiment loop"): every draw of the loop from the
    generator's MT19937 stream reproduced in C (the generator ends in the same state), each ZL
    group's draws, CS coding, us_if and fused move, with the state updated in place; with the
    raycast arena's C kernel also the arena, the counters, the coverage cells, the trial ends and
    the restarts, and Q groups whose arithmetic C reproduces (lr_power 1), so that one C call
    makes all the moves up to the next compaction. Same numbers as ``compiled=False``, the torch
    loop (draws with torch, the controllers' act / learn), which stays the reference and the
    path for other controllers and where the compiled parts are not available.

    In the torch loop a batched move costs about a millisecond at B = 200, much of it per-op
    overhead of small tensors (docs/performance.md, "The rest of the move loop"), so it avoids
    work that does not change the result: what depends only on the batch's composition (row
    slices, the route rows) is recomputed only when the batch is compacted, what depends on the
    trial counters only when a trial ends, and a single group is never sliced.
    """
    ctrls = [c for c, _ in groups]
    sizes = [n for _, n in groups]
    check_collaborators(arena, ctrls)
    B = sum(sizes)
    T, M = trials, moves
    astate = arena.reset(B, generator=generator)
    start_sensors = arena.sense(astate)                                     # (B, 5)
    sensors = start_sensors.clone()
    cstates = [c.init(generator) for c in ctrls]
    gid = torch.arange(B)                                                   # global id of each row
    trial = torch.zeros(B, dtype=torch.long)
    k = torch.zeros(B, dtype=torch.long)                                    # moves in this trial
    rec = Records.zeros(B, T)
    cell = cover_cell(arena)
    start_cell = cover_index(astate, cell)                                 # (B,)
    visited = torch.zeros(B, COVER_SIDE * COVER_SIDE, dtype=torch.bool)
    visited[torch.arange(B), start_cell] = True
    start_visited = visited.clone()              # each row's visited cells at a trial start
    routes = RouteRecorder(route_agents, T, route_last)
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=B * T, desc=desc, unit="trial", smoothing=0.05)
    active = torch.ones(B, dtype=torch.bool)
    stream = _compiled_stream(arena, ctrls, cstates, start_sensors, generator, compiled)
    spec = LoopSpec(arena, T, M, compact, generator, routes, bar, cell, stream)
    state = LoopState(ctrls, sizes, cstates, gid, trial, k, rec, astate, sensors, start_sensors,
                      visited, start_visited, active, start_cell)
    try:
        if stream is not None and _loop_compiled_arena(arena, astate):
            n_loop = _loop_moves_compiled(spec, state)
        else:
            n_loop = _loop_moves(spec, state)
    finally:
        if stream is not None:
            stream.sync()
    if bar is not None:
        bar.close()
    rec.write_ended(state.ended, state.ended_cells)
    return rec, (routes.buf, arena.reset(1)), n_loop


def _loop_moves(spec: LoopSpec, state: LoopState) -> int:
    """The move loop of :func:`simulate` in torch (``spec.stream``: the compiled ZL groups' C
    stream, or None). Returns the loop count; ``state.ended``, ``state.ended_cells`` and
    ``spec.routes`` are filled in place (the loop's other names are its own, compacted)."""
    arena, T, M, generator, compact = spec.arena, spec.T, spec.M, spec.generator, spec.compact
    cell, routes, bar, stream = spec.cell, spec.routes, spec.bar, spec.stream
    ctrls, sizes, cstates = state.ctrls, state.sizes, state.cstates
    gid, trial, k, active = state.gid, state.trial, state.k, state.active
    astate, sensors, start_sensors = state.astate, state.sensors, state.start_sensors
    visited, start_visited, start_cell = state.visited, state.start_visited, state.start_cell
    ended, ended_cells = state.ended, state.ended_cells
    if stream is not None:
        from .. import loop_kernel
    n_loop = 0
    n_active = active.shape[0]
    # An arena's step() takes precomputed outcomes: computed once for the whole batch when a
    # controller needs them.
    share_outcomes = any(c.needs_outcomes for c in ctrls)
    # Controllers that cannot answer "no move" (response -1) skip the wasted-move handling.
    may_waste = any(c.wastes_moves for c in ctrls)
    Bc = -1                                      # forces the per-batch setup below
    while True:
        if n_active == 0:
            break
        if n_active <= compact * Bc:
            # Drop the finished agents from every per-agent tensor (order kept).
            keep = active.nonzero().squeeze(1)
            ctrls, cstates, sizes = compact_groups(keep, ctrls, cstates, sizes)
            astate = _slice_state(astate, keep)
            sensors, start_sensors = sensors[keep], start_sensors[keep]
            gid, trial, k, start_cell = gid[keep], trial[keep], k[keep], start_cell[keep]
            visited, start_visited = visited[keep], start_visited[keep]
            active = active[keep]
            Bc = -1
        if Bc != gid.shape[0]:
            # Per-batch setup: the rows of each group (None: the single group is the whole
            # batch) and the route agents' rows.
            Bc = gid.shape[0]
            slices = group_slices(sizes)
            groups_now = list(zip(range(len(ctrls)), ctrls, slices))
            # Controllers that read the arena state only to compute outcomes do not need it
            # when the outcomes are passed.
            wants_state = [c.reads_arena_state and not (share_outcomes and c.needs_outcomes)
                           for c in ctrls]
            is_route = routes.rows(gid)
            here = None
            if stream is not None:
                # Compiled ZL groups: runs of them, each one C call per move, and the other (Q)
                # controllers in between, in the batch's order (the draws' order).
                plan, fast = zl_plan(ctrls, cstates, sizes)
        if is_route is not None and here is None:
            # Route rows: active route agents in their last `route_last` trials (changes only
            # when a trial ends).
            here = routes.here(is_route, active, trial)
            any_here = bool(here.any())
        n_loop += 1
        # Each controller chooses its agents' responses (ZL learns inside its 60-step move).
        pendings = []
        acts = []
        out_all = arena.outcomes(astate) if share_outcomes else None           # (Bc, 3)
        if stream is not None:
            if out_all is None:
                out_all = arena.outcomes(astate)
            pendings = [None] * len(ctrls)
            actions = torch.empty(Bc, dtype=torch.long)
            for x in plan:
                if isinstance(x, int):
                    c, sl = ctrls[x], slices[x]
                    a, pendings[x] = c.act(cstates[x], sensors if sl is None else sensors[sl],
                                           arena, None, trial if sl is None else trial[sl],
                                           generator, stream=stream)
                    if sl is None:
                        actions = a
                    else:
                        actions[sl] = a
                else:
                    loop_kernel.act_groups(x, stream, sensors, out_all, trial,
                                    None if n_active == Bc else active, actions)
            groups_act = ()
            if not share_outcomes:
                out_all = None
        else:
            groups_act = groups_now
        for i, c, sl in groups_act:
            if sl is None:
                kw = {"outcomes": out_all} if out_all is not None else {}
                a, pend = c.act(cstates[i], sensors, arena, astate if wants_state[i] else None,
                                trial, generator, **kw)
            else:
                kw = {"outcomes": out_all[sl]} if out_all is not None else {}
                a, pend = c.act(cstates[i], sensors[sl], arena,
                                _slice_state(astate, sl) if wants_state[i] else None, trial[sl],
                                generator, **kw)
            acts.append(a)
            pendings.append(pend)
        if stream is None:
            actions = acts[0] if len(acts) == 1 else torch.cat(acts)
        if actions.dtype != torch.long:
            actions = actions.long()
        wasted = actions < 0 if may_waste else None          # ZL no_response="wasted": no move
        if wasted is not None and bool(wasted.any()):
            step_actions = actions.clamp(min=0)
        else:
            wasted, step_actions = None, actions
        if out_all is not None:
            sensors2, collided, new_state = arena.step(astate, step_actions, outcomes=out_all)
        else:
            sensors2, collided, new_state = arena.step(astate, step_actions)
        if wasted is not None:
            new_state = new_state.where(wasted, astate)
            collided = collided & ~wasted
            sensors2 = torch.where(wasted[:, None], sensors, sensors2)
        for i, c, sl in groups_now:
            if stream is not None and fast[i]:
                continue                  # learned in place inside the compiled move
            if sl is None:
                cstates[i] = c.learn(cstates[i], pendings[i], sensors2, collided, active)
            else:
                cstates[i] = c.learn(cstates[i], pendings[i], sensors2[sl], collided[sl],
                                     active[sl])
        if n_active == Bc:
            k += 1
        else:
            k += active
        visited.scatter_(1, cover_index(new_state, cell)[:, None], True)
        end = collided | (k >= M)                                           # (Bc,) trial over
        if n_active != Bc:
            end &= active
        ends = end.nonzero().squeeze(1)
        n_ends = ends.numel()
        if n_ends:
            ended.append(torch.stack([new_state.distance.double(), gid, trial, collided, k,
                                      new_state.n_forward])[:, ends])
            # bytes summed in int32: the same counts, ~2x faster than a bool sum here
            ended_cells.append(visited[ends].view(torch.uint8).sum(dim=1, dtype=torch.int32))
        if is_route is not None and any_here:
            # Poses of the route agents during their last `route_last` trials (every move of them).
            routes.record(gid, trial, here, new_state)
        if n_ends:
            # Per-agent restart: the ended agents go back to the start pose, learning kept.
            trial += end
            k.masked_fill_(end, 0)
            astate = arena.reset(Bc, state=new_state, where=end)
            sensors = torch.where(end[:, None], start_sensors, sensors2)
            for i, c, sl in groups_now:
                if stream is not None and fast[i]:
                    if c.params.trace_reset == "trial":
                        _reset_traces_(cstates[i], end if sl is None else end[sl])
                    continue
                cstates[i] = c.new_trial(cstates[i], end if sl is None else end[sl])
            visited[ends] = start_visited[ends]
            active = trial < T
            n_active = int(active.sum())
            here = None
            if bar is not None:
                bar.update(n_ends)
                if n_loop % 500 == 0:
                    bar.set_postfix(moves=n_loop, agents=n_active, refresh=False)
        else:
            astate, sensors = new_state, sensors2
    return n_loop
