"""The compiled move loop (:mod:`zltorch.loop_kernel`, docs/performance.md, "The compiled
experiment loop"): when it can run, and the whole move in C for the raycast arena's C kernel.

Same numbers as the torch loop (:func:`.move_loop._loop_moves`): every draw of the loop comes from
the generator's MT19937 stream reproduced in C, which leaves the generator in the same state.
"""

from __future__ import annotations

import ctypes
import math

import torch

from .compaction import compact_groups, group_slices
from .loop_state import LoopSpec, LoopState
from .records import COVER_SIDE


def _compiled_stream(arena, ctrls, cstates, sensors, generator, compiled):
    """The C copy of ``generator``'s stream if the loop runs compiled (see :func:`.simulate`)."""
    if compiled is False:
        return None
    from .. import loop_kernel
    from ..agents.controllers import QController, ZLController
    ok = (sensors.dtype == torch.bool and generator is not None
          and torch.get_default_dtype() == torch.float32           # the Q keys' torch.rand
          and generator.device.type == "cpu" and loop_kernel.loop_available()
          and all((isinstance(c, ZLController) and loop_kernel.ZLLoopGroup.supports(c, cs))
                  or type(c) is QController for c, cs in zip(ctrls, cstates)))
    if not ok:
        if compiled:
            raise RuntimeError("simulate(compiled=True): the compiled loop cannot run these "
                               "controllers here")
        return None
    return loop_kernel.Stream(generator)


def zl_plan(ctrls, cstates, sizes) -> tuple[list, list[bool]]:
    """The groups of a batch in its order (the draws' order): runs of consecutive ZL groups, each
    run a ``loop_kernel.GroupRun`` (one C call per move), and the other groups by index; and per
    group whether it runs in C. The ZL groups' states in ``cstates`` are replaced (in place) by the
    loop groups' states, which C updates in place."""
    from .. import loop_kernel
    from ..agents.controllers import ZLController
    plan, run, fast, lo = [], [], [], 0
    for i, (c, n) in enumerate(zip(ctrls, sizes)):
        if isinstance(c, ZLController):
            lg = loop_kernel.ZLLoopGroup(c, cstates[i], lo)
            cstates[i] = lg.state
            run.append(lg)
            fast.append(True)
        else:
            if run:
                plan.append(loop_kernel.GroupRun(run))
                run = []
            plan.append(i)
            fast.append(False)
        lo += n
    if run:
        plan.append(loop_kernel.GroupRun(run))
    return plan, fast


def _loop_compiled_arena(arena, astate) -> bool:
    from .. import loop_kernel
    return loop_kernel.arena_supported(arena, astate)


def _loop_moves_compiled(spec: LoopSpec, state: LoopState) -> int:
    """:func:`.move_loop._loop_moves` with the whole move in C (``zl_loop_run`` /
    ``zl_loop_post`` in zl_move.c) for the raycast arena's C kernel. When every group runs in C
    (ZL groups, and Q groups whose arithmetic C reproduces), one C call makes the moves up to the
    next compaction (or route record); else each move is the outcomes, the groups in order (ZL in
    C, Q in torch), the rest of the move in C and the Q updates. The per-agent tensors are owned
    here and updated in place by C; the records are written into ``rec`` directly. Returns the
    loop count."""
    from .. import kernels, loop_kernel
    arena, T, M, generator, compact = spec.arena, spec.T, spec.M, spec.generator, spec.compact
    cell, routes, bar, stream = spec.cell, spec.routes, spec.bar, spec.stream
    ctrls, sizes, cstates, rec = state.ctrls, state.sizes, state.cstates, state.rec
    gid, trial, k, active = state.gid, state.trial, state.k, state.active
    astate, sensors, start_sensors = state.astate, state.sensors, state.start_sensors
    visited, start_visited = state.visited, state.start_visited
    lib = loop_kernel._typed_post(stream.lib)
    fast = arena._fast
    s0 = arena.reset(1)
    start = (float(s0.x[0]), float(s0.y[0]), float(s0.heading[0]))
    route_last = routes.last
    own = lambda t: t.contiguous().clone()                                  # noqa: E731
    x, y, th, dist = (own(t) for t in (astate.x, astate.y, astate.heading, astate.distance))
    nfwd, nmov = own(astate.n_forward), own(astate.n_moves)
    # several layouts (zltorch.arena.multi): each agent's layout, and the layouts' start poses
    layout = getattr(astate, "layout", None)
    layout = None if layout is None else own(layout.long())
    starts = (None if layout is None
              else arena.start_poses.to(torch.float32).double().contiguous())
    sensors, start_sensors = own(sensors), own(start_sensors)
    gid, trial, k, active = own(gid), own(trial), own(k), own(active)
    visited, start_visited = own(visited), own(start_visited)
    recs = [rec.success, rec.moves, rec.forward, rec.cells, rec.distance]
    assert all(t.is_contiguous() for t in recs)
    n_loop = 0
    n_active = active.shape[0]
    Bc = -1
    while n_active:
        if n_active <= compact * Bc:
            keep = active.nonzero().squeeze(1)
            ctrls, cstates, sizes = compact_groups(keep, ctrls, cstates, sizes)
            x, y, th, dist, nfwd, nmov = (t[keep] for t in (x, y, th, dist, nfwd, nmov))
            if layout is not None:
                layout = layout[keep]
            sensors, start_sensors = sensors[keep], start_sensors[keep]
            gid, trial, k, active = gid[keep], trial[keep], k[keep], active[keep]
            visited, start_visited = visited[keep], start_visited[keep]
            Bc = -1
        if Bc != gid.shape[0]:
            Bc = gid.shape[0]
            slices = group_slices(sizes)
            plan, fast_ctrl = zl_plan(ctrls, cstates, sizes)
            trial_reset = [i for i, c in enumerate(ctrls)
                           if fast_ctrl[i] and c.params.trace_reset == "trial"]
            # Every group in C (ZL groups and Q groups whose arithmetic C reproduces)?
            items = None
            if all(not isinstance(it, int)
                   or loop_kernel.QLoopGroup.supports(ctrls[it], cstates[it]) for it in plan):
                pairs, qgroups = [], []
                for item in plan:
                    if isinstance(item, int):
                        qsl = slices[item]
                        qg = loop_kernel.QLoopGroup(ctrls[item], cstates[item],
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
            is_route = routes.rows(gid)
            if is_route is not None:
                is_route = is_route.contiguous()
            route_gid, route_trial = e(Bc, dtype=torch.long), e(Bc, dtype=torch.long)
            route_pose = e((Bc, 3), dtype=torch.float64)
            ptr = lambda t: None if t is None else t.data_ptr()                # noqa: E731
            ctx = loop_kernel.LoopCtx(Bc, T, M, route_last, COVER_SIDE, 1, cell, *start,
                               fast._gp, loop_kernel.fn_address(fast._outcomes),
                               loop_kernel.fn_address(fast._step),
                               *[ptr(t) for t in (
                                   x, y, th, dist, nfwd, nmov, nx, ny, nth, ndist, nnfwd, nnmov,
                                   step_actions, wasted, sensors, sensors2, start_sensors,
                                   outcomes, collided, actions, trial, k, gid, active,
                                   active_prev, end, visited, start_visited, *recs, is_route,
                                   route_gid, route_trial, route_pose, layout, starts)],
                               n_active, 0, 0, -1, 0, kernels.loop_threads(Bc))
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
                routes.record_first(ctx.n_route, route_gid, route_pose, route_trial)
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
                loop_kernel.act_groups(item, stream, sensors, outcomes, trial,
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
            routes.record_first(ctx.n_route, route_gid, route_pose, route_trial)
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
