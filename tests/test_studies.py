"""zltorch.studies: the Optuna plumbing shared by tune.py and search.py (storages and their errors,
a worker's liveness record, recovery of a silent worker's trials, the ask-score-tell loop)."""

import os
import time

import pytest

optuna = pytest.importorskip("optuna")
from optuna.trial import TrialState  # noqa: E402

from zltorch.studies import storage as storage_mod  # noqa: E402
from zltorch.studies.storage import StorageError, open_storage  # noqa: E402


def test_silent_worker_of_another_host_is_failed_and_requeued(tmp_path):
    """A worker on another host is dead when its liveness record (the study user attribute
    alive:host:pid that WorkerBeat rewrites) is older than grace; a fresh record keeps it."""
    storage = open_storage(f"sqlite:///{tmp_path / 'l.db'}", heartbeat=None)
    study = optuna.create_study(study_name="l", storage=storage, direction="maximize")
    asked = []
    for w in ("far-host:11", "far-host:12", "far-host:13"):
        t = study.ask()
        t.suggest_float("mu", 0.1, 1.0)
        t.set_user_attr("worker", w)
        asked.append(t.number)
    study.set_user_attr("alive:far-host:11", time.time() - 100)    # silent for 100 s
    study.set_user_attr("alive:far-host:12", time.time())          # alive
    # far-host:13 has no record (an older worker): left to Optuna's own heartbeat
    assert storage_mod.recover_dead_trials(study, max_retry=1, grace=30) == [asked[0]]
    by_num = {t.number: t for t in study.trials}
    assert by_num[asked[0]].state == TrialState.FAIL
    assert by_num[asked[1]].state == by_num[asked[2]].state == TrialState.RUNNING
    retry = [t for t in study.trials if t.user_attrs.get("retry_of") == asked[0]]
    assert len(retry) == 1 and retry[0].state == TrialState.WAITING
    assert "silent" in retry[0].user_attrs["retry_reason"]
    # the retry of a retry is not enqueued again (max_retry=1)
    study.set_user_attr("alive:far-host:11", time.time() - 100)
    t = study.ask()
    assert t.number == retry[0].number and t.params == by_num[asked[0]].params
    t.set_user_attr("worker", "far-host:11")
    assert storage_mod.recover_dead_trials(study, max_retry=1, grace=30) == [t.number]
    assert not [x for x in study.trials if x.user_attrs.get("retry_of") == t.number]


def test_worker_beat_writes_a_liveness_record(tmp_path):
    study = optuna.create_study(direction="maximize")
    with storage_mod.WorkerBeat(study, 1) as beat:
        first = study.user_attrs[beat.key]
        time.sleep(1.3)
    assert beat.key == f"alive:{storage_mod.HOST}:{os.getpid()}"
    assert study.user_attrs[beat.key] > first


def test_ask_score_tell_tells_every_trial_even_on_ctrl_c():
    from zltorch.studies.ask_tell import ask_score_tell
    studies = [optuna.create_study(), optuna.create_study()]
    seen = []

    def score(block, alive, trials, sets):
        seen.append(list(alive))
        return [s if s < 2 else float("nan") for s in sets]

    counter = iter(range(100))
    st = ask_score_tell(studies, 2, lambda t: (t.suggest_float("x", 0, 1), next(counter))[1],
                        score)
    assert seen == [[0, 1, 2, 3]] and (st.completed, st.failed, st.pruned) == (2, 2, 0)
    assert [t.state for t in studies[0].trials] == [TrialState.COMPLETE] * 2
    assert [t.state for t in studies[1].trials] == [TrialState.FAIL] * 2

    def interrupted(block, alive, trials, sets):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        ask_score_tell(studies[0], 3, lambda t: t.suggest_float("x", 0, 1), interrupted)
    assert [t.state for t in studies[0].trials[2:]] == [TrialState.FAIL] * 3


def test_bad_storage_urls_raise_storage_error(tmp_path):
    for url, match in (("notaurl", "not a URL"),
                       ("postgresql://nouser@127.0.0.1:1/none", "postgresql://nouser@127.0.0.1:1/none"),
                       ("postgresql://u:secret@127.0.0.1:1/none", r"u:\*\*\*@"),   # password hidden
                       ("nosuchdialect://x/y", "nosuchdialect")):
        with pytest.raises(StorageError, match=match):
            open_storage(url)
    s = open_storage(f"journal:{tmp_path}/j.log")
    assert isinstance(s, optuna.storages.JournalStorage)


def test_concurrent_creation_of_a_fresh_storage_is_retried(tmp_path, monkeypatch):
    """Two workers opening the same new database at once: the loser's schema creation fails
    (seen with SQLite: "UNIQUE constraint failed: alembic_version.version_num"); it must retry and
    open the schema the winner made, while any other error is reported at once."""
    real = storage_mod._rdb_storage
    calls = []

    def racing(url, engine_kwargs, hb):
        calls.append(url)
        if len(calls) == 1:
            raise RuntimeError("(sqlite3.IntegrityError) UNIQUE constraint failed: "
                               "alembic_version.version_num")
        return real(url, engine_kwargs, hb)

    monkeypatch.setattr(storage_mod, "_rdb_storage", racing)
    storage = open_storage(f"sqlite:///{tmp_path / 'fresh.db'}", heartbeat=None)
    assert storage is not None and len(calls) == 2

    def broken(url, engine_kwargs, hb):
        calls.append(url)
        raise RuntimeError("disk I/O error")

    monkeypatch.setattr(storage_mod, "_rdb_storage", broken)
    calls.clear()
    with pytest.raises(StorageError, match="disk I/O error"):
        open_storage(f"sqlite:///{tmp_path / 'other.db'}", heartbeat=None)
    assert len(calls) == 1

