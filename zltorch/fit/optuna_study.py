"""Batched Optuna study of the ZL network's Table 3 parameters (``fitting/tune.py``).

One *round* asks Optuna for ``K`` trials (parameter sets, :mod:`zltorch.fit.search_space`), turns
them into one :class:`~zltorch.params.ZLParams` whose searched fields are ``(K * R,)`` tensors
(each set repeated ``R`` times), scores them all with ONE batched simulation
``run_agents("zl", arena, K * R, trials, moves, zl_params=..., seed=...)`` and tells Optuna the K
values.  Objectives:

* ``fit`` (minimise): the negative binomial log-likelihood of a reference curve's successes
  ``k_t`` of ``n_t`` under each set's simulated proportion,
  ``NLL = -sum_t log Binom(k_t; n_t, p_t)``, ``p_t = (s_t + 1/2) / (R + 1)`` where ``s_t`` of the
  set's ``R`` repetitions succeeded on trial t (the +1/2, +1 keeps p off 0 and 1, so one unlucky
  trial cannot give -inf; it is the Jeffreys-prior posterior mean of the simulated rate).
* ``performance`` (maximise): the proportion of the last ``last`` trials (default 30, the Fig. 10
  metric) ending without a collision, times ``min(1, f / min_forward)`` where ``f`` is the
  forward-move fraction in those trials: a robot that only turns in place also never collides, and
  without the factor the study finds it (``min_forward = 0`` switches the factor off).

Pruning is *across seed blocks* (the engine cannot resume a simulation from a saved state): the R
repetitions are split into ``seed_blocks`` blocks; block 1 runs for all K sets, each set reports its
objective on block 1 (``trial.report(value, step=0)``), the pruner (``MedianPruner`` by default:
worse than the median of completed trials at the same step) stops the losers, and block 2 runs only
for the survivors, and so on; a completed trial's value pools all its blocks.

Storage and workers: any Optuna storage URL (SQLite, PostgreSQL, MySQL: ``RDBStorage``), or
``journal:PATH`` for an Optuna journal file.  Studies resume by name (``load_if_exists``).  A trial
left RUNNING by a killed worker is marked FAIL and its parameters are enqueued again (once), so the
next round re-evaluates them: at once when the dead worker was on this host (its pid is recorded in
the trial's ``worker`` user attribute), else through Optuna's heartbeat after ``grace_period``
seconds (RDB storages only).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import socket
import sys
import threading
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np
import torch

from ..params import ZLParams
from .curves import LearningCurve, binomial_loglik, load_curve
from .search_space import DEFAULT_SPACE, SearchSpace

__all__ = ["TuneConfig", "StorageError", "open_storage", "open_study", "run_study", "Reference",
           "load_reference", "write_outputs", "write_trials_csv", "make_arena",
           "recover_dead_trials", "fit_nll", "performance_value"]

OBJECTIVES = ("fit", "performance")
HOST = socket.gethostname()


class StorageError(RuntimeError):
    """The storage URL cannot be opened; the message names the URL and the cause."""


# ----------------------------------------------------------------------------------------------
# reference curves
@dataclass
class Reference:
    """A reference curve for the ``fit`` objective: ``trials`` (N,) sorted, ``successes`` and ``n``
    (N,) float; ``meta``: the ``# key: value`` provenance lines of the file (moves, arena, ...)."""

    path: Path
    agent: str
    trials: np.ndarray
    successes: np.ndarray
    n: np.ndarray
    meta: dict[str, str]

    @property
    def proportion(self) -> np.ndarray:
        return self.successes / self.n

    def first(self, n_trials: int) -> "Reference":
        keep = self.trials < n_trials
        if not keep.any():
            raise ValueError(f"{self.path}: no reference trial below {n_trials}")
        return dataclasses.replace(self, trials=self.trials[keep], successes=self.successes[keep],
                                   n=self.n[keep])


def _read_meta(path: Path) -> dict[str, str]:
    meta = {}
    try:
        for line in path.read_text().splitlines():
            s = line.strip()
            if s.startswith("#") and ":" in s:
                k, v = s[1:].split(":", 1)
                meta[k.strip().lower()] = v.strip()
    except OSError:
        pass
    return meta


def load_reference(path, agent: str | None = None) -> Reference:
    """Load a reference-curve CSV (:func:`zltorch.fit.curves.load_curve`) and pick one agent
    (``agent``; default ``zl`` if present, else the only one).  A curve with proportions only
    (no ``n``) is read as ``n = 1`` per trial, the smooth Bernoulli continuation of the binomial."""
    path = Path(path)
    curve: LearningCurve = load_curve(path)
    agents = curve.agents
    if agent is None:
        agent = "zl" if "zl" in agents else agents[0]
        if len(agents) > 1 and "zl" not in agents:
            raise ValueError(f"{path}: several curves {agents}; choose one with --reference-agent")
    c = curve.select(agent)
    if c.n is None:
        n = np.ones(len(c), dtype=float)
        s = c.proportion.astype(float)
    else:
        n = c.n.astype(float)
        s = c.successes.astype(float)
    return Reference(path=path, agent=agent, trials=c.trials.astype(np.int64), successes=s, n=n,
                     meta=_read_meta(path))


# ----------------------------------------------------------------------------------------------
# objectives
def simulated_proportion(successes: torch.Tensor, reps: torch.Tensor | int) -> torch.Tensor:
    """``(s + 1/2) / (R + 1)``: the simulated success rate kept off 0 and 1 (see module doc)."""
    return (successes.double() + 0.5) / (torch.as_tensor(reps, dtype=torch.float64) + 1.0)


def fit_nll(ref: Reference, succ_sum: torch.Tensor, reps: int) -> torch.Tensor:
    """Negative binomial log-likelihood of ``ref`` for each set: ``succ_sum`` (K, T) successes of
    ``reps`` repetitions per trial -> (K,)."""
    p = simulated_proportion(succ_sum[:, torch.as_tensor(ref.trials)], reps)
    ll = binomial_loglik(torch.as_tensor(ref.successes), torch.as_tensor(ref.n), p)
    return -ll.sum(dim=1)


def performance_value(p_last: torch.Tensor, fwd: torch.Tensor, min_forward: float) -> torch.Tensor:
    """``p_last * min(1, fwd / min_forward)`` (``p_last`` when ``min_forward`` is 0)."""
    if min_forward <= 0:
        return p_last.double()
    return p_last.double() * torch.clamp(fwd.double() / min_forward, max=1.0)


# ----------------------------------------------------------------------------------------------
# configuration
@dataclass
class TuneConfig:
    """Everything a study run needs (``fitting/tune.py --help`` documents each)."""

    objective: str = "fit"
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

    def validate(self) -> None:
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective {self.objective!r}; expected one of {OBJECTIVES}")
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


# ----------------------------------------------------------------------------------------------
# storage
def _driver_hint(url: str) -> str:
    scheme = url.split(":", 1)[0].lower()
    if scheme.startswith("postgresql"):
        return (" (PostgreSQL needs a driver: pip install 'psycopg[binary]' for postgresql:// "
                "(SQLAlchemy 2.1's default), or psycopg2-binary with postgresql+psycopg2://)")
    if scheme.startswith("mysql"):
        return " (MySQL needs a driver, e.g. pip install pymysql, and URL mysql+pymysql://...)"
    return ""


def _redact(url: str) -> str:
    """The URL with any password replaced by ***."""
    try:
        from sqlalchemy.engine import make_url
        return make_url(url).render_as_string(hide_password=True)
    except Exception:
        return url


def _creation_race(exc: BaseException) -> bool:
    """Two workers creating the same fresh database at once: the loser's CREATE / version INSERT
    fails (SQLite: UNIQUE constraint on alembic_version, or "table ... already exists")."""
    text = f"{exc} {getattr(exc, 'orig', '')}".lower()
    return "already exists" in text or ("unique" in text and "alembic_version" in text)


def _rdb_storage_retrying(url: str, engine_kwargs: dict, hb: dict, attempts: int = 5):
    """``_rdb_storage``, retried where another worker is creating the same schema right now: the
    next attempt finds the schema made and simply opens it."""
    import time as _time
    for attempt in range(attempts):
        try:
            return _rdb_storage(url, engine_kwargs, hb)
        except Exception as e:   # noqa: BLE001 - re-raised unless it is the creation race
            if attempt == attempts - 1 or not _creation_race(e):
                raise
            _time.sleep(0.2 * (attempt + 1))


def open_storage(url: str, heartbeat: int | None = 20, grace: int | None = None,
                 max_retry: int = 1):
    """An Optuna storage for ``url``: ``journal:PATH`` -> JournalStorage(JournalFileBackend(PATH)),
    anything else -> RDBStorage (with heartbeats when ``heartbeat``; SQLite gets a 60 s lock timeout
    and WAL journaling so that several local processes can share the file; PostgreSQL/MySQL a 10 s
    connect timeout).  Raises :class:`StorageError` naming the URL when it cannot be opened."""
    import optuna
    shown = _redact(url)
    if url.startswith("journal:"):
        path = url[len("journal:"):]
        if path.startswith("//"):
            path = path[2:]
        try:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            from optuna.storages.journal import JournalFileBackend
            return optuna.storages.JournalStorage(JournalFileBackend(path))
        except Exception as e:
            raise StorageError(f"cannot open storage {shown}: {type(e).__name__}: {e}") from None
    if "://" not in url:
        raise StorageError(f"storage {url!r} is not a URL: expected e.g. sqlite:///study.db, "
                           f"postgresql://user:pass@host:5432/db or journal:PATH")
    scheme = url.split(":", 1)[0].lower()
    if scheme in ("postgresql", "postgres"):
        url = _postgres_driver(url)
        scheme = url.split(":", 1)[0].lower()
    engine_kwargs: dict[str, Any] = {}
    if scheme.startswith("sqlite"):
        db = url.split(":///", 1)[1] if ":///" in url else ""
        if db and db != ":memory:":
            try:
                Path(db).parent.mkdir(parents=True, exist_ok=True)
                import sqlite3
                con = sqlite3.connect(db, timeout=60)
                con.execute("PRAGMA journal_mode=WAL")
                con.close()
            except Exception as e:
                raise StorageError(f"cannot open storage {shown}: {type(e).__name__}: {e}") from None
        engine_kwargs = {"connect_args": {"timeout": 60}}
    elif scheme.startswith(("postgresql", "mysql")):
        engine_kwargs = {"connect_args": {"connect_timeout": 10}, "pool_pre_ping": True}
    hb = {}
    if heartbeat:
        hb = dict(heartbeat_interval=int(heartbeat), grace_period=int(grace or 4 * heartbeat),
                  heartbeat_stale_trial_callback=_requeue_callback(max_retry))
    try:
        return _rdb_storage_retrying(url, engine_kwargs, hb)
    except ModuleNotFoundError as e:
        raise StorageError(f"cannot open storage {shown}: missing module {e.name!r}"
                           f"{_driver_hint(url)}") from None
    except ImportError as e:      # Optuna's "Failed to import DB access module", cause: the driver
        cause = e.__cause__
        name = getattr(cause, "name", None)
        raise StorageError(f"cannot open storage {shown}: the database driver "
                           f"{repr(name) + ' ' if name else ''}is not installed"
                           f"{_driver_hint(url)}") from None
    except Exception as e:
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        orig = getattr(e, "orig", None)
        if orig is not None and str(orig).strip():
            msg = str(orig).strip().splitlines()[0]
        raise StorageError(f"cannot open storage {shown}: {type(e).__name__}: {msg}"
                           f"{_driver_hint(url) if 'No module' in msg else ''}") from None


_CREATE_RACE = ("already exists", "duplicate key", "database is locked", "UniqueViolation")


def _rdb_storage(url: str, engine_kwargs: dict, hb: dict, attempts: int = 6):
    """RDBStorage(url), retried when another worker is creating the same tables at the same moment
    (two workers started together on an empty database race in CREATE TABLE)."""
    import random
    import optuna
    for attempt in range(attempts):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                return optuna.storages.RDBStorage(url, engine_kwargs=engine_kwargs, **hb)
        except Exception as e:
            if attempt == attempts - 1 or not any(m in str(e) for m in _CREATE_RACE):
                raise
            time.sleep(0.3 + random.random() * (attempt + 1))


def _postgres_driver(url: str) -> str:
    """``postgresql://`` means psycopg (v3) to SQLAlchemy 2.1; use psycopg2 when only it exists."""
    import importlib.util
    if importlib.util.find_spec("psycopg") is None and importlib.util.find_spec("psycopg2"):
        return "postgresql+psycopg2" + url[url.index(":"):]
    if url.startswith("postgres:"):        # Heroku-style alias, unknown to SQLAlchemy
        return "postgresql" + url[len("postgres"):]
    return url


def _requeue_callback(max_retry: int) -> Callable:
    def callback(study, frozen) -> None:
        _requeue(study, frozen, max_retry)
    return callback


def _requeue(study, frozen, max_retry: int) -> bool:
    """Enqueue a failed trial's parameters again, at most ``max_retry`` times along a chain."""
    retries = int(frozen.user_attrs.get("retries", 0))
    if retries >= max_retry or not frozen.params:
        return False
    study.enqueue_trial(dict(frozen.params),
                        user_attrs={"retry_of": frozen.number, "retries": retries + 1},
                        skip_if_exists=False)
    return True


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # A zombie (killed, not yet reaped by its parent) is dead for our purpose.
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return True


def recover_dead_trials(study, max_retry: int = 1, orphan_after: float = 300.0) -> list[int]:
    """Mark FAIL the RUNNING trials whose worker (``user_attrs['worker'] = 'host:pid'``) is a dead
    process on this host, and let Optuna's heartbeat fail stale ones of other hosts; re-enqueue
    their parameters (at most ``max_retry`` times).  A RUNNING trial with no ``worker`` attribute
    that started more than ``orphan_after`` seconds ago is an orphan (its worker was killed between
    ``study.ask()`` and setting the attribute, milliseconds later) and is failed too.  Returns the
    numbers of the trials failed here."""
    import datetime
    import optuna
    from optuna.trial import TrialState
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        optuna.storages.fail_stale_trials(study)          # other hosts: heartbeat (RDB only)
    failed = []
    me = os.getpid()
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        w = str(t.user_attrs.get("worker", ""))
        host, _, pid = w.rpartition(":")
        if not w:
            age = (datetime.datetime.now() - t.datetime_start).total_seconds() \
                if t.datetime_start else 0.0
            if age < orphan_after:
                continue
        elif host != HOST or not pid.isdigit() or int(pid) == me or _pid_alive(int(pid)):
            continue
        try:
            study._storage.set_trial_user_attr(t._trial_id, "fail_reason",
                                               f"worker {w} died (found by {HOST}:{me})")
            if study._storage.set_trial_state_values(t._trial_id, state=TrialState.FAIL):
                failed.append(t.number)
        except optuna.exceptions.UpdateFinishedTrialError:
            continue                                      # another worker got there first
        _requeue(study, t, max_retry)
    return failed


class _Heartbeat:
    """One thread recording heartbeats for a round's trials (Optuna's own thread is per trial and
    lives in ``study.optimize``, which the ask/tell loop does not use)."""

    def __init__(self, storage, trial_ids: Sequence[int]):
        from optuna.storages._heartbeat import is_heartbeat_enabled
        self.storage, self.ids = storage, list(trial_ids)
        self.enabled = is_heartbeat_enabled(storage)
        self.stop = threading.Event()
        self.thread = None

    def __enter__(self):
        if self.enabled:
            interval = self.storage.get_heartbeat_interval()
            def beat():
                while True:
                    for i in list(self.ids):
                        try:
                            self.storage.record_heartbeat(i)
                        except Exception:
                            pass
                    if self.stop.wait(interval):
                        return
            self.thread = threading.Thread(target=beat, daemon=True)
            self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        if self.thread is not None:
            self.thread.join()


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
        raise StorageError(f"cannot read study {name!r} from {_redact(cfg.storage_url())}: "
                           f"{type(e).__name__}: {e}") from None
    sampler = optuna.samplers.TPESampler(seed=(cfg.seed * 1_000_003 + n_existing) % 2**32,
                                         constant_liar=True, n_startup_trials=max(cfg.batch, 8))
    try:
        study = optuna.create_study(study_name=name, storage=storage, direction=cfg.direction,
                                    sampler=sampler, pruner=pruner, load_if_exists=True)
    except ValueError as e:   # e.g. the stored study has the other direction
        raise ValueError(f"study {name!r} in {_redact(cfg.storage_url())}: {e}") from None
    if study.direction.name.lower() != cfg.direction:
        raise ValueError(f"study {name!r} in {_redact(cfg.storage_url())} is a "
                         f"{study.direction.name.lower()} study; objective {cfg.objective!r} "
                         f"needs {cfg.direction}: use another --study-name")
    return study


# ----------------------------------------------------------------------------------------------
# arena and engine
def make_arena(name: str):
    """``grid`` -> GridArena(); a packaged layout name (``paper``, ...) or a layout JSON path ->
    RaycastArena(layout)."""
    if name == "grid":
        try:
            from ..arena import GridArena
        except ImportError:
            try:
                from ..arena.grid import GridArena
            except ImportError:
                raise ValueError("arena 'grid': GridArena is not available in this version of "
                                 "zltorch.arena; use a raycast layout (e.g. --arena paper)") from None
        return GridArena()
    from ..arena.raycast import RaycastArena
    try:
        return RaycastArena(name)
    except (OSError, FileNotFoundError, KeyError) as e:
        raise ValueError(f"arena {name!r}: {e}") from None


def _default_engine():
    from ..experiment import run_agents
    return run_agents


def _block_seed(seed: int, first_trial: int, block: int) -> int:
    return (int(seed) * 1_000_003 + int(first_trial) * 7919 + int(block) * 104_729) % (2**63 - 1)


# ----------------------------------------------------------------------------------------------
# the loop
@dataclass
class RoundStats:
    completed: int = 0
    pruned: int = 0
    failed: int = 0
    wall: float = 0.0


def _resolve(cfg: TuneConfig) -> tuple[TuneConfig, Optional[Reference]]:
    """Fill trials/moves/arena defaults (from the reference's provenance for ``fit``)."""
    ref = None
    if cfg.objective == "fit":
        ref = load_reference(cfg.reference, cfg.reference_agent)
        moves = cfg.moves or int(ref.meta.get("moves", 20))
        trials = cfg.trials or int(ref.trials.max()) + 1
        ref = ref.first(trials)
        trials = int(ref.trials.max()) + 1
        cfg = dataclasses.replace(cfg, moves=moves, trials=trials)
    else:
        cfg = dataclasses.replace(cfg, moves=cfg.moves or 20, trials=cfg.trials or 60)
    return cfg, ref


def run_study(cfg: TuneConfig, engine: Callable | None = None, arena=None, log=print):
    """Run ``cfg.rounds`` rounds of K trials; return ``(study, resolved cfg, reference)``.

    ``engine`` defaults to :func:`zltorch.experiment.run_agents` (tests pass a stand-in with the
    same signature); ``arena`` defaults to ``make_arena(cfg.arena)``."""
    from optuna.trial import TrialState
    cfg.validate()
    cfg, ref = _resolve(cfg)
    engine = engine or _default_engine()
    arena = arena if arena is not None else make_arena(cfg.arena)
    study = open_study(cfg)
    study.set_user_attr(f"config:{HOST}:{os.getpid()}", _config_summary(cfg))
    orphan_after = cfg.grace or (4 * cfg.heartbeat if cfg.heartbeat else 300)
    rec = recover_dead_trials(study, cfg.max_retry, orphan_after)
    if rec:
        log(f"resume: trials {rec} were left RUNNING by a dead worker: marked FAIL, parameters "
            f"enqueued again")
    if cfg.enqueue_base and not study.trials:
        base = {d.name: d.from_value(float(getattr(cfg.base_params, d.field))) for d in cfg.space}
        study.enqueue_trial(base, user_attrs={"enqueued": "base parameters (Table 3)"})
        log(f"enqueued the base parameters as the first trial: {base}")
    n_done = len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))
    log(f"study {study.study_name!r} ({cfg.direction}) in {_redact(cfg.storage_url())}: "
        f"{len(study.trials)} trials so far ({n_done} complete); {cfg.rounds} rounds x "
        f"{cfg.batch} sets x {cfg.reps} reps, {cfg.trials} trials x {cfg.moves} moves, "
        f"{len(cfg.space)} parameters")
    bar = None
    if cfg.progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=cfg.rounds, desc="rounds", unit="round", file=sys.stderr)
    stats = RoundStats()
    t0 = time.perf_counter()
    try:
        for r in range(cfg.rounds):
            if r:
                recover_dead_trials(study, cfg.max_retry, orphan_after)
            s = _one_round(study, cfg, ref, engine, arena)
            stats.completed += s.completed
            stats.pruned += s.pruned
            stats.failed += s.failed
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
    stats.wall = time.perf_counter() - t0
    study._last_round_stats = stats
    return study, cfg, ref


def _config_summary(cfg: TuneConfig) -> dict:
    return {"objective": cfg.objective, "reference": str(cfg.reference) if cfg.reference else None,
            "arena": cfg.arena, "trials": cfg.trials, "moves": cfg.moves, "reps": cfg.reps,
            "batch": cfg.batch, "seed": cfg.seed, "seed_blocks": cfg.seed_blocks,
            "last": cfg.last, "min_forward": cfg.min_forward,
            "space": [d.describe() for d in cfg.space]}


def _one_round(study, cfg: TuneConfig, ref: Optional[Reference], engine, arena) -> RoundStats:
    from optuna.trial import TrialState
    K, R, T, M = cfg.batch, cfg.reps, cfg.trials, cfg.moves
    worker = f"{HOST}:{os.getpid()}"
    trials, sets = [], []
    stats = RoundStats()
    # seed blocks: sizes as equal as possible, summing to R
    sizes = [R // cfg.seed_blocks + (1 if b < R % cfg.seed_blocks else 0)
             for b in range(cfg.seed_blocks)]
    succ = torch.zeros(K, T, dtype=torch.float64)      # successes summed over reps so far
    last_succ = torch.zeros(K, dtype=torch.float64)
    fwd = torch.zeros(K, dtype=torch.float64)
    mov = torch.zeros(K, dtype=torch.float64)
    reps_done = torch.zeros(K, dtype=torch.float64)
    alive = list(range(K))
    L = min(cfg.last, T)
    values = torch.full((K,), float("nan"), dtype=torch.float64)
    with _Heartbeat(study._storage, []) as heart:
        try:
            with warnings.catch_warnings():
                # we beat the heart ourselves (_Heartbeat): Optuna's "use with Study.optimize" is moot
                warnings.filterwarnings("ignore", message="Heartbeat of storage is supposed")
                for _ in range(K):
                    t = study.ask()
                    # at once, so that a kill leaves as few trials as possible without an owner
                    t.set_user_attr("worker", worker)
                    heart.ids.append(t._trial_id)
                    trials.append(t)
            for t in trials:
                sets.append(cfg.space.suggest(t))
            for b, rb in enumerate(sizes):
                if not alive:
                    break
                params = cfg.space.batch_params([sets[i] for i in alive], rb, base=cfg.base_params)
                seed = _block_seed(cfg.seed, trials[0].number, b)
                rec = engine("zl", arena, len(alive) * rb, T, M, zl_params=params, seed=seed)
                idx = torch.as_tensor(alive)
                s = rec.success.double().reshape(len(alive), rb, T)
                succ[idx] += s.sum(1)
                last_succ[idx] += s[:, :, T - L:].sum((1, 2))
                f = getattr(rec, "forward", None)
                mv = getattr(rec, "moves", None)
                if f is not None and mv is not None:
                    fwd[idx] += f.double().reshape(len(alive), rb, T)[:, :, T - L:].sum((1, 2))
                    mov[idx] += mv.double().reshape(len(alive), rb, T)[:, :, T - L:].sum((1, 2))
                reps_done[idx] += rb
                p_last = last_succ / (reps_done.clamp(min=1) * L)
                fwd_frac = torch.where(mov > 0, fwd / mov.clamp(min=1), torch.ones_like(mov))
                if cfg.objective == "fit":
                    vals = torch.stack([fit_nll(ref, succ[i:i + 1], int(reps_done[i]))[0]
                                        for i in range(K)])
                else:
                    vals = performance_value(p_last, fwd_frac,
                                             cfg.min_forward if f is not None else 0.0)
                values = vals
                survivors = []
                for i in alive:
                    v = float(vals[i])
                    trials[i].report(v, step=b)
                    if b < len(sizes) - 1 and trials[i].should_prune():
                        _set_attrs(trials[i], succ[i], reps_done[i], p_last[i], fwd_frac[i],
                                   blocks=b + 1)
                        study.tell(trials[i], state=TrialState.PRUNED)
                        stats.pruned += 1
                    else:
                        survivors.append(i)
                alive = survivors
        except BaseException:
            # leave no trial RUNNING when this worker fails with an error (a kill cannot be caught:
            # those trials are recovered by recover_dead_trials / the heartbeat)
            for i in [i for i in alive if i < len(trials)]:
                try:
                    study.tell(trials[i], state=TrialState.FAIL)
                except Exception:
                    pass
            raise
        for i in alive:
            v = float(values[i])
            _set_attrs(trials[i], succ[i], reps_done[i], last_succ[i] / (reps_done[i] * L),
                       fwd[i] / mov[i] if mov[i] > 0 else float("nan"), blocks=len(sizes))
            if math.isfinite(v):
                study.tell(trials[i], v)
                stats.completed += 1
            else:
                study.tell(trials[i], state=TrialState.FAIL)
                stats.failed += 1
    return stats


def _set_attrs(trial, succ: torch.Tensor, reps: torch.Tensor, p_last, fwd_frac, blocks: int):
    n = float(reps)
    trial.set_user_attr("reps", int(n))
    trial.set_user_attr("blocks", int(blocks))
    trial.set_user_attr("p_last", round(float(p_last), 6))
    trial.set_user_attr("forward_fraction", round(float(fwd_frac), 6))
    trial.set_user_attr("curve", [round(float(x) / max(n, 1.0), 6) for x in succ.tolist()])


# ----------------------------------------------------------------------------------------------
# outputs
def _completed(study):
    from optuna.trial import TrialState
    return study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))


def write_outputs(study, cfg: TuneConfig, ref: Optional[Reference], out: Path) -> dict:
    """Write best_params.json, fit_vs_reference.png, optuna_history.png, optuna_importance.png and
    trials.csv into ``out``; return the summary dict (also the JSON's content)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import optuna
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    done = _completed(study)
    summary: dict[str, Any] = {
        "study_name": study.study_name, "storage": _redact(cfg.storage_url()),
        "objective": cfg.objective, "direction": cfg.direction,
        "value_meaning": ("negative binomial log-likelihood of the reference (lower is better)"
                          if cfg.objective == "fit" else
                          f"proportion of the last {min(cfg.last, cfg.trials)} trials with no "
                          f"collision x min(1, forward fraction / {cfg.min_forward})"),
        "reference": str(cfg.reference) if cfg.reference else None,
        "arena": cfg.arena, "trials": cfg.trials, "moves": cfg.moves, "reps": cfg.reps,
        "n_trials": len(study.trials), "n_complete": len(done),
        "n_pruned": sum(t.state.name == "PRUNED" for t in study.trials),
        "n_failed": sum(t.state.name == "FAIL" for t in study.trials),
        "space": {d.name: {"low": d.low, "high": d.high, "log": d.log} for d in cfg.space},
    }
    best = None
    if done:
        best = study.best_trial
        values = cfg.space.values_from_trial_params(best.params)
        summary.update({
            "best_value": best.value, "best_trial": best.number,
            "best_searched": dict(best.params), "best_values": values,
            "best_p_last": best.user_attrs.get("p_last"),
            "best_forward_fraction": best.user_attrs.get("forward_fraction"),
            "best_worker": best.user_attrs.get("worker"),
            "params": cfg.space.params_for(values, cfg.base_params).to_dict(),
        })
        if cfg.objective == "fit":
            table3 = cfg.space.params_for({d.field: getattr(ZLParams(), d.field) for d in cfg.space},
                                          cfg.base_params)
            summary["table3_values"] = {d.field: getattr(table3, d.field) for d in cfg.space}
    else:
        summary.update({"best_value": None, "params": None,
                        "note": "no completed trial yet: nothing to report as best"})
    (out / "best_params.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")

    # trials table
    write_trials_csv(study, out / "trials.csv")

    # fitted vs reference
    fig, ax = plt.subplots(figsize=(7, 4))
    if best is not None and "curve" in best.user_attrs:
        curve = np.asarray(best.user_attrs["curve"])
        ax.plot(np.arange(curve.size), curve, "-o", ms=3, label=f"best (trial {best.number}, "
                f"{best.user_attrs.get('reps')} reps)")
    if ref is not None:
        p, n, z = ref.proportion, ref.n, 1.96
        centre = (p + z * z / (2 * n)) / (1 + z * z / n)            # Wilson score interval
        half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
        ax.errorbar(ref.trials, p, yerr=[p - (centre - half), centre + half - p], fmt="s", ms=3,
                    color="k", alpha=0.6,
                    label=f"reference {Path(ref.path).name} (n={int(n.max())}, 95% Wilson)")
    ax.set_xlabel("trial")
    ax.set_ylabel("proportion with no collision")
    ax.set_ylim(-0.02, 1.02)
    ttl = ("fit: best simulated curve vs reference" if cfg.objective == "fit"
           else "performance: curve of the best parameter set")
    if best is not None:
        ttl += f"  (value {best.value:.4g})"
    ax.set_title(ttl, fontsize=10)
    ax.legend(fontsize=8)
    if best is None:
        ax.text(0.5, 0.5, "no completed trial yet", ha="center", transform=ax.transAxes)
    fig.tight_layout()
    fig.savefig(out / "fit_vs_reference.png", dpi=110)
    plt.close(fig)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        _optuna_plot(lambda: optuna.visualization.matplotlib.plot_optimization_history(study),
                     out / "optuna_history.png", "optimisation history",
                     None if done else "no completed trial yet")
        why = _importance_unavailable(done, cfg.space)
        _optuna_plot(lambda: optuna.visualization.matplotlib.plot_param_importances(study),
                     out / "optuna_importance.png", "parameter importance", why)
        summary["importance_note"] = why
        if why is None:
            try:
                summary["importance"] = {k: round(float(v), 4) for k, v in
                                         optuna.importance.get_param_importances(study).items()}
            except Exception as e:
                summary["importance_note"] = f"importance failed: {e}"
    (out / "best_params.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
    return summary


def write_trials_csv(study, path: Path) -> None:
    """``study.trials_dataframe()`` as CSV; without pandas, the same columns written by hand
    (number, value, datetime_start, datetime_complete, duration, params_*, user_attrs_*, state;
    list-valued user attributes such as the curve as JSON)."""
    try:
        import pandas  # noqa: F401
        study.trials_dataframe().to_csv(path, index=False)
        return
    except ImportError:
        pass
    import csv
    trials = study.get_trials(deepcopy=False)
    pnames = list(dict.fromkeys(k for t in trials for k in t.params))
    unames = sorted({k for t in trials for k in t.user_attrs})
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["number", "value", "datetime_start", "datetime_complete", "duration"]
                   + [f"params_{n}" for n in pnames] + [f"user_attrs_{n}" for n in unames]
                   + ["state"])
        for t in trials:
            dur = (t.datetime_complete - t.datetime_start
                   if t.datetime_complete and t.datetime_start else None)
            ua = [json.dumps(t.user_attrs[n]) if isinstance(t.user_attrs.get(n), (list, dict))
                  else t.user_attrs.get(n, "") for n in unames]
            w.writerow([t.number, "" if t.value is None else repr(t.value),
                        t.datetime_start or "", t.datetime_complete or "", dur or ""]
                       + [t.params.get(n, "") for n in pnames] + ua + [t.state.name])


def _importance_unavailable(done, space) -> Optional[str]:
    if len(done) < 2:
        return f"parameter importance needs >= 2 completed trials (have {len(done)})"
    if len({t.value for t in done}) < 2:
        return "parameter importance needs completed trials with different values (all equal)"
    if len(space) < 2:
        return None
    return None


def _optuna_plot(make, path: Path, title: str, unavailable: Optional[str]) -> None:
    import matplotlib.pyplot as plt
    if unavailable is None:
        try:
            ax = make()
            fig = ax.figure if hasattr(ax, "figure") else plt.gcf()
            fig.set_size_inches(7, 4.5)
            fig.tight_layout()
            fig.savefig(path, dpi=110)
            plt.close(fig)
            return
        except Exception as e:
            unavailable = f"{title} failed: {type(e).__name__}: {e}"
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.axis("off")
    ax.text(0.5, 0.5, f"{title}\n\n{unavailable}", ha="center", va="center", wrap=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
