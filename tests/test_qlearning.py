"""Batched Q-learning (Table 4) against a scalar tabular transcription; tie-breaking; validation."""

import math
import random

import pytest
import torch
from scipy import stats

from zltorch.agents.qlearning import (
    LR_READINGS,
    QParams,
    act,
    collision_reward,
    initial_state,
    reset,
    update,
)


def reference_update(Q, N, s, a, r, s2, terminal, c, gamma):
    """Watkins' rule on plain dicts, one agent, written from Table 4 independently of the module."""
    N[(s, a)] = N.get((s, a), 0) + 1
    eta = c / N[(s, a)]
    best_next = 0.0 if terminal else max(Q.get((s2, b), 0.0) for b in range(3))
    old = Q.get((s, a), 0.0)
    Q[(s, a)] = old + eta * (r + gamma * best_next - old)


@pytest.mark.parametrize("c", [1.6, 1.0 / 6.0])
def test_batched_update_matches_scalar_reference(c):
    B, S, A, steps = 8, 5, 3, 300
    params = QParams(lr_numerator=c, gamma=0.9, punishment=1.0)
    rng = random.Random(1234)
    state = initial_state(B, S, A, dtype=torch.float64)
    Qs = [dict() for _ in range(B)]
    Ns = [dict() for _ in range(B)]
    for _ in range(steps):
        obs = [rng.randrange(S) for _ in range(B)]
        acts = [rng.randrange(A) for _ in range(B)]
        nxt = [rng.randrange(S) for _ in range(B)]
        coll = [rng.random() < 0.3 for _ in range(B)]
        active = [rng.random() < 0.8 for _ in range(B)]
        for i in range(B):
            if active[i]:
                reference_update(Qs[i], Ns[i], obs[i], acts[i], -1.0 if coll[i] else 0.0, nxt[i],
                                 coll[i], c, 0.9)
        collided = torch.tensor(coll)
        state = update(
            params, state, torch.tensor(obs), torch.tensor(acts),
            collision_reward(params, collided, torch.float64), torch.tensor(nxt), collided,
            mask=torch.tensor(active),
        )
    for i in range(B):
        for s in range(S):
            for a in range(A):
                assert state.q[i, s, a].item() == pytest.approx(Qs[i].get((s, a), 0.0), abs=1e-12)
                assert state.n[i, s, a].item() == Ns[i].get((s, a), 0)


def test_update_same_state_bootstrap_uses_old_table():
    # s' == s: the target uses max Q(s, .) before this update.
    p = QParams(lr_numerator=1.0, gamma=0.5)
    st = initial_state(1, 1, dtype=torch.float64)
    st.q[0, 0] = torch.tensor([2.0, 0.0, 0.0], dtype=torch.float64)
    z = torch.zeros(1, dtype=torch.long)
    new = update(p, st, z, torch.tensor([1]), torch.zeros(1, dtype=torch.float64), z,
                 torch.tensor([False]))
    assert new.q[0, 0, 1].item() == pytest.approx(1.0)  # 0 + 1 * (0 + 0.5 * 2 - 0)
    assert st.q[0, 0, 1].item() == 0.0  # input untouched


def test_lr_reading():
    assert QParams().lr_numerator == 1.6
    assert QParams.from_reading("1/6").lr_numerator == pytest.approx(1 / 6)
    assert QParams.from_reading("1.6", gamma=0.5).gamma == 0.5
    assert set(LR_READINGS) == {"1.6", "1/6"}
    for reading, first in (("1.6", -1.6), ("1/6", -1 / 6)):
        p = QParams.from_reading(reading)
        st = initial_state(1, 4, dtype=torch.float64)
        z = torch.zeros(1, dtype=torch.long)
        st = update(p, st, z, z, collision_reward(p, torch.tensor([True]), torch.float64), z,
                    torch.tensor([True]))
        assert st.q[0, 0, 0].item() == pytest.approx(first)  # eta = c / 1 on the first visit
        st = update(p, st, z, z, collision_reward(p, torch.tensor([True]), torch.float64), z,
                    torch.tensor([True]))
        assert st.q[0, 0, 0].item() == pytest.approx(first + (p.lr_numerator / 2) * (-1 - first))
    with pytest.raises(ValueError, match="1/7"):
        QParams.from_reading("1/7")


def test_tie_breaking_is_uniform():
    g = torch.Generator().manual_seed(0)
    B = 30000
    st = initial_state(B, 4)
    a = act(QParams(), st, torch.zeros(B, dtype=torch.long), g)
    counts = torch.bincount(a, minlength=3).numpy()
    assert stats.chisquare(counts).pvalue > 1e-3
    assert abs(counts / B - 1 / 3).max() < 0.02
    # Two-way tie: the losing action is never taken, the two tied ones equally often.
    st.q[:, 1] = torch.tensor([0.0, -1.0, 0.0])
    a = act(QParams(), st, torch.ones(B, dtype=torch.long), g)
    counts = torch.bincount(a, minlength=3).numpy()
    assert counts[1] == 0
    assert stats.chisquare(counts[[0, 2]]).pvalue > 1e-3


def test_greedy_picks_max_and_is_deterministic_with_seed():
    B = 64
    st = initial_state(B, 32)
    gen = torch.Generator().manual_seed(3)
    st.q.uniform_(-1, 0, generator=gen)
    obs = torch.randint(32, (B,), generator=gen)
    a = act(QParams(), st, obs, torch.Generator().manual_seed(1))
    expected = st.q[torch.arange(B), obs].argmax(-1)
    assert torch.equal(a, expected)
    a1 = act(QParams(epsilon=0.3), st, obs, torch.Generator().manual_seed(5))
    a2 = act(QParams(epsilon=0.3), st, obs, torch.Generator().manual_seed(5))
    assert torch.equal(a1, a2)


def test_epsilon_one_is_uniform():
    B = 30000
    st = initial_state(B, 1)
    st.q[:, 0] = torch.tensor([1.0, 0.0, 0.0])
    a = act(QParams(epsilon=1.0), st, torch.zeros(B, dtype=torch.long),
            torch.Generator().manual_seed(2))
    assert stats.chisquare(torch.bincount(a, minlength=3).numpy()).pvalue > 1e-3


def test_reset_masks_agents():
    p = QParams()
    st = initial_state(4, 2)
    z = torch.zeros(4, dtype=torch.long)
    coll = torch.ones(4, dtype=torch.bool)
    st = update(p, st, z, z, collision_reward(p, coll), z, coll)
    st = reset(st, torch.tensor([True, False, True, False]))
    assert st.q[[0, 2]].abs().sum() == 0 and st.n[[0, 2]].sum() == 0
    assert (st.q[[1, 3], 0, 0] == -1.6).all() and (st.n[[1, 3], 0, 0] == 1).all()


@pytest.mark.parametrize(
    "field, value",
    [("lr_numerator", 0.0), ("lr_numerator", -1.0), ("gamma", 1.5), ("gamma", -0.1),
     ("punishment", -1.0), ("epsilon", 2.0), ("epsilon", math.nan), ("gamma", "x")],
)
def test_bad_params_raise(field, value):
    with pytest.raises(ValueError, match=field) as err:
        QParams(**{field: value})
    assert "expected" in str(err.value)


def test_bad_obs_raise():
    st = initial_state(3, 4)
    with pytest.raises(ValueError, match="obs"):
        act(QParams(), st, torch.tensor([0, 4, 1]))
    with pytest.raises(ValueError, match="shape"):
        act(QParams(), st, torch.tensor([0, 1]))
