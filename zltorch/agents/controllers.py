"""The four controllers of Gutnisky & Zanutto (2004), §4.2-4.4, behind one interface.

* ``zl``     the ZL operant network on the free-path CSs ``[ahead, left, right, CX]`` (§4.2,
  Fig. 4);
* ``zl_raw`` the ZL network on the five raw sensor bits as CSs plus CX (§5, "data not shown");
* ``q4``     tabular Q-learning (Table 4) on the 4 free-path codes;
* ``q32``    tabular Q-learning on the 32 raw sensor codes.

Agents of one *family* that share their options run as one batch: ``zl`` and ``zl_raw`` agents
share one ZL network call with ``n_cs = 6`` columns (free-path agents use
``[ahead, left, right, CX, 0, 0]``, raw agents ``[bit0..bit4, CX]``; a CS that is always 0 has
trace 0, so its VX never changes and its W column never reaches Y — the padding changes nothing);
``q4`` and ``q32`` agents share one Q table of 32 states (a ``q4`` agent only ever visits rows
0-3).

One move of the engine, for a group of B agents (the interface is declared in
:mod:`zltorch.experiment.protocols`, with the capabilities each controller declares)::

    actions, pending = ctrl.act(cstate, sensors, arena, arena_state, trial, generator)
    sensors2, collided, arena_state = arena.step(arena_state, actions)
    cstate = ctrl.learn(cstate, pending, sensors2, collided, active)
    cstate = ctrl.new_trial(cstate, where=trial_ended)

ZL learns inside ``act`` (the US of a colliding response arrives within the 60-step move, §4.3);
``learn`` keeps the new state only where ``active``. Q acts greedily (ties random, §4.3) and learns
in ``learn``. The exploration schedule of §4.3 (random response with probability 0.4 per move during
trials 0 .. random_response_trials-1) is the operant model's; Q-learning has none (§4.3, "the best
performance is achieved without forcing any exploration").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional

import torch

from ..arena.freepath import FREE_PATH_TABLE
from ..network import ZLState, initial_state as zl_initial_state
from ..network_move import BACKENDS, draw_move_random, run_move_unchecked
from ..params import ZLParams
from . import qlearning as ql
from .qlearning import QParams

KINDS = ("zl", "zl_raw", "q4", "q32")
FAMILY = {"zl": "zl", "zl_raw": "zl", "q4": "q", "q32": "q"}
RAW_KINDS = ("zl_raw", "q32")

_FP = torch.tensor(FREE_PATH_TABLE, dtype=torch.long)          # (32,) raw code -> free-path code
_BITS = torch.tensor([1, 2, 4, 8, 16], dtype=torch.long)
_TURNS = torch.tensor([False, True, True])      # the responses that turn (left, right)


def sensor_codes(sensors: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, 5) bool sensors -> (raw code (B,) in 0..31, free-path code (B,) in 0..3)."""
    raw = _raw_code(sensors)
    return raw, _FP[raw]


def _raw_code(sensors: torch.Tensor) -> torch.Tensor:
    # an integer matrix-vector product: the same sum of bits as (sensors.long() * _BITS).sum(1),
    # in two ops instead of three
    return sensors.long() @ _BITS


def _cs_tables(n_cs: int) -> tuple[torch.Tensor, torch.Tensor]:
    """CS patterns of unit intensity per raw code: free-path (32, n_cs) and raw (32, n_cs).

    Free-path rows: one-hot of the free-path code in columns 0-2 (none: no CS), CX in column 3.
    Raw rows (n_cs = 6 only): the five sensor bits in columns 0-4, CX in column 5."""
    codes = torch.arange(32)
    fp = torch.zeros(32, n_cs)
    has = _FP < 3
    fp[codes[has], _FP[has]] = 1.0
    fp[:, 3] = 1.0
    raw = torch.zeros(32, n_cs)
    if n_cs == 6:
        raw[:, :5] = ((codes[:, None] & _BITS) > 0).float()
        raw[:, 5] = 1.0
    return fp, raw


def _cx_mask(n_cs: int, is_raw: torch.Tensor) -> torch.Tensor:
    """(B, n_cs) bool: the CX column of each agent."""
    m = torch.zeros(is_raw.shape[0], n_cs, dtype=torch.bool)
    m[:, 3] = ~is_raw
    if n_cs == 6:
        m[:, 5] = is_raw
    return m


@dataclass
class ZLController:
    """ZL agents on free-path CSs (``is_raw`` False) or raw sensor CSs (True), one network batch.

    ``params`` may hold per-agent (B,) tensors. ``backend`` goes to
    :func:`zltorch.network_move.run_move`.
    Trace reset (``params.trace_reset``): "move" is done by run_move itself, "trial" here at each
    trial start (:meth:`new_trial`), "never" nowhere.

    >>> ctrl = ZLController(ZLParams(), torch.zeros(8, dtype=torch.bool))
    >>> s = ctrl.init(torch.Generator().manual_seed(0)); s.w.shape
    torch.Size([8, 3, 6])
    """

    params: ZLParams
    is_raw: torch.Tensor                     # (B,) bool
    backend: str = "auto"
    dtype: torch.dtype = torch.float32
    n_cs: Optional[int] = None               # None: 6 if any agent is raw, else 4

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:   # run_move's check, made once here (act skips it)
            raise ValueError(f"backend: {self.backend!r}; expected one of {BACKENDS}")
        B = self.is_raw.shape[0]
        self.n_agents = B
        if self.n_cs is None:
            self.n_cs = 6 if bool(self.is_raw.any()) else 4
        tp = self.params.as_tensors(B, self.dtype)
        fp, raw = _cs_tables(self.n_cs)
        self._fp, self._raw = fp.to(self.dtype), raw.to(self.dtype)
        cx = _cx_mask(self.n_cs, self.is_raw)
        # (B, n_cs) per-agent intensities: cs_intensity on CS columns, cx_intensity on CX.
        self._scale = torch.where(cx, tp.cx_intensity[:, None], tp.cs_intensity[:, None])
        self._us = tp.us_intensity                   # (B,)
        self._rrp = tp.random_response_prob.double()  # (B,)
        # Precomputed once for act(), which runs every move: one CS-pattern table for both
        # codings (free-path rows 0-31, raw rows 32-63) and each agent's row offset in it, so
        # a pattern is one lookup; the US column; the no-exploration probabilities.
        self._table = torch.cat([self._fp, self._raw])                    # (64, n_cs)
        self._row_off = (self.is_raw.long() * 32) if bool(self.is_raw.any()) else None
        self._us_col = self._us[:, None]                                  # (B, 1)
        # Extension E1 (docs/model.md): the aversive US of a turn that does not collide, or
        # None where no agent has one (the paper: us_if exactly as before).
        turn = tp.turn_us
        self._turn_us = turn.contiguous() if bool((turn != 0).any()) else None   # (B,)
        self._no_rrp = torch.zeros_like(self._rrp)
        self._params_grad = self.params.needs_grad()

    def init(self, generator: Optional[torch.Generator] = None) -> ZLState:
        """Naive agents (traces 0, VX 0, W = w_init)."""
        return zl_initial_state(self.n_agents, self.n_cs, 3, self.params, generator, self.dtype)

    def select(self, index: torch.Tensor, cstate: ZLState) -> tuple["ZLController", ZLState]:
        """The controller and state of a subset of its agents (index (b,) long)."""
        # Scalar parameters are every agent's: the same object is kept (ZLParams.select would
        # validate an equal copy, and the kernel's packed parameters are cached per object).
        params = self.params if self.params.batch_size() is None else self.params.select(index)
        return (ZLController(params, self.is_raw[index], self.backend, self.dtype, self.n_cs),
                cstate.select(index))

    def cs(self, sensors: torch.Tensor) -> torch.Tensor:
        """(B, 5) sensors -> (B, n_cs) CS intensities."""
        raw = _raw_code(sensors)
        if self._row_off is not None:
            raw = raw + self._row_off
        return self._table[raw] * self._scale

    # Capabilities (zltorch.experiment.protocols.Controller):
    needs_outcomes = True      # act() uses arena.outcomes (the engine may pass them precomputed,
    reads_arena_state = True   # and then arena_state, which is read only for them, as None)

    @property
    def wastes_moves(self) -> bool:
        """Whether act() can answer -1 (no move): only with no_response="wasted"."""
        return self.params.no_response == "wasted"

    def act(self, cstate: ZLState, sensors: torch.Tensor, arena: Any, arena_state: Any,
            trial: torch.Tensor, generator: Optional[torch.Generator] = None,
            outcomes: Optional[torch.Tensor] = None):
        # §4.3 rule 2: random responses with probability 0.4 per move in trials 0..29, then none.
        p = torch.where(trial < self.params.random_response_trials, self._rrp, self._no_rrp)
        # The US a response would bring: us_intensity where it would collide (§4.2).
        if outcomes is None:
            outcomes = arena.outcomes(arena_state)                                  # (B, 3) bool
        us_if = self._us_col * outcomes.to(self.dtype)                              # (B, 3)
        if self._turn_us is not None:      # extension E1: a safe turn brings turn_us
            safe_turn = ~outcomes & _TURNS
            us_if = torch.where(safe_turn, self._turn_us[:, None], us_if)
        # run_move(..., random_prob=p, generator=generator) without its per-move input checks:
        # cs, us_if and the draws are made here with the right shapes.
        rand = draw_move_random(self.params, cstate.batch_size, cstate.n_responses, p, generator,
                                cstate.t_us.dtype)
        res = run_move_unchecked(self.params, cstate, self.cs(sensors), us_if, rand, True,
                        self.backend, self._params_grad)
        return res.response, res.state

    def learn(self, cstate: ZLState, pending: ZLState, sensors2, collided, active) -> ZLState:
        # ZL learned inside the move; finished agents keep their state unchanged (the move's
        # new state is fresh, so while every agent is active it is kept as it is).
        if bool(active.all()):
            return pending
        return cstate.merge(pending, active)

    def new_trial(self, cstate: ZLState, where: torch.Tensor) -> ZLState:
        if self.params.trace_reset == "trial":
            return cstate.reset_traces(where=where)
        return cstate


@dataclass
class QController:
    """Tabular Q agents (Table 4) on 4 free-path states (``is_raw`` False) or 32 raw states
    (True)."""

    params: QParams
    is_raw: torch.Tensor                     # (B,) bool
    dtype: torch.dtype = torch.float32
    n_states: Optional[int] = None           # None: 32 if any agent is raw, else 4

    def __post_init__(self) -> None:
        self.n_agents = self.is_raw.shape[0]
        if self.n_states is None:
            self.n_states = 32 if bool(self.is_raw.any()) else 4
        # Precomputed once for obs(), act() and learn(), which run every move: one table maps
        # (raw code + 32 for raw agents) to the observed state; the agents' row indices. The
        # observations made here are in range by construction, so the hot path uses Q-learning
        # without its input checks (qlearning's public act / update keep them).
        self._obs_table = torch.cat([_FP, torch.arange(32)])               # (64,)
        self._row_off = (self.is_raw.long() * 32) if bool(self.is_raw.any()) else None
        self._rows = torch.arange(self.n_agents)
        own = self.params.batch_size()
        if own is not None and own != self.n_agents:
            raise ValueError(f"QController: QParams holds per-agent tensors of length {own}, but "
                             f"the controller has {self.n_agents} agents")
        # Exploration limited to the first trials: only where a schedule is set (the paper's
        # agent is greedy in every trial, and its random stream must stay as it is).
        p = self.params
        self._eps_schedule = (isinstance(p.epsilon_trials, torch.Tensor)
                              or p.epsilon_trials != float("inf"))
        self._eps = p.per_agent("epsilon", self.n_agents, torch.float64)
        self._eps_trials = p.per_agent("epsilon_trials", self.n_agents, torch.float64)

    def init(self, generator: Optional[torch.Generator] = None) -> ql.QState:
        return ql.initial_state(self.n_agents, self.n_states, 3, self.dtype,
                                q_init=self.params.per_agent("q_init", self.n_agents, self.dtype))

    def select(self, index: torch.Tensor, cstate: ql.QState) -> tuple["QController", ql.QState]:
        return (QController(self.params.select(index), self.is_raw[index], self.dtype,
                            self.n_states),
                ql.QState(q=cstate.q[index], n=cstate.n[index]))

    def obs(self, sensors: torch.Tensor) -> torch.Tensor:
        """(B, 5) sensors -> (B,) observed state: the raw code (q32) or the free-path code (q4)."""
        raw = _raw_code(sensors)
        if self._row_off is None:
            return _FP[raw]
        return self._obs_table[raw + self._row_off]

    # Capabilities (zltorch.experiment.protocols.Controller):
    needs_outcomes = False
    reads_arena_state = False   # act() ignores arena_state (the engine may pass None)
    wastes_moves = False        # act() always answers an action

    def act(self, cstate: ql.QState, sensors: torch.Tensor, arena: Any, arena_state: Any,
            trial: torch.Tensor, generator: Optional[torch.Generator] = None,
            outcomes: Optional[torch.Tensor] = None, stream=None):
        obs = self.obs(sensors)
        eps = None
        if self._eps_schedule:
            eps = torch.where(trial.double() < self._eps_trials, self._eps, 0.0)
        actions = ql.act_unchecked(self.params, cstate, obs, generator, self._rows, eps, stream)
        return actions, (obs, actions)

    def learn(self, cstate: ql.QState, pending, sensors2, collided, active) -> ql.QState:
        obs, actions = pending
        # a collision ends the trial (terminal); a trial cut at M moves bootstraps as usual.
        return ql.update_unchecked(self.params, cstate, obs, actions, ql.collision_reward(
            self.params, collided, self.dtype, actions), self.obs(sensors2), collided, active,
            self._rows)

    def new_trial(self, cstate, where):
        return cstate


def make_controller(kinds: list[str], zl_params: ZLParams = ZLParams(),
                    q_params: QParams = QParams(), backend: str = "auto"):
    """One controller for a list of per-agent kinds of one family."""
    fams = {FAMILY[k] for k in kinds}
    if len(fams) != 1:
        raise ValueError(f"make_controller: kinds {sorted(set(kinds))} belong to different "
                         "families")
    is_raw = torch.tensor([k in RAW_KINDS for k in kinds], dtype=torch.bool)
    if fams == {"zl"}:
        return ZLController(zl_params, is_raw, backend=backend)
    return QController(q_params, is_raw)
