"""Batched tabular Q-learning, the comparison agent of Gutnisky & Zanutto (2004), §4.4 and Table 4.

The paper runs two Q-learning agents: one on the 32 raw sensor states (``sum(bit_k << k)`` over the
five sensors) and one on the 4 free-path codes (``0 ahead, 1 left, 2 right, 3 no signal``; see
docs/architecture.md). Both use Watkins' one-step rule with a visit-count learning rate

    (Q1)  n(i, a) <- n(i, a) + 1
    (Q2)  eta     =  c / n(i, a)                                   Table 4: c = "1,6"
    (Q3)  Q(i, a) <- Q(i, a) + eta * (r + gamma * (1 - terminal) * max_a' Q(i', a') - Q(i, a))

with ``r = -punishment`` on a collision and 0 otherwise (Table 4: punishment 1), and greedy action
selection with uniformly random tie-breaking (§4.3: "the best performance is achieved without
forcing any exploration").

Readings that the paper leaves open (reading notes, row 21):

- ``"1,6"`` is read as a decimal comma, c = 1.6 (default). The alternative reading 1/6 is one
  keyword away: ``QParams.from_reading("1/6")``. With c = 1.6 the first update of a pair
  overshoots (eta = 1.6 > 1), which is what the table says; we do not cap it.
- The discount factor is not given; ``gamma = 0.9`` by default (see ``QParams``).

Everything is batched over a leading agent dimension B (one naive agent per repetition); resets and
inactive agents are masks, never Python branches over agents.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch

__all__ = [
    "LR_READINGS",
    "QParams",
    "QState",
    "initial_state",
    "act",
    "act_unchecked",
    "collision_reward",
    "update",
    "update_unchecked",
    "reset",
]

# The two readings of Table 4's learning-rate numerator "1,6".
LR_READINGS: dict[str, float] = {"1.6": 1.6, "1/6": 1.0 / 6.0}


@dataclass(frozen=True)
class QParams:
    """Constants of the Q-learning agent (Table 4). Scalars; validated on construction.

    gamma = 0.9 (not in the paper): the only reinforcement is the punishment at a collision, and the
    episode ends there. With gamma = 0 only the state-action pair immediately before a collision
    would ever become negative; a discount < 1 lets the punishment propagate back so that states
    that lead to a collision a few moves later also look bad (0.9**k after k moves), while keeping
    the values bounded in the non-terminating 400-step trials.
    """

    lr_numerator: float = 1.6  # c in eta = c / n(i, a), Table 4 "1,6" read as a decimal comma
    gamma: float = 0.9  # discount factor, not in the paper (see class docstring)
    punishment: float = 1.0  # magnitude of the reinforcement on collision, Table 4; r = -punishment
    epsilon: float = 0.0  # probability of a uniformly random action, §4.3: greedy was best

    def __post_init__(self) -> None:
        _check("lr_numerator", self.lr_numerator, 0.0, float("inf"), "(0, inf)", open_low=True)
        _check("gamma", self.gamma, 0.0, 1.0, "[0, 1]")
        _check("punishment", self.punishment, 0.0, float("inf"), "[0, inf)")
        _check("epsilon", self.epsilon, 0.0, 1.0, "[0, 1]")

    @classmethod
    def from_reading(cls, lr_reading: str = "1.6", **kwargs) -> "QParams":
        """Build params from a reading of Table 4's "1,6": ``"1.6"`` (decimal comma) or ``"1/6"``."""
        if lr_reading not in LR_READINGS:
            raise ValueError(
                f"lr_reading={lr_reading!r} is not a known reading of Table 4's '1,6'; "
                f"expected one of {sorted(LR_READINGS)}"
            )
        return cls(lr_numerator=LR_READINGS[lr_reading], **kwargs)

    def replace(self, **changes) -> "QParams":
        return replace(self, **changes)


def _check(name: str, value, low: float, high: float, text: str, open_low: bool = False) -> None:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"QParams.{name}={value!r} is not a number; expected a float in {text}") from None
    bad = v != v or v < low or v > high or (open_low and v == low)
    if bad:
        raise ValueError(f"QParams.{name}={value!r} is out of range; expected a value in {text}")


@dataclass
class QState:
    """The tensors that change: ``q`` (B, S, A) action values, ``n`` (B, S, A) visit counts (long)."""

    q: torch.Tensor
    n: torch.Tensor

    @property
    def n_agents(self) -> int:
        return self.q.shape[0]

    @property
    def n_states(self) -> int:
        return self.q.shape[1]

    @property
    def n_actions(self) -> int:
        return self.q.shape[2]


def initial_state(
    n_agents: int, n_states: int, n_actions: int = 3, dtype: torch.dtype = torch.float32, device=None
) -> QState:
    """A naive agent per row: Q = 0, n = 0.

    >>> s = initial_state(50, 4)        # 50 repetitions of the 4-state agent
    >>> s.q.shape, s.n.shape
    (torch.Size([50, 4, 3]), torch.Size([50, 4, 3]))
    """
    for name, v in (("n_agents", n_agents), ("n_states", n_states), ("n_actions", n_actions)):
        if int(v) != v or v < 1:
            raise ValueError(f"{name}={v!r} must be a positive integer")
    shape = (int(n_agents), int(n_states), int(n_actions))
    return QState(
        q=torch.zeros(shape, dtype=dtype, device=device),
        n=torch.zeros(shape, dtype=torch.long, device=device),
    )


def _check_obs(obs: torch.Tensor, qstate: QState, name: str) -> None:
    if obs.shape != (qstate.n_agents,):
        raise ValueError(f"{name} has shape {tuple(obs.shape)}; expected ({qstate.n_agents},)")
    if obs.numel() and (int(obs.min()) < 0 or int(obs.max()) >= qstate.n_states):
        raise ValueError(
            f"{name} has values in [{int(obs.min())}, {int(obs.max())}]; expected states in "
            f"[0, {qstate.n_states - 1}]"
        )


def act(
    params: QParams, qstate: QState, obs: torch.Tensor, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Greedy action with uniformly random tie-breaking; epsilon-greedy when ``params.epsilon > 0``.

    obs (B,) long state index -> actions (B,) long in {0 forward, 1 left, 2 right}.

    Ties are broken by drawing a uniform key per action and taking the largest key among the
    maximal actions, so each maximal action is chosen with probability 1/|argmax set|. Ties matter
    here: a naive agent's table is all zeros, and actions never followed by a collision stay at
    exactly 0, so without random tie-breaking every agent would always start by going forward.

    >>> a = act(QParams(), initial_state(8, 4), torch.zeros(8, dtype=torch.long), torch.Generator().manual_seed(0))
    >>> a.shape
    torch.Size([8])
    """
    obs = obs.long()
    _check_obs(obs, qstate, "obs")
    return act_unchecked(params, qstate, obs, generator)


def act_unchecked(params: QParams, qstate: QState, obs: torch.Tensor,
                  generator: torch.Generator | None = None,
                  rows: torch.Tensor | None = None) -> torch.Tensor:
    """:func:`act` without the checks of ``obs`` (long, (B,), states in range), for a caller that
    made it so (the experiment's controller, every move); ``rows`` may pass ``arange(B)``."""
    b = torch.arange(qstate.n_agents, device=obs.device) if rows is None else rows
    q_s = qstate.q[b, obs]  # (B, A)
    is_max = q_s == q_s.max(dim=-1, keepdim=True).values  # (B, A)
    keys = torch.rand(q_s.shape, generator=generator, device=q_s.device)  # (B, A)
    greedy = torch.where(is_max, keys, -1.0).argmax(dim=-1)  # (B,)
    if params.epsilon <= 0.0:
        return greedy
    # epsilon-greedy: draw both numbers for every agent so the stream does not depend on the outcome
    explore = torch.rand(qstate.n_agents, generator=generator, device=q_s.device) < params.epsilon
    random_a = torch.randint(
        qstate.n_actions, (qstate.n_agents,), generator=generator, device=q_s.device
    )
    return torch.where(explore, random_a, greedy)


def collision_reward(params: QParams, collided: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Table 4: r = -punishment after a collision, 0 otherwise. collided (B,) bool -> (B,) float."""
    return -params.punishment * collided.to(dtype)


def update(
    params: QParams,
    qstate: QState,
    obs: torch.Tensor,
    actions: torch.Tensor,
    reward: torch.Tensor,
    next_obs: torch.Tensor,
    terminal: torch.Tensor,
    mask: torch.Tensor | None = None,
) -> QState:
    """One Q-learning update (Eqs. Q1-Q3 in the module docstring) for each active agent.

    obs, actions, next_obs (B,) long; reward (B,) float (use ``collision_reward``); terminal (B,)
    bool (a collision ends the trial: no bootstrap from ``next_obs``, whose value is then ignored);
    mask (B,) bool, agents to update (default all). Inactive agents are returned unchanged.
    Returns a new QState; the input is not modified.
    """
    obs, actions, next_obs = obs.long(), actions.long(), next_obs.long()
    _check_obs(obs, qstate, "obs")
    _check_obs(next_obs, qstate, "next_obs")
    if actions.shape != obs.shape or (
        actions.numel() and (int(actions.min()) < 0 or int(actions.max()) >= qstate.n_actions)
    ):
        raise ValueError(
            f"actions must have shape {tuple(obs.shape)} and values in [0, {qstate.n_actions - 1}]; "
            f"got shape {tuple(actions.shape)}"
        )
    return update_unchecked(params, qstate, obs, actions, reward, next_obs, terminal, mask)


def update_unchecked(params: QParams, qstate: QState, obs: torch.Tensor, actions: torch.Tensor,
                     reward: torch.Tensor, next_obs: torch.Tensor, terminal: torch.Tensor,
                     mask: torch.Tensor | None = None,
                     rows: torch.Tensor | None = None) -> QState:
    """:func:`update` without the checks of ``obs``, ``actions`` and ``next_obs`` (long, (B,),
    in range), for a caller that made them so (the experiment's controller, every move);
    ``rows`` may pass ``arange(B)``."""
    B = qstate.n_agents
    dev = qstate.q.device
    if mask is None:
        mask = torch.ones(B, dtype=torch.bool, device=dev)
    b = torch.arange(B, device=dev) if rows is None else rows

    # Eq. Q1: count the visit first, so the first update of a pair uses eta = c / 1.
    n_old = qstate.n[b, obs, actions]  # (B,)
    n_new_sa = n_old + mask.long()  # (B,)
    # Eq. Q2: eta = c / n; inactive agents get eta = 0 (n may still be 0 for them).
    eta = torch.where(mask, params.lr_numerator / n_new_sa.clamp(min=1).to(qstate.q.dtype), 0.0)
    # Eq. Q3: bootstrap from the old table, no bootstrap after a terminal transition.
    q_sa = qstate.q[b, obs, actions]  # (B,)
    q_next = qstate.q[b, next_obs].max(dim=-1).values  # (B,)
    not_term = (~terminal.bool()).to(qstate.q.dtype)
    target = reward.to(qstate.q.dtype) + params.gamma * not_term * q_next
    q_new_sa = q_sa + eta * (target - q_sa)

    q = qstate.q.clone()
    n = qstate.n.clone()
    q[b, obs, actions] = q_new_sa
    n[b, obs, actions] = n_new_sa
    return QState(q=q, n=n)


def reset(qstate: QState, where: torch.Tensor) -> QState:
    """Make the agents where ``where`` (B,) bool naive again (Q = 0, n = 0): a new repetition (§4.3)."""
    w = where.bool().view(-1, 1, 1)  # (B, 1, 1)
    return QState(
        q=torch.where(w, torch.zeros_like(qstate.q), qstate.q),
        n=torch.where(w, torch.zeros_like(qstate.n), qstate.n),
    )
