"""What an experiment is: the named agents, an agent's spec, the config and the result."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Sequence, Union

import numpy as np

from ..agents.qlearning import QParams
from ..params import ZLParams
from .protocols import Arena
from .records import Records
from .routes import Route

#: Named agents for the command line: (kind, changes to the config's ZLParams).
PRESETS: dict[str, tuple[str, dict]] = {
    "zl": ("zl", {}),                                  # the operant model on free-path CSs
    "zl_raw": ("zl_raw", {}),                          # the operant model on raw sensors (§5)
    "q4": ("q4", {}),                                  # Q-learning on 4 free-path states
    "q32": ("q32", {}),                                # Q-learning on 32 raw states
    "zl_never": ("zl", {"trace_reset": "never"}),      # ZL, traces carried across moves and trials
    "zl_trial": ("zl", {"trace_reset": "trial"}),      # ZL, traces cleared at each trial start
    "zl_raw_never": ("zl_raw", {"trace_reset": "never"}),
    # Reading R11 (docs/model.md): the paper bounds W without saying how far.  With |W| <= 1 a
    # response cannot cross mu on the context CX alone (0.15 x W < 0.35), so in the no-signal
    # state ZL can only act at random; these two let it learn an action there.
    "zl_wmax3": ("zl", {"w_max": 3.0}),                # ZL, response weights clipped to ±3
    "zl_wfree": ("zl", {"w_bound": "none"}),           # ZL, response weights unbounded
}
PAPER_AGENTS = ("zl", "q4", "q32", "zl_raw")


@dataclass(frozen=True)
class AgentSpec:
    """One agent of an experiment: a display ``name``, its ``kind`` (one of KINDS), and changes to
    the experiment's ZLParams (``zl_changes``, ZL kinds only) or QParams (``q_changes``, Q kinds
    only), e.g. a tuned set (``experiments/avoid.py --zl-params FILE``)."""

    name: str
    kind: str
    zl_changes: dict = field(default_factory=dict)
    q_changes: dict = field(default_factory=dict)

    @staticmethod
    def from_name(name: str) -> "AgentSpec":
        if name not in PRESETS:
            raise ValueError(f"unknown agent {name!r}; expected one of {sorted(PRESETS)}")
        kind, changes = PRESETS[name]
        return AgentSpec(name, kind, dict(changes))


@dataclass
class ExperimentConfig:
    """An experiment: R repetitions x T trials x M moves of each agent, in one batch.

    ``arena`` None builds the default ``RaycastArena()``; ``route_reps`` repetitions of each agent
    have their poses recorded during the last ``route_last`` trials (Figs. 6-8)."""

    agents: Sequence[Union[str, AgentSpec]] = PAPER_AGENTS   # agent names (PRESETS) or specs
    reps: int = 50                  # §4.3: 50 repetitions, each from a naive agent
    trials: int = 150               # §4.3: 150 trials
    moves: int = 400                # §4.3: 400 moves per trial, or until a collision
    seed: int = 0                   # one seed fixes everything
    arena: Optional[Arena] = None   # RaycastArena / GridArena instance (None: RaycastArena())
    zl_params: ZLParams = field(default_factory=ZLParams)   # Table 3 (scalars)
    q_params: QParams = field(default_factory=QParams)      # Table 4
    backend: str = "auto"           # run_move backend
    route_reps: int = 10            # repetitions per agent whose routes are recorded
    route_last: int = 30            # ... during the last this many trials


@dataclass
class ExperimentResult:
    config: ExperimentConfig
    names: list[str]
    records: dict[str, Records]     # name -> (reps, trials)
    routes: dict[str, Optional[Route]]
    wall_time: float                # seconds
    loop_moves: int                 # iterations of the move loop (the slowest agent's moves)


def _check_positive(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name}: {value!r}; expected a positive integer")
    return int(value)
