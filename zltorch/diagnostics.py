"""Why a ZL agent does (or does not) learn obstacle avoidance: what it does in each free-path state.

The free-path CSs of Gutnisky & Zanutto (2004, §4.2, Fig. 4) code four states: free ahead, free
left, free right, and *no signal* (nothing detected, or no free direction: only the context CX is
on). :func:`diagnose_zl` runs ZL agents through the experiment's own move loop, logs every move of
a window of trials (the state the agent was in, the response it made, whether that move collided),
and reads the response weights W at the end. The report answers four questions:

* responses by free-path state: does the agent go forward where the path is free ahead, and turn
  towards a free side?
* the no-signal state's action: with only CX on, a response crosses μ only when
  ``W_j[CX] * cx_intensity`` does (Eq. 8: Y_j = W_j · [P, T_US, T_CS]); below that the agent acts
  at random (the exploration noise's choice or the no-response rule);
* the CX weight that crosses μ: each response's CX drive ``W_j[CX] * cx_intensity`` against μ;
* where punishment lands: the moves that collided, by state and response (the US arrives inside the
  colliding move, so only that move's response is punished; Eq. 9 with P > Ω).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch

from .agents.controllers import ZLController, sensor_codes
from .experiment import simulate
from .params import ZLParams

STATES = ("ahead", "left", "right", "no signal")    # free-path codes 0..3 (zltorch.arena.freepath)
RESPONSES = ("forward", "left", "right", "none")    # response -1 (no move) is "none"
CX_COLUMN = 2 + 3                                   # W columns: P, US, then CSs ahead,
                                                    # left, right, CX


@dataclass
class _LoggingZL(ZLController):
    """A ZLController that records, during trials [first, last), each move's state and response."""

    first: int = 0
    last: int = 0

    def __post_init__(self) -> None:
        super().__post_init__()
        self.counts = torch.zeros(4, 4, dtype=torch.long)       # (state, response)
        self.collisions = torch.zeros(4, 4, dtype=torch.long)
        self._pending: Optional[tuple] = None

    def act(self, cstate, sensors, arena, arena_state, trial, generator=None, outcomes=None):
        response, state = super().act(cstate, sensors, arena, arena_state, trial, generator,
                                      outcomes)
        _, fp = sensor_codes(sensors)
        self._pending = (fp, response.clamp(min=-1) % 4,
                         (trial >= self.first) & (trial < self.last))
        return response, state

    def learn(self, cstate, pending, sensors2, collided, active):
        fp, resp, inside = self._pending
        keep = inside & active
        idx = (fp * 4 + resp)[keep]
        self.counts += torch.bincount(idx, minlength=16).view(4, 4)
        self.collisions += torch.bincount(idx[collided[keep]], minlength=16).view(4, 4)
        new = super().learn(cstate, pending, sensors2, collided, active)
        self.final_w = new.w              # (B, 3, 2 + n_cs): the weights after the last move
        return new


def diagnose_zl(params: ZLParams, arena, agents: int = 20, trials: int = 150, moves: int = 400,
                window: tuple[int, int] = (120, 150), seed: int = 0) -> dict:
    """Run ``agents`` naive ZL agents (free-path CSs) and report the module's four answers for the
    trials in ``window`` (JSON-ready dict)."""
    first, last = window
    if not 0 <= first < last <= trials:
        raise ValueError(f"window {window}: expected 0 <= first < last <= trials = {trials}")
    ctrl = _LoggingZL(params, torch.zeros(agents, dtype=torch.bool), first=first, last=last)
    g = torch.Generator().manual_seed(int(seed))
    # no compaction (compact=0): the controller keeps every agent, so its log stays whole
    rec, _, _ = simulate(arena, [(ctrl, agents)], trials, moves, g, compact=0.0)
    counts, coll = ctrl.counts.double(), ctrl.collisions.double()
    by_state = {}
    for s, name in enumerate(STATES):
        n = float(counts[s].sum())
        by_state[name] = {
            "moves": int(n),
            "response_share": {r: (float(counts[s, i]) / n if n else None)
                               for i, r in enumerate(RESPONSES)},
            "collided_share": {r: (float(coll[s, i] / counts[s, i]) if counts[s, i] else None)
                               for i, r in enumerate(RESPONSES)},
        }
    return {"agents": agents, "trials": trials, "moves": moves, "window": [first, last],
            "seed": seed, "by_state": by_state,
            "punished": {f"{STATES[s]}/{RESPONSES[r]}": int(coll[s, r])
                         for s in range(4) for r in range(4) if coll[s, r]},
            "cx_drive": cx_drive(params, ctrl.final_w),
            "no_collision_in_window": float(rec.success[:, first:last].double().mean())}


def cx_drive(params: ZLParams, w: torch.Tensor) -> dict:
    """Each response's drive from CX alone, ``W_j[CX] * cx_intensity`` (w: (B, 3, 2 + 4)), against
    μ: the mean over agents and the share of agents in which it crosses μ."""
    drive = w[:, :, CX_COLUMN].double() * float(params.cx_intensity)          # (B, 3)
    mu = float(params.mu)
    return {r: {"mean_drive": float(drive[:, j].mean()), "mu": mu,
                "share_crossing_mu": float((drive[:, j] > mu).double().mean())}
            for j, r in enumerate(RESPONSES[:3])}
