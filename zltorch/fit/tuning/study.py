"""Batched Optuna study of the ZL network's Table 3 parameters (``fitting/tune.py``).

One *round* asks Optuna for ``K`` trials (parameter sets, :mod:`zltorch.studies.search_space`),
turns them into one :class:`~zltorch.params.ZLParams` whose searched fields are ``(K * R,)`` tensors
(each set repeated ``R`` times), scores them all with ONE batched simulation per seed block
``run_agents("zl", arena, K * R, trials, moves, zl_params=..., seed=...)`` and tells Optuna the K
values (:func:`zltorch.studies.ask_tell.ask_score_tell`).  The objectives, ``fit`` and
``performance``, are in :mod:`zltorch.fit.tuning.objectives`; the report in
:mod:`zltorch.fit.tuning.report`.

Pruning is *across seed blocks*: the R repetitions are split into ``seed_blocks`` blocks; after
each block but the last the pruner (``MedianPruner`` by default: worse than the median of completed
trials at the same step) stops the losers and the next block runs only for the survivors; a
completed trial's value pools all its blocks.

Storage and workers (:mod:`zltorch.studies.storage`): any Optuna storage URL (SQLite, PostgreSQL,
MySQL) or ``journal:PATH``.  Studies resume by name (``load_if_exists``).  A trial left RUNNING by
a killed worker is marked FAIL and its parameters are enqueued again (once), so that the next round
re-evaluates them: at once when the dead worker was on this host (its pid is recorded in the
trial's ``worker`` user attribute), else when the worker's liveness record is ``grace`` seconds old.
"""

from __future__ import annotations

import dataclasses
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, NamedTuple, Optional

from zltorch.arena import make_arena
from zltorch.params import ZLParams
from zltorch.studies.ask_tell import RoundStats, ask_score_tell, block_sizes
from zltorch.studies.search_space import DEFAULT_SPACE, SearchSpace
from zltorch.studies.storage import (
    HOST,
    StorageError,
    WorkerBeat,
    open_storage,
    recover_dead_trials,
    redact,
    worker_id,
)

from ..data.success import CHOICE_TASKS, TASKS, ChoiceDesign
from .choice_scoring import ChoiceTaskScorer, base_value, reference_design
from .objectives import (
    CurveScorer,
    Reference,
    default_engine,
    fit_nll,
    load_reference,
    performance_value,
)
from .report import write_outputs, write_trials_csv

__all__ = ["TuneConfig", "TuneResult", "StorageError", "open_storage", "open_study", "run_study",
           "Reference", "load_reference", "write_outputs", "write_trials_csv", "make_arena",
           "recover_dead_trials", "fit_nll", "performance_value", "RoundStats", "HOST"]

OBJECTIVES = ("fit", "performance")


# ----------------------------------------------------------------------------------------------
# configuration
@dataclass
class TuneConfig:
    """Everything a study run needs (``fitting/tune.py --help`` documents each)."""

    objective: str = "fit"
    task: str = "arena"                       # arena | bandit | reversal (choice tasks: fit only)
    reference: Optional[Path] = None          # fit: reference CSV
    reference_agent: Optional[str] = None
    space: SearchSpace = DEFAULT_SPACE
    base_params: ZLParams = field(default_factory=ZLParams)
    arena: str = "paper"
    trials: Optional[int] = None              # None: the reference's (fit) / 60 (performance)
    moves: Optional[int] = None               # None: the reference's '# moves:' / 20
    reps: int = 4                             # R repetitions per parameter set
    batch: int = 8                            # K parameter sets per round
    rounds: int = 4                           # rounds run by this invocation
    seed: int = 0
    seed_blocks: int = 2                      # pruning across seed blocks (1: no pruning)
    pruner: str = "median"                    # median | none
    last: int = 30                            # performance: last trials scored
    min_forward: float = 0.3                  # performance: forward-fraction floor
    storage: Optional[str] = None             # None: sqlite:///<out>/study.db
    study_name: Optional[str] = None
    out: Path = Path("results/tune")
    heartbeat: int = 20                       # seconds between heartbeats (RDB storages)
    grace: Optional[int] = None               # stale after this many seconds (default 4x heartbeat)
    max_retry: int = 1                        # re-enqueue a dead worker's trial this many times
    enqueue_base: bool = False                # new study: first trial = base_params' values
    progress: bool = True
    design: Optional[ChoiceDesign] = None     # a choice task's design (from the reference)

    def validate(self) -> None:
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective {self.objective!r}; expected one of {OBJECTIVES}")
        if self.task not in TASKS:
            raise ValueError(f"task {self.task!r}; expected one of {TASKS}")
        if self.task in CHOICE_TASKS and self.objective != "fit":
            raise ValueError(f"task {self.task!r} has only the objective 'fit' (a reference "
                             f"curve made by fitting/make_reference.py)")
        for name in ("reps", "batch", "seed_blocks"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{name}={v!r}; expected a positive integer")
        if not isinstance(self.rounds, int) or self.rounds < 0:
            raise ValueError(f"rounds={self.rounds!r}; expected an integer >= 0")
        if self.seed_blocks > self.reps:
            raise ValueError(f"seed_blocks={self.seed_blocks} > reps={self.reps}: each block needs "
                             f"at least one repetition")
        if self.pruner not in ("median", "none"):
            raise ValueError(f"pruner {self.pruner!r}; expected 'median' or 'none'")
        for name in ("trials", "moves"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, int) or v < 1):
                raise ValueError(f"{name}={v!r}; expected a positive integer")
        if self.last < 1:
            raise ValueError(f"last={self.last}; expected >= 1")
        if not 0 <= self.min_forward <= 1:
            raise ValueError(f"min_forward={self.min_forward}; expected a number in [0, 1]")
        if self.objective == "fit" and self.reference is None:
            raise ValueError("objective 'fit' needs a reference curve (--reference FILE)")

    @property
    def direction(self) -> str:
        return "minimize" if self.objective == "fit" else "maximize"

    def storage_url(self) -> str:
        return self.storage or f"sqlite:///{Path(self.out).resolve() / 'study.db'}"

    def default_study_name(self) -> str:
        if self.objective == "fit":
            return f"zl-fit-{Path(self.reference).stem}"
        return f"zl-performance-{Path(str(self.arena)).stem}"


def open_study(cfg: TuneConfig):
    """Create or load (resume) the study of ``cfg``; raises StorageError for a bad URL."""
    import optuna
    storage = open_storage(cfg.storage_url(), cfg.heartbeat, cfg.grace, cfg.max_retry)
    pruner = (optuna.pruners.MedianPruner(n_startup_trials=5, n_warmup_steps=0)
              if cfg.pruner == "median" and cfg.seed_blocks > 1 else optuna.pruners.NopPruner())
    name = cfg.study_name or cfg.default_study_name()
    # A new sampler seed per invocation that depends on the study's size, so that a resumed run
    # does not replay the proposals of the first one; concurrent workers should use distinct --seed.
    try:
        n_existing = len(optuna.load_study(study_name=name, storage=storage).trials)
    except KeyError:
        n_existing = 0
    except Exception as e:
        raise StorageError(f"cannot read study {name!r} from {redact(cfg.storage_url())}: "
                           f"{type(e).__name__}: {e}") from None
    sampler = optuna.samplers.TPESampler(seed=(cfg.seed * 1_000_003 + n_existing) % 2**32,
                                         constant_liar=True, n_startup_trials=max(cfg.batch, 8))
    try:
        study = optuna.create_study(study_name=name, storage=storage, direction=cfg.direction,
                                    sampler=sampler, pruner=pruner, load_if_exists=True)
    except ValueError as e:   # e.g. the stored study has the other direction
        raise ValueError(f"study {name!r} in {redact(cfg.storage_url())}: {e}") from None
    if study.direction.name.lower() != cfg.direction:
        raise ValueError(f"study {name!r} in {redact(cfg.storage_url())} is a "
                         f"{study.direction.name.lower()} study; objective {cfg.objective!r} "
                         f"needs {cfg.direction}: use another --study-name")
    return study


def _config_summary(cfg: TuneConfig) -> dict:
    return {"objective": cfg.objective, "task": cfg.task,
            "reference": str(cfg.reference) if cfg.reference else None,
            "arena": cfg.arena, "trials": cfg.trials, "moves": cfg.moves, "reps": cfg.reps,
            "batch": cfg.batch, "seed": cfg.seed, "seed_blocks": cfg.seed_blocks,
            "last": cfg.last, "min_forward": cfg.min_forward,
            "space": [d.describe() for d in cfg.space]}


def _resolve(cfg: TuneConfig) -> tuple[TuneConfig, Optional[Reference]]:
    """Fill trials/moves/arena defaults (from the reference's provenance for ``fit``)."""
    ref = None
    if cfg.objective == "fit":
        ref = load_reference(cfg.reference, cfg.reference_agent)
        ref_task = ref.meta.get("task", "arena")
        if ref_task != cfg.task:
            raise ValueError(f"{cfg.reference}: a reference of task {ref_task!r} ('# task:' "
                             f"line; none: arena), not of task {cfg.task!r}")
    if cfg.task in CHOICE_TASKS:
        if cfg.task == "gng" and cfg.trials is not None:
            raise ValueError(f"--trials {cfg.trials}: a go/no-go curve is cue-major (every "
                             f"presentation of cue 0, then of cue 1, ...; choice_task), so it "
                             f"cannot be cut at a trial; make a shorter reference instead "
                             f"(make_reference.py --task gng --trials N)")
        trials = cfg.trials or int(ref.trials.max()) + 1
        ref = ref.first(trials)
        design = reference_design(ref)
        return dataclasses.replace(cfg, trials=design.trials, moves=None, design=design), ref
    if cfg.objective == "fit":
        moves = cfg.moves or int(ref.meta.get("moves", 20))
        trials = cfg.trials or int(ref.trials.max()) + 1
        ref = ref.first(trials)
        trials = int(ref.trials.max()) + 1
        cfg = dataclasses.replace(cfg, moves=moves, trials=trials)
    else:
        cfg = dataclasses.replace(cfg, moves=cfg.moves or 20, trials=cfg.trials or 60)
    return cfg, ref


class TuneResult(NamedTuple):
    """What :func:`run_study` returns: the study, the resolved config, the reference curve (fit)
    and what this invocation's rounds did."""

    study: object
    cfg: TuneConfig
    ref: Optional[Reference]
    stats: RoundStats


def run_study(cfg: TuneConfig, engine: Callable | None = None, arena=None,
              log=print) -> TuneResult:
    """Run ``cfg.rounds`` rounds of K trials; return ``(study, resolved cfg, reference, stats)``.

    ``engine`` defaults to :func:`zltorch.experiment.run_agents` (tests pass a stand-in with the
    same signature); ``arena`` defaults to ``make_arena(cfg.arena)``."""
    from optuna.trial import TrialState
    cfg.validate()
    cfg, ref = _resolve(cfg)
    choice_task = cfg.task in CHOICE_TASKS
    if not choice_task:
        engine = engine or default_engine()
        arena = arena if arena is not None else make_arena(cfg.arena)
    study = open_study(cfg)
    study.set_user_attr(f"config:{HOST}:{os.getpid()}", _config_summary(cfg))
    grace = cfg.grace or (4 * cfg.heartbeat if cfg.heartbeat else 300)
    rec = recover_dead_trials(study, cfg.max_retry, grace)
    if rec:
        log(f"resume: trials {rec} were left RUNNING by a dead worker: marked FAIL, parameters "
            f"enqueued again")
    if cfg.enqueue_base and not study.trials:
        base = {d.name: d.from_value(float(base_value(cfg, d))) for d in cfg.space}
        study.enqueue_trial(base, user_attrs={"enqueued": "base parameters (Table 3)"})
        log(f"enqueued the base parameters as the first trial: {base}")
    n_done = len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))
    log(f"study {study.study_name!r} ({cfg.direction}) in {redact(cfg.storage_url())}: "
        f"{len(study.trials)} trials so far ({n_done} complete); {cfg.rounds} rounds x "
        f"{cfg.batch} sets x {cfg.reps} reps, "
        + (f"{cfg.trials} trials of {cfg.task} (reward probabilities "
           f"{','.join(f'{p:g}' for p in cfg.design.probs)}"
           + (f", reversed every {cfg.design.reversal_every}" if cfg.design.reversal_every
              else "") + "), "
           if choice_task else f"{cfg.trials} trials x {cfg.moves} moves, ")
        + f"{len(cfg.space)} parameters")
    bar = None
    if cfg.progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=cfg.rounds, desc="rounds", unit="round", file=sys.stderr)
    stats = RoundStats()
    sizes = block_sizes(cfg.reps, cfg.seed_blocks)
    try:
        with WorkerBeat(study, cfg.heartbeat):
            for r in range(cfg.rounds):
                if r:
                    recover_dead_trials(study, cfg.max_retry, grace)
                scorer = (ChoiceTaskScorer(cfg, ref, cfg.design, cfg.batch, sizes) if choice_task
                          else CurveScorer(cfg, ref, engine, arena, cfg.batch, sizes))
                stats += ask_score_tell(study, cfg.batch, cfg.space.suggest, scorer.score,
                                        blocks=len(sizes), record=scorer.record,
                                        worker=worker_id())
                if bar is not None:
                    try:
                        best = f"{study.best_value:.4g}"
                    except ValueError:
                        best = "-"
                    bar.set_postfix(best=best, done=stats.completed, pruned=stats.pruned)
                    bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return TuneResult(study, cfg, ref, stats)
