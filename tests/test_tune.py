"""fitting/tune.py and zltorch.fit.{search_space, optuna_study}: the batched Optuna study.

In-process tests use a stand-in engine (same signature as zltorch.experiment.run_agents, success
probability rising with mu) so they take milliseconds; the subprocess tests run the real engine at
tiny sizes.  The PostgreSQL test uses $ZLTORCH_TEST_POSTGRES_URL (set by `.ci/postgres.sh start`)
or starts a throwaway cluster itself, and skips with the reason when neither is possible.
"""

from __future__ import annotations

import glob
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

optuna = pytest.importorskip("optuna")
from optuna.trial import TrialState  # noqa: E402

from conftest import load_script  # noqa: E402
from zltorch.fit.tuning import study as os_mod  # noqa: E402
from zltorch.fit.tuning.study import (  # noqa: E402
    Reference,
    StorageError,
    TuneConfig,
    fit_nll,
    open_storage,
    performance_value,
    run_study,
    write_outputs,
)
from zltorch.params import ZLParams  # noqa: E402
from zltorch.studies import storage as storage_mod  # noqa: E402
from zltorch.studies.search_space import (  # noqa: E402
    DEFAULT_SPACE,
    Dimension,
    SearchSpace,
    build_space,
    load_space_file,
    parse_param_override,
)

ROOT = Path(__file__).resolve().parent.parent
TUNE = ROOT / "fitting" / "tune.py"
REFERENCE = ROOT / "fitting" / "references" / "zl_table3_paper_r20_t40_m12_seed0.csv"
OUTPUTS = ("best_params.json", "fit_vs_reference.png", "optuna_history.png",
           "optuna_importance.png", "trials.csv")
# tiny real-engine settings for the worker tests
TINY = ["--trials", "3", "--moves", "4", "--batch", "4", "--reps", "2", "--no-progress"]


# ------------------------------------------------------------------------------------------------
# search space
def test_default_space_is_valid_and_contains_table3():
    names = DEFAULT_SPACE.names
    assert "mu" in names and "1-psi" in names and len(names) == 9
    t3 = ZLParams()
    for d in DEFAULT_SPACE:
        x = d.from_value(getattr(t3, d.field))
        assert d.low <= x <= d.high, d.name


def test_empty_space_is_an_error():
    with pytest.raises(ValueError, match="empty"):
        SearchSpace([])
    with pytest.raises(ValueError, match="empty"):
        build_space(only=True)
    with pytest.raises(ValueError, match="empty"):
        build_space(overrides=[f"{n}=drop" for n in DEFAULT_SPACE.names])


@pytest.mark.parametrize("text, match", [
    ("foo=0:1", "not a numeric ZLParams field"),
    ("mu=-1:2", "outside the valid range of mu"),
    ("epsilon=0.1:1.5", "outside the valid range of epsilon"),
    ("beta=0.1:1.0", "outside the valid range of beta"),          # beta is open at 1
    ("1-psi=0.5:1.5", "gives psi=-0.5"),
    ("mu=0:1:log", "log scale needs low > 0"),
    ("mu=0.5:0.2", "must be <"),
    ("mu=a:b", "must be numbers"),
    ("mu", "expected name=low:high"),
])
def test_bad_dimensions_are_clear_errors(text, match):
    with pytest.raises(ValueError, match=match):
        build_space(overrides=[text])


def test_overrides_merge_replace_and_drop(tmp_path):
    s = build_space(overrides=["mu=0.2:0.5", "psi=0.99:0.9999", "beta=drop"])
    assert s["mu"] == Dimension("mu", 0.2, 0.5, False)
    assert "1-psi" not in s.names and "psi" in s.names and "beta" not in s.names
    f = tmp_path / "space.json"
    f.write_text(json.dumps({"replace": True, "params": {
        "mu": [0.2, 0.6], "eta_i": {"low": 0.1, "high": 1, "log": True}}}))
    assert build_space(f).names == ["mu", "eta_i"]
    t = tmp_path / "space.toml"
    t.write_text("[params.omega]\nlow = 0.3\nhigh = 0.9\n")
    s = build_space(t)
    assert s["omega"].low == 0.3 and len(s) == len(DEFAULT_SPACE)
    bad = tmp_path / "bad.json"
    bad.write_text('{"params": {"nope": [0, 1]}}')
    with pytest.raises(ValueError, match=r"bad\.json.*nope"):
        load_space_file(bad)
    with pytest.raises(ValueError, match="cannot drop"):
        build_space(overrides=["kappa=drop"])
    assert parse_param_override("1-psi=1e-5:1e-3:log")[1].log


def test_batch_params_repeat_interleave():
    space = SearchSpace([Dimension("mu", 0.1, 1.0), Dimension("1-psi", 1e-5, 1e-2, log=True)])
    sets = [{"mu": 0.2, "psi": 0.999}, {"mu": 0.3, "psi": 0.99}, {"mu": 0.4, "psi": 0.9}]
    p = space.batch_params(sets, reps=2)
    assert p.batch_size() == 6
    assert torch.allclose(p.mu, torch.tensor([0.2, 0.2, 0.3, 0.3, 0.4, 0.4], dtype=torch.float64))
    assert torch.allclose(p.psi, torch.tensor([0.999, 0.999, 0.99, 0.99, 0.9, 0.9],
                                              dtype=torch.float64))
    assert p.kappa == ZLParams().kappa                     # unsearched fields untouched


# ------------------------------------------------------------------------------------------------
# objectives
def test_fit_nll_is_smallest_at_the_reference_proportion():
    ref = Reference(path=Path("r.csv"), agent="zl", trials=np.arange(3),
                    successes=np.array([2.0, 5.0, 8.0]), n=np.array([10.0, 10.0, 10.0]), meta={})
    R = 9
    # successes s with (s + 1/2)/(R + 1) closest to 0.2, 0.5, 0.8 -> s = 1.5, 4.5, 7.5: use 2, 5, 7
    good = torch.tensor([[1.5, 4.5, 7.5]])
    bad = torch.tensor([[7.5, 4.5, 1.5]])
    assert fit_nll(ref, good, R)[0] < fit_nll(ref, bad, R)[0]
    zero = torch.zeros(1, 3)
    assert torch.isfinite(fit_nll(ref, zero, R)).all()    # never -inf: p kept off 0


def test_performance_penalises_spinning():
    p = torch.tensor([0.9, 0.9, 0.5])
    f = torch.tensor([0.0, 0.6, 0.6])
    v = performance_value(p, f, 0.3)
    assert v[0] == 0 and v[1] == pytest.approx(0.9) and v[2] == pytest.approx(0.5)
    assert performance_value(p, f, 0.0)[0] == pytest.approx(0.9)


# ------------------------------------------------------------------------------------------------
# the batched loop, with a stand-in engine
def fake_engine(calls):
    def run_agents(kind, arena, n_agents, trials, moves, *, zl_params, seed=0, **kw):
        assert kind == "zl"
        calls.append(SimpleNamespace(n=n_agents, params=zl_params, seed=seed, trials=trials))
        g = torch.Generator().manual_seed(seed)
        tp = zl_params.as_tensors(n_agents, torch.float64)
        prob = torch.sigmoid(6 * (tp.mu - 0.5))[:, None].expand(n_agents, trials)
        success = torch.rand(n_agents, trials, generator=g, dtype=torch.float64) < prob
        mv = torch.full((n_agents, trials), moves, dtype=torch.long)
        return SimpleNamespace(success=success, moves=mv, forward=mv // 2)
    return run_agents


def _cfg(tmp_path, **kw):
    base = dict(objective="performance", space=SearchSpace([Dimension("mu", 0.1, 1.0),
                                                             Dimension("beta", 1e-4, 0.1, True)]),
                trials=5, moves=3, reps=2, batch=3, rounds=1, seed_blocks=1, out=tmp_path,
                progress=False, study_name="t")
    base.update(kw)
    return TuneConfig(**base)


def test_one_round_is_one_batched_simulation(tmp_path):
    calls = []
    study, cfg, _, _ = run_study(_cfg(tmp_path), engine=fake_engine(calls), arena=object(),
                              log=lambda m: None)
    assert len(calls) == 1 and calls[0].n == 3 * 2
    trials = sorted(study.trials, key=lambda t: t.number)
    mus = torch.tensor([t.params["mu"] for t in trials], dtype=torch.float64)
    assert torch.allclose(calls[0].params.mu, torch.repeat_interleave(mus, 2))
    assert all(t.state == TrialState.COMPLETE for t in trials)
    # the value is the stand-in's success rate x the forward factor (forward fraction 1/3 >= 0.3)
    for k, t in enumerate(trials):
        s = torch.tensor(t.user_attrs["curve"])
        assert t.value == pytest.approx(float(s.mean()), abs=1e-5)


def test_pruning_across_seed_blocks_runs_only_survivors(tmp_path):
    calls = []
    cfg = _cfg(tmp_path, batch=8, reps=4, seed_blocks=2, rounds=3, trials=10)
    study, _, _, _ = run_study(cfg, engine=fake_engine(calls), arena=object(),
                               log=lambda m: None)
    assert [c.n for c in calls[:2]] == [8 * 2, 8 * 2]      # round 1: no pruning before 5 complete
    pruned = [t for t in study.trials if t.state == TrialState.PRUNED]
    assert pruned, "the MedianPruner pruned nothing in rounds 2-3"
    later = calls[2:]
    assert any(c.n < 16 for c in later[1::2])               # second blocks ran fewer agents
    n_second = sum(c.n for c in later[1::2]) // 2
    assert n_second == 16 - len(pruned)
    for t in pruned:
        assert t.user_attrs["reps"] == 2 and 0 in t.intermediate_values


def test_fit_objective_and_outputs(tmp_path):
    calls = []
    cfg = _cfg(tmp_path, objective="fit", reference=REFERENCE, trials=8, moves=None, rounds=2,
               batch=4)
    study, cfg, ref, _ = run_study(cfg, engine=fake_engine(calls), arena=object(),
                                   log=lambda m: None)
    assert cfg.moves == 12 and cfg.trials == 8 and len(ref.trials) == 8   # from '# moves: 12'
    assert study.direction.name == "MINIMIZE"
    write_outputs(study, cfg, ref, tmp_path / "out")
    for f in OUTPUTS:
        assert (tmp_path / "out" / f).stat().st_size > 0, f
    best = json.loads((tmp_path / "out" / "best_params.json").read_text())
    assert best["best_value"] == pytest.approx(study.best_value)
    assert ZLParams.from_dict(best["params"]).mu == pytest.approx(study.best_params["mu"])


def test_outputs_with_too_few_trials_for_importance(tmp_path):
    cfg = _cfg(tmp_path, batch=1, reps=1)
    study, cfg, ref, _ = run_study(cfg, engine=fake_engine([]), arena=object(),
                                   log=lambda m: None)
    summary = write_outputs(study, cfg, ref, tmp_path / "out")
    assert "needs >= 2 completed trials" in summary["importance_note"]
    assert (tmp_path / "out" / "optuna_importance.png").stat().st_size > 0


def test_dead_local_worker_trials_are_failed_and_requeued(tmp_path):
    cfg = _cfg(tmp_path, rounds=1, batch=2)
    storage = open_storage(cfg.storage_url())
    study = optuna.create_study(study_name="t", storage=storage, direction="maximize")
    t = study.ask()
    t.suggest_float("mu", 0.1, 1.0)
    t.suggest_float("beta", 1e-4, 0.1, log=True)
    dead = subprocess.Popen(["true"])
    dead.wait()
    t.set_user_attr("worker", f"{os_mod.HOST}:{dead.pid}")
    lost = t.number
    study2, _, _, _ = run_study(cfg, engine=fake_engine([]), arena=object(),
                                log=lambda m: None)
    by_num = {x.number: x for x in study2.trials}
    assert by_num[lost].state == TrialState.FAIL
    retry = [x for x in study2.trials if x.user_attrs.get("retry_of") == lost]
    assert len(retry) == 1 and retry[0].state == TrialState.COMPLETE
    assert retry[0].params == by_num[lost].params


def test_stale_heartbeat_of_another_host_is_failed_and_requeued(tmp_path):
    cfg = _cfg(tmp_path, rounds=1, batch=2, heartbeat=1, grace=1)
    storage = open_storage(cfg.storage_url(), heartbeat=1, grace=1)
    study = optuna.create_study(study_name="t", storage=storage, direction="maximize")
    t = study.ask()
    t.suggest_float("mu", 0.1, 1.0)
    t.suggest_float("beta", 1e-4, 0.1, log=True)
    t.set_user_attr("worker", "some-other-machine:1")
    storage.record_heartbeat(t._trial_id)
    time.sleep(2.2)
    study2, _, _, _ = run_study(cfg, engine=fake_engine([]), arena=object(),
                                log=lambda m: None)
    assert study2.trials[t.number].state == TrialState.FAIL
    assert any(x.user_attrs.get("retry_of") == t.number and x.state == TrialState.COMPLETE
               for x in study2.trials)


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


# ------------------------------------------------------------------------------------------------
# the command line (real engine)
def _tune(*args, timeout=240, **kw):
    return subprocess.run([sys.executable, str(TUNE), *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT, **kw)


def _tune_main():
    return load_script(TUNE).main


def test_help(capsys):
    with pytest.raises(SystemExit) as e:
        _tune_main()(["--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for flag in ("--objective", "--reference", "--storage", "--study-name", "--quick", "--space",
                 "--params", "--rounds", "--batch", "--reps", "--trials", "--moves", "--arena",
                 "--seed", "1-psi"):
        assert flag in text


def test_quick_writes_every_file(tmp_path):
    t0 = time.perf_counter()
    r = _tune("--quick", "--out", tmp_path / "q")
    wall = time.perf_counter() - t0
    assert r.returncode == 0, r.stderr[-2000:]
    for f in OUTPUTS + ("study.db",):
        assert (tmp_path / "q" / f).stat().st_size > 0, f
    best = json.loads((tmp_path / "q" / "best_params.json").read_text())
    assert best["n_complete"] >= 1 and best["objective"] == "fit"
    assert "best value" in r.stdout
    assert wall < 120, f"--quick took {wall:.0f} s"   # < 60 s on an idle machine


def test_unreachable_storage_exits_2_with_the_url(tmp_path):
    url = "postgresql://nouser@127.0.0.1:1/none"
    r = _tune("--quick", "--out", tmp_path / "e", "--storage", url, timeout=120)
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert f"cannot open storage {url}" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("args, match", [
    (["--storage", "postgresql://nouser@127.0.0.1:1/none"], "postgresql://nouser@127.0.0.1:1/none"),
    (["--storage", "notaurl"], "not a URL"),
    (["--only"], "search space is empty"),
    (["--params", "mu=drop", "lambda_pos=drop", "lambda_neg=drop", "omega=drop", "eta_i=drop",
      "eta_d=drop", "1-psi=drop", "epsilon=drop", "beta=drop"], "search space is empty"),
    (["--params", "nope=0:1"], "not a numeric ZLParams field"),
    (["--reps", "2", "--seed-blocks", "3"], "seed_blocks=3 > reps=2"),
    (["--arena", "no-such-layout"], "no-such-layout"),
])
def test_cli_errors_are_clear(tmp_path, capsys, args, match):
    rc = _tune_main()(["--quick", "--no-progress", "--out", str(tmp_path / "e"), *args])
    err = capsys.readouterr().err
    assert rc == 2 and match in err and "Traceback" not in err, err


def test_cli_bad_reference_names_file_and_line(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("# comment\ntrial,successes,n\n0,5,3\n")
    rc = _tune_main()(["--quick", "--out", str(tmp_path / "e"), "--reference", str(bad)])
    assert rc == 2 and f"{bad}, line 3: successes=5 > n=3" in capsys.readouterr().err


def _completed_by_worker(url, name):
    st = optuna.load_study(study_name=name, storage=open_storage(url, heartbeat=None))
    done = [t for t in st.trials if t.state == TrialState.COMPLETE]
    return st, done


def _completed_in_stdout(out: str) -> int:
    for line in out.splitlines():
        if line.startswith("this run:"):
            return int(line.split()[2])
    raise AssertionError(f"no 'this run:' line in {out!r}")


def _two_workers(tmp_path, url, name):
    procs = [subprocess.Popen([sys.executable, str(TUNE), *TINY, "--rounds", "2", "--seed", str(s),
                               "--storage", url, "--study-name", name, "--out", tmp_path / f"w{s}"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
             for s in (1, 2)]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (o, e) in zip(procs, outs):
        assert p.returncode == 0, e[-2000:]
    n_each = [_completed_in_stdout(o) for o, _ in outs]
    st, done = _completed_by_worker(url, name)
    workers = {t.user_attrs["worker"] for t in done}
    assert len(workers) == 2, workers
    assert len(done) == sum(n_each), (len(done), n_each)
    assert not [t for t in st.trials if t.state == TrialState.RUNNING]
    assert len({t.number for t in st.trials}) == len(st.trials) == 2 * 2 * 4


def test_two_workers_share_one_sqlite_storage(tmp_path):
    _two_workers(tmp_path, f"sqlite:///{tmp_path}/shared.db", "shared")


def test_killed_worker_resumes_without_losing_trials(tmp_path):
    url = f"sqlite:///{tmp_path}/k.db"
    args = [sys.executable, str(TUNE), "--trials", "5", "--moves", "10", "--batch", "4", "--reps",
            "2", "--no-progress", "--storage", url, "--study-name", "k", "--out", tmp_path / "k",
            "--heartbeat", "1", "--grace", "2", "--rounds", "200"]
    p = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)
    try:
        deadline = time.time() + 180
        while time.time() < deadline:
            time.sleep(0.5)
            try:
                st, done = _completed_by_worker(url, "k")
            except (KeyError, StorageError, Exception):
                continue
            # kill once a round has completed and the next one is running
            if len(done) >= 4 and any(t.state == TrialState.RUNNING for t in st.trials):
                break
        else:
            pytest.fail("the worker completed no round in 180 s")
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait()
    st, done = _completed_by_worker(url, "k")
    before = {t.number: t.value for t in done}
    running = [t.number for t in st.trials if t.state == TrialState.RUNNING]
    with_params = {t.number for t in st.trials if t.state == TrialState.RUNNING and t.params}
    assert before
    time.sleep(2)          # past --grace, for a trial killed before it was given its owner
    r = subprocess.run(args[:-1] + ["1"], capture_output=True, text=True, timeout=240, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    st, done = _completed_by_worker(url, "k")
    after = {t.number: t.value for t in done}
    assert all(after.get(n) == v for n, v in before.items())     # nothing lost or changed
    assert len(after) > len(before)                              # and the study went on
    for n in running:                                            # the killed round: FAIL ...
        assert st.trials[n].state == TrialState.FAIL
    for n in with_params:                                        # ... and its parameters retried
        assert any(t.user_attrs.get("retry_of") == n and t.state in (TrialState.COMPLETE,
                                                                       TrialState.PRUNED)
                   for t in st.trials)
    if running:
        assert "marked FAIL" in r.stdout


# ------------------------------------------------------------------------------------------------
# PostgreSQL (several machines share one server)
def _pg_bin():
    for d in sorted(glob.glob("/usr/lib/postgresql/*/bin"), reverse=True):
        if os.access(f"{d}/initdb", os.X_OK) and os.access(f"{d}/pg_ctl", os.X_OK):
            return d
    d = shutil.which("initdb")
    return os.path.dirname(d) if d else None


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def postgres_url():
    url = os.environ.get("ZLTORCH_TEST_POSTGRES_URL")
    import importlib.util
    if importlib.util.find_spec("psycopg") is None and importlib.util.find_spec("psycopg2") is None:
        pytest.skip("no PostgreSQL driver for Python: pip install 'psycopg[binary]' "
                    "(the lead's 'postgres' extra)")
    if url:
        yield url
        return
    bindir = _pg_bin()
    if bindir is None:
        pytest.skip("no PostgreSQL server binaries (initdb/pg_ctl): apt-get install postgresql, "
                    "or run `eval \"$(bash .ci/postgres.sh start)\"`")
    pre = []
    if os.geteuid() == 0:
        try:
            import pwd
            pwd.getpwnam("postgres")
        except KeyError:
            pytest.skip("running as root and no 'postgres' user to run the server as")
        pre = ["runuser", "-u", "postgres", "--"]
    d = tempfile.mkdtemp(prefix="zltorch-pg-")
    if os.geteuid() == 0:
        shutil.chown(d, "postgres")
    port = _free_port()
    def run(*a):
        return subprocess.run(pre + list(a), capture_output=True, text=True, timeout=120)

    # SQL_ASCII (what initdb makes in the C locale): open_storage must cope with it (its text
    # comes back as bytes unless the client encoding is set; it once failed intermittently)
    r = run(f"{bindir}/initdb", "-D", f"{d}/data", "-A", "trust", "-U", "tuner", "-E", "SQL_ASCII",
            "--locale=C")
    if r.returncode:
        shutil.rmtree(d, ignore_errors=True)
        pytest.skip(f"initdb failed: {r.stderr.strip()[-300:]}")
    r = run(f"{bindir}/pg_ctl", "-D", f"{d}/data", "-l", f"{d}/log", "-w", "-t", "30", "-o",
            f"-p {port} -k {d} -c listen_addresses=127.0.0.1 -c fsync=off", "start")
    if r.returncode:
        log = Path(f"{d}/log").read_text()[-300:] if Path(f"{d}/log").exists() else ""
        shutil.rmtree(d, ignore_errors=True)
        pytest.skip(f"PostgreSQL server did not start: {r.stderr.strip()[-200:]} {log}")
    try:
        r = run(f"{bindir}/createdb", "-h", "127.0.0.1", "-p", str(port), "-U", "tuner", "optuna")
        assert r.returncode == 0, r.stderr
        yield f"postgresql://tuner@127.0.0.1:{port}/optuna"
    finally:
        run(f"{bindir}/pg_ctl", "-D", f"{d}/data", "-m", "fast", "-w", "stop")
        shutil.rmtree(d, ignore_errors=True)


def test_two_workers_share_one_postgres_server(tmp_path, postgres_url):
    _two_workers(tmp_path, postgres_url, f"pg-{uuid.uuid4().hex[:8]}")


# ------------------------------------------------------------------------------------------------
# the shipped reference curve: honest provenance, and regenerable by the command in its header
def test_shipped_reference_is_labelled_simulated_and_regenerates(tmp_path, capsys):
    text = REFERENCE.read_text()
    assert "NOT data from Gutnisky & Zanutto" in text and "# seed: 0" in text
    cmd = next(ln for ln in text.splitlines() if ln.startswith("# command:"))
    argv = cmd.split("make_reference.py", 1)[1].split()
    mod = load_script("fitting/make_reference.py")
    assert mod.main(argv + ["--out", str(tmp_path / "again.csv")]) == 0
    def strip(t):
        return [ln for ln in t.splitlines() if not ln.startswith("#")]

    assert strip((tmp_path / "again.csv").read_text()) == strip(text), (
        f"the engine no longer reproduces {REFERENCE.name}; if the change is intended, regenerate "
        f"it: {cmd[len('# command: '):]}")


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
    storage = os_mod.open_storage(f"sqlite:///{tmp_path / 'fresh.db'}", heartbeat=None)
    assert storage is not None and len(calls) == 2

    def broken(url, engine_kwargs, hb):
        calls.append(url)
        raise RuntimeError("disk I/O error")

    monkeypatch.setattr(storage_mod, "_rdb_storage", broken)
    calls.clear()
    with pytest.raises(os_mod.StorageError, match="disk I/O error"):
        os_mod.open_storage(f"sqlite:///{tmp_path / 'other.db'}", heartbeat=None)
    assert len(calls) == 1
