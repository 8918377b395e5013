"""The controller search as an Optuna study: ask K sets, score all K in one batch, tell K.

One *round* of :func:`run_search` asks Optuna for ``K`` trials (parameter sets of one agent kind,
from :data:`~zltorch.search.evaluate.SPACES`), evaluates them with ONE batched simulation per
*seed block* (``R`` repetitions split into blocks with their own seeds), reports each set's score
after every block, lets the MedianPruner stop the sets below the median of completed trials, and
tells Optuna the survivors' scores pooled over all their repetitions.

Score: the mean over repetitions of the proportion of the last ``last`` trials that end with no
collision *and* visit at least ``travel_cells`` coverage cells (a robot that spins in place scores
0). Each trial also keeps, as user attributes, the per-repetition scores, the paper's metric and
the forward fraction, so that the selection bias (tuning score vs validation) can be shown later.

The round is :func:`zltorch.studies.ask_tell.ask_score_tell`, the loop ``fitting/tune.py`` uses too.
Storage, resume and workers are those of :mod:`zltorch.studies.storage`: any Optuna URL, a study
resumes by name, several workers share one study, a killed worker's trials are failed and
re-enqueued.
"""

from __future__ import annotations

import os
import sys
import warnings
from dataclasses import dataclass
from typing import Optional

from ..arena import make_arena
from ..studies.ask_tell import RoundStats, ask_score_tell, block_seed, block_sizes
from ..studies.storage import (
    StorageError,
    WorkerBeat,
    open_storage,
    recover_dead_trials,
    redact,
    worker_id,
)
from .evaluate import (
    SPACES,
    Candidate,
    evaluate,
    forward_fraction_last,
    no_collision_per_rep,
    params_from_values,
    travel_per_rep,
)
from .layouts import TrainingRooms

KIND_FAMILY = {"zl": "zl", "zl_raw": "zl", "q4": "q", "q32": "q"}

__all__ = ["SearchConfig", "run_search", "open_search_study", "StorageError"]


@dataclass
class SearchConfig:
    """A controller-search run (``fitting/search.py --help`` documents each field)."""

    kind: str = "zl"                  # agent kind searched: zl, zl_raw, q4, q32
    arena: str = "paper"              # raycast layout name or JSON path, or "grid"
    layouts: str = ""                 # training layouts (search/layouts.py), e.g.
                                      # "paper,random:0-15"; "" -> the one arena above
    trials: int = 150                 # §4.3: 150 trials per repetition
    moves: int = 400                  # §4.3: 400 moves per trial
    reps: int = 8                     # repetitions per set (split into seed blocks)
    seed_blocks: int = 2              # pruning after each block but the last
    batch: int = 64                   # K sets per round
    rounds: int = 1                   # rounds run by this invocation
    last: int = 30                    # score the last trials (Fig. 10: 30)
    travel_cells: int = 10            # a collision-free trial travels when it visits >= this many
                                      # cells
    seed: int = 0                     # sampler and simulation seed (give each worker its own)
    storage: str = ""                 # Optuna storage URL
    study_name: str = ""              # "" -> search-<kind>-<arena>
    enqueue_paper: bool = True        # a new study's first trial is the paper's parameter set
    heartbeat: int = 60               # seconds between heartbeats (RDB storages; 0: off)
    progress: bool = True

    def validate(self) -> None:
        if self.kind not in KIND_FAMILY:
            raise ValueError(f"kind {self.kind!r}; expected one of {sorted(KIND_FAMILY)}")
        for name in ("trials", "moves", "reps", "seed_blocks", "batch", "last"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name}={v!r}; expected a positive integer")
        if self.rounds < 0 or self.travel_cells < 0:
            raise ValueError("rounds and travel_cells must be >= 0")
        if self.seed_blocks > self.reps:
            raise ValueError(f"seed_blocks={self.seed_blocks} > reps={self.reps}: each block needs "
                             f"at least one repetition")
        if not self.storage:
            raise ValueError("storage: give an Optuna storage URL (sqlite:///FILE.db, "
                             "postgresql://..., journal:PATH)")

    @property
    def family(self) -> str:
        return KIND_FAMILY[self.kind]

    @property
    def name(self) -> str:
        stem = os.path.splitext(os.path.basename(self.arena))[0]
        if self.layouts:
            stem = self.layouts.replace(",", "+").replace(":", "")
        return self.study_name or f"search-{self.kind}-{stem}"

    def summary(self) -> dict:
        keys = ("kind", "arena", "trials", "moves", "reps", "seed_blocks", "batch", "last",
                "travel_cells") + (("layouts",) if self.layouts else ())
        return {k: getattr(self, k) for k in keys}


def open_search_study(cfg: SearchConfig):
    """Create or load the study of ``cfg`` (StorageError for a bad URL; ValueError when the stored
    study was made with other settings, which would make its scores incomparable)."""
    import optuna
    storage = open_storage(cfg.storage, cfg.heartbeat or None)
    try:
        n_existing = len(optuna.load_study(study_name=cfg.name, storage=storage).trials)
    except KeyError:
        n_existing = 0
    # A sampler seed that moves with the study's size: a resumed or second worker does not replay
    # the proposals of the first.
    sampler = optuna.samplers.TPESampler(seed=(cfg.seed * 1_000_003 + n_existing) % 2**32,
                                         constant_liar=True, multivariate=True,
                                         n_startup_trials=max(cfg.batch, 16))
    pruner = (optuna.pruners.MedianPruner(n_startup_trials=cfg.batch, n_warmup_steps=0)
              if cfg.seed_blocks > 1 else optuna.pruners.NopPruner())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        study = optuna.create_study(study_name=cfg.name, storage=storage, direction="maximize",
                                    sampler=sampler, pruner=pruner, load_if_exists=True)
    stored = study.user_attrs.get("search_config")
    if stored is None:
        study.set_user_attr("search_config", cfg.summary())
    elif stored != cfg.summary():
        diff = {k: (stored.get(k), v) for k, v in cfg.summary().items() if stored.get(k) != v}
        raise ValueError(f"study {cfg.name!r} in {redact(cfg.storage)} was made with other "
                         f"settings (stored vs asked: {diff}); use another --study-name")
    return study


RoundResult = RoundStats      # the name search.py's callers have used


class _SearchScorer:
    """``score`` / ``record`` of one search round: one :func:`evaluate` batch per seed block; a
    set's score is the mean over all its repetitions so far (``travel_per_rep``)."""

    def __init__(self, cfg: SearchConfig, arena, K: int):
        self.cfg, self.arena = cfg, arena
        self.sizes = block_sizes(cfg.reps, cfg.seed_blocks)
        self.scores: list[list[float]] = [[] for _ in range(K)]   # per-repetition scores
        self.paper: list[list[float]] = [[] for _ in range(K)]    # per-repetition paper's metric
        self.fwd: list[list[float]] = [[] for _ in range(K)]
        # several training layouts: a block runs reps x every layout (search/layouts.py)
        self.rooms = arena if isinstance(arena, TrainingRooms) else None
        self.layout_scores: list[list[list[float]]] = [[] for _ in range(K)]

    def suggest(self, trial) -> dict:
        return {d.field: d.suggest(trial) for d in SPACES[self.cfg.family]}

    def score(self, b: int, alive: list[int], trials, sets) -> list[float]:
        cfg = self.cfg
        cands = [Candidate(f"set{i}", cfg.kind, params_from_values(cfg.family, sets[i]))
                 for i in alive]
        reps, rooms = self.sizes[b], self.rooms
        arena = rooms.arena(reps) if rooms else self.arena
        recs, *_ = evaluate(cands, reps * (rooms.n if rooms else 1), cfg.trials, cfg.moves,
                            arena, block_seed(cfg.seed, trials[0].number, b))
        values = []
        for i in alive:
            r = recs[f"set{i}"]
            per_rep = travel_per_rep(r, cfg.last, cfg.travel_cells)
            if rooms:
                self.layout_scores[i].append(rooms.per_layout(per_rep, reps))
            self.scores[i] += per_rep.tolist()
            self.paper[i] += no_collision_per_rep(r, cfg.last).tolist()
            self.fwd[i].append(forward_fraction_last(r, cfg.last))
            values.append(sum(self.scores[i]) / len(self.scores[i]))
        return values

    def record(self, i: int, pruned: bool) -> dict:
        scores, paper, fwd = self.scores[i], self.paper[i], self.fwd[i]
        extra = {}
        if self.rooms:       # each layout's score, the blocks' means weighted by their reps
            w = self.sizes[:len(self.layout_scores[i])]
            per = [sum(wb * blk[j] for wb, blk in zip(w, self.layout_scores[i])) / sum(w)
                   for j in range(self.rooms.n)]
            extra = {"travel_per_layout": dict(zip(self.rooms.names,
                                                   (round(x, 6) for x in per)))}
        return {**extra, "reps": len(scores), "travel_per_rep": [round(x, 6) for x in scores],
                "p_no_collision": round(sum(paper) / len(paper), 6),
                "forward_fraction": round(sum(f for f in fwd if f == f)
                                          / max(1, sum(f == f for f in fwd)), 6)}


def _one_round(study, cfg: SearchConfig, arena) -> RoundStats:
    sc = _SearchScorer(cfg, arena, cfg.batch)
    return ask_score_tell(study, cfg.batch, sc.suggest, sc.score, blocks=len(sc.sizes),
                          record=sc.record, worker=worker_id())


def run_search(cfg: SearchConfig, log=print):
    """Run ``cfg.rounds`` rounds; return ``(study, [RoundResult, ...])``."""
    from optuna.trial import TrialState
    cfg.validate()
    arena = TrainingRooms(cfg.layouts) if cfg.layouts else make_arena(cfg.arena)
    study = open_search_study(cfg)
    grace = 4 * cfg.heartbeat if cfg.heartbeat else 3600
    failed = recover_dead_trials(study, 1, grace)
    if failed:
        log(f"resume: trials {failed} were left RUNNING by a dead worker: failed and re-enqueued")
    if cfg.enqueue_paper and not study.trials:
        base = params_from_values(cfg.family, {})
        study.enqueue_trial({d.name: d.searched(getattr(base, d.field))
                             for d in SPACES[cfg.family]},
                            user_attrs={"enqueued": "the paper's parameter set"})
    n_done = len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))
    log(f"study {cfg.name!r} in {redact(cfg.storage)}: {len(study.trials)} trials "
        f"({n_done} complete); this run: {cfg.rounds} rounds x {cfg.batch} sets x {cfg.reps} reps, "
        f"{cfg.trials} trials x {cfg.moves} moves, "
        f"{f'layouts {cfg.layouts}' if cfg.layouts else f'arena {cfg.arena}'}")
    bar = None
    if cfg.progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=cfg.rounds, desc=f"search {cfg.kind}", unit="round", file=sys.stderr)
    results = []
    try:
        with WorkerBeat(study, cfg.heartbeat):
            for r in range(cfg.rounds):
                if r:
                    recover_dead_trials(study, 1, grace)
                results.append(_one_round(study, cfg, arena))
                if bar is not None:
                    try:
                        best = f"{study.best_value:.3f}"
                    except ValueError:
                        best = "-"
                    bar.set_postfix(best=best, last_round=f"{results[-1].seconds:.0f}s")
                    bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return study, results


def top_trials(study, n: int) -> list:
    """The ``n`` completed trials with the highest score (ties: more repetitions, then earlier)."""
    from optuna.trial import TrialState
    done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    done.sort(key=lambda t: (-t.value, -int(t.user_attrs.get("reps", 0)), t.number))
    return done[:n]


def best_params(study, family: str, n: int = 1) -> list[tuple[object, Optional[object]]]:
    """``[(trial, params)]`` of the top ``n`` trials (params: scalar ZLParams / QParams)."""
    from .evaluate import trial_values
    return [(t, params_from_values(family, trial_values(family, t.params)))
            for t in top_trials(study, n)]

