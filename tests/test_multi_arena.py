"""Many layouts in one batch (zltorch.arena.multi): each agent's run is its layout's run alone,
exactly, in the C and torch arenas and in the experiment loop (compiled and torch)."""

from __future__ import annotations

import pytest
import torch

from zltorch.agents.controllers import make_controller
from zltorch.agents.qlearning import QParams
from zltorch.arena import MultiArenaState, MultiRaycastArena, RaycastArena, make_arena
from zltorch.experiment import simulate
from zltorch.params import ZLParams

LAYOUTS = ["paper", "field", "sparse:3", "corridors:1"]


def _random_walk(arena, state, n_moves, seed):
    """Poses, sensors, outcomes and collisions of a random walk with restarts on collision."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(n_moves):
        o = arena.outcomes(state)
        # mostly safe moves, so the walk explores; sometimes any move
        safe = torch.multinomial((~o).float() + 1e-3, 1, generator=g)[:, 0]
        anyway = torch.randint(0, 3, safe.shape, generator=g)
        a = torch.where(torch.rand(safe.shape, generator=g) < 0.1, anyway, safe)
        sensors, collided, state = arena.step(state, a, outcomes=o)
        out.append((o, sensors, collided, state.x.clone(), state.y.clone(),
                    state.heading.clone(), state.distance.clone(), state.n_forward.clone()))
        state = arena.reset(state.batch_size, state=state, where=collided)
    return [torch.stack(t) for t in zip(*out)]


@pytest.mark.parametrize("backend", ["c", "torch"])
def test_each_agent_moves_as_in_its_layout_alone(backend):
    B = 24
    al = torch.arange(B) % len(LAYOUTS)
    multi = MultiRaycastArena(LAYOUTS, agent_layout=al, backend=backend)
    assert multi.backend == backend
    joint = _random_walk(multi, multi.reset(B), 150, seed=3)
    for lay_i, lay in enumerate(LAYOUTS):
        rows = (al == lay_i).nonzero()[:, 0]
        alone_arena = make_arena(lay, backend=backend)
        # the same walk: the random draws are per batch row, so run all B rows in this layout
        alone = _random_walk(alone_arena, alone_arena.reset(B), 150, seed=3)
        for j, (a, b) in enumerate(zip(joint, alone)):
            if j == 0:      # outcomes feed the draws: the rows differ once the layouts differ
                pass
            assert torch.equal(a[:, rows], b[:, rows]), (lay, j)


def test_one_layout_equals_the_plain_arena_bit_for_bit():
    plain = RaycastArena("field")
    multi = MultiRaycastArena(["field"])
    a = _random_walk(plain, plain.reset(16), 120, seed=5)
    b = _random_walk(multi, multi.reset(16), 120, seed=5)
    assert all(torch.equal(x, y) for x, y in zip(a, b))


def _records(arena, kind, B, compiled, seed=1, compact=0.0):
    zp, qp = ZLParams(), QParams()
    ctrl = make_controller([kind] * B, zp, qp, "auto")
    g = torch.Generator().manual_seed(seed)
    rec, _, _ = simulate(arena, [(ctrl, B)], 6, 120, g, compact=compact, compiled=compiled)
    return rec


@pytest.mark.parametrize("kind", ["zl", "q4"])
@pytest.mark.parametrize("compiled", [None, False])
def test_experiment_rows_equal_their_layout_alone(kind, compiled):
    """Without compaction every draw is per batch row, so row b of a batch in several layouts is
    row b of the same batch all in b's layout: the records must be equal, exactly."""
    B = 16
    al = torch.arange(B) % 3
    lays = LAYOUTS[:3]
    joint = _records(MultiRaycastArena(lays, agent_layout=al), kind, B, compiled)
    for i, lay in enumerate(lays):
        rows = (al == i).nonzero()[:, 0]
        alone = _records(make_arena(lay), kind, B, compiled)
        for f in ("success", "moves", "forward", "cells", "distance"):
            assert torch.equal(getattr(joint, f)[rows], getattr(alone, f)[rows]), (lay, f)


def test_compiled_loop_equals_torch_loop_with_compaction():
    B = 18
    arena = MultiRaycastArena(LAYOUTS[:3], agent_layout=torch.arange(B) % 3)
    a = _records(arena, "zl", B, None, compact=0.75)
    b = _records(arena, "zl", B, False, compact=0.75)
    for f in ("success", "moves", "forward", "cells", "distance"):
        assert torch.equal(getattr(a, f), getattr(b, f)), f


def test_states_carry_the_layout_and_bad_input_is_named():
    arena = MultiRaycastArena(["paper", "open"], agent_layout=[1, 0])
    s = arena.reset(5)
    assert isinstance(s, MultiArenaState) and s.layout.tolist() == [1, 0, 1, 0, 1]
    sub = s.select(torch.tensor([0, 1]))
    assert isinstance(sub, MultiArenaState) and sub.layout.tolist() == [1, 0]
    _, _, s2 = arena.step(s, torch.zeros(5, dtype=torch.long))
    assert isinstance(s2, MultiArenaState) and torch.equal(s2.layout, s.layout)
    r = arena.reset(5, state=s2, where=torch.tensor([True, False, True, False, False]))
    assert float(r.x[0]) == arena.start_poses[1, 0] and float(r.x[2]) == arena.start_poses[1, 0]
    with pytest.raises(ValueError, match="agent_layout"):
        MultiRaycastArena(["paper", "open"], agent_layout=[2])
    with pytest.raises(ValueError, match="non-empty"):
        MultiRaycastArena([])
    with pytest.raises(ValueError, match="free_poses"):
        arena.free_poses()
