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

import math
from dataclasses import dataclass, replace
from typing import Optional, Union

import torch

__all__ = [
    "LR_READINGS",
    "Q_RANGES",
    "QParams",
    "QState",
    "initial_state",
    "act",
    "act_unchecked",
    "collision_reward",
    "turns_punished",
    "update",
    "update_unchecked",
    "reset",
]

# The two readings of Table 4's learning-rate numerator "1,6".
LR_READINGS: dict[str, float] = {"1.6": 1.6, "1/6": 1.0 / 6.0}


Number = Union[float, int, torch.Tensor]

# Valid ranges: (low, high, low_open).  One table for the checks and for the search space
# (zltorch.search), so that a searched value is always a legal one.
Q_RANGES: dict[str, tuple[float, float, bool]] = {
    "lr_numerator": (0.0, math.inf, True),
    "lr_power": (0.0, 1.0, False),
    "gamma": (0.0, 1.0, False),
    "punishment": (0.0, math.inf, False),
    "epsilon": (0.0, 1.0, False),
    "epsilon_trials": (0.0, math.inf, False),
    "q_init": (-math.inf, math.inf, False),
    "turn_punishment": (0.0, math.inf, False),
}


@dataclass(frozen=True)
class QParams:
    """Constants of the Q-learning agent (Table 4), validated on construction.

    Each field is a number or a (B,) tensor holding one value per agent, so that one batch runs
    many parameter sets (as ``ZLParams`` does); the defaults are Table 4 and the readings below.

    gamma = 0.9 (not in the paper): the only reinforcement is the punishment at a collision, and the
    episode ends there. With gamma = 0 only the state-action pair immediately before a collision
    would ever become negative; a discount < 1 lets the punishment propagate back so that states
    that lead to a collision a few moves later also look bad (0.9**k after k moves), while keeping
    the values bounded in the non-terminating 400-step trials.

    ``lr_power``, ``epsilon_trials`` and ``q_init`` are not in the paper; their defaults are the
    paper's agent (eta = c / n, greedy, a naive table of zeros). They are here so that a search can
    give Q-learning the same chance as the operant model: a learning-rate schedule
    eta = c / n(i, a)**p (p = 0: a constant rate), exploration limited to the first trials (as
    §4.3 limits the operant model's random responses), optimistic or pessimistic initial values.
    """

    lr_numerator: Number = 1.6  # c in eta = c / n(i, a)**p, Table 4 "1,6" read as a decimal comma
    lr_power: Number = 1.0      # p in eta = c / n(i, a)**p: 1 is Table 4's schedule, 0 a constant
                                # rate
    gamma: Number = 0.9         # discount factor, not in the paper (see class docstring)
    punishment: Number = 1.0    # magnitude of the reinforcement on collision, Table 4:
                                # r = -punishment
    epsilon: Number = 0.0       # probability of a uniformly random action, §4.3: greedy was best
    epsilon_trials: Number = math.inf  # epsilon applies in trials < this (inf: every trial)
    q_init: Number = 0.0        # initial value of every Q(i, a) (0: the paper's naive agent)
    turn_punishment: Number = 0.0  # extension E1 (docs/model.md, not the paper): r = -this after
                                # a turn that does not collide, against spinning (0: the paper)

    def __post_init__(self) -> None:
        sizes = set()
        for name, (low, high, open_low) in Q_RANGES.items():
            value = getattr(self, name)
            text = f"{'(' if open_low else '['}{low:g}, {high:g}{')' if high == math.inf else ']'}"
            if isinstance(value, torch.Tensor):
                if value.dim() > 1 or not torch.is_floating_point(value):
                    raise ValueError(f"QParams.{name}: a {value.dtype} tensor of shape "
                                     f"{tuple(value.shape)}; expected a number or a floating-point "
                                     f"tensor of shape (B,)")
                if value.dim() == 1:
                    sizes.add(value.shape[0])
                for i, v in enumerate(value.detach().reshape(-1).tolist()):
                    _check(name, v, low, high, text, open_low, where=f" (agent {i})")
            else:
                _check(name, value, low, high, text, open_low)
        if len(sizes) > 1:
            raise ValueError(f"QParams: per-agent tensors have different lengths {sorted(sizes)}; "
                             f"all (B,) tensors must share one B")

    @classmethod
    def from_reading(cls, lr_reading: str = "1.6", **kwargs) -> "QParams":
        """Build params from a reading of Table 4's "1,6": ``"1.6"`` (decimal comma) or
        ``"1/6"``."""
        if lr_reading not in LR_READINGS:
            raise ValueError(
                f"lr_reading={lr_reading!r} is not a known reading of Table 4's '1,6'; "
                f"expected one of {sorted(LR_READINGS)}"
            )
        return cls(lr_numerator=LR_READINGS[lr_reading], **kwargs)

    def replace(self, **changes) -> "QParams":
        return replace(self, **changes)

    def batch_size(self) -> int | None:
        """The B of the per-agent tensors, or None where every field is a number."""
        for name in Q_RANGES:
            v = getattr(self, name)
            if isinstance(v, torch.Tensor) and v.dim() == 1:
                return v.shape[0]
        return None

    def select(self, index) -> "QParams":
        """The parameters of a subset of agents (per-agent tensors indexed, numbers kept)."""
        if self.batch_size() is None:
            return self
        return self.replace(**{n: getattr(self, n)[index] for n in Q_RANGES
                               if isinstance(getattr(self, n), torch.Tensor)
                               and getattr(self, n).dim() == 1})

    def per_agent(self, name: str, batch: int, dtype: torch.dtype) -> torch.Tensor | float:
        """Field ``name`` as a (batch,) tensor of ``dtype`` if it is per-agent, else the number."""
        v = getattr(self, name)
        if isinstance(v, torch.Tensor):
            return v.to(dtype).expand(batch) if v.dim() == 0 else v.to(dtype)
        return float(v)

    def to_dict(self) -> dict:
        """JSON-friendly dict (per-agent tensors become lists, inf stays a float)."""
        return {n: (getattr(self, n).detach().tolist() if isinstance(getattr(self, n), torch.Tensor)
                    else getattr(self, n)) for n in Q_RANGES}

    @classmethod
    def stack(cls, sets: list["QParams"]) -> "QParams":
        """One QParams whose per-agent tensors hold each of ``sets`` (numbers only) in turn."""
        if not sets:
            raise ValueError("QParams.stack: expected at least one parameter set")
        changes = {}
        for name in Q_RANGES:
            vals = [float(getattr(s, name)) for s in sets]
            if len(set(vals)) > 1:
                changes[name] = torch.tensor(vals, dtype=torch.float64)
        return sets[0].replace(**changes)


def _check(name: str, value, low: float, high: float, text: str, open_low: bool = False,
           where: str = "") -> None:
    try:
        if isinstance(value, (bool, str)):
            raise TypeError
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"QParams.{name}={value!r} is not a number; expected a float in "
                         f"{text}") from None
    infinite_ok = name == "epsilon_trials" and v == math.inf      # inf: epsilon in every trial
    bad = (v != v or v < low or v > high or (open_low and v == low)
           or (not math.isfinite(v) and not infinite_ok))
    if bad:
        raise ValueError(f"QParams.{name}={value!r}{where} is out of range; expected a value in "
                         f"{text}")


@dataclass
class QState:
    """The tensors that change: ``q`` (B, S, A) action values, ``n`` (B, S, A) visit counts
    (long)."""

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
    n_agents: int, n_states: int, n_actions: int = 3, dtype: torch.dtype = torch.float32,
    device=None,
    q_init: float | torch.Tensor = 0.0,
) -> QState:
    """A naive agent per row: Q = q_init (0: the paper's agent; a number or (B,) per agent), n = 0.

    >>> s = initial_state(50, 4)        # 50 repetitions of the 4-state agent
    >>> s.q.shape, s.n.shape
    (torch.Size([50, 4, 3]), torch.Size([50, 4, 3]))
    """
    for name, v in (("n_agents", n_agents), ("n_states", n_states), ("n_actions", n_actions)):
        if int(v) != v or v < 1:
            raise ValueError(f"{name}={v!r} must be a positive integer")
    shape = (int(n_agents), int(n_states), int(n_actions))
    q = torch.zeros(shape, dtype=dtype, device=device)
    if isinstance(q_init, torch.Tensor) or q_init != 0.0:
        q += torch.as_tensor(q_init, dtype=dtype, device=device).reshape(-1, 1, 1)
    return QState(q=q, n=torch.zeros(shape, dtype=torch.long, device=device))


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

    >>> g = torch.Generator().manual_seed(0)
    >>> a = act(QParams(), initial_state(8, 4), torch.zeros(8, dtype=torch.long), g)
    >>> a.shape
    torch.Size([8])
    """
    obs = obs.long()
    _check_obs(obs, qstate, "obs")
    return act_unchecked(params, qstate, obs, generator)


def act_unchecked(params: QParams, qstate: QState, obs: torch.Tensor,
                  generator: torch.Generator | None = None,
                  rows: torch.Tensor | None = None,
                  epsilon: float | torch.Tensor | None = None,
                  stream=None) -> torch.Tensor:
    """:func:`act` without the checks of ``obs`` (long, (B,), states in range), for a caller that
    made it so (the experiment's controller, every move); ``rows`` may pass ``arange(B)``;
    ``epsilon`` (a number or (B,)) replaces ``params.epsilon`` (the controller's schedule);
    ``stream`` (a :class:`zltorch.loop_kernel.Stream` of ``generator``) makes the same draws in
    C."""
    b = torch.arange(qstate.n_agents, device=obs.device) if rows is None else rows
    q_s = qstate.q[b, obs]  # (B, A)
    is_max = q_s == q_s.max(dim=-1, keepdim=True).values  # (B, A)
    if stream is not None:
        keys = stream.rand(*q_s.shape)
    else:
        keys = torch.rand(q_s.shape, generator=generator, device=q_s.device)  # (B, A)
    greedy = torch.where(is_max, keys, -1.0).argmax(dim=-1)  # (B,)
    eps = params.epsilon if epsilon is None else epsilon
    if not isinstance(eps, torch.Tensor) and eps <= 0.0:
        return greedy
    # epsilon-greedy: draw both numbers for every agent so the stream does not depend on the outcome
    if stream is not None:
        explore = stream.rand(qstate.n_agents) < eps
        random_a = stream.randint(qstate.n_actions, qstate.n_agents)
    else:
        explore = torch.rand(qstate.n_agents, generator=generator, device=q_s.device) < eps
        random_a = torch.randint(
            qstate.n_actions, (qstate.n_agents,), generator=generator, device=q_s.device
        )
    return torch.where(explore, random_a, greedy)


def collision_reward(params: QParams, collided: torch.Tensor,
                     dtype: torch.dtype = torch.float32,
                     actions: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Table 4: r = -punishment after a collision, 0 otherwise. collided (B,) bool -> (B,) float.

    With ``actions`` (B,) and a turn_punishment (extension E1, docs/model.md): plus
    -turn_punishment after a turn (action 1 or 2) that did not collide."""
    r = -params.per_agent("punishment", collided.shape[0], dtype) * collided.to(dtype)
    if actions is not None and turns_punished(params):
        turned = (actions > 0) & ~collided
        r = r + (-params.per_agent("turn_punishment", collided.shape[0], dtype)) * turned.to(dtype)
    return r


def turns_punished(params: QParams) -> bool:
    """Whether extension E1 is on for some agent (else the reward is the paper's, bit for bit)."""
    v = params.turn_punishment
    return bool((v != 0).any()) if isinstance(v, torch.Tensor) else v != 0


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
            f"actions must have shape {tuple(obs.shape)} and values in [0, "
            f"{qstate.n_actions - 1}]; got shape {tuple(actions.shape)}"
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
    # Eq. Q2: eta = c / n (c / n**p with a searched power); inactive agents get eta = 0 (n may
    # still be 0 for them). Per-agent parameters are (B,) tensors, numbers stay numbers.
    dt = qstate.q.dtype
    n_f = n_new_sa.clamp(min=1).to(dt)
    power = params.per_agent("lr_power", B, dt)
    if isinstance(power, torch.Tensor) or power != 1.0:
        n_f = n_f.pow(power)
    eta = torch.where(mask, params.per_agent("lr_numerator", B, dt) / n_f, 0.0)
    # Eq. Q3: bootstrap from the old table, no bootstrap after a terminal transition.
    q_sa = qstate.q[b, obs, actions]  # (B,)
    q_next = qstate.q[b, next_obs].max(dim=-1).values  # (B,)
    not_term = (~terminal.bool()).to(qstate.q.dtype)
    target = reward.to(qstate.q.dtype) + params.per_agent("gamma", B, dt) * not_term * q_next
    q_new_sa = q_sa + eta * (target - q_sa)

    q = qstate.q.clone()
    n = qstate.n.clone()
    q[b, obs, actions] = q_new_sa
    n[b, obs, actions] = n_new_sa
    return QState(q=q, n=n)


def reset(qstate: QState, where: torch.Tensor, q_init: float | torch.Tensor = 0.0) -> QState:
    """Make the agents where ``where`` (B,) bool naive again (Q = q_init, n = 0): a new
    repetition (§4.3)."""
    w = where.bool().view(-1, 1, 1)  # (B, 1, 1)
    q0 = torch.as_tensor(q_init, dtype=qstate.q.dtype).reshape(-1, 1, 1)
    naive = torch.zeros_like(qstate.q) + q0
    return QState(
        q=torch.where(w, naive, qstate.q),
        n=torch.where(w, torch.zeros_like(qstate.n), qstate.n),
    )
