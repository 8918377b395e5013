"""The obstacle-avoidance experiment of Gutnisky & Zanutto (2004), §4.3-4.4, batched.

"In each trial the agent controls the mobile vehicle during 400 steps or until it collides,
starting from the same position. The experiment consists of 150 trials. Fifty repetitions of the
experiment are performed [...] Each repetition starts with a naïve agent." (§4.3)

Every repetition of every agent is one row of one batch. The loop runs over moves; everything per
agent is a tensor op:

* each agent has its own trial counter: a trial ends at a collision or after ``moves`` moves, the
  agent then restarts at the start pose (``arena.reset(..., where=ended)``) and keeps what it learned
  (Q table, ZL weights VX and W); the others carry on;
* an agent that has done all its trials is frozen: it neither learns nor counts;
* the run ends when every agent has done ``trials`` trials.

Beside the paper's metric (the trial ends with no collision) each trial records the moves, the
forward moves, the distance travelled and the number of distinct coverage cells (10 cm squares in
the raycast arena, grid cells in the grid arena) visited, because a robot spinning in place can end
400 moves without a collision and travel nowhere.

    >>> rec = run_agents("q4", arena, 50, trials=150, moves=400, seed=0)
    >>> rec.success.shape, rec.success[:, -30:].float().mean()       # (50, 150), Fig. 10 metric
"""

from __future__ import annotations

import ctypes
import dataclasses
import inspect
import math
import time
from dataclasses import dataclass, field
from typing import Any, Optional, Sequence, Union

import numpy as np
import torch

from .agents.controllers import FAMILY, KINDS, make_controller
from .agents.qlearning import QParams
from .params import ZLParams

#: Named agents for the command line: (kind, changes to the config's ZLParams).
PRESETS: dict[str, tuple[str, dict]] = {
    "zl": ("zl", {}),                                  # the operant model on free-path CSs
    "zl_raw": ("zl_raw", {}),                          # the operant model on raw sensors (§5)
    "q4": ("q4", {}),                                  # Q-learning on 4 free-path states
    "q32": ("q32", {}),                                # Q-learning on 32 raw states
    "zl_never": ("zl", {"trace_reset": "never"}),      # ZL, traces carried across moves and trials
    "zl_trial": ("zl", {"trace_reset": "trial"}),      # ZL, traces cleared at each trial start
    "zl_raw_never": ("zl_raw", {"trace_reset": "never"}),
    # Reading R11 (docs/model.md): the paper bounds W without saying how far.  With |W| <= 1 a
    # response cannot cross mu on the context CX alone (0.15 x W < 0.35), so in the no-signal
    # state ZL can only act at random; these two let it learn an action there.
    "zl_wmax3": ("zl", {"w_max": 3.0}),                # ZL, response weights clipped to ±3
    "zl_wfree": ("zl", {"w_bound": "none"}),           # ZL, response weights unbounded
}
PAPER_AGENTS = ("zl", "q4", "q32", "zl_raw")
COVER_SIDE = 64   # coverage cells per side (enough for 640 cm at 10 cm, or 64 grid cells)


@dataclass(frozen=True)
class AgentSpec:
    """One agent of an experiment: a display ``name``, its ``kind`` (one of KINDS), and changes to
    the experiment's ZLParams (``zl_changes``, ZL kinds only) or QParams (``q_changes``, Q kinds
    only), e.g. a tuned set (``experiments/avoid.py --zl-params FILE``)."""

    name: str
    kind: str
    zl_changes: dict = field(default_factory=dict)
    q_changes: dict = field(default_factory=dict)

    @staticmethod
    def from_name(name: str) -> "AgentSpec":
        if name not in PRESETS:
            raise ValueError(f"unknown agent {name!r}; expected one of {sorted(PRESETS)}")
        kind, changes = PRESETS[name]
        return AgentSpec(name, kind, dict(changes))


@dataclass
class Records:
    """Per agent and trial, shape (n_agents, trials).

    success  bool   the trial ended with no collision after ``moves`` moves (the paper's metric)
    moves    long   moves made in the trial (the colliding one included)
    forward  long   forward moves completed in the trial
    distance float  path length of the robot's centre in the trial (cm, or cells in the grid arena)
    cells    long   distinct coverage cells visited in the trial (start cell included)
    """

    success: torch.Tensor
    moves: torch.Tensor
    forward: torch.Tensor
    distance: torch.Tensor
    cells: torch.Tensor

    def select(self, index) -> "Records":
        return Records(**{f.name: getattr(self, f.name)[index] for f in dataclasses.fields(self)})

    @property
    def forward_fraction(self) -> torch.Tensor:
        return self.forward.double() / self.moves.clamp(min=1).double()


@dataclass
class Route:
    """The poses of one trial of one agent: ``poses`` (L+1, 3) x, y, heading (as the arena stores
    it), start pose first; ``collided`` True when no recorded trial was collision-free (then the
    longest one is kept)."""

    agent: str
    repetition: int
    trial: int
    poses: np.ndarray
    collided: bool
    moves: int


@dataclass
class ExperimentConfig:
    """An experiment: R repetitions x T trials x M moves of each agent, in one batch.

    ``arena`` None builds the default ``RaycastArena()``; ``route_reps`` repetitions of each agent
    have their poses recorded during the last ``route_last`` trials (Figs. 6-8)."""

    agents: Sequence[Union[str, AgentSpec]] = PAPER_AGENTS   # agent names (PRESETS) or specs
    reps: int = 50                  # §4.3: 50 repetitions, each from a naive agent
    trials: int = 150               # §4.3: 150 trials
    moves: int = 400                # §4.3: 400 moves per trial, or until a collision
    seed: int = 0                   # one seed fixes everything
    arena: Any = None               # RaycastArena / GridArena instance (None: RaycastArena())
    zl_params: ZLParams = field(default_factory=ZLParams)   # Table 3 (scalars)
    q_params: QParams = field(default_factory=QParams)      # Table 4
    backend: str = "auto"           # run_move backend
    route_reps: int = 10            # repetitions per agent whose routes are recorded
    route_last: int = 30            # ... during the last this many trials


@dataclass
class ExperimentResult:
    config: ExperimentConfig
    names: list[str]
    records: dict[str, Records]     # name -> (reps, trials)
    routes: dict[str, Optional[Route]]
    wall_time: float                # seconds
    loop_moves: int                 # iterations of the move loop (the slowest agent's moves)


def _check_positive(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name}: {value!r}; expected a positive integer")
    return int(value)


def _slice_state(state, sl: slice):
    return type(state)(**{f.name: getattr(state, f.name)[sl] for f in dataclasses.fields(state)})


_COVER_STRIDE = torch.tensor([[COVER_SIDE], [1]])    # (cx, cy) -> cx * COVER_SIDE + cy


def _cover_index(state, cell: float) -> torch.Tensor:
    # x and y in one (2, B) tensor: half the small ops of doing them one at a time (hot loop)
    c = torch.div(torch.stack([state.x, state.y]).double(), cell, rounding_mode="floor")
    return (c.long().clamp_(0, COVER_SIDE - 1) * _COVER_STRIDE).sum(0)


def _cover_cell(arena, state) -> float:
    cell = getattr(arena, "cover_cell", None)
    if cell is not None:
        return float(cell)
    return 10.0 if torch.is_floating_point(state.x) else 1.0


def simulate(arena, groups: list[tuple[Any, int]], trials: int, moves: int,
             generator: torch.Generator, route_agents: Sequence[int] = (), route_last: int = 30,
             progress: bool = False, desc: str = "trials", compact: float = 0.75,
             compiled: Optional[bool] = None):
    """The batched move loop shared by :func:`run_agents` and :func:`run_experiment`.

    groups: (controller, number of agents) pairs; the batch is their agents in order. Agents that
    have done all their trials are dropped from the batch (every tensor indexed down) once the
    active ones are at most ``compact`` of it, so the long tail of the run costs only what the
    agents still running need. Returns (Records of the whole batch, route buffers, loop moves).

    ``compiled`` (None: where available) runs the loop compiled (:mod:`zltorch.kernels.loop`,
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
    B = sum(n for _, n in groups)
    T, M = trials, moves
    astate = arena.reset(B, generator=generator)
    start_sensors = arena.sense(astate)                                     # (B, 5)
    sensors = start_sensors.clone()
    ctrls = [c for c, _ in groups]
    sizes = [n for _, n in groups]
    cstates = [c.init(generator) for c in ctrls]
    gid = torch.arange(B)                                                   # global id of each row
    trial = torch.zeros(B, dtype=torch.long)
    k = torch.zeros(B, dtype=torch.long)                                    # moves in this trial
    rec = Records(success=torch.zeros(B, T, dtype=torch.bool),
                  moves=torch.zeros(B, T, dtype=torch.long),
                  forward=torch.zeros(B, T, dtype=torch.long),
                  distance=torch.zeros(B, T, dtype=torch.float64),
                  cells=torch.zeros(B, T, dtype=torch.long))
    # Ended trials, written into `rec` once after the loop (each (agent, trial) ends once):
    # per move with ends, one (6, n) float64 stack (exact for these counts and the float32
    # distances) and the cells, instead of a dozen small ops.
    ended: list[torch.Tensor] = []
    ended_cells: list[torch.Tensor] = []
    cell = _cover_cell(arena, astate)
    start_cell = _cover_index(astate, cell)                                 # (B,)
    visited = torch.zeros(B, COVER_SIDE * COVER_SIDE, dtype=torch.bool)
    visited[torch.arange(B), start_cell] = True
    start_visited = visited.clone()              # each row's visited cells at a trial start
    sel = torch.as_tensor(list(route_agents), dtype=torch.long)            # global ids
    route_buf: list[tuple[torch.Tensor, torch.Tensor]] = []
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=B * T, desc=desc, unit="trial", smoothing=0.05)
    n_loop = 0
    active = torch.ones(B, dtype=torch.bool)
    n_active = B
    share_outcomes = ("outcomes" in inspect.signature(arena.step).parameters
                      and any(getattr(c, "needs_outcomes", False) for c in ctrls))
    # Controllers that cannot answer "no move" (response -1) skip the wasted-move handling.
    may_waste = any(getattr(c, "wastes_moves", True) for c in ctrls)
    Bc = -1                                      # forces the per-batch setup below
    stream = _compiled_stream(arena, ctrls, cstates, start_sensors, generator, compiled)
    try:
        if stream is not None and _loop_compiled_arena(arena, astate):
            n_loop = _loop_moves_compiled(**locals())
        else:
            n_loop = _loop_moves(**locals())
    finally:
        if stream is not None:
            stream.sync()
    if bar is not None:
        bar.close()
    if ended:
        dist, g, tr, col, n_moves, n_fwd = torch.cat(ended, dim=1)
        at = g.long() * T + tr.long()                                       # flat (agent, trial)
        rec.success.view(-1)[at] = col == 0
        rec.moves.view(-1)[at] = n_moves.long()
        rec.forward.view(-1)[at] = n_fwd.long()
        rec.distance.view(-1)[at] = dist
        rec.cells.view(-1)[at] = torch.cat(ended_cells).long()
    return rec, (route_buf, arena.reset(1)), n_loop


def _compiled_stream(arena, ctrls, cstates, sensors, generator, compiled):
    """The C copy of ``generator``'s stream if the loop runs compiled (see :func:`simulate`)."""
    if compiled is False:
        return None
    from .agents.controllers import QController, ZLController
    from . import loop
    ok = (sensors.dtype == torch.bool and generator is not None
          and torch.get_default_dtype() == torch.float32           # the Q keys' torch.rand
          and generator.device.type == "cpu" and loop.loop_available()
          and all((isinstance(c, ZLController) and loop.ZLLoopGroup.supports(c, cs))
                  or type(c) is QController for c, cs in zip(ctrls, cstates)))
    if not ok:
        if compiled:
            raise RuntimeError("simulate(compiled=True): the compiled loop cannot run these "
                               "controllers here")
        return None
    return loop.Stream(generator)


def _loop_moves(*, arena, T, M, generator, route_last, compact, ctrls, sizes, cstates, gid,
                trial, k, rec, ended, ended_cells, cell, start_cell, visited, start_visited, sel,
                route_buf, bar, n_loop, active, n_active, share_outcomes, may_waste, Bc, astate,
                start_sensors, sensors, stream, **_):
    """The move loop of :func:`simulate` (its locals in, the loop count out; ``rec``, ``ended``,
    ``ended_cells`` and ``route_buf`` are filled in place)."""
    if stream is not None:
        from .agents.controllers import ZLController
        from . import loop
    while True:
        if n_active == 0:
            break
        if n_active <= compact * Bc:
            # Drop the finished agents from every per-agent tensor (order kept).
            keep = active.nonzero().squeeze(1)
            lo = 0
            new_ctrls, new_states, new_sizes = [], [], []
            for c, cs, n in zip(ctrls, cstates, sizes):
                local = keep[(keep >= lo) & (keep < lo + n)] - lo
                lo += n
                if local.numel():
                    c2, cs2 = c.select(local, cs)
                    new_ctrls.append(c2), new_states.append(cs2), new_sizes.append(local.numel())
            ctrls, cstates, sizes = new_ctrls, new_states, new_sizes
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
            slices, lo = [], 0
            for n in sizes:
                slices.append(slice(lo, lo + n) if len(sizes) > 1 else None)
                lo += n
            groups_now = list(zip(range(len(ctrls)), ctrls, slices))
            # Controllers that read the arena state only to compute outcomes do not need it
            # when the outcomes are passed.
            wants_state = [getattr(c, "reads_arena_state", True)
                           and not (share_outcomes and getattr(c, "needs_outcomes", False))
                           for c in ctrls]
            is_route = torch.isin(gid, sel) if sel.numel() else None
            here = None
            if stream is not None:
                # Compiled loop: runs of consecutive ZL groups, each one C call per move, and
                # the other (Q) controllers in between, in the batch's order (the draws' order).
                plan, run, fast, lo = [], [], [], 0
                for (i, c, sl), n in zip(groups_now, sizes):
                    if isinstance(c, ZLController):
                        lg = loop.ZLLoopGroup(c, cstates[i], lo)
                        cstates[i] = lg.state
                        run.append(lg)
                        fast.append(True)
                    else:
                        if run:
                            plan.append(loop.GroupRun(run))
                            run = []
                        plan.append(i)
                        fast.append(False)
                    lo += n
                if run:
                    plan.append(loop.GroupRun(run))
        if is_route is not None and here is None:
            # Route rows: active route agents in their last `route_last` trials (changes only
            # when a trial ends).
            here = is_route & active & (trial >= T - route_last)
            any_here = bool(here.any())
        n_loop += 1
        # Each controller chooses its agents' responses (ZL learns inside its 60-step move).
        pendings = []
        acts = []
        # An arena whose step() accepts precomputed outcomes gets them once for the whole batch.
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
                    loop.act_groups(x, stream, sensors, out_all, trial,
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
        visited.scatter_(1, _cover_index(new_state, cell)[:, None], True)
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
            pose = torch.stack([new_state.x[here].double(), new_state.y[here].double(),
                                new_state.heading[here].double()], dim=1)       # (n, 3)
            route_buf.append((gid[here], pose, trial[here]))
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


def _loop_compiled_arena(arena, astate) -> bool:
    from . import loop
    return loop.arena_supported(arena, astate)


def _loop_moves_compiled(*, arena, T, M, route_last, compact, ctrls, sizes, cstates, gid, trial,
                         k, rec, cell, visited, start_visited, sel, route_buf, bar, n_loop,
                         active, n_active, astate, start_sensors, sensors, stream, generator, **_):
    """:func:`_loop_moves` with the whole move in C (``zl_loop_run`` / ``zl_loop_post`` in
    zl_move.c) for the raycast arena's C kernel. When every group runs in C (ZL groups, and Q
    groups whose arithmetic C reproduces), one C call makes the moves up to the next compaction
    (or route record); else each move is the outcomes, the groups in order (ZL in C, Q in
    torch), the rest of the move in C and the Q updates. The per-agent tensors are owned here
    and updated in place by C; the records are written into ``rec`` directly."""
    from .agents.controllers import ZLController
    from . import loop
    lib = loop._typed_post(stream.lib)
    fast = arena._fast
    s0 = arena.reset(1)
    start = (float(s0.x[0]), float(s0.y[0]), float(s0.heading[0]))
    own = lambda t: t.contiguous().clone()                                  # noqa: E731
    x, y, th, dist = (own(t) for t in (astate.x, astate.y, astate.heading, astate.distance))
    nfwd, nmov = own(astate.n_forward), own(astate.n_moves)
    sensors, start_sensors = own(sensors), own(start_sensors)
    gid, trial, k, active = own(gid), own(trial), own(k), own(active)
    visited, start_visited = own(visited), own(start_visited)
    recs = [rec.success, rec.moves, rec.forward, rec.cells, rec.distance]
    assert all(t.is_contiguous() for t in recs)
    Bc = -1
    while n_active:
        if n_active <= compact * Bc:
            keep = active.nonzero().squeeze(1)
            lo = 0
            new_ctrls, new_states, new_sizes = [], [], []
            for c, cs, n in zip(ctrls, cstates, sizes):
                local = keep[(keep >= lo) & (keep < lo + n)] - lo
                lo += n
                if local.numel():
                    c2, cs2 = c.select(local, cs)
                    new_ctrls.append(c2), new_states.append(cs2), new_sizes.append(local.numel())
            ctrls, cstates, sizes = new_ctrls, new_states, new_sizes
            x, y, th, dist, nfwd, nmov = (t[keep] for t in (x, y, th, dist, nfwd, nmov))
            sensors, start_sensors = sensors[keep], start_sensors[keep]
            gid, trial, k, active = gid[keep], trial[keep], k[keep], active[keep]
            visited, start_visited = visited[keep], start_visited[keep]
            Bc = -1
        if Bc != gid.shape[0]:
            Bc = gid.shape[0]
            slices, plan, run, fast_ctrl, lo = [], [], [], [], 0
            for i, (c, n) in enumerate(zip(ctrls, sizes)):
                sl = slice(lo, lo + n) if len(sizes) > 1 else None
                slices.append(sl)
                if isinstance(c, ZLController):
                    lg = loop.ZLLoopGroup(c, cstates[i], lo)
                    cstates[i] = lg.state
                    run.append(lg)
                    fast_ctrl.append(True)
                else:
                    if run:
                        plan.append(loop.GroupRun(run))
                        run = []
                    plan.append(i)
                    fast_ctrl.append(False)
                lo += n
            if run:
                plan.append(loop.GroupRun(run))
            trial_reset = [i for i, c in enumerate(ctrls)
                           if fast_ctrl[i] and c.params.trace_reset == "trial"]
            # Every group in C (ZL groups and Q groups whose arithmetic C reproduces)?
            items = None
            if all(not isinstance(it, int)
                                   or loop.QLoopGroup.supports(ctrls[it], cstates[it])
                                   for it in plan):
                pairs, qgroups = [], []
                for item in plan:
                    if isinstance(item, int):
                        qsl = slices[item]
                        qg = loop.QLoopGroup(ctrls[item], cstates[item],
                                             qsl.start if qsl is not None else 0)
                        cstates[item] = qg.state
                        qgroups.append(qg)
                        pairs.append((1, qg.ptr))
                    else:
                        pairs += [(0, ctypes.addressof(g.args)) for g in item.groups]
                items = (ctypes.c_int64 * (2 * len(pairs)))(*[v for pr in pairs for v in pr])
                items_ptr, n_items = ctypes.addressof(items), len(pairs)
            e = torch.empty
            nx, ny, nth, ndist = (e(Bc, dtype=torch.float32) for _ in range(4))
            nnfwd, nnmov, step_actions, actions = (e(Bc, dtype=torch.long) for _ in range(4))
            wasted, collided, active_prev, end = (e(Bc, dtype=torch.bool) for _ in range(4))
            sensors2, outcomes = e((Bc, 5), dtype=torch.bool), e((Bc, 3), dtype=torch.bool)
            is_route = torch.isin(gid, sel).contiguous() if sel.numel() else None
            route_gid, route_trial = e(Bc, dtype=torch.long), e(Bc, dtype=torch.long)
            route_pose = e((Bc, 3), dtype=torch.float64)
            ptr = lambda t: None if t is None else t.data_ptr()                # noqa: E731
            ctx = loop.LoopCtx(Bc, T, M, route_last, COVER_SIDE, 1, cell, *start,
                               fast._gp, loop.fn_address(fast._outcomes),
                               loop.fn_address(fast._step),
                               *[ptr(t) for t in (
                                   x, y, th, dist, nfwd, nmov, nx, ny, nth, ndist, nnfwd, nnmov,
                                   step_actions, wasted, sensors, sensors2, start_sensors,
                                   outcomes, collided, actions, trial, k, gid, active,
                                   active_prev, end, visited, start_visited, *recs, is_route,
                                   route_gid, route_trial, route_pose)],
                               n_active, 0, 0, -1, 0)
            cptr = ctypes.addressof(ctx)
            compact_at = math.floor(compact * Bc)
        if items is not None:
            # Every group in C: moves in one call until the batch is to be compacted, a move
            # recorded route poses, or every agent is done (the trial-start trace resets too).
            done = lib.zl_loop_run(stream.ptr, n_items, items_ptr, cptr, compact_at,
                                   50 if bar is not None else 2000)   # Ctrl-C stays prompt
            if done < 0:
                _loop_failed(ctx)
            n_loop += done
            n_active = ctx.n_active
            if ctx.n_route:
                n = ctx.n_route
                route_buf.append((route_gid[:n].clone(), route_pose[:n].clone(),
                                  route_trial[:n].clone()))
            if bar is not None and ctx.ends_total:
                bar.update(ctx.ends_total)
                bar.set_postfix(moves=n_loop, agents=n_active, refresh=False)
            continue
        n_loop += 1
        # Q controllers in torch between the C parts of the move.
        if lib.zl_loop_outcomes(cptr) != 0:
            _loop_failed(ctx)
        pendings = {}
        all_active = n_active == Bc
        for item in plan:
            if isinstance(item, int):
                c, sl = ctrls[item], slices[item]
                a, pendings[item] = c.act(cstates[item], sensors if sl is None else sensors[sl],
                                          arena, None, trial if sl is None else trial[sl],
                                          generator, stream=stream)
                actions[sl if sl is not None else slice(None)] = a
            else:
                loop.act_groups(item, stream, sensors, outcomes, trial,
                                None if all_active else active, actions)
        if lib.zl_loop_post(cptr) != 0:
            _loop_failed(ctx)
        for i, pend in pendings.items():
            sl = slices[i]
            if sl is None:
                cstates[i] = ctrls[i].learn(cstates[i], pend, sensors2, collided, active_prev)
            else:
                cstates[i] = ctrls[i].learn(cstates[i], pend, sensors2[sl], collided[sl],
                                            active_prev[sl])
        n_active = ctx.n_active
        if ctx.n_route:
            n = ctx.n_route
            route_buf.append((route_gid[:n].clone(), route_pose[:n].clone(),
                              route_trial[:n].clone()))
        if ctx.n_ends:
            for i in trial_reset:
                sl = slices[i]
                _reset_traces_(cstates[i], end if sl is None else end[sl])
            if bar is not None:
                bar.update(ctx.n_ends)
                if n_loop % 500 == 0:
                    bar.set_postfix(moves=n_loop, agents=n_active, refresh=False)
    return n_loop


def _loop_failed(ctx) -> None:
    if ctx.bad >= 0:
        raise ValueError(f"unknown action at row {ctx.bad}: expected 0 (forward), 1 (turn left "
                         f"45°) or 2 (turn right 45°)")
    raise RuntimeError("the compiled experiment loop rejected its arguments")


def _reset_traces_(state, where: torch.Tensor) -> None:
    """``ZLState.reset_traces(where)`` in place (the compiled loop's states): the same products
    with keep = ~where and the same fills."""
    keep = (~where).to(state.t_us.dtype)
    state.t_cs.mul_(keep[:, None])
    state.t_us.mul_(keep)
    state.t_r.mul_(keep[:, None])
    state.r_active.masked_fill_(where, -1)
    state.r_left.masked_fill_(where, 0)


def _pick_routes(names_of: list[str], rep_of: list[int], rec: Records, route) -> dict:
    """Per agent name, over its recorded repetitions: the collision-free recorded trial with the
    most coverage, or, if there is none, the longest recorded trial (labelled collided)."""
    buf, start = route
    out: dict[str, Route] = {}
    scores: dict[str, tuple] = {}
    if not buf:
        return out
    gids = torch.cat([g for g, _, _ in buf]).numpy()
    poses = torch.cat([p for _, p, _ in buf]).numpy()          # (L, 3), in time order per agent
    tri = torch.cat([t for _, _, t in buf]).numpy()
    s0 = np.array([float(start.x[0]), float(start.y[0]), float(start.heading[0])])
    T = rec.success.shape[1]
    for b in np.unique(gids):
        name = names_of[b]
        mine = gids == b
        for t in np.unique(tri[mine]):
            if t >= T:
                continue
            keep = mine & (tri == t)
            ok = bool(rec.success[b, t])
            # collision-free: the one covering most ground; else the longest (most moves)
            score = ((ok, int(rec.cells[b, t]), int(rec.moves[b, t])) if ok
                     else (ok, int(rec.moves[b, t]), int(rec.cells[b, t])))
            if name not in scores or score > scores[name]:
                scores[name] = score
                out[name] = Route(agent=name, repetition=rep_of[b], trial=int(t),
                                  poses=np.vstack([s0[None], poses[keep]]), collided=not ok,
                                  moves=int(rec.moves[b, t]))
    return out


def run_agents(kind: str, arena, n_agents: int, trials: int, moves: int, *,
               zl_params: ZLParams = ZLParams(), q_params: QParams = QParams(), seed: int = 0,
               backend: str = "auto", progress: bool = False,
               generator: Optional[torch.Generator] = None) -> Records:
    """``n_agents`` naive agents of one kind, ``trials`` x ``moves`` each, in one batch.

    ``zl_params`` may hold per-agent (n_agents,) tensors (e.g. K parameter sets x R repetitions,
    ``torch.repeat_interleave``d). Returns :class:`Records` of shape (n_agents, trials).

    >>> rec = run_agents("zl", RaycastArena(), 8, trials=5, moves=50, seed=1)
    >>> rec.success.shape
    torch.Size([8, 5])
    """
    if kind not in KINDS:
        raise ValueError(f"unknown agent kind {kind!r}; expected one of {KINDS}")
    n_agents = _check_positive("n_agents", n_agents)
    trials = _check_positive("trials", trials)
    moves = _check_positive("moves", moves)
    g = generator if generator is not None else torch.Generator().manual_seed(int(seed))
    ctrl = make_controller([kind] * n_agents, zl_params, q_params, backend)
    rec, _, _ = simulate(arena, [(ctrl, n_agents)], trials, moves, g, progress=progress, desc=kind)
    return rec


def run_experiment(config: ExperimentConfig, progress: bool = True) -> ExperimentResult:
    """Every agent of ``config`` x ``config.reps`` repetitions in one batch (see the module doc).

    Agents of one family (ZL: zl, zl_raw; Q: q4, q32) with the same options and parameter changes
    (``AgentSpec.zl_changes`` / ``q_changes``) share one controller.
    """
    reps = _check_positive("reps", config.reps)
    trials = _check_positive("trials", config.trials)
    moves = _check_positive("moves", config.moves)
    specs = [a if isinstance(a, AgentSpec) else AgentSpec.from_name(a) for a in config.agents]
    if not specs:
        raise ValueError("agents: expected at least one agent")
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise ValueError(f"agents: duplicate names in {names}")
    for s in specs:
        if s.kind not in KINDS:
            raise ValueError(f"agent {s.name!r}: unknown kind {s.kind!r}; expected one of {KINDS}")
        if s.zl_changes and FAMILY[s.kind] != "zl":
            raise ValueError(f"agent {s.name!r}: zl_changes given for a Q-learning agent")
        if s.q_changes and FAMILY[s.kind] != "q":
            raise ValueError(f"agent {s.name!r}: q_changes given for a ZL agent")
    if config.zl_params.batch_size() is not None:
        raise ValueError("run_experiment takes scalar ZLParams; use run_agents for per-agent ones")
    arena = config.arena
    if arena is None:
        from .arena.raycast import RaycastArena
        arena = RaycastArena()
    # Group the agents: one controller per family and option/parameter set, each a contiguous slice.
    keyed: dict[tuple, list[AgentSpec]] = {}
    for s in specs:
        key = (FAMILY[s.kind], tuple(sorted((k, repr(v)) for k, v in s.zl_changes.items())),
               tuple(sorted((k, repr(v)) for k, v in s.q_changes.items())))
        keyed.setdefault(key, []).append(s)
    groups, names_of, rep_of, slices = [], [], [], {}
    start = 0
    for key, members in keyed.items():
        kinds = []
        for s in members:
            slices[s.name] = slice(start + len(kinds), start + len(kinds) + reps)
            kinds += [s.kind] * reps
            names_of += [s.name] * reps
            rep_of += list(range(reps))
        zp = config.zl_params.replace(**members[0].zl_changes)
        qp = config.q_params.replace(**members[0].q_changes)
        ctrl = make_controller(kinds, zp, qp, config.backend)
        groups.append((ctrl, len(kinds)))
        start += len(kinds)
    route_agents = [slices[n].start + r for n in names for r in range(min(config.route_reps, reps))]
    g = torch.Generator().manual_seed(int(config.seed))
    t0 = time.perf_counter()
    rec, route, n_loop = simulate(arena, groups, trials, moves, g, route_agents,
                                  min(config.route_last, trials), progress)
    wall = time.perf_counter() - t0
    records = {n: rec.select(slices[n]) for n in names}
    routes = _pick_routes(names_of, rep_of, rec, route)
    return ExperimentResult(config=config, names=names, records=records,
                            routes={n: routes.get(n) for n in names}, wall_time=wall,
                            loop_moves=n_loop)


def travelled(rec: Records, min_cells: int) -> torch.Tensor:
    """(n, T) bool: a collision-free trial in which the robot visited at least ``min_cells``
    coverage cells — a trial that avoided obstacles while going somewhere."""
    return rec.success & (rec.cells >= min_cells)


def per_trial_rows(result: ExperimentResult, min_cells: int, level: float = 0.95) -> list[dict]:
    """The per-trial table: one row per agent and trial (proportions over repetitions, means)."""
    from .stats import proportion_ci
    rows = []
    for name in result.names:
        r = result.records[name]
        R, T = r.success.shape
        succ = r.success.sum(0).numpy()
        trav = travelled(r, min_cells).sum(0).numpy()
        lo, hi = proportion_ci(succ, np.full(T, R), level=level)
        ff = r.forward_fraction.mean(0).numpy()
        for t in range(T):
            rows.append({
                "agent": name, "trial": t, "reps": R,
                "p_no_collision": succ[t] / R, "ci_low": float(lo[t]), "ci_high": float(hi[t]),
                "p_travel_no_collision": trav[t] / R,
                "mean_moves": float(r.moves[:, t].double().mean()),
                "mean_forward_fraction": float(ff[t]),
                "mean_distance": float(r.distance[:, t].mean()),
                "mean_cells": float(r.cells[:, t].double().mean()),
            })
    return rows


def spin_check(arena, spacing: Optional[float] = None, n_turns: int = 8) -> dict:
    """Is "turn in place for the whole trial" collision-free, at the start and anywhere?

    Eight 45° turns the same way bring the robot back to its pose, so spinning from a pose is
    collision-free for ever iff those eight turns are. Poses: a grid of centres (``spacing`` cm, or
    every cell of a grid arena) x the eight headings reachable from the start heading; a pose counts
    when the robot is not inside an obstacle and not all three moves collide there (e.g. touching).
    Returns the fraction of those poses where spinning left / right is collision-free, and the
    verdict at the start pose."""
    s0 = arena.reset(1)
    grid = not torch.is_floating_point(s0.x)
    size = float(arena.size)
    if grid:
        rows, cols = np.asarray(arena.blocked).shape
        X, Y, H = torch.meshgrid(torch.arange(cols), torch.arange(rows), torch.arange(8), indexing="ij")
        X, Y, H = X.reshape(-1), Y.reshape(-1), H.reshape(-1)
        ok = ~torch.as_tensor(np.asarray(arena.blocked))[Y, X]
        state = arena.make_state(X, Y, H)
    else:
        from matplotlib.path import Path as MplPath
        sp = spacing or 10.0
        xs = torch.arange(sp, size - sp / 2, sp, dtype=torch.float64)
        headings = torch.remainder(float(s0.heading[0]) + torch.arange(8, dtype=torch.float64) * math.pi / 4, 2 * math.pi)
        X, Y, H = torch.meshgrid(xs, xs, headings, indexing="ij")
        X, Y, H = X.reshape(-1), Y.reshape(-1), H.reshape(-1)
        pts = np.stack([X.numpy(), Y.numpy()], 1)
        ok = np.ones(pts.shape[0], bool)
        for poly in arena.layout.obstacles:
            ok &= ~MplPath(np.asarray(poly)).contains_points(pts)
        ok = torch.as_tensor(ok)
        state = arena.make_state(X, Y, H)
    state = _slice_state(state, ok.nonzero().squeeze(1))
    legal = ~arena.outcomes(state).all(dim=1)
    state = _slice_state(state, legal.nonzero().squeeze(1))
    out = {"poses": int(legal.sum())}
    for name, a in (("left", 1), ("right", 2)):
        safe = torch.ones(state.x.shape[0], dtype=torch.bool)
        st = state
        for _ in range(n_turns):
            acts = torch.full((st.x.shape[0],), a, dtype=torch.long)
            _, col, st = arena.step(st, acts)
            safe &= ~col
        st0 = s0
        safe0 = True
        for _ in range(n_turns):
            _, col, st0 = arena.step(st0, torch.tensor([a]))
            safe0 &= not bool(col[0])
        out[f"spin_{name}_safe_fraction"] = float(safe.double().mean()) if safe.numel() else float("nan")
        out[f"spin_{name}_safe_at_start"] = bool(safe0)
    return out
