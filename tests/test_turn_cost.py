"""Extension E1 (docs/model.md, not the paper): a cost of turns that do not collide, for ZL
(ZLParams.turn_us, an aversive US) and Q (QParams.turn_punishment). Off by default (the paper,
bit for bit); the compiled loop and the torch loop agree on it exactly; it does what it says."""

from __future__ import annotations

import pytest
import torch

from zltorch.agents.controllers import QController, ZLController
from zltorch.agents.qlearning import QParams, collision_reward, turns_punished
from zltorch.arena import MultiRaycastArena
from zltorch.experiment import simulate
from zltorch.params import ZLParams


def test_off_by_default():
    assert ZLParams().turn_us == 0.0 and QParams().turn_punishment == 0.0
    assert ZLController(ZLParams(), torch.zeros(3, dtype=torch.bool))._turn_us is None
    assert not turns_punished(QParams())
    with pytest.raises(ValueError, match="turn_us"):
        ZLParams(turn_us=-1.0)
    with pytest.raises(ValueError, match="turn_punishment"):
        QParams(turn_punishment=-0.5)


def test_q_reward_of_a_safe_turn():
    p = QParams(punishment=1.0, turn_punishment=0.25)
    collided = torch.tensor([False, False, False, True, True])
    actions = torch.tensor([0, 1, 2, 1, 0])
    r = collision_reward(p, collided, torch.float32, actions)
    assert r.tolist() == [0.0, -0.25, -0.25, -1.0, -1.0]
    # without the extension the actions change nothing
    assert torch.equal(collision_reward(QParams(), collided, torch.float32, actions),
                       collision_reward(QParams(), collided, torch.float32))


def test_zl_us_of_a_safe_turn_reaches_the_move():
    """A ZL agent with turn_us learns inside the move from the US a safe turn brings: its
    weights after one move differ from the paper's agent only where it turned."""
    B = 64
    arena = MultiRaycastArena(["paper"])
    g0, g1 = torch.Generator().manual_seed(4), torch.Generator().manual_seed(4)
    outs = []
    for params, g in ((ZLParams(), g0), (ZLParams(turn_us=2.0), g1)):
        ctrl = ZLController(params, torch.zeros(B, dtype=torch.bool), backend="torch")
        st = ctrl.init(g)
        a_state = arena.reset(B)
        sensors, _, _ = arena.step(a_state, torch.zeros(B, dtype=torch.long))
        outs.append(ctrl.act(st, sensors, arena, a_state, torch.zeros(B, dtype=torch.long), g))
    (resp0, st0), (resp1, st1) = outs
    assert torch.equal(resp0, resp1)           # the US comes after the response
    outcomes = arena.outcomes(arena.reset(B))
    turned_safe = (resp0 > 0) & ~outcomes.gather(1, resp0.clamp(min=0)[:, None])[:, 0]
    assert bool(turned_safe.any())
    differs = (st0.w != st1.w).flatten(1).any(1)
    assert torch.equal(differs, turned_safe)


def _records(compiled, seed=3):
    arena = MultiRaycastArena(["paper", "sparse:2"], agent_layout=[0, 0, 1, 1])
    zp = ZLParams(turn_us=torch.tensor([0.0, 1.0, 2.0, 0.5] * 4, dtype=torch.float64))
    qp = QParams(turn_punishment=torch.tensor([0.0, 0.1, 0.3, 0.05] * 4, dtype=torch.float64),
                 lr_power=1.0)
    q_torch = QParams(turn_punishment=0.2, lr_power=0.5)     # lr_power != 1: Q in torch
    groups = [(ZLController(zp, torch.zeros(16, dtype=torch.bool)), 16),
              (QController(qp, torch.zeros(16, dtype=torch.bool)), 16),
              (QController(q_torch, torch.ones(8, dtype=torch.bool)), 8)]
    g = torch.Generator().manual_seed(seed)
    rec, _, _ = simulate(arena, groups, 8, 80, g, compiled=compiled)
    return rec


def test_compiled_loop_equals_torch_loop_with_the_extension():
    a, b = _records(None), _records(False)
    for field in ("success", "moves", "forward", "cells", "distance"):
        assert torch.equal(getattr(a, field), getattr(b, field)), field


def test_q_spins_less_with_the_extension():
    """In an open room, where turning on the spot is safe, the paper's Q-4 ends up spinning; with
    a cost of turns it moves forward more."""
    arena = MultiRaycastArena(["field"])
    fwd = []
    for tp in (0.0, 0.1):
        ctrl = QController(QParams(turn_punishment=tp), torch.zeros(24, dtype=torch.bool))
        rec, _, _ = simulate(arena, [(ctrl, 24)], 40, 200, torch.Generator().manual_seed(1))
        fwd.append(float(rec.forward[:, -10:].sum()) / float(rec.moves[:, -10:].sum()))
    assert fwd[1] > fwd[0] + 0.1, fwd
