"""The compiled experiment loop on several threads (zltorch/kernels/zl_loop_par.h) gives the
one-thread loop's numbers bit for bit: records, routes, the generator's final state; with ZL
groups of several reading options, Q groups (in C and in torch), several layouts, compaction, and
route recording."""

from __future__ import annotations

import math
import random

import pytest
import torch

from zltorch import kernels, loop_kernel as loop
from zltorch.arena import MultiRaycastArena, RaycastArena
from zltorch.search.evaluate import Q_SPACE, ZL_SPACE, Candidate, evaluate, params_from_values

pytestmark = pytest.mark.skipif(not loop.loop_available(), reason="no compiled loop here")


def _sample(space, rng):
    out = {}
    for d in space:
        if d.choices:
            out[d.field] = rng.choice(d.choices)
        else:
            x = (math.exp(rng.uniform(math.log(d.low), math.log(d.high))) if d.log
                 else rng.uniform(d.low, d.high))
            out[d.field] = d.to_value(x)
    return out


def _candidates(n_zl, n_q, seed, q_c=True):
    rng = random.Random(seed)
    cands = [Candidate(f"z{i}", "zl", params_from_values("zl", _sample(ZL_SPACE, rng)))
             for i in range(n_zl)]
    for i in range(n_q):
        vals = _sample(Q_SPACE, rng)
        if q_c:      # lr_power 1: the Q update in C (else the Q groups run in torch)
            vals["lr_power"] = 1.0
        cands.append(Candidate(f"q{i}", "q4" if i % 2 else "q32", params_from_values("q", vals)))
    return cands


def _run(threads, cands, reps, arena, trials=8, moves=60, route_reps=0):
    old = kernels.set_kernel_options(threads=threads)
    try:
        g_seed = 11
        rec, route, n_loop, _, _ = evaluate(cands, reps, trials, moves, arena, seed=g_seed,
                                            route_reps=route_reps, route_last=3)
    finally:
        kernels.set_kernel_options(threads=old["threads"])
    return rec, route, n_loop


def _assert_same(a, b):
    rec_a, route_a, n_a = a
    rec_b, route_b, n_b = b
    assert n_a == n_b
    assert rec_a.keys() == rec_b.keys()
    for name in rec_a:
        for field in ("success", "moves", "forward", "cells", "distance"):
            x, y = getattr(rec_a[name], field), getattr(rec_b[name], field)
            assert torch.equal(x, y), (name, field)
    _assert_equal_tree(route_a, route_b)


def _assert_equal_tree(x, y):
    """Equal, exactly, through nested tuples / lists / dicts of tensors and numbers."""
    assert type(x) is type(y)
    if isinstance(x, torch.Tensor):
        assert torch.equal(x, y)
    elif isinstance(x, dict):
        assert x.keys() == y.keys()
        for k in x:
            _assert_equal_tree(x[k], y[k])
    elif isinstance(x, (list, tuple)):
        assert len(x) == len(y)
        for u, v in zip(x, y):
            _assert_equal_tree(u, v)
    else:
        assert x == y


@pytest.mark.parametrize("threads", [2, 3])
def test_zl_and_q_in_several_layouts_equal_one_thread(threads):
    arena = MultiRaycastArena(["paper", "sparse:1", "corridors:2"],
                              agent_layout=torch.arange(3).repeat_interleave(2))
    cands = _candidates(9, 4, seed=3)
    one = _run(1, cands, 6, arena, route_reps=1)
    many = _run(threads, cands, 6, arena, route_reps=1)
    _assert_same(one, many)


def test_q_in_torch_and_one_layout_equal_one_thread():
    # lr_power != 1: the Q groups run in torch between the C parts (the serial per-move path);
    # ZL alone in the plain arena runs every group in C
    cands = _candidates(5, 3, seed=8, q_c=False)
    _assert_same(_run(1, cands, 8, RaycastArena()), _run(2, cands, 8, RaycastArena()))
    zl = _candidates(7, 0, seed=9)
    _assert_same(_run(1, zl, 40, RaycastArena(), moves=120),
                 _run(2, zl, 40, RaycastArena(), moves=120))


def test_the_thread_count_is_the_loops():
    old = kernels.set_kernel_options(threads=2)
    try:
        assert kernels.loop_threads(8) == 2
    finally:
        kernels.set_kernel_options(threads=old["threads"])
