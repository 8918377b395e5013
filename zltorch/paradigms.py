"""Conditioning paradigms for B agents: classical (Pavlovian) trials, the free-path avoidance toy
task and appetitive reward learning.  They drive :class:`~zltorch.module.ZLNetwork` with the same
step and move as the arena experiment, and are what tests/test_conditioning.py and
experiments/conditioning.py measure (docs/model.md, "Which paradigm works under which reading").

The ZL papers (Lew et al. 2001; Zanutto & Lew 2000) fitted their own parameters to each paradigm.
Table 3 of Gutnisky & Zanutto (2004) was tuned for obstacle avoidance and shows no anticipatory
classical acquisition under the per-move trace reset, so the classical paradigms here also run with
:data:`CLASSICAL_PARAMS`, a stated set that differs from Table 3 in two values only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import torch

from .module import ZLNetwork
from .network import ZLState
from .network_move import run_move
from .params import ZLParams

#: Table 3 as printed.
TABLE3 = ZLParams()

#: A stated parameter set for classical conditioning (not the paper's): Table 3 with
#: η_d = 0.05 (instead of 1.5, so that the CS-only steps before the US do not erase the CS's
#: associative strength) and US intensity 1 (instead of 6, so that the bounded prediction
#: X <= Σ|V|T can reach the US value and the Rescorla-Wagner error can vanish, which
#: blocking needs).
CLASSICAL_PARAMS = ZLParams(eta_d=0.05, us_intensity=1.0)


@dataclass
class ClassicalSchedule:
    """One classical trial of ``trial_steps`` steps: CSs in ``cs_columns`` on in steps
    [cs_on, cs_off), US on in [us_on, us_off) (or never where ``us`` is False)."""

    cs_columns: Sequence[int] = (0,)
    us: bool = True
    cs_on: int = 0
    cs_off: int = 25
    us_on: int = 20
    us_off: int = 30
    trial_steps: int = 60
    cs_intensity: float = 1.0


def classical_trials(net: ZLNetwork, n_trials: int, schedule: ClassicalSchedule,
                     state: Optional[ZLState] = None, batch: int = 50,
                     reset_traces: bool = True,
                     generator: Optional[torch.Generator] = None) -> tuple[torch.Tensor, ZLState]:
    """Run ``n_trials`` classical trials; no response is ever executed (a Pavlovian procedure).

    Returns P at the step just before US onset, (n_trials, B), and the final state.  With
    ``reset_traces`` every trace is cleared at the start of each trial (the weights are kept)."""
    state = net.initial_state(batch) if state is None else state
    B = state.batch_size
    dt = net.dtype
    us_value = float(net.params.us_intensity)
    no = torch.zeros(B, dtype=torch.bool)
    cs_on = torch.zeros(B, net.n_cs, dtype=dt)
    for c in schedule.cs_columns:
        cs_on[:, c] = schedule.cs_intensity
    cs_off = torch.zeros(B, net.n_cs, dtype=dt)
    pre_us = []
    for _ in range(n_trials):
        if reset_traces:
            state = state.reset_traces()
        for t in range(schedule.trial_steps):
            cs = cs_on if schedule.cs_on <= t < schedule.cs_off else cs_off
            on = schedule.us and schedule.us_on <= t < schedule.us_off
            us = torch.full((B,), us_value if on else 0.0, dtype=dt)
            out, state = net.step(cs, us, state, generator, can_respond=no)
            if t == schedule.us_on - 1:
                pre_us.append(out.p)
    return torch.stack(pre_us), state


def free_path_task(net: ZLNetwork, n_moves: int, batch: int = 50,
                   generator: Optional[torch.Generator] = None, random_prob: float = 0.0,
                   backend: str = "auto") -> tuple[torch.Tensor, ZLState]:
    """The free-path avoidance toy task: each move shows one of the free-path CSs (columns 0-2) and
    the context CX (column 3, intensity cx_intensity); the response with the CS's index is safe,
    any other brings the aversive US.  Returns (n_moves, B) bool "safe response chosen"."""
    if net.n_cs != 4 or net.n_responses != 3:
        raise ValueError("free_path_task needs ZLNetwork(n_cs=4, n_responses=3)")
    p = net.params
    state = net.initial_state(batch, generator)
    dt = net.dtype
    rows = torch.arange(batch)
    correct = []
    for _ in range(n_moves):
        free = torch.randint(0, 3, (batch,), generator=generator)
        cs = torch.zeros(batch, 4, dtype=dt)
        cs[rows, free] = torch.as_tensor(p.cs_intensity, dtype=dt).expand(batch)
        cs[:, 3] = torch.as_tensor(p.cx_intensity, dtype=dt).expand(batch)
        us_if = torch.as_tensor(p.us_intensity, dtype=dt).expand(batch)[:, None].repeat(1, 3)
        us_if[rows, free] = 0.0
        res = run_move(p, state, cs, us_if, aversive=net.aversive, random_prob=random_prob,
                       generator=generator, backend=backend)
        state = res.state
        correct.append(res.response == free)
    return torch.stack(correct), state


def reward_task(net: ZLNetwork, n_moves: int, rewarded: int = 0, batch: int = 50,
                generator: Optional[torch.Generator] = None,
                backend: str = "auto") -> tuple[torch.Tensor, ZLState]:
    """Appetitive reward learning: one CS (column 0) and CX (column 1) every move; response
    ``rewarded`` brings the US (use ``ZLNetwork(..., us="appetitive")``).  Returns (n_moves, B)
    bool "rewarded response chosen"."""
    if net.n_cs != 2:
        raise ValueError("reward_task needs ZLNetwork(n_cs=2, ...): the CS and the context")
    p = net.params
    state = net.initial_state(batch, generator)
    dt = net.dtype
    cs = torch.zeros(batch, 2, dtype=dt)
    cs[:, 0] = torch.as_tensor(p.cs_intensity, dtype=dt)
    cs[:, 1] = torch.as_tensor(p.cx_intensity, dtype=dt)
    us_if = torch.zeros(batch, net.n_responses, dtype=dt)
    us_if[:, rewarded] = torch.as_tensor(p.us_intensity, dtype=dt)
    chosen = []
    for _ in range(n_moves):
        res = run_move(p, state, cs, us_if, aversive=net.aversive, generator=generator,
                       backend=backend)
        state = res.state
        chosen.append(res.response == rewarded)
    return torch.stack(chosen), state
