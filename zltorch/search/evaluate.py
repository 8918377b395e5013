"""Evaluate many controllers in one batch, and the search spaces of the controller search.

The controller search (``fitting/search.py``, issue 9) asks whether *any* ZL parameter set, under
*any* reading of the paper's silences, learns the obstacle-avoidance task of Gutnisky & Zanutto
(2004, §4.3-4.4), and gives the Q-learning baselines the same search over their own parameters.
This module holds the two pieces the search and its validation share:

* :func:`evaluate`: candidates (a name, an agent kind and a scalar parameter set each) x R
  repetitions in ONE batch, through the experiment's own slicing
  (:func:`zltorch.experiment.run_groups`). ZL candidates that share
  their reading options run as one controller whose numeric parameters are per-agent tensors (the
  options cannot differ inside one fused-kernel call); every Q candidate runs in one controller.
* the search spaces :data:`ZL_SPACE` (every Table 3 number, the bound of W, the §4.3
  exploration levels, and the readings ``trace_reset``, ``w_bound``, ``no_response``,
  ``noise_dist`` as categorical dimensions) and :data:`Q_SPACE` (discount, learning-rate
  schedule, ε and its duration, initial values).

``w_bound = "none"`` runs as ``"clip"`` at ±1e30 (:func:`run_options`): the clip is then the
identity for every finite weight, so both give the same numbers (tests/test_search.py checks it),
and a batch needs one controller fewer.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping, Optional, Sequence, Union

import torch

from ..agents.controllers import FAMILY, QController, ZLController
from ..agents.qlearning import Q_RANGES, QParams
from ..experiment import BatchSpec, Records, run_groups, travelled
from ..params import NUMERIC_FIELDS, OPTION_FIELDS, PARAMS, ZLParams
from ..studies.dimension import Dimension, search_dimension

ParamsType = Union[ZLParams, QParams]
UNBOUNDED_W = 1e30      # |W| <= 1e30 clips no finite weight: "none" as a clip (module docstring)


# ----------------------------------------------------------------------------------------------
# search spaces
#: The search spaces' dimension type: the one of the fitting code (name, low, high, log, or
#: ``choices`` for a categorical reading option; ``1-<field>`` searches the complement).
Dim = Dimension


def _check_space(dims: Sequence[Dim], family: str) -> tuple[Dim, ...]:
    cls = ZLParams if family == "zl" else QParams
    fields = {f.name for f in dataclasses.fields(cls)}
    for d in dims:
        if d.field not in fields:
            raise ValueError(f"search space: {d.name!r} is not a {cls.__name__} field")
        if not d.choices:
            for b in (d.low, d.high):
                v = d.to_value(b)
                # building the parameters checks the value against the one range table
                cls(**{d.field: float(v)})
    return tuple(dims)


#: The ZL space: Table 3's numbers, the W bound (reading R11), the §4.3 exploration levels, and
#: the readings as categorical dimensions (docs/model.md R7, R11, R18, R20): the ``search`` column
#: of the parameter table (zltorch.params.PARAMS), in its ``rank`` order.  The two times of the
#: §4.3 schedule (noise raised at step 15, random responses in trials 0-29) stay the paper's: they
#: are integers the fused kernel takes once per batch.
ZL_SPACE = _check_space([search_dimension(p) for p in sorted(
    (p for p in PARAMS if p.search is not None), key=lambda p: p.search.rank)], "zl")

#: The Q space: the paper's agent is lr_numerator 1.6, lr_power 1, gamma 0.9 (ours), greedy, Q0 = 0.
#: ``epsilon_trials`` is categorical: epsilon in the first 30 trials only (as §4.3 schedules the
#: operant model's random responses) or in every trial.
Q_SPACE = _check_space([
    Dim("lr_numerator", 0.05, 5.0, log=True), Dim("lr_power", 0.0, 1.0),
    Dim("gamma", 0.0, 0.999), Dim("epsilon", 0.0, 0.2),
    Dim("epsilon_trials", choices=(30.0, math.inf)), Dim("q_init", -1.0, 1.0),
], "q")

SPACES = {"zl": ZL_SPACE, "q": Q_SPACE}


def params_from_values(family: str, values: Mapping[str, Any],
                       base: Optional[ParamsType] = None) -> ParamsType:
    """A scalar ZLParams / QParams: ``base`` (the paper's) with ``values`` (field: value) set."""
    cls = ZLParams if family == "zl" else QParams
    base = cls() if base is None else base
    return base.replace(**{k: (float(v) if isinstance(v, (int, float)) and not isinstance(v, bool)
                               else v) for k, v in values.items()})


def trial_values(family: str, trial_params: Mapping[str, Any]) -> dict[str, Any]:
    """``{field: value}`` from an Optuna trial's ``params`` (searched names, e.g. ``1-psi``)."""
    return {d.field: d.from_trial(trial_params[d.name]) for d in SPACES[family]
            if d.name in trial_params}


# ----------------------------------------------------------------------------------------------
# batched evaluation
@dataclass(frozen=True)
class Candidate:
    """One controller to evaluate: a display ``name``, a ``kind`` (zl, zl_raw, q4, q32) and its
    scalar parameters (ZLParams for ZL kinds, QParams for Q kinds)."""

    name: str
    kind: str
    params: ParamsType

    def __post_init__(self) -> None:
        want = ZLParams if FAMILY.get(self.kind) == "zl" else QParams
        if self.kind not in FAMILY:
            raise ValueError(f"candidate {self.name!r}: unknown kind {self.kind!r}; expected one "
                             f"of {sorted(FAMILY)}")
        if not isinstance(self.params, want) or self.params.batch_size() is not None:
            raise ValueError(f"candidate {self.name!r}: kind {self.kind} takes scalar "
                             f"{want.__name__}, got {type(self.params).__name__}")


def run_options(p: ZLParams) -> ZLParams:
    """The parameters as run: ``w_bound="none"`` as a clip at ±UNBOUNDED_W (same numbers)."""
    return p.replace(w_bound="clip", w_max=UNBOUNDED_W) if p.w_bound == "none" else p


def option_key(p: ZLParams) -> tuple:
    return tuple((name, getattr(p, name)) for name in OPTION_FIELDS)


def _stack_repeated(sets: list, reps: int, numeric: Sequence[str]):
    """One parameter object: ``sets`` stacked, each repeated ``reps`` times (agents in order)."""
    base = sets[0]
    changes = {}
    for name in numeric:
        vals = [float(getattr(s, name)) for s in sets]
        if len(set(vals)) > 1:     # a value every agent shares stays a number
            col = torch.tensor(vals, dtype=torch.float64)
            changes[name] = torch.repeat_interleave(col, reps)
    return base.replace(**changes) if changes else base


def evaluate(candidates: Sequence[Candidate], reps: int, trials: int, moves: int, arena,
             seed: int, backend: str = "auto", progress: bool = False,
             route_last: int = 30, route_reps: int = 0):
    """Every candidate x ``reps`` naive repetitions, in one batch; returns
    ``({name: Records (reps, trials)}, (route buffers, start), loop moves, names_of, rep_of)``.

    Same candidates, reps and seed -> the same numbers."""
    names = [c.name for c in candidates]
    if len(set(names)) != len(names):
        raise ValueError(f"evaluate: duplicate candidate names in {names}")
    zl_groups: dict[tuple, list[Candidate]] = {}
    q_members: list[Candidate] = []
    for c in candidates:
        if FAMILY[c.kind] == "zl":
            zl_groups.setdefault(option_key(run_options(c.params)), []).append(c)
        else:
            q_members.append(c)
    groups = []
    for members in zl_groups.values():
        params = _stack_repeated([run_options(c.params) for c in members], reps, NUMERIC_FIELDS)
        is_raw = torch.tensor([c.kind == "zl_raw" for c in members for _ in range(reps)])
        groups.append((ZLController(params, is_raw, backend=backend), [c.name for c in members]))
    if q_members:
        params = _stack_repeated([c.params for c in q_members], reps, tuple(Q_RANGES))
        is_raw = torch.tensor([c.kind == "q32" for c in q_members for _ in range(reps)])
        groups.append((QController(params, is_raw), [c.name for c in q_members]))
    run = run_groups(arena, groups, BatchSpec(reps, trials, moves, seed, route_reps, route_last,
                                              progress))
    return ({n: run.records[n] for n in names}, run.route, run.loop_moves, run.names_of,
            run.rep_of)


def travel_per_rep(rec: Records, last: int, min_cells: int) -> torch.Tensor:
    """(R,) float64: per repetition, the proportion of the last ``last`` trials that end with no
    collision AND visit at least ``min_cells`` coverage cells (the search objective: a robot that
    spins in place never collides, and scores 0 here)."""
    T = rec.success.shape[1]
    return travelled(rec, min_cells)[:, T - min(last, T):].double().mean(1)


def no_collision_per_rep(rec: Records, last: int) -> torch.Tensor:
    """(R,) float64: per repetition, the paper's metric over the last ``last`` trials."""
    T = rec.success.shape[1]
    return rec.success[:, T - min(last, T):].double().mean(1)


def forward_fraction_last(rec: Records, last: int) -> float:
    """Forward moves / moves over the last ``last`` trials of every repetition."""
    T = rec.success.shape[1]
    f, m = rec.forward[:, T - min(last, T):].sum(), rec.moves[:, T - min(last, T):].sum()
    return float(f) / float(m) if int(m) else math.nan
