"""The obstacle-avoidance experiment of Gutnisky & Zanutto (2004), §4.3-4.4, batched.

"In each trial the agent controls the mobile vehicle during 400 steps or until it collides,
starting from the same position. The experiment consists of 150 trials. Fifty repetitions of the
experiment are performed [...] Each repetition starts with a naïve agent." (§4.3)

Every repetition of every agent is one row of one batch (:func:`simulate`, the move loop). The
package, one concern a module:

* :mod:`.protocols`   the declared interfaces: :class:`Controller`, :class:`Arena`;
* :mod:`.config`      the named agents, :class:`AgentSpec`, :class:`ExperimentConfig`, the result;
* :mod:`.move_loop`       :func:`simulate` and its torch loop;
* :mod:`.compiled_loop`    the compiled loop (:mod:`zltorch.loop_kernel`);
* :mod:`.compaction`  finished agents leaving the batch;
* :mod:`.batches`     many controllers in one batch, each member a slice (run_groups);
* :mod:`.records`     :class:`Records` per agent and trial, the coverage cells;
* :mod:`.routes`      the route poses of Figs. 6-8;
* :mod:`.report`      the per-trial table, the travel metric, :func:`spin_check`;
* here                :func:`run_agents` and :func:`run_experiment`, the entry points.

Beside the paper's metric (the trial ends with no collision) each trial records the moves, the
forward moves, the distance travelled and the number of distinct coverage cells (10 cm squares in
the raycast arena, grid cells in the grid arena) visited, because a robot spinning in place can end
400 moves without a collision and travel nowhere.

    >>> rec = run_agents("q4", arena, 50, trials=150, moves=400, seed=0)
    >>> rec.success.shape, rec.success[:, -30:].float().mean()       # (50, 150), Fig. 10 metric
"""

from __future__ import annotations

import time
from typing import Optional

import torch

from ..agents.controllers import FAMILY, KINDS, make_controller
from ..agents.qlearning import QParams
from ..params import ZLParams
from .batches import BatchSpec, run_groups
from .config import (
    PAPER_AGENTS,
    PRESETS,
    AgentSpec,
    ExperimentConfig,
    ExperimentResult,
    _check_positive,
)
from .move_loop import simulate
from .protocols import Arena, Controller

# used by zltorch.envs.core (the gymnasium env counts coverage cells as the experiment does)
from .records import COVER_SIDE, Records, cover_cell, cover_index
from .report import per_trial_rows, spin_check, travelled, write_rows_csv
from .routes import Route, _pick_routes

__all__ = [
    "COVER_SIDE", "PAPER_AGENTS", "PRESETS", "AgentSpec", "Arena", "Controller", "cover_cell",
    "cover_index",
    "BatchSpec", "ExperimentConfig", "ExperimentResult", "Records", "Route", "per_trial_rows",
    "run_agents", "run_groups",
    "run_experiment", "simulate", "spin_check", "travelled", "write_rows_csv",
]


def run_agents(kind: str, arena, n_agents: int, trials: int, moves: int, *,
               zl_params: ZLParams = ZLParams(), q_params: QParams = QParams(), seed: int = 0,
               backend: str = "auto", progress: bool = False,
               generator: Optional[torch.Generator] = None) -> Records:
    """``n_agents`` naive agents of one kind, ``trials`` x ``moves`` each, in one batch.

    ``zl_params`` may hold per-agent (n_agents,) tensors (e.g. K parameter sets x R repetitions,
    ``torch.repeat_interleave``d). Returns :class:`Records` of shape (n_agents, trials).

    >>> rec = run_agents("zl", RaycastArena(), 8, trials=5, moves=50, seed=1)
    >>> rec.success.shape
    torch.Size([8, 5])
    """
    if kind not in KINDS:
        raise ValueError(f"unknown agent kind {kind!r}; expected one of {KINDS}")
    n_agents = _check_positive("n_agents", n_agents)
    trials = _check_positive("trials", trials)
    moves = _check_positive("moves", moves)
    g = generator if generator is not None else torch.Generator().manual_seed(int(seed))
    ctrl = make_controller([kind] * n_agents, zl_params, q_params, backend)
    rec, _, _ = simulate(arena, [(ctrl, n_agents)], trials, moves, g, progress=progress, desc=kind)
    return rec


def run_experiment(config: ExperimentConfig, progress: bool = True) -> ExperimentResult:
    """Every agent of ``config`` x ``config.reps`` repetitions in one batch (see the module doc).

    Agents of one family (ZL: zl, zl_raw; Q: q4, q32) with the same options and parameter changes
    (``AgentSpec.zl_changes`` / ``q_changes``) share one controller.
    """
    reps = _check_positive("reps", config.reps)
    trials = _check_positive("trials", config.trials)
    moves = _check_positive("moves", config.moves)
    specs = [a if isinstance(a, AgentSpec) else AgentSpec.from_name(a) for a in config.agents]
    if not specs:
        raise ValueError("agents: expected at least one agent")
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise ValueError(f"agents: duplicate names in {names}")
    for s in specs:
        if s.kind not in KINDS:
            raise ValueError(f"agent {s.name!r}: unknown kind {s.kind!r}; expected one of {KINDS}")
        if s.zl_changes and FAMILY[s.kind] != "zl":
            raise ValueError(f"agent {s.name!r}: zl_changes given for a Q-learning agent")
        if s.q_changes and FAMILY[s.kind] != "q":
            raise ValueError(f"agent {s.name!r}: q_changes given for a ZL agent")
    if config.zl_params.batch_size() is not None:
        raise ValueError("run_experiment takes scalar ZLParams; use run_agents for per-agent ones")
    arena = config.arena
    if arena is None:
        from ..arena.raycast import RaycastArena
        arena = RaycastArena()
    # Group the agents: one controller per family and option/parameter set (batches.py slices)
    keyed: dict[tuple, list[AgentSpec]] = {}
    for s in specs:
        key = (FAMILY[s.kind], tuple(sorted((k, repr(v)) for k, v in s.zl_changes.items())),
               tuple(sorted((k, repr(v)) for k, v in s.q_changes.items())))
        keyed.setdefault(key, []).append(s)
    groups = []
    for members in keyed.values():
        kinds = [s.kind for s in members for _ in range(reps)]
        zp = config.zl_params.replace(**members[0].zl_changes)
        qp = config.q_params.replace(**members[0].q_changes)
        groups.append((make_controller(kinds, zp, qp, config.backend), [s.name for s in members]))
    spec = BatchSpec(reps, trials, moves, config.seed, config.route_reps,
                     config.route_last, progress)
    t0 = time.perf_counter()
    run = run_groups(arena, groups, spec, route_members=names)
    wall = time.perf_counter() - t0
    records = {n: run.records[n] for n in names}
    routes = _pick_routes(run.names_of, run.rep_of, run.batch, run.route)
    return ExperimentResult(config=config, names=names, records=records,
                            routes={n: routes.get(n) for n in names}, wall_time=wall,
                            loop_moves=run.loop_moves)
