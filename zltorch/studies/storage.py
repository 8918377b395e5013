"""Optuna storages shared by several workers, and the recovery of a dead worker's trials.

:func:`open_storage` opens any Optuna storage URL (SQLite, PostgreSQL, MySQL: ``RDBStorage``;
``journal:PATH``: an Optuna journal file) and raises :class:`StorageError` naming the URL (password
hidden) when it cannot.  :func:`recover_dead_trials` fails the trials a dead worker left RUNNING and
enqueues their parameters again (once by default), through Optuna's public API only:

* a worker on *this host* is dead when the pid of its trial's ``worker`` user attribute
  (``host:pid``) is no longer a live process;
* a worker on *another host* is dead when its liveness record, the study user attribute
  ``alive:host:pid`` that :class:`WorkerBeat` rewrites every ``heartbeat`` seconds, is older than
  ``grace`` seconds (the hosts' clocks must agree to well within ``grace``);
* trials beaten by Optuna itself (``study.optimize``, or workers of zltorch <= 0.1) are failed by
  :func:`optuna.storages.fail_stale_trials` after the storage's ``grace_period``.

Why a liveness record of our own: Optuna records heartbeats only inside ``study.optimize``; an
ask-and-tell loop gets none, and the only way to beat a trial by hand needs its storage id, which
Optuna does not expose on :class:`optuna.trial.Trial` (``trial._trial_id``; the heartbeat helpers
live in the private ``optuna.storages._heartbeat``; see optuna/optuna#3293, closed without an API).
The storage is still opened with ``heartbeat_interval`` / ``grace_period`` and a retry callback, so
that trials Optuna beats are recovered by Optuna.

Failed trials are finished with ``study.tell(number, state=FAIL)`` (one worker wins; the others get
an error and skip the trial) and enqueued again by :class:`RetryDeadTrial`, a thin wrapper around
Optuna's ``RetryHeartbeatStaleTrialCallback`` (``RetryFailedTrialCallback`` before Optuna 4.9) that
keeps the ``retry_of`` / ``retries`` user attributes stored studies already carry.
"""

from __future__ import annotations

import copy
import datetime
import os
import random
import socket
import threading
import time
import warnings
from pathlib import Path
from typing import Any, Optional

__all__ = ["HOST", "StorageError", "open_storage", "redact", "RetryDeadTrial", "WorkerBeat",
           "recover_dead_trials", "worker_id"]

HOST = socket.gethostname()
ALIVE_PREFIX = "alive:"


class StorageError(RuntimeError):
    """The storage URL cannot be opened; the message names the URL and the cause."""


def worker_id() -> str:
    """``host:pid`` of this process, the ``worker`` user attribute of the trials it asks."""
    return f"{HOST}:{os.getpid()}"


def redact(url: str) -> str:
    """The URL with any password replaced by ***."""
    try:
        from sqlalchemy.engine import make_url
        return make_url(url).render_as_string(hide_password=True)
    except Exception:
        return url


def _driver_hint(url: str) -> str:
    scheme = url.split(":", 1)[0].lower()
    if scheme.startswith("postgresql"):
        return (" (PostgreSQL needs a driver: pip install 'psycopg[binary]' for postgresql:// "
                "(SQLAlchemy 2.1's default), or psycopg2-binary with postgresql+psycopg2://)")
    if scheme.startswith("mysql"):
        return " (MySQL needs a driver, e.g. pip install pymysql, and URL mysql+pymysql://...)"
    return ""


def _postgres_driver(url: str) -> str:
    """``postgresql://`` means psycopg (v3) to SQLAlchemy 2.1; use psycopg2 when only it exists."""
    import importlib.util
    if importlib.util.find_spec("psycopg") is None and importlib.util.find_spec("psycopg2"):
        return "postgresql+psycopg2" + url[url.index(":"):]
    if url.startswith("postgres:"):        # Heroku-style alias, unknown to SQLAlchemy
        return "postgresql" + url[len("postgres"):]
    return url


def _retry_callback_class():
    import optuna
    # Optuna >= 4.9 renamed RetryFailedTrialCallback (and RDBStorage's failed_trial_callback)
    cls = getattr(optuna.storages, "RetryHeartbeatStaleTrialCallback", None)
    if cls is not None:
        return cls, "heartbeat_stale_trial_callback"
    return optuna.storages.RetryFailedTrialCallback, "failed_trial_callback"


class RetryDeadTrial:
    """Enqueue a dead worker's trial again (same parameters), at most ``max_retry`` times along a
    chain of retries; the new trial's user attributes are ``retry_of`` (the lost trial's number),
    ``retries`` and ``retry_reason``.  Usable as RDBStorage's stale-trial callback."""

    def __init__(self, max_retry: int = 1):
        self.max_retry = int(max_retry)
        cls, _ = _retry_callback_class()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")            # experimental / deprecated class warnings
            self._retry = cls(max_retry=self.max_retry)
        self._history = cls.retry_history

    def __call__(self, study, frozen, reason: str = "heartbeat stale") -> bool:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            chain = len(self._history(frozen))
        retries = max(int(frozen.user_attrs.get("retries", 0)), chain)
        if retries >= self.max_retry or not frozen.params:
            return False
        t = copy.deepcopy(frozen)
        t.user_attrs = {"retry_of": frozen.number, "retries": retries + 1, "retry_reason": reason}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self._retry(study, t)
        return True


def _rdb_storage(url: str, engine_kwargs: dict, heartbeat: dict):
    import optuna
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        return optuna.storages.RDBStorage(url, engine_kwargs=engine_kwargs, **heartbeat)


def _creation_race(exc: BaseException) -> bool:
    """Two workers creating the same fresh database at once: the loser's CREATE TABLE / version
    INSERT fails (SQLite: UNIQUE constraint on alembic_version, "table ... already exists",
    "database is locked"; PostgreSQL: duplicate key / UniqueViolation)."""
    text = f"{exc} {getattr(exc, 'orig', '')}".lower()
    return (any(m in text for m in ("already exists", "duplicate key", "database is locked",
                                    "uniqueviolation"))
            or ("unique" in text and "alembic_version" in text))


def open_storage(url: str, heartbeat: int | None = 20, grace: int | None = None,
                 max_retry: int = 1, attempts: int = 6):
    """An Optuna storage for ``url``: ``journal:PATH`` -> JournalStorage(JournalFileBackend(PATH)),
    anything else -> RDBStorage (with ``heartbeat_interval=heartbeat``, ``grace_period=grace``
    (default 4 x heartbeat) and :class:`RetryDeadTrial` when ``heartbeat``; SQLite gets a 60 s lock
    timeout and WAL journaling so that several local processes can share the file; PostgreSQL/MySQL
    a 10 s connect timeout, PostgreSQL the UTF-8 client encoding).  Opening is retried when another
    worker is creating the same schema at that moment.  Raises :class:`StorageError` naming the
    URL when it cannot be opened."""
    import optuna
    shown = redact(url)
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
                raise StorageError(f"cannot open storage {shown}: {type(e).__name__}: "
                                   f"{e}") from None
        engine_kwargs = {"connect_args": {"timeout": 60}}
    elif scheme.startswith("postgresql"):
        # client_encoding: a database created in the C locale is SQL_ASCII, whose text psycopg
        # returns as bytes, and SQLAlchemy's parse of "select version()" then fails with
        # "TypeError: cannot use a string pattern on a bytes-like object" (psycopg/psycopg#813)
        engine_kwargs = {"connect_args": {"connect_timeout": 10, "client_encoding": "utf8"},
                         "pool_pre_ping": True}
    elif scheme.startswith("mysql"):
        engine_kwargs = {"connect_args": {"connect_timeout": 10}, "pool_pre_ping": True}
    hb: dict[str, Any] = {}
    if heartbeat:
        _, callback_kw = _retry_callback_class()
        hb = {"heartbeat_interval": int(heartbeat), "grace_period": int(grace or 4 * heartbeat),
              callback_kw: RetryDeadTrial(max_retry)}
    try:
        for attempt in range(attempts):
            try:
                return _rdb_storage(url, engine_kwargs, hb)
            except Exception as e:   # noqa: BLE001 - re-raised unless it is the creation race
                if attempt == attempts - 1 or not _creation_race(e):
                    raise
                time.sleep(0.2 + random.random() * 0.3 * (attempt + 1))
    except ModuleNotFoundError as e:
        raise StorageError(f"cannot open storage {shown}: missing module {e.name!r}"
                           f"{_driver_hint(url)}") from None
    except ImportError as e:      # Optuna's "Failed to import DB access module", cause: the driver
        name = getattr(e.__cause__, "name", None)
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


# ----------------------------------------------------------------------------------------------
# liveness and recovery
class WorkerBeat:
    """``with WorkerBeat(study, interval):`` rewrites the study user attribute ``alive:host:pid``
    (the time, ``time.time()``) every ``interval`` seconds from a daemon thread, so that workers on
    other hosts can tell this one is alive (``interval`` 0 or None: off)."""

    def __init__(self, study, interval: Optional[float]):
        self.study, self.interval = study, interval
        self.key = ALIVE_PREFIX + worker_id()
        self.stop = threading.Event()
        self.thread: Optional[threading.Thread] = None

    def beat(self) -> None:
        try:
            self.study.set_user_attr(self.key, round(time.time(), 3))
        except Exception:    # noqa: BLE001 - a missed beat is retried at the next interval
            pass

    def __enter__(self) -> "WorkerBeat":
        if self.interval:
            self.beat()                               # before the first trial is asked

            def run():
                while not self.stop.wait(self.interval):
                    self.beat()
            self.thread = threading.Thread(target=run, name="zltorch-worker-beat", daemon=True)
            self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        if self.thread is not None:
            self.thread.join()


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


def _dead_reason(t, alive: dict, grace: float, now: float, me: str) -> Optional[str]:
    """Why the RUNNING trial ``t`` has no live worker, or None when it may still have one."""
    w = str(t.user_attrs.get("worker", ""))
    if not w:
        # killed between study.ask() and setting the attribute (milliseconds later): an orphan
        start = t.datetime_start
        age = (datetime.datetime.now() - start).total_seconds() if start else 0.0
        return f"no worker recorded, started {age:.0f} s ago" if age >= grace else None
    host, _, pid = w.rpartition(":")
    if w == me or not pid.isdigit():
        return None
    if host == HOST:
        return None if _pid_alive(int(pid)) else f"worker {w} died (found by {me})"
    last = alive.get(w)
    if last is None:          # a worker without liveness records: Optuna's heartbeat decides
        return None
    silent = now - float(last)
    return f"worker {w} silent for {silent:.0f} s (found by {me})" if silent > grace else None


def recover_dead_trials(study, max_retry: int = 1, grace: float = 300.0) -> list[int]:
    """Fail the RUNNING trials of dead workers (see the module doc) and enqueue their parameters
    again (at most ``max_retry`` times); ``grace``: seconds of silence after which a worker of
    another host, or a trial with no worker at all, counts as dead.  Returns the numbers of the
    trials this call failed (the Optuna-heartbeat ones excepted)."""
    import optuna
    from optuna.trial import TrialState
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        optuna.storages.fail_stale_trials(study)       # trials Optuna beats (RDB storages)
    alive = {k[len(ALIVE_PREFIX):]: v for k, v in study.user_attrs.items()
             if k.startswith(ALIVE_PREFIX)}
    now, me = time.time(), worker_id()
    retry = RetryDeadTrial(max_retry)
    failed = []
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        reason = _dead_reason(t, alive, grace, now, me)
        if reason is None:
            continue
        try:
            frozen = study.tell(t.number, state=TrialState.FAIL)
        except (ValueError, RuntimeError, optuna.exceptions.UpdateFinishedTrialError):
            continue                                      # another worker got there first
        failed.append(t.number)
        retry(study, frozen if frozen is not None else t, reason=reason)
    return failed
