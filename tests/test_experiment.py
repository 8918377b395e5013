"""The experiment engine (zltorch/experiment/): the declared interfaces, Q agents against a scalar
tabular replay, per-agent resets, frozen finished agents, determinism."""

from __future__ import annotations

import math

import pytest
import torch

from zltorch.agents import qlearning as ql
from zltorch.agents.controllers import QController, ZLController, sensor_codes
from zltorch.arena.freepath import free_path, raw_code
from zltorch.arena.grid import GridArena
from zltorch.arena.raycast import RaycastArena
from zltorch.experiment import (
    Arena,
    Controller,
    ExperimentConfig,
    per_trial_rows,
    run_agents,
    run_experiment,
    simulate,
    spin_check,
)
from zltorch.experiment.protocols import ARENA_MEMBERS, CONTROLLER_MEMBERS
from zltorch.params import ZLParams


@pytest.fixture(scope="module")
def arena():
    torch.set_num_threads(1)
    return RaycastArena()


class Scripted:
    """Each agent repeats its own fixed action; records the pose it acts from."""

    def __init__(self, actions):
        self.actions = torch.as_tensor(actions, dtype=torch.long)
        self.n_agents = len(actions)
        self.log = []

    # Capabilities (zltorch.experiment.protocols.Controller): reads the pose, may not move.
    needs_outcomes = False
    reads_arena_state = True
    wastes_moves = True

    def init(self, generator=None):
        return None

    def select(self, index, cstate):
        raise AssertionError("the test runs with compaction off")

    def act(self, cstate, sensors, arena, astate, trial, generator=None, outcomes=None):
        self.log.append((astate.x.clone(), astate.y.clone(), astate.heading.clone(), trial.clone()))
        return self.actions.clone(), None

    def learn(self, cstate, pending, sensors2, collided, active):
        return cstate

    def new_trial(self, cstate, where):
        return cstate


class LoggingQ(QController):
    """A QController that keeps every transition it learns from, and its last state."""

    def __post_init__(self):
        super().__post_init__()
        self.log = []

    def learn(self, cstate, pending, sensors2, collided, active):
        obs, actions = pending
        self.log.append((obs.clone(), actions.clone(), collided.clone(), self.obs(sensors2).clone(),
                         active.clone(), cstate.q.clone()))
        self.last = super().learn(cstate, pending, sensors2, collided, active)
        return self.last


def test_every_collaborator_declares_its_interface(arena):
    ctrls = [ZLController(ZLParams(), torch.zeros(2, dtype=torch.bool)),
             ZLController(ZLParams(no_response="wasted"), torch.zeros(2, dtype=torch.bool)),
             QController(ql.QParams(), torch.zeros(2, dtype=torch.bool)), Scripted([0, 1])]
    for c in ctrls:
        assert isinstance(c, Controller), type(c)
        assert all(isinstance(getattr(c, f), bool)
                   for f in ("needs_outcomes", "reads_arena_state", "wastes_moves"))
    assert [c.wastes_moves for c in ctrls] == [False, True, False, True]
    for a in (arena, GridArena()):
        assert isinstance(a, Arena), type(a)
        assert all(hasattr(a, m) for m in ARENA_MEMBERS)


def test_an_undeclared_collaborator_is_named(arena):
    class Bare:                                       # a controller with no capability flags
        n_agents = 2

        def init(self, generator=None):
            return None

    g = torch.Generator().manual_seed(0)
    missing = [m for m in CONTROLLER_MEMBERS if not hasattr(Bare(), m)]
    with pytest.raises(TypeError, match="controller Bare does not declare " + ", ".join(missing)):
        simulate(arena, [(Bare(), 2)], 1, 5, g)
    with pytest.raises(TypeError, match="arena object does not declare cover_cell"):
        simulate(object(), [(Scripted([0, 0]), 2)], 1, 5, g)


def test_sensor_codes_match_the_arena_helpers():
    bits = torch.tensor([[(c >> k) & 1 for k in range(5)] for c in range(32)], dtype=torch.bool)
    raw, fp = sensor_codes(bits)
    assert torch.equal(raw, raw_code(bits)) and torch.equal(fp, free_path(bits))


def test_zl_cs_vectors():
    ctrl = ZLController(ZLParams(), torch.tensor([False, True]))
    bits = torch.tensor([[True, False, False, False, False]] * 2)     # left-facing sees a wall
    cs = ctrl.cs(bits)
    assert torch.allclose(cs[0], torch.tensor([1.0, 0, 0, 0.15, 0, 0]))   # free ahead + CX
    assert torch.allclose(cs[1], torch.tensor([1.0, 0, 0, 0, 0, 0.15]))   # raw bit 0 + CX


@pytest.mark.parametrize("kind", ["q4", "q32"])
def test_engine_q_learning_equals_scalar_replay(arena, kind):
    """The batched Q agents in the engine learn exactly what a plain-dict Watkins agent learns from
    the same transitions (terminal at a collision, bootstrap at the 400-move cut, no update once
    finished), act greedily on the table they hold, and see consistent observations."""
    B, T, M = 6, 6, 25
    params = ql.QParams()
    ctrl = LoggingQ(params, torch.full((B,), kind == "q32"))
    g = torch.Generator().manual_seed(3)
    rec, _, _ = simulate(arena, [(ctrl, B)], T, M, g, compact=0.0)
    start_obs = ctrl.obs(arena.sense(arena.reset(1)))[0]
    for b in range(B):
        Q, N = {}, {}
        prev_next, prev_end = None, True
        n_moves = 0
        for obs, act, col, nxt, active, q_before in ctrl.log:
            if not active[b]:
                continue
            s, a, s2, c = int(obs[b]), int(act[b]), int(nxt[b]), bool(col[b])
            # greedy on the table the agent held (ties broken at random)
            row = [Q.get((s, j), 0.0) for j in range(3)]
            assert math.isclose(row[a], max(row), abs_tol=1e-6)
            assert torch.allclose(q_before[b, s], torch.tensor(row, dtype=q_before.dtype),
                                  atol=1e-6)
            # observation bookkeeping: after a trial end the agent is back at the start
            assert s == (int(start_obs) if prev_end else prev_next)
            # Watkins' rule with eta = c / n(s, a), written out here
            N[(s, a)] = N.get((s, a), 0) + 1
            target = (-params.punishment if c else 0.0) + (0.0 if c else params.gamma * max(
                Q.get((s2, j), 0.0) for j in range(3)))
            old = Q.get((s, a), 0.0)
            Q[(s, a)] = old + params.lr_numerator / N[(s, a)] * (target - old)
            n_moves += 1
            prev_end = c or n_moves == M
            if prev_end:
                n_moves = 0
            prev_next = s2
        for (s, a), v in Q.items():
            assert math.isclose(float(ctrl.last.q[b, s, a]), v, rel_tol=1e-5, abs_tol=1e-6)
        assert int(ctrl.last.n[b].sum()) == int(rec.moves[b].sum())


def _moves_to_collision(arena, action, limit=100):
    st = arena.reset(1)
    for i in range(limit):
        _, col, st = arena.step(st, torch.tensor([action]))
        if col[0]:
            return i + 1
    return None


def test_per_agent_resets(arena):
    """Agent 1 (always left) collides at move c of every trial and restarts at the start pose;
    agent 0 (always forward) is never interrupted by it and runs its M-move trials to the end."""
    n_fwd, c = _moves_to_collision(arena, 0), _moves_to_collision(arena, 1)
    assert n_fwd is not None and c is not None and c + 1 < n_fwd, "layout: start corridor changed"
    T, M = 4, n_fwd - 1
    ctrl = Scripted([0, 1])
    rec, _, n_loop = simulate(arena, [(ctrl, 2)], T, M, torch.Generator().manual_seed(0),
                              compact=0.0)
    assert rec.success[0].all() and (rec.moves[0] == M).all() and (rec.forward[0] == M).all()
    assert not rec.success[1].any() and (rec.moves[1] == c).all() and (rec.forward[1] == 0).all()
    assert n_loop == T * M                                             # the slowest agent's moves
    x0, y0, h0 = arena.start_pose
    xs = torch.stack([e[0] for e in ctrl.log])
    ys = torch.stack([e[1] for e in ctrl.log])
    trials = torch.stack([e[3] for e in ctrl.log])
    # agent 1 acts from the start pose at moves 0, c, 2c, ... and never in between
    for t in range(T * c):
        at_start = (math.isclose(float(xs[t, 1]), x0, abs_tol=1e-4)
                    and math.isclose(float(ys[t, 1]), y0, abs_tol=1e-4))
        assert at_start == (t % c == 0)
        assert int(trials[t, 1]) == t // c
    # agent 0 goes straight ahead one step per move, back to the start only every M moves
    for t in range(T * M):
        assert math.isclose(float(ys[t, 0]), y0 + arena.step_length * (t % M), abs_tol=1e-3)
        assert int(trials[t, 0]) == t // M
    # agent 1 is frozen once done: its trial counter stays at T
    assert (trials[T * c:, 1] == T).all()


def test_zl_keeps_weights_across_trials_and_records_shapes(arena):
    rec = run_agents("zl", arena, 4, trials=3, moves=15, seed=2, backend="torch")
    assert rec.success.shape == (4, 3) and rec.moves.dtype == torch.long
    assert ((rec.moves >= 1) & (rec.moves <= 15)).all()
    assert (rec.forward <= rec.moves).all() and (rec.cells >= 1).all()
    # trace reset per trial: the engine clears traces (only) of the agents whose trial ended
    ctrl = ZLController(ZLParams(trace_reset="trial"), torch.zeros(3, dtype=torch.bool))
    s = ctrl.init()
    s = s.__class__(**{**s.__dict__, "t_us": torch.ones(3), "w": torch.full_like(s.w, 0.3)})
    s2 = ctrl.new_trial(s, torch.tensor([True, False, True]))
    assert torch.equal(s2.t_us, torch.tensor([0.0, 1.0, 0.0])) and torch.equal(s2.w, s.w)


def test_per_agent_zl_params(arena):
    """The fitting entry point: per-agent ZLParams tensors (K sets x R reps) in one batch."""
    mu = torch.tensor([0.3, 0.3, 0.5, 0.5], dtype=torch.float64)
    rec = run_agents("zl", arena, 4, trials=2, moves=10, zl_params=ZLParams(mu=mu), seed=0,
                     backend="torch")
    assert rec.success.shape == (4, 2)
    with pytest.raises(ValueError):
        run_agents("zl", arena, 3, trials=2, moves=10, zl_params=ZLParams(mu=mu))
    with pytest.raises(ValueError):
        run_agents("dqn", arena, 3, trials=2, moves=10)
    with pytest.raises(ValueError):
        run_agents("q4", arena, 0, trials=2, moves=10)


def test_same_seed_same_records_and_compaction(arena):
    cfg = dict(agents=("zl", "q4", "q32", "zl_raw"), reps=3, trials=4, moves=20, arena=arena,
               backend="torch")
    a = run_experiment(ExperimentConfig(seed=5, **cfg), progress=False)
    b = run_experiment(ExperimentConfig(seed=5, **cfg), progress=False)
    assert per_trial_rows(a, 5) == per_trial_rows(b, 5)
    for n in a.names:
        assert torch.equal(a.records[n].moves, b.records[n].moves)
        assert torch.equal(a.records[n].cells, b.records[n].cells)
    # Dropping finished agents from the batch (compaction) leaves every trial recorded.
    rb = simulate(arena, [(QController(ql.QParams(), torch.tensor([False, True] * 3)), 6)], 5, 30,
                  torch.Generator().manual_seed(1), compact=0.99)[0]
    assert (rb.moves >= 1).all() and (rb.moves <= 30).all()
    assert ((rb.moves == 30) | ~rb.success).all()


def test_routes_are_whole_trials_of_the_last_trials(arena):
    T, M = 5, 30
    res = run_experiment(ExperimentConfig(agents=("q4", "zl"), reps=3, trials=T, moves=M,
                                          arena=arena, route_reps=2, route_last=2, seed=1),
                         progress=False)
    x0, y0, _ = arena.start_pose
    for name, route in res.routes.items():
        assert route is not None and route.trial >= T - 2 and route.repetition < 2
        assert route.poses.shape == (route.moves + 1, 3)
        assert route.moves == int(res.records[name].moves[route.repetition, route.trial])
        success = res.records[name].success[route.repetition, route.trial]
        assert route.collided == (not bool(success))
        assert math.isclose(route.poses[0, 0], x0) and math.isclose(route.poses[0, 1], y0)


def test_spin_check_on_the_arenas_free_poses():
    """docs/arena.md, "field": 2,102 free poses, spinning safe from 58.8 %, left safe at the start;
    the grid arena: every free cell x 8 headings, and turning in place never collides there."""
    field = RaycastArena("field")
    poses = field.free_poses()
    assert poses.x.shape[0] >= 2102            # outside the obstacles; some of them touch a wall
    out = spin_check(field)
    assert out["poses"] == 2102 and round(out["spin_left_safe_fraction"], 3) == 0.588
    assert out["spin_left_safe_at_start"] and not out["spin_right_safe_at_start"]
    grid = GridArena()
    free = int((~torch.as_tensor(grid.blocked)).sum())
    assert grid.free_poses().x.shape[0] == 8 * free
    g = spin_check(grid)
    assert g["spin_left_safe_fraction"] == g["spin_right_safe_fraction"] == 1.0
