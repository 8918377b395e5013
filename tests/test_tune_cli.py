"""fitting/tune.py, the command: help, --quick, clear errors, several workers on one SQLite or
PostgreSQL storage (a killed worker resumes without losing a trial), and the shipped reference
curve (honestly labelled, regenerable by the command in its header). These run the real engine at
tiny sizes. The PostgreSQL test takes conftest's ``postgres_url`` fixture."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

optuna = pytest.importorskip("optuna")
from optuna.trial import TrialState  # noqa: E402

from conftest import load_script  # noqa: E402
from zltorch.studies.storage import StorageError, open_storage  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
TUNE = ROOT / "fitting" / "tune.py"
REFERENCE = ROOT / "fitting" / "references" / "zl_table3_paper_r20_t40_m12_seed0.csv"
OUTPUTS = ("best_params.json", "fit_vs_reference.png", "optuna_history.png",
           "optuna_importance.png", "trials.csv")
# tiny real-engine settings for the worker tests
TINY = ["--trials", "3", "--moves", "4", "--batch", "4", "--reps", "2", "--no-progress"]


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
    r = _tune("--quick", "--out", tmp_path / "q")
    assert r.returncode == 0, r.stderr[-2000:]
    for f in OUTPUTS + ("study.db",):
        assert (tmp_path / "q" / f).stat().st_size > 0, f
    best = json.loads((tmp_path / "q" / "best_params.json").read_text())
    assert best["n_complete"] >= 1 and best["objective"] == "fit"
    assert "best value" in r.stdout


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


def test_two_workers_share_one_postgres_server(tmp_path, postgres_url):
    _two_workers(tmp_path, postgres_url, f"pg-{uuid.uuid4().hex[:8]}")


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

