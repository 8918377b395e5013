"""The compiled experiment loop (zltorch.loop_kernel) against the torch loop: same numbers."""

import math

import pytest
import torch

from zltorch import loop_kernel as loop
from zltorch.agents.controllers import QController, ZLController
from zltorch.agents.qlearning import QParams
from zltorch.arena.raycast import RaycastArena
from zltorch.experiment import simulate
from zltorch.params import ZLParams

pytestmark = pytest.mark.skipif(not loop.loop_available(),
                                reason="compiled loop not available (no kernel or inexact stream)")


def test_stream_reproduces_torch_draws_and_generator_state():
    g1, g2 = torch.Generator().manual_seed(7), torch.Generator().manual_seed(7)
    with loop.Stream(g2) as s:
        for n in (16, 17, 180, 545, 36000, 36011):
            assert torch.equal(torch.randn(60, n // 60 + 1, 3, generator=g1),
                               s.randn(60, n // 60 + 1, 3))
            assert torch.equal(torch.randint(0, 3, (60, n // 60 + 1), generator=g1),
                               s.randint(3, 60, n // 60 + 1))
            assert torch.equal(torch.rand(n, generator=g1, dtype=torch.float64),
                               s.rand(n, dtype=torch.float64))
            assert torch.equal(torch.rand(n, 3, generator=g1), s.rand(n, 3))
    assert torch.equal(g1.get_state(), g2.get_state())
    assert torch.equal(torch.randn(100, generator=g1), torch.randn(100, generator=g2))


def _groups():
    B = 6
    raw = torch.tensor([False, True] * (B // 2))
    zl = [ZLController(ZLParams(), raw),
          ZLController(ZLParams(trace_reset="trial", no_response="wasted", noise_dist="uniform"),
                       raw),
          ZLController(ZLParams(trace_reset="never", w_bound="none",
                                cs_intensity=torch.linspace(0.5, 1.5, B, dtype=torch.float64)),
                                raw)]
    q = QController(QParams(epsilon=torch.full((B,), 0.1, dtype=torch.float64),
                            epsilon_trials=torch.tensor([3.0, math.inf] * (B // 2),
                                                        dtype=torch.float64),
                            lr_power=torch.linspace(0, 1, B, dtype=torch.float64)), raw)
    return [(zl[0], B), (q, B), (zl[1], B), (zl[2], B)]


def _assert_loops_agree(make_arena, make_groups, trials, moves, seed, route_agents, route_last):
    """The compiled loop and the torch loop (compiled=False) from the same seed: the same records,
    routes, loop moves, final generator state and next draws."""
    out = []
    for compiled in (False, True):
        g = torch.Generator().manual_seed(seed)
        rec, (buf, _), n = simulate(make_arena(), make_groups(), trials, moves, g,
                                    route_agents=route_agents, route_last=route_last,
                                    compiled=compiled)
        out.append((rec, buf, n, g.get_state(), torch.rand(4, generator=g)))
    (r0, b0, n0, s0, x0), (r1, b1, n1, s1, x1) = out
    assert n0 == n1
    for f in ("success", "moves", "forward", "distance", "cells"):
        assert torch.equal(getattr(r0, f), getattr(r1, f)), f
    assert len(b0) == len(b1)
    assert all(torch.equal(a, b) for u, v in zip(b0, b1) for a, b in zip(u, v))
    assert torch.equal(s0, s1) and torch.equal(x0, x1)


@pytest.mark.parametrize("seed", [0, 3])
def test_compiled_loop_equals_torch_loop(seed):
    _assert_loops_agree(RaycastArena, _groups, 6, 50, seed, (0, 7, 13), 3)


def _groups_q_in_c():
    B = 6
    raw = torch.tensor([False, True] * (B // 2))
    f64 = lambda *v: torch.tensor(v * (B // len(v)), dtype=torch.float64)  # noqa: E731
    qs = [QParams(), QParams(epsilon=0.1), QParams(epsilon=0.2, epsilon_trials=3.0),
          QParams(lr_numerator=f64(0.5, 1.6, 3.0), gamma=f64(0.0, 0.9, 0.99),
                  punishment=f64(1.0, 2.0), epsilon=f64(0.0, 0.3),
                  epsilon_trials=f64(2.0, math.inf)),
          QParams(epsilon=f64(0.05, 0.2))]
    out = [(ZLController(ZLParams(), raw), B)]
    for p in qs:
        c = QController(p, raw)
        assert loop.QLoopGroup.supports(c, c.init())
        out.append((c, B))
    out.append((ZLController(ZLParams(trace_reset="trial"), raw), B))
    return out


@pytest.mark.parametrize("seed", [1, 2])
def test_compiled_loop_with_q_in_c_equals_torch_loop(seed):
    _assert_loops_agree(RaycastArena, _groups_q_in_c, 8, 60, seed, (0, 9, 20), 4)


def test_compiled_loop_on_the_grid_arena_equals_torch_loop():
    from zltorch.arena.grid import GridArena
    _assert_loops_agree(GridArena, _groups, 5, 40, 4, (1, 8), 2)


@pytest.mark.parametrize("lr_power", [1.0, "per-agent"])
def test_compiled_loop_with_q_only_equals_torch_loop(lr_power):
    B = 8
    raw = torch.tensor([False, True] * (B // 2))
    power = (torch.linspace(0.0, 1.0, B, dtype=torch.float64) if lr_power == "per-agent"
             else lr_power)

    def groups():
        return [(QController(QParams(lr_power=power, epsilon=0.05), raw), B),
                (QController(QParams(), raw), B)]
    _assert_loops_agree(RaycastArena, groups, 6, 80, 11, (2, 12), 2)
