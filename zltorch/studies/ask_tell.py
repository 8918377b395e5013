"""The one batched Optuna loop: ask K trials, score all K in one batch, tell K.

:func:`ask_score_tell` is used by ``fitting/tune.py`` (:mod:`zltorch.fit.tuning.study`), the
controller search ``fitting/search.py`` (:mod:`zltorch.search.study`) and parameter recovery
(:func:`zltorch.fit.inference.zl_recovery.fit_optuna`, several in-memory studies at once).

Pruning is *across seed blocks* (a simulation cannot be resumed from a saved state): the caller's
``score`` runs block ``b`` for the sets still alive and returns each one's value pooled over blocks
``0..b``; every alive trial reports it (``trial.report(value, step=b)``), the study's pruner stops
the losers (``study.tell(trial, state=PRUNED)``) and the next block runs for the survivors only.
After the last block the survivors are told their values (FAIL when a value is not finite).  On
any exception, Ctrl-C included, every trial not yet told is told FAIL before the exception goes on,
so this worker leaves no trial RUNNING (a SIGKILL cannot be caught: see
:func:`zltorch.studies.storage.recover_dead_trials`).  Only Optuna's public API is used.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from typing import Any, Callable, Optional, Sequence

__all__ = ["RoundStats", "ask_score_tell", "block_sizes", "block_seed"]


@dataclass
class RoundStats:
    """What one or more rounds did: trials completed, pruned, failed; wall seconds."""

    completed: int = 0
    pruned: int = 0
    failed: int = 0
    seconds: float = 0.0

    def __iadd__(self, other: "RoundStats") -> "RoundStats":
        self.completed += other.completed
        self.pruned += other.pruned
        self.failed += other.failed
        self.seconds += other.seconds
        return self

    @property
    def wall(self) -> float:          # the name tune.py has printed since 0.1
        return self.seconds


def block_sizes(reps: int, blocks: int) -> list[int]:
    """``reps`` repetitions in ``blocks`` blocks, sizes as equal as possible."""
    return [reps // blocks + (1 if b < reps % blocks else 0) for b in range(blocks)]


def block_seed(seed: int, first_trial: int, block: int) -> int:
    """The simulation seed of one seed block of the round whose first trial is ``first_trial``."""
    return (int(seed) * 1_000_003 + int(first_trial) * 7919 + int(block) * 104_729) % (2**63 - 1)


def _studies(study) -> list:
    return list(study) if isinstance(study, (list, tuple)) else [study]


def ask_score_tell(study, n: int, suggest: Callable[[Any], Any],
                   score: Callable[[int, list[int], list, list], Sequence[float]], *,
                   blocks: int = 1,
                   record: Optional[Callable[[int, bool], dict]] = None,
                   worker: Optional[str] = None) -> RoundStats:
    """One round: ask ``n`` trials of ``study`` (or of each study of a list, in order), score them
    in ``blocks`` seed blocks, tell every one of them.

    * ``suggest(trial)`` right after each ask: the trial's parameter set (any object);
    * ``score(block, alive, trials, sets)``: run ``block`` for the trials ``alive`` (indices into
      ``trials`` / ``sets``) in one batch; return one value per alive trial, pooled over blocks
      ``0..block``;
    * ``record(i, pruned)``: user attributes of trial ``i``, set just before it is told;
    * ``worker``: set as each trial's ``worker`` user attribute at once after its ask, so that a
      killed worker's trials can be found (:func:`zltorch.studies.storage.recover_dead_trials`).

    Returns this round's :class:`RoundStats` (a value: nothing is stored on the study)."""
    from optuna.trial import TrialState
    t0 = time.perf_counter()
    stats = RoundStats()
    owners, trials, sets = [], [], []
    told: set[int] = set()
    alive: list[int] = []
    last: dict[int, float] = {}

    def finish(i: int, pruned: bool, value: Optional[float] = None) -> None:
        if record is not None:
            for k, v in record(i, pruned).items():
                trials[i].set_user_attr(k, v)
        if pruned:
            owners[i].tell(trials[i], state=TrialState.PRUNED)
            stats.pruned += 1
        elif value is not None and math.isfinite(value):
            owners[i].tell(trials[i], value)
            stats.completed += 1
        else:
            owners[i].tell(trials[i], state=TrialState.FAIL)
            stats.failed += 1
        told.add(i)

    try:
        with warnings.catch_warnings():
            # Optuna warns that storage heartbeats need Study.optimize: see zltorch.studies.storage
            warnings.filterwarnings("ignore", message="Heartbeat of storage is supposed")
            for s in _studies(study):
                for _ in range(n):
                    t = s.ask()
                    owners.append(s)
                    trials.append(t)
                    if worker:
                        t.set_user_attr("worker", worker)
                    sets.append(suggest(t))
        alive = list(range(len(trials)))
        for b in range(blocks):
            if not alive:
                break
            values = [float(v) for v in score(b, alive, trials, sets)]
            if len(values) != len(alive):
                raise ValueError(f"score returned {len(values)} values for {len(alive)} trials")
            survivors = []
            for i, v in zip(alive, values):
                last[i] = v
                trials[i].report(v, step=b)
                if b < blocks - 1 and trials[i].should_prune():
                    finish(i, pruned=True)
                    continue
                survivors.append(i)
            alive = survivors
        for i in alive:
            finish(i, pruned=False, value=last.get(i))
    except BaseException:
        for i in range(len(trials)):
            if i not in told:
                try:
                    owners[i].tell(trials[i], state=TrialState.FAIL)
                except Exception:     # noqa: BLE001 - already finished, or the storage is gone
                    pass
        raise
    stats.seconds = time.perf_counter() - t0
    return stats
